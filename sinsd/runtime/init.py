"""Initial conditions: from the config at once, or from the first good GNSS fix.

With ``mode = "gnss"`` the pipeline stays in WAIT_INIT until a fix is 3-D (``fix_type`` ≥ 3)
with a known horizontal accuracy at most ``min_accuracy_m`` and (when known) a velocity
accuracy at most ``max_velocity_accuracy_mps``. The fix becomes the NED origin
(``docs/conventions.md``): the estimate starts at r = 0. Attitude comes from the newest
external attitude prior (MAVLink ATTITUDE_QUATERNION) when one arrived, else from the
config's Euler angles.

Items are duck-typed: a fix has ``lat_deg, lon_deg, alt_m, velocity_ned_mps, h_acc_m, v_acc_m,
vel_acc_mps, fix_type``; an attitude prior has ``quaternion`` and ``sigma_rad``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

UNKNOWN_VELOCITY_SD_MPS = 1.0  # for a velocity component the receiver did not give


@dataclass(frozen=True)
class InitialConditions:
    """Origin and start of the estimate. Angles of the origin in degrees, height ellipsoidal;
    ``q`` body→NED; SDs per axis (m, m/s, rad)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    v_ned: tuple[float, float, float]
    q: tuple[float, float, float, float]
    pos_sd: tuple[float, float, float]
    vel_sd: tuple[float, float, float]
    att_sd_rad: tuple[float, float, float]
    source: str = "config"
    t_s: float | None = None  # a fix's time stamp (receive time, s), None for the config


class Initializer:
    def __init__(self, *, mode: str, config_ic: InitialConditions, min_accuracy_m: float,
                 max_velocity_accuracy_mps: float) -> None:
        if mode not in ("config", "gnss"):
            raise ValueError("mode must be 'config' or 'gnss'")
        self.mode = mode
        self.config_ic = config_ic
        self.min_accuracy_m = min_accuracy_m
        self.max_velocity_accuracy_mps = max_velocity_accuracy_mps
        self._fix: InitialConditions | None = None
        self._att: tuple[Array, float] | None = None
        self.counters: dict[str, int] = dict.fromkeys(
            ("gnss.fixes", "gnss.rejected.not_3d", "gnss.rejected.accuracy",
             "gnss.rejected.velocity_accuracy", "gnss.rejected.nonfinite",
             "attitude.priors", "attitude.rejected"), 0)

    def offer(self, item: object) -> None:
        """A GNSS fix or an attitude prior (anything else is ignored)."""
        if hasattr(item, "quaternion"):
            q = np.asarray(item.quaternion, dtype=float)  # type: ignore[attr-defined]
            sd = float(item.sigma_rad)  # type: ignore[attr-defined]
            n = float(np.linalg.norm(q)) if np.isfinite(q).all() else 0.0
            if q.shape != (4,) or not 0.5 < n < 1.5 or not (sd > 0 and math.isfinite(sd)):
                self.counters["attitude.rejected"] += 1
                return
            self.counters["attitude.priors"] += 1
            self._att = (q / n, sd)
        elif hasattr(item, "fix_type"):
            self._offer_fix(item)

    def _offer_fix(self, f: object) -> None:
        c = self.counters
        c["gnss.fixes"] += 1
        lat, lon, alt = float(f.lat_deg), float(f.lon_deg), float(f.alt_m)  # type: ignore
        if not all(math.isfinite(v) for v in (lat, lon, alt)) or abs(lat) > 90:
            c["gnss.rejected.nonfinite"] += 1
            return
        if int(f.fix_type) < 3:  # type: ignore[attr-defined]
            c["gnss.rejected.not_3d"] += 1
            return
        h_acc, v_acc = float(f.h_acc_m), float(f.v_acc_m)  # type: ignore[attr-defined]
        if not (h_acc <= self.min_accuracy_m):  # NaN (unknown) fails too
            c["gnss.rejected.accuracy"] += 1
            return
        vel_acc = float(f.vel_acc_mps)  # type: ignore[attr-defined]
        if math.isfinite(vel_acc) and vel_acc > self.max_velocity_accuracy_mps:
            c["gnss.rejected.velocity_accuracy"] += 1
            return
        cfg = self.config_ic
        v = np.asarray(f.velocity_ned_mps, dtype=float)  # type: ignore[attr-defined]
        known = np.isfinite(v)
        vel_sd = tuple(float(vel_acc if math.isfinite(vel_acc) and vel_acc > 0 else cfg.vel_sd[i])
                       if known[i] else UNKNOWN_VELOCITY_SD_MPS for i in range(3))
        pos_sd = (max(h_acc, 1e-3), max(h_acc, 1e-3),
                  v_acc if math.isfinite(v_acc) and v_acc > 0 else cfg.pos_sd[2])
        self._fix = replace(cfg, lat_deg=lat, lon_deg=((lon + 180.0) % 360.0) - 180.0,
                            alt_m=alt, v_ned=tuple(np.where(known, v, 0.0).tolist()),
                            pos_sd=pos_sd, vel_sd=vel_sd, source="gnss",
                            t_s=float(f.t_s) if hasattr(f, "t_s") else None)

    def conditions(self) -> InitialConditions | None:
        """The conditions to start from now, or None (WAIT_INIT)."""
        ic = self.config_ic if self.mode == "config" else self._fix
        if ic is None:
            return None
        if self._att is not None:
            q, sd = self._att
            ic = replace(ic, q=tuple(q.tolist()), att_sd_rad=(sd, sd, sd))
        return ic
