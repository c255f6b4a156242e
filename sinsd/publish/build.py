"""Payloads (``docs/zenoh.md``) from a runtime :class:`~sinsd.runtime.pipeline.Output`. Pure.

Sigmas are square roots of the covariance diagonal; lat/lon/alt convert the NED position
about the estimate's origin (the initial fix); ``euler_deg`` is [roll, pitch, yaw] (ZYX).

The blocks are read through the layout of the output's model (:data:`LAYOUTS`): the state
slice of each quantity in ``x`` and its slice in the covariance ``P``. The paper model's P is
over its 28 states; the nav model's over its 21-dimensional tangent (attitude error a body
rotation vector), so its sensor-error blocks sit one place earlier in P than in x. The paper
model's specific-force and rate states are not published. The nav model's tangent holds p and
v errors in the body frame (ρ_p, ρ_v): its σ are read from the NED covariance
:func:`sinsd.models.nav.ned_covariance` (R P_ρρ Rᵀ), so position and velocity σ are per NED
axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sinsd import quat
from sinsd.earth import ned_to_geodetic
from sinsd.models import nav
from sinsd.publish.payloads import Bias, Health, InnovationRecord, Innovations, Pose, Timing
from sinsd.state import BA, BW, SA, SW, Q, R, V


@dataclass(frozen=True)
class Layout:
    """Where a model keeps what the payloads publish: (x slice, P slice) per quantity."""

    r: tuple[slice, slice]
    v: tuple[slice, slice]
    q: slice
    b_a: tuple[slice, slice]
    b_g: tuple[slice, slice]
    s_a: tuple[slice, slice]
    s_g: tuple[slice, slice]


LAYOUTS: dict[str, Layout] = {
    "paper": Layout(r=(R, R), v=(V, V), q=Q, b_a=(BA, BA), b_g=(BW, BW), s_a=(SA, SA),
                    s_g=(SW, SW)),
    "nav": Layout(r=(nav.P, nav.DP), v=(nav.V, nav.DV), q=nav.Q, b_a=(nav.BA, nav.DBA),
                  b_g=(nav.BG, nav.DBG), s_a=(nav.SA, nav.DSA), s_g=(nav.SG, nav.DSG)),
}


def _finite_or_none(v: float | None) -> float | None:
    return float(v) if v is not None and math.isfinite(v) else None


def _l(v: np.ndarray) -> list[float]:
    return [float(a) for a in v]


def estimate_payloads(out) -> tuple[Pose, Bias] | None:
    """Pose and bias of an output that carries an estimate (else None)."""
    if out.x is None or out.P is None or out.origin is None:
        return None
    name = getattr(out, "model", "paper")
    lay = LAYOUTS[name]
    x, P = out.x, out.P
    if name == "nav":
        P = nav.ned_covariance(x, P)
    sd = np.sqrt(np.maximum(np.diagonal(P), 0.0))

    def pair(b: tuple[slice, slice]) -> tuple[list[float], list[float]]:
        return _l(x[b[0]]), _l(sd[b[1]])

    r, r_sd = pair(lay.r)
    lat0, lon0, h0 = out.origin
    lat, lon, h = ned_to_geodetic(x[lay.r[0]], math.radians(lat0), math.radians(lon0), h0)
    lon_deg = (math.degrees(float(lon)) + 180.0) % 360.0 - 180.0
    q = x[lay.q] / np.linalg.norm(x[lay.q])
    v, v_sd = pair(lay.v)
    common = {"t": out.t, "epoch": out.epoch, "filter": out.filter}
    pose = Pose(**common, position_ned_m=r, position_sigma_m=r_sd,
                lat_deg=math.degrees(float(lat)), lon_deg=lon_deg, alt_m=float(h),
                velocity_ned_mps=v, velocity_sigma_mps=v_sd, quaternion=_l(q),
                euler_deg=_l(np.degrees(quat.to_euler(q))), valid=out.valid)
    (ba, ba_sd), (bg, bg_sd) = pair(lay.b_a), pair(lay.b_g)
    (sa, sa_sd), (sg, sg_sd) = pair(lay.s_a), pair(lay.s_g)
    bias = Bias(**common, accel_bias_mps2=ba, accel_bias_mps2_sigma=ba_sd,
                gyro_bias_radps=bg, gyro_bias_radps_sigma=bg_sd,
                accel_scale=sa, accel_scale_sigma=sa_sd,
                gyro_scale=sg, gyro_scale_sigma=sg_sd)
    return pose, bias


def timing_payload(out, *, latency_ms: float) -> Timing:
    return Timing(t=out.t, epoch=out.epoch, filter=out.filter, step_ms=out.step_ms,
                  budget_ms=out.budget_ms, overrun=out.overrun,
                  overruns_total=out.overruns_total, samples=out.samples,
                  latency_ms=max(0.0, latency_ms))


def health_payload(out) -> Health:
    return Health(t=out.t, epoch=out.epoch, filter=out.filter, state=out.state,
                  counters={k: int(v) for k, v in out.counters.items() if v >= 0},
                  nis=_finite_or_none(out.nis),
                  degraded=[str(r) for r in getattr(out, "degraded", ())],
                  since_aided_s=_finite_or_none(getattr(out, "since_aided_s", None)),
                  gnss_checks_failed=list(getattr(out, "gnss_checks_failed", ())),
                  nis_ratio=_finite_or_none(getattr(out, "nis_ratio", None)))


def innovations_payload(out) -> Innovations | None:
    """The epoch's measurement records, or None when it had none."""
    recs = getattr(out, "innovations", ())
    if not recs:
        return None
    return Innovations(t=out.t, epoch=out.epoch, filter=out.filter, records=[
        InnovationRecord(t=r.t, kind=r.kind, innovation=_l(r.innovation),
                         variance=_l(np.maximum(r.variance, 0.0)),
                         test_ratio=max(float(r.test_ratio), 0.0), rejected=bool(r.rejected))
        for r in recs])
