"""Payloads (``docs/zenoh.md``) from a runtime :class:`~sinsd.runtime.pipeline.Output`. Pure.

Sigmas are square roots of the covariance diagonal; lat/lon/alt convert the NED position
about the estimate's origin (the initial fix); ``euler_deg`` is [roll, pitch, yaw] (ZYX).
"""

from __future__ import annotations

import math

import numpy as np

from sinsd import quat
from sinsd.earth import ned_to_geodetic
from sinsd.publish.payloads import Bias, Health, Pose, Timing
from sinsd.state import BA, BW, SA, SW, Q, R, V


def _l(v: np.ndarray) -> list[float]:
    return [float(a) for a in v]


def estimate_payloads(out) -> tuple[Pose, Bias] | None:
    """Pose and bias of an output that carries an estimate (else None)."""
    if out.x is None or out.P is None or out.origin is None:
        return None
    x, sd = out.x, np.sqrt(np.maximum(np.diagonal(out.P), 0.0))
    lat0, lon0, h0 = out.origin
    lat, lon, h = ned_to_geodetic(x[R], math.radians(lat0), math.radians(lon0), h0)
    lon_deg = (math.degrees(float(lon)) + 180.0) % 360.0 - 180.0
    q = x[Q] / np.linalg.norm(x[Q])
    common = {"t": out.t, "epoch": out.epoch, "filter": out.filter}
    pose = Pose(**common, position_ned_m=_l(x[R]), position_sigma_m=_l(sd[R]),
                lat_deg=math.degrees(float(lat)), lon_deg=lon_deg, alt_m=float(h),
                velocity_ned_mps=_l(x[V]), velocity_sigma_mps=_l(sd[V]), quaternion=_l(q),
                euler_deg=_l(np.degrees(quat.to_euler(q))), valid=out.valid)
    bias = Bias(**common, accel_bias_mps2=_l(x[BA]), accel_bias_mps2_sigma=_l(sd[BA]),
                gyro_bias_radps=_l(x[BW]), gyro_bias_radps_sigma=_l(sd[BW]),
                accel_scale=_l(x[SA]), accel_scale_sigma=_l(sd[SA]),
                gyro_scale=_l(x[SW]), gyro_scale_sigma=_l(sd[SW]))
    return pose, bias


def timing_payload(out, *, latency_ms: float) -> Timing:
    return Timing(t=out.t, epoch=out.epoch, filter=out.filter, step_ms=out.step_ms,
                  budget_ms=out.budget_ms, overrun=out.overrun,
                  overruns_total=out.overruns_total, samples=out.samples,
                  latency_ms=max(0.0, latency_ms))


def health_payload(out) -> Health:
    nis = out.nis if out.nis is not None and math.isfinite(out.nis) else None
    return Health(t=out.t, epoch=out.epoch, filter=out.filter, state=out.state,
                  counters={k: int(v) for k, v in out.counters.items() if v >= 0}, nis=nis)
