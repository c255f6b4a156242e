"""GNSS position and velocity as measurements of either model's state (docs/aiding.md).

**nav model** (:class:`NavGnssMeasurement`).

The receiver reports the antenna's position and velocity. With the antenna at the body-frame
lever arm ℓ (m) from the IMU, the state x = (p, v, q, s_a, s_g, b_a, b_g) predicts::

    p_ant = p + R ℓ                       (NED, m)
    v_ant = v + R (ω_eb × ℓ),  ω_eb = (ω̃ − b_g) / (1 + s_g) − Rᵀ ω_ie      (NED, m/s)

with R = C(q) body→NED and ω̃ the gyro reading at the fix's time (rad/s). The Jacobians in
the model's left-invariant tangent (R' = R Exp(δθ), p' = p + R J_l(δθ) ρ_p, v' likewise; at
ξ = 0 a body-frame ρ moves p or v by R ρ) are::

    ∂p_ant/∂ρ_p = R,   ∂p_ant/∂δθ = −R [ℓ×]
    ∂v_ant/∂ρ_v = R,   ∂v_ant/∂δθ = −R [(ω_eb × ℓ)×] + R [ℓ×] [(Rᵀ ω_ie)×]
    ∂v_ant/∂δb_g = R [ℓ×] / (1 + s_g),   ∂v_ant/∂δs_g = R [ℓ×] diag(ω̂_ib / (1 + s_g))

(from ω × ℓ = −[ℓ×] ω and ∂ω̂/∂b_g = −I/(1+s_g), ∂ω̂/∂s_g = −diag(ω̂)/(1+s_g)).

**paper model** (:class:`PaperGnssMeasurement`). The 28-state x = (r, v, Q, a, ω, …) keeps
the quaternion additively and the body's rate relative to the (Earth-fixed) NED frame ω as a
state, so with the rotation C̃ = C(Q)/|Q|² (a pure rotation for any Q ≠ 0, as in the model's
dynamics)::

    p_ant = r + C̃ ℓ,   v_ant = v + C̃ (ω × ℓ)

    ∂p_ant/∂r = I,   ∂p_ant/∂Q = M(Q, ℓ)
    ∂v_ant/∂v = I,   ∂v_ant/∂Q = M(Q, ω × ℓ),   ∂v_ant/∂ω = −C̃ [ℓ×]

with M(Q, b) = ∂(C b)/∂Q / |Q|² − 2 (C b) Qᵀ / |Q|⁴ (``sinsd.models.paper._d_rotate_dq``);
no gyro reading is needed.

**Horizontal velocity** (``kind = "velocity_ne"``, both models): a receiver that reports its
ground speed and course but no vertical speed (MAVLink GPS_RAW_INT's ``vel``/``cog`` without a
GLOBAL_POSITION_INT) measures the first two rows of v_ant, h = (v_ant,N, v_ant,E), with the
first two rows of the velocity Jacobian above.

Noise: the receiver's 1-σ accuracies with floors, σ_p = max(h_acc, floor_p) horizontally and
max(v_acc, floor_p) vertically, σ_v = max(s_acc, floor_v) on each axis; an unknown (NaN)
accuracy takes the configured default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.earth import geodetic_to_ned
from sinsd.models.nav import BG, DBG, DP, DSG, DTH, DV, N_TANGENT, SG, V
from sinsd.models.nav import P as POS
from sinsd.models.nav import Q as QUAT
from sinsd.models.paper import _d_rotate_dq
from sinsd.models.preintegration import skew
from sinsd.state import Q as PQ
from sinsd.state import R as PR
from sinsd.state import V as PV
from sinsd.state import W as PW

Array = NDArray[np.float64]

KINDS = ("position", "velocity", "velocity_ne")
# The rows of the 3-D quantity (position or velocity, NED) each kind measures.
_ROWS = {"position": slice(0, 3), "velocity": slice(0, 3), "velocity_ne": slice(0, 2)}


@dataclass(frozen=True, slots=True)
class GnssNoise:
    """Floors and defaults of the fix's 1-σ accuracies: m for position, m/s for velocity."""

    position_floor_m: float = 0.5
    velocity_floor_mps: float = 0.3
    default_h_acc_m: float = 2.5
    default_v_acc_m: float = 5.0
    default_s_acc_mps: float = 0.5

    def position_sd(self, h_acc_m: float, v_acc_m: float) -> Array:
        """(σ_N, σ_E, σ_D), m."""
        h = self.default_h_acc_m if not math.isfinite(h_acc_m) else h_acc_m
        v = self.default_v_acc_m if not math.isfinite(v_acc_m) else v_acc_m
        f = self.position_floor_m
        return np.array([max(h, f), max(h, f), max(v, f)])

    def velocity_sd(self, s_acc_mps: float) -> Array:
        """(σ_vN, σ_vE, σ_vD), m/s."""
        s = self.default_s_acc_mps if not math.isfinite(s_acc_mps) else s_acc_mps
        return np.full(3, max(s, self.velocity_floor_mps))


class _FixKind:
    """The ``kind`` of a fix measurement, checked, and its dimension (2 for the north-east
    velocity, else 3)."""

    kind: str

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS} (got {self.kind!r})")

    @property
    def dim(self) -> int:
        return 2 if self.kind == "velocity_ne" else 3


@dataclass(frozen=True)
class NavGnssMeasurement(_FixKind):
    """One fix's position or velocity as a function of nav states (see the module docstring).

    ``kind``: ``"position"``, ``"velocity"`` or ``"velocity_ne"`` (north and east only);
    ``lever_arm_b`` (3,) m; ``gyro_radps`` (3,)
    the gyro reading at the fix's time (used by the velocity's lever-arm term);
    ``w_ie_ned`` (3,) the Earth rate in the NED frame, rad/s."""

    kind: str
    lever_arm_b: Array
    gyro_radps: Array
    w_ie_ned: Array


    def _omega_eb(self, x: Array, R: Array) -> tuple[Array, Array]:
        """(ω̂_ib, ω_eb) (…, 3): the corrected body rate and the rate relative to the Earth."""
        w_ib = (self.gyro_radps - x[..., BG]) / (1.0 + x[..., SG])
        w_ie_b = np.einsum("...ji,j->...i", R, self.w_ie_ned)
        return w_ib, w_ib - w_ie_b

    def observe(self, x: Array) -> Array:
        """Predicted antenna position (NED m) or velocity (NED m/s), (…, dim) for x (…, 22)."""
        x = np.asarray(x, dtype=float)
        R = quat.dcm(x[..., QUAT])
        ell = np.asarray(self.lever_arm_b, float)
        if self.kind == "position":
            return x[..., POS] + R @ ell
        _, w_eb = self._omega_eb(x, R)
        v = x[..., V] + np.einsum("...ij,...j->...i", R, np.cross(w_eb, ell))
        return v[..., _ROWS[self.kind]]

    def jacobian(self, x: Array) -> Array:
        """∂h/∂ξ (dim, 21) at one state x (22,), ξ the model's tangent (module docstring)."""
        x = np.asarray(x, dtype=float)
        R = quat.dcm(x[QUAT])
        ell = np.asarray(self.lever_arm_b, float)
        H = np.zeros((3, N_TANGENT))
        if self.kind == "position":
            H[:, DP] = R
            H[:, DTH] = -R @ skew(ell)
            return H
        w_ib, w_eb = self._omega_eb(x, R)
        one_s = 1.0 + x[SG]
        RL = R @ skew(ell)
        H[:, DV] = R
        H[:, DTH] = -R @ skew(np.cross(w_eb, ell)) + RL @ skew(R.T @ self.w_ie_ned)
        H[:, DBG] = RL / one_s
        H[:, DSG] = RL * (w_ib / one_s)
        return H[_ROWS[self.kind]]

    def jacobian_batch(self, X: Array) -> Array:
        """:meth:`jacobian` of every state of X (N, 22) at once: (N, dim, 21)."""
        X = np.asarray(X, dtype=float)
        R = quat.dcm(X[:, QUAT])  # (N, 3, 3)
        ell = np.asarray(self.lever_arm_b, float)
        H = np.zeros((X.shape[0], 3, N_TANGENT))
        RL = R @ skew(ell)
        if self.kind == "position":
            H[:, :, DP] = R
            H[:, :, DTH] = -RL
            return H[:, _ROWS[self.kind]]
        w_ib, w_eb = self._omega_eb(X, R)
        one_s = 1.0 + X[:, SG]
        w_ie_b = np.einsum("nji,j->ni", R, self.w_ie_ned)
        H[:, :, DV] = R
        H[:, :, DTH] = -R @ skew_batch(np.cross(w_eb, ell)) + RL @ skew_batch(w_ie_b)
        H[:, :, DBG] = RL / one_s[:, None, :]
        H[:, :, DSG] = RL * (w_ib / one_s)[:, None, :]
        return H[:, _ROWS[self.kind]]


@dataclass(frozen=True)
class PaperGnssMeasurement(_FixKind):
    """One fix's position or velocity as a function of the paper model's 28 states (module
    docstring). ``kind``: ``"position"``, ``"velocity"`` or ``"velocity_ne"`` (north and east
    only); ``lever_arm_b`` (3,) m."""

    kind: str
    lever_arm_b: Array


    def _arm(self, x: Array) -> Array:
        """The body-frame vector the attitude rotates: ℓ (position) or ω × ℓ (velocity)."""
        ell = np.asarray(self.lever_arm_b, float)
        if self.kind == "position":
            return np.broadcast_to(ell, (*x.shape[:-1], 3))
        return np.cross(x[..., PW], ell)

    def observe(self, x: Array) -> Array:
        """Predicted antenna position (NED m) or velocity (NED m/s), (…, dim) for x (…, 28)."""
        x = np.asarray(x, dtype=float)
        q = x[..., PQ]
        n = np.sum(q * q, axis=-1)[..., None]
        rot = quat.rotate(q, self._arm(x)) / n
        out = x[..., PR if self.kind == "position" else PV] + rot
        return out[..., _ROWS[self.kind]]

    def jacobian(self, x: Array) -> Array:
        """∂h/∂x (dim, 28) at one state x (28,) (module docstring); also batched,
        (N, dim, 28)."""
        x = np.asarray(x, dtype=float)
        q = x[..., PQ]
        n = np.sum(q * q, axis=-1)[..., None, None]
        b = self._arm(x)
        C = quat.dcm(q)
        H = np.zeros((*x.shape[:-1], 3, x.shape[-1]))
        i3 = np.arange(3)
        pos = self.kind == "position"
        H[..., i3, (PR.start if pos else PV.start) + i3] = 1.0
        Cb = np.einsum("...ij,...j->...i", C, b)
        H[..., PQ] = _d_rotate_dq(q, b) / n - 2.0 * Cb[..., :, None] * q[..., None, :] / n**2
        if not pos:
            ell = np.asarray(self.lever_arm_b, float)
            H[..., PW] = -(C / n) @ skew(ell)
        return H[..., _ROWS[self.kind], :]

    def jacobian_batch(self, X: Array) -> Array:
        """:meth:`jacobian` of every state of X (N, 28): (N, dim, 28)."""
        return self.jacobian(np.asarray(X, dtype=float))


def skew_batch(v: Array) -> Array:
    """[v×] of every row of v (N, 3): (N, 3, 3)."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


@dataclass(frozen=True)
class StackedMeasurement:
    """Several measurements of one state taken together: h = (h₁, h₂, …), H = [H₁; H₂; …]."""

    parts: tuple

    @property
    def dim(self) -> int:
        return sum(p.dim for p in self.parts)

    def observe(self, x: Array) -> Array:
        return np.concatenate([p.observe(x) for p in self.parts], axis=-1)

    def jacobian(self, x: Array) -> Array:
        return np.concatenate([p.jacobian(x) for p in self.parts], axis=-2)

    def jacobian_batch(self, X: Array) -> Array:
        """[H₁; H₂; …] of every state of X (N, 22): (N, dim, 21)."""
        return np.concatenate([p.jacobian_batch(X) if hasattr(p, "jacobian_batch") else
                               np.stack([p.jacobian(x) for x in X]) for p in self.parts],
                              axis=1)


def fix_to_ned(lat_deg: float, lon_deg: float, alt_m: float,
               origin: tuple[float, float, float]) -> Array:
    """A fix's geodetic position (deg, deg, ellipsoid m) in the NED frame of ``origin``
    (lat0 deg, lon0 deg, h0 m): the exact ECEF difference rotated to NED at the origin."""
    lat0, lon0, h0 = origin
    return np.asarray(geodetic_to_ned(math.radians(lat_deg), math.radians(lon_deg), alt_m,
                                      math.radians(lat0), math.radians(lon0), h0), dtype=float)


def innovation_test_ratio(nu: Array, S: Array, gate_sd: float) -> float:
    """The innovation test ratio r = νᵀ S⁻¹ ν / (gate² · m); the measurement passes when r ≤ 1
    (a gate of ``gate_sd`` standard deviations per component, in the χ² sense)."""
    nu = np.asarray(nu, float)
    L = np.linalg.cholesky(0.5 * (S + S.T))
    z = np.linalg.solve(L, nu)
    return float(z @ z) / (gate_sd**2 * nu.size)


__all__ = ["KINDS", "GnssNoise", "NavGnssMeasurement", "PaperGnssMeasurement",
           "StackedMeasurement", "fix_to_ned", "innovation_test_ratio"]
