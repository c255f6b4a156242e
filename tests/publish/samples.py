"""Sample payloads shared by the daemon tests (plausible values, not a simulation)."""

from __future__ import annotations

from sinsd.publish.payloads import Bias, Health, InnovationRecord, Innovations, Pose, Timing


def pose(epoch: int = 0, *, filter: str = "sckf") -> Pose:
    return Pose(t=float(epoch), epoch=epoch, filter=filter,
                position_ned_m=[1.0 * epoch, -2.0, 0.5], position_sigma_m=[3.0, 3.0, 5.0],
                lat_deg=56.47, lon_deg=84.95, alt_m=150.0,
                velocity_ned_mps=[0.1, 0.0, 0.0], velocity_sigma_mps=[0.1, 0.1, 0.1],
                quaternion=[1.0, 0.0, 0.0, 0.0], euler_deg=[0.0, 0.0, 0.0], valid=True)


def bias(epoch: int = 0, *, filter: str = "sckf") -> Bias:
    return Bias(t=float(epoch), epoch=epoch, filter=filter,
                accel_bias_mps2=[-0.02] * 3, accel_bias_mps2_sigma=[0.03] * 3,
                gyro_bias_radps=[-0.0025] * 3, gyro_bias_radps_sigma=[0.003] * 3,
                accel_scale=[0.012] * 3, accel_scale_sigma=[0.002] * 3,
                gyro_scale=[0.002] * 3, gyro_scale_sigma=[0.0002] * 3)


def timing(epoch: int = 0, *, filter: str = "sckf") -> Timing:
    return Timing(t=float(epoch), epoch=epoch, filter=filter, step_ms=3.5, budget_ms=200.0,
                  overrun=False, overruns_total=0, samples=819, latency_ms=0.2)


def health(epoch: int = 0, *, filter: str = "sckf") -> Health:
    return Health(t=float(epoch), epoch=epoch, filter=filter, state="RUNNING",
                  counters={"bad_crc": 0, "gaps": 1, "repairs": 0}, nis=5.8)


def innovations(epoch: int = 0, *, filter: str = "sckf") -> Innovations:
    return Innovations(t=float(epoch), epoch=epoch, filter=filter, records=[
        InnovationRecord(t=epoch - 0.31, kind="position", innovation=[0.4, -0.2, 0.9],
                         variance=[2.5, 2.5, 2.6], test_ratio=0.02, rejected=False),
        InnovationRecord(t=epoch - 0.31, kind="velocity", innovation=[0.05, 0.01, -0.02],
                         variance=[0.1, 0.1, 0.1], test_ratio=0.001, rejected=False)])


ALL = {"pose": pose, "bias": bias, "timing": timing, "health": health,
       "innovations": innovations}
