"""Truth trajectories of the paper's two motions (and a static one); ``docs/study.md``.

The paper defines its motions by what the IMU senses: "uniformly accelerated motion with an
*apparent* acceleration (specific force) of 1 m/s² along two axes" and "circular motion with a
constant angular rate of 0.15 rad/s and constant normal acceleration of 1 m/s²". So each
scenario fixes a constant body specific force f_b and a constant body rate ω_nb, and the
truth is the solution of the navigation equations (eq. 1: ṙ = v, v̇ = g_n(r) + C(Q) f_b −
2 ω_ie × v, Q̇ = ½ Ω(ω_nb) Q) integrated by SciPy's DOP853 at rtol = atol = 1e-12 with dense
output — a method independent of the filters' fixed-step RK4.

What an ideal IMU senses: f_b, and the inertial rate ω_ib = ω_nb + C(Q)ᵀ ω_ie.

=========  =====================================  ===================  =================
scenario   f_b (body, m/s²)                       ω_nb (body, rad/s)   initial v (NED)
=========  =====================================  ===================  =================
accel      [1, 1, −γ₀]                             0                    0
circle     [0, 1, −γ₀]                             [0, 0, 0.15]         [1/0.15, 0, 0]
static     [0, 0, −γ₀]                             0                    0
=========  =====================================  ===================  =================

γ₀ is normal gravity at the origin, so the level vehicle neither climbs nor sinks at t = 0;
Coriolis then bends the motion slightly (a few mm/s² at these speeds), as the model says.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp

from sinsd import quat
from sinsd.earth import DEFAULT_ORIGIN, earth_rate_ned, normal_gravity
from sinsd.sim import manoeuvre
from sinsd.state import N_STATE, A, Q, R, V, W

Array = NDArray[np.float64]

CIRCLE_RATE_RADPS = 0.15
CIRCLE_ACCEL_MPS2 = 1.0
ACCEL_MPS2 = 1.0


@dataclass(frozen=True)
class Truth:
    """A truth trajectory sampled at times ``t`` (s); arrays are ``(K, ·)``."""

    scenario: str
    t: Array
    r_ned: Array  # m
    v_ned: Array  # m/s
    q: Array  # body -> NED
    f_b: Array  # specific force, body, m/s^2
    w_nb_b: Array  # body rate relative to nav, body, rad/s
    w_ib_b: Array  # body rate relative to inertial space, body, rad/s (gyro truth)

    def state(self) -> Array:
        """The navigation part of the 28-state vector, ``(K, 28)``; sensor errors left 0."""
        x = np.zeros((self.t.size, N_STATE))
        x[:, R], x[:, V], x[:, Q] = self.r_ned, self.v_ned, self.q
        x[:, A], x[:, W] = self.f_b, self.w_nb_b
        return x


@dataclass(frozen=True)
class ScenarioSpec:
    """Constant body specific force (its horizontal part; −γ₀ is added on z) and rate."""

    f_b_horizontal: tuple[float, float]
    w_nb_b: tuple[float, float, float]
    v0_ned: tuple[float, float, float]


SCENARIOS: dict[str, ScenarioSpec] = {
    "accel": ScenarioSpec((ACCEL_MPS2, ACCEL_MPS2), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    "circle": ScenarioSpec((0.0, CIRCLE_ACCEL_MPS2), (0.0, 0.0, CIRCLE_RATE_RADPS),
                           (CIRCLE_ACCEL_MPS2 / CIRCLE_RATE_RADPS, 0.0, 0.0)),
    "static": ScenarioSpec((0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
}
# Every scenario name: the constant-input ones above, then the manoeuvres of
# :mod:`sinsd.sim.manoeuvre` (closed-form motion, no integration).
SCENARIO_NAMES: tuple[str, ...] = (*SCENARIOS, *manoeuvre.MANOEUVRES)


def trajectory(scenario: str, t: ArrayLike, *,
               lat0_rad: float = math.radians(DEFAULT_ORIGIN.lat_deg),
               h0_m: float = DEFAULT_ORIGIN.alt_m) -> Truth:
    """Evaluate a scenario of :data:`SCENARIO_NAMES` at times ``t`` (s, ≥ 0): ``accel``,
    ``circle`` or ``static`` (constant f_b and ω_nb, integrated) or a manoeuvre ``copter`` or
    ``car`` (closed-form motion, :mod:`sinsd.sim.manoeuvre`)."""
    if scenario not in SCENARIO_NAMES:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of: "
                         f"{', '.join(SCENARIO_NAMES)}")
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if t.size and (t.min() < 0 or not np.all(np.isfinite(t))):
        raise ValueError("trajectory times must be finite and >= 0")
    if scenario in manoeuvre.MANOEUVRES:
        return Truth(scenario, t, *manoeuvre.evaluate(scenario, t, lat0_rad=lat0_rad,
                                                      h0_m=h0_m))
    spec = SCENARIOS[scenario]
    t_end = float(t.max()) if t.size else 0.0
    # Solve to a horizon that doubles as needed, so a simulator asking for successive chunks
    # of a long run reuses one cached solution (amortised linear, not quadratic, time).
    horizon = 0.0 if t_end <= 0.0 else 64.0 * 2.0 ** max(0, math.ceil(math.log2(t_end / 64.0)))
    f_b, w_nb, sol = _solve(scenario, lat0_rad, h0_m, horizon)
    z = sol(t).T if sol is not None else np.tile(_z0(spec), (t.size, 1))
    q = z[:, 6:10] / np.linalg.norm(z[:, 6:10], axis=1, keepdims=True)
    k = t.size
    w_ie = earth_rate_ned(lat0_rad)
    w_ib = w_nb + quat.rotate_t(q, np.broadcast_to(w_ie, (k, 3)))
    return Truth(scenario, t, z[:, 0:3], z[:, 3:6], q, np.tile(f_b, (k, 1)),
                 np.tile(w_nb, (k, 1)), w_ib)


def _z0(spec: ScenarioSpec) -> Array:
    return np.concatenate([np.zeros(3), spec.v0_ned, [1.0, 0.0, 0.0, 0.0]])


@functools.lru_cache(maxsize=32)
def _solve(scenario: str, lat0_rad: float, h0_m: float, t_end: float
           ) -> tuple[Array, Array, object]:
    """Constant f_b, ω_nb and the dense DOP853 solution over [0, t_end] (cached: every Monte
    Carlo run of a scenario shares one truth). The step is tolerance-controlled at
    rtol = atol = 1e-12, far tighter than a fixed 100 Hz RK4, and capped at 1 s."""
    spec = SCENARIOS[scenario]
    g0 = float(normal_gravity(lat0_rad, h0_m))
    f_b = np.array([*spec.f_b_horizontal, -g0])
    w_nb = np.asarray(spec.w_nb_b, dtype=float)
    w_ie = earth_rate_ned(lat0_rad)
    om = 0.5 * quat.omega_matrix(w_nb)

    fx, fy, fz = f_b.tolist()
    wx, wy, wz = w_ie.tolist()

    def rhs(_t: float, z: Array) -> Array:
        # v̇ = g_n + C(Q) f_b − 2 ω_ie × v on scalars: the operations (and their order) of
        # quat.dcm/quat.rotate and np.cross on one state, without the batched stacking.
        q = z[6:10]
        vx, vy, vz, q0, q1, q2, q3 = z[3:10].tolist()
        gz = float(normal_gravity(lat0_rad, h0_m - z[2]))
        c00 = q0*q0 + q1*q1 - q2*q2 - q3*q3
        c01 = 2*(q1*q2 - q0*q3)
        c02 = 2*(q1*q3 + q0*q2)
        c10 = 2*(q1*q2 + q0*q3)
        c11 = q0*q0 - q1*q1 + q2*q2 - q3*q3
        c12 = 2*(q2*q3 - q0*q1)
        c20 = 2*(q1*q3 - q0*q2)
        c21 = 2*(q2*q3 + q0*q1)
        c22 = q0*q0 - q1*q1 - q2*q2 + q3*q3
        out = np.empty(10)
        out[0:3] = z[3:6]
        out[3] = (0.0 + (c00*fx + c01*fy + c02*fz)) - 2.0 * (wy*vz - wz*vy)
        out[4] = (0.0 + (c10*fx + c11*fy + c12*fz)) - 2.0 * (wz*vx - wx*vz)
        out[5] = (gz + (c20*fx + c21*fy + c22*fz)) - 2.0 * (wx*vy - wy*vx)
        out[6:10] = om @ q
        return out

    if t_end <= 0.0:
        return f_b, w_nb, None
    sol = solve_ivp(rhs, (0.0, t_end), _z0(spec), method="DOP853", rtol=1e-12, atol=1e-12,
                    dense_output=True, max_step=1.0)
    if not sol.success:
        raise RuntimeError(f"truth integration failed: {sol.message}")
    f_b.setflags(write=False)
    w_nb.setflags(write=False)
    return f_b, w_nb, sol.sol
