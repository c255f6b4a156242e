"""Truth trajectories of the paper's two motions (SPEC §4), analytic in closed form.

Each scenario returns, at arbitrary times, the vehicle's position, velocity and attitude in the
NED tangent plane and what an ideal IMU would sense in body axes: the specific force
f_b = C(Q)ᵀ (v̇ − g_n + 2 ω_ie × v) and the inertial rate ω_ib = ω_nb + C(Q)ᵀ ω_ie. The
expressions are analytic, hence independent of the filters' RK4 propagation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinsd import quat
from sinsd.earth import earth_rate_ned, normal_gravity
from sinsd.state import N_STATE, A, Q, R, V, W

Array = NDArray[np.float64]

# Circle of SPEC §4: yaw rate 0.15 rad/s, centripetal acceleration 1 m/s².
CIRCLE_RATE_RADPS = 0.15
CIRCLE_ACCEL_MPS2 = 1.0
# Accel of SPEC §4: 1 m/s² along body x and y, level, constant attitude, from rest.
ACCEL_MPS2 = (1.0, 1.0, 0.0)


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


def trajectory(scenario: str, t: ArrayLike, *, lat0_rad: float = math.radians(56.47),
               h0_m: float = 150.0) -> Truth:
    """Evaluate scenario ``accel``, ``circle`` or ``static`` at times ``t`` (s)."""
    try:
        fn = SCENARIOS[scenario]
    except KeyError:
        raise ValueError(f"unknown scenario {scenario!r}; expected one of: "
                         f"{', '.join(SCENARIOS)}") from None
    t = np.atleast_1d(np.asarray(t, dtype=float))
    r, v, vdot, q, w_nb = fn(t)
    w_ie = earth_rate_ned(lat0_rad)
    g = np.zeros_like(r)
    g[:, 2] = normal_gravity(lat0_rad, h0_m - r[:, 2])
    cor = 2.0 * np.cross(np.broadcast_to(w_ie, v.shape), v)
    f_b = quat.rotate_t(q, vdot - g + cor)
    w_ib = w_nb + quat.rotate_t(q, np.broadcast_to(w_ie, v.shape))
    return Truth(scenario, t, r, v, q, f_b, w_nb, w_ib)


def _accel(t: Array) -> tuple[Array, ...]:
    acc = np.asarray(ACCEL_MPS2)
    tt = t[:, None]
    q = np.zeros((t.size, 4))
    q[:, 0] = 1.0
    return 0.5 * acc * tt**2, acc * tt, np.broadcast_to(acc, (t.size, 3)).copy(), q, \
        np.zeros((t.size, 3))


def _circle(t: Array) -> tuple[Array, ...]:
    om, acc = CIRCLE_RATE_RADPS, CIRCLE_ACCEL_MPS2
    speed = acc / om  # 6.67 m/s; radius speed/om = 44.4 m
    psi = om * t
    c, s = np.cos(psi), np.sin(psi)
    z = np.zeros_like(t)
    r = np.stack([speed / om * s, speed / om * (1.0 - c), z], -1)
    v = np.stack([speed * c, speed * s, z], -1)
    vdot = np.stack([-speed * om * s, speed * om * c, z], -1)
    q = np.stack([np.cos(psi / 2), z, z, np.sin(psi / 2)], -1)
    w = np.stack([z, z, np.full_like(t, om)], -1)
    return r, v, vdot, q, w


def _static(t: Array) -> tuple[Array, ...]:
    z = np.zeros((t.size, 3))
    q = np.zeros((t.size, 4))
    q[:, 0] = 1.0
    return z, z.copy(), z.copy(), q, z.copy()


SCENARIOS = {"accel": _accel, "circle": _circle, "static": _static}
