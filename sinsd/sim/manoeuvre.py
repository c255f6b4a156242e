"""Manoeuvring truth scenarios ``copter`` and ``car``, in closed form at any sample time.

The constant-input scenarios of :mod:`sinsd.sim.truth` fix what the IMU senses and integrate
the navigation equations. These two fix the *motion* instead — position r(t) and attitude
Q(t) as closed forms with analytic derivatives — and derive what an ideal IMU senses, so the
truth is self-consistent to rounding at every time t ≥ 0 (no integrator, no sample grid):

    v = ṙ,   a = r̈,
    f_b = C(Q)ᵀ (a − g_n(r) + 2 ω_ie × v),     g_n = [0, 0, γ(φ0, h0 − r_D)]
    ω_nb: C(Q)ᵀ Ċ(Q) = [ω_nb ×]                (so Q̇ = ½ Ω(ω_nb) Q, as in the model)
    ω_ib = ω_nb + C(Q)ᵀ ω_ie

with the local NED frame fixed to the Earth at the origin (φ0, h0), γ the WGS-84 normal
gravity and ω_ie the Earth rate (frames and units: ``docs/conventions.md``). Attitudes are
ZYX Euler angles, C = Rz(ψ) Ry(θ) Rx(φ) (:func:`sinsd.quat.from_euler`), and the body rate
of Euler angles with rates (φ̇, θ̇, ψ̇) is

    ω_nb = [φ̇ − ψ̇ sin θ,  θ̇ cos φ + ψ̇ sin φ cos θ,  −θ̇ sin φ + ψ̇ cos φ cos θ].

``copter`` — a climbing figure-eight flown by a multirotor (period T = 16 s, Ω = 2π/T):

    r_s = P(u),  P(u) = [A sin u,  B sin 2u,  −H (1 − cos u)],   A = 20 m, B = 7 m, H = 7.5 m

(it climbs 15 m over one lobe and descends over the other), entered from hover by the time
warp u = Ω σ(t), σ̇ = S(t / 6 s) (S the septic smoothstep below; σ = t − 3 s once airborne),
so the copter starts at rest, level, with zero rate; v_s = P′ u̇, a_s = P″ u̇² + P′ ü and
r⃛_s = P‴ u̇³ + 3 P″ u̇ ü + P′ u⃛. On top, vibration as real motion,
r_vib,i = −σ̇ (a_i / ω_v²) sin(ω_v t + ϕ_i) with ω_v = 2π·120 Hz, a = [0.3, 0.3, 0.5] m/s²
and ϕ = [0, 2π/3, 4π/3] (so r̈_vib,i = a_i sin(ω_v t + ϕ_i) once airborne); r = r_s + r_vib.

The attitude is the thrust-aligned one of the smooth motion: yaw along the path's
horizontal tangent, ψ = atan2(P′_E, P′_N) (continuous: the heading of the eight spans less
than a turn around ψ_c = −90°), ψ̇ = u̇ (P′_N P″_E − P′_E P″_N) / (P′_N² + P′_E²), and the
body z axis along τ = [0, 0, g₀] − a_s (g₀ = 9.80665 m/s²), which fixes roll (the
coordinated-turn bank) and pitch (nose down to accelerate). Its rate follows from the jerk:
ż_b = (I − z_b z_bᵀ) τ̇ / |τ|, τ̇ = −r⃛_s, ω_x = −y_b·ż_b, ω_y = x_b·ż_b and
ω_z = (ψ̇ cos θ − ω_y sin φ) / cos φ. On top sits a coning motion Q = Q_f ⊗ exp(ρ),
ρ = ε σ̇ [cos ω_c t, sin ω_c t, 0] with ε = 0.5 mrad and ω_c = 2π·10 Hz, whose body rate is
J_r(ρ) ρ̇ (J_r the right Jacobian of SO(3)), so ω_nb = exp(ρ)ᵀ ω_f + J_r(ρ) ρ̇. The motion is
periodic after the take-off and defined for all t ≥ 0.

``car`` — a 120 s drive on a level road, repeated (each lap starts where the last ended,
heading unchanged): speed s(t) and yaw rate ψ̇(t) are piecewise-constant levels joined by
septic smoothsteps S(x) = 35x⁴ − 84x⁵ + 70x⁶ − 20x⁷ (three continuous derivatives):

=========  ======================================================================
time (s)   manoeuvre
=========  ======================================================================
0–3        at rest, heading north
3–15       accelerate 0 → 20 m/s
18–28      right turn of 90° at 20 m/s (yaw rate π/16 rad/s)
30–36      brake 20 → 10 m/s
38–44      left turn of 90° at 10 m/s (π/9 rad/s)
46–51      brake 10 → 2 m/s
52–60      right turn of 180° at 2 m/s (π/6.5 rad/s)
61–64      stop; at rest until 70
70–78      accelerate 0 → 15 m/s
80–96      left turn of 180° at 15 m/s (π/14 rad/s)
104–112    brake 15 → 0 m/s; at rest until 120
=========  ======================================================================

ψ = ∫ψ̇ (exact, piecewise polynomial), v = s [cos ψ, sin ψ, 0], r = ∫v by 8-point
Gauss–Legendre on a fixed grid (0.5 s cells aligned to the profile's breakpoints) plus the
same rule from the last grid node to t, exact to rounding at any t. The body rolls out of
the turn and pitches with the longitudinal acceleration like a car on its suspension:
φ = −k_φ s ψ̇, θ = k_θ ṡ with k_φ = 0.5°/(m/s²), k_θ = 0.3°/(m/s²).

Envelopes and the self-consistency checks are in ``docs/scenarios.md``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PPoly

from sinsd import quat
from sinsd.earth import earth_rate_ned, normal_gravity

Array = NDArray[np.float64]

MANOEUVRES: tuple[str, ...] = ("copter", "car")

# copter
COPTER_PERIOD_S = 16.0
COPTER_A_M, COPTER_B_M, COPTER_H_M = 20.0, 7.0, 7.5
COPTER_HEADING_CENTRE_RAD = -0.5 * math.pi
COPTER_RAMP_S = 6.0  # take-off from hover into the eight
COPTER_G_REF = 9.80665  # m/s², the gravity the thrust direction balances
VIB_HZ = 120.0
VIB_MPS2 = (0.3, 0.3, 0.5)
VIB_PHASE_RAD = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
CONING_HZ = 10.0
CONING_RAD = 0.5e-3

# car
CAR_LAP_S = 120.0
CAR_ROLL_RAD_PER_MPS2 = math.radians(0.5)
CAR_PITCH_RAD_PER_MPS2 = math.radians(0.3)
# (start s, duration s, new speed m/s)
CAR_SPEED = ((3.0, 12.0, 20.0), (30.0, 6.0, 10.0), (46.0, 5.0, 2.0), (61.0, 3.0, 0.0),
             (70.0, 8.0, 15.0), (104.0, 8.0, 0.0))
# (start s, ramp s, plateau s, turn angle rad; + = right): ψ̇ = angle / (ramp + plateau)
CAR_TURNS = ((18.0, 2.0, 6.0, 0.5 * math.pi), (38.0, 1.5, 3.0, -0.5 * math.pi),
             (52.0, 1.5, 5.0, math.pi), (80.0, 2.0, 12.0, -math.pi))
CAR_GRID_S = 0.5

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def evaluate(scenario: str, t: Array, *, lat0_rad: float, h0_m: float
             ) -> tuple[Array, Array, Array, Array, Array, Array]:
    """``(r_ned, v_ned, q, f_b, w_nb_b, w_ib_b)`` of manoeuvre ``scenario`` at times ``t``
    (s, 1-D, finite, ≥ 0): m, m/s, body→NED quaternion, m/s², rad/s, rad/s."""
    if scenario == "copter":
        r, v, a, q, w_nb = _copter(t)
    elif scenario == "car":
        r, v, a, q, w_nb = _car(t)
    else:
        raise ValueError(f"unknown manoeuvre {scenario!r}; expected one of: "
                         f"{', '.join(MANOEUVRES)}")
    w_ie = np.broadcast_to(earth_rate_ned(lat0_rad), v.shape)
    g_n = np.zeros_like(v)
    g_n[:, 2] = normal_gravity(lat0_rad, h0_m - r[:, 2])
    f_b = quat.rotate_t(q, a - g_n + 2.0 * np.cross(w_ie, v))
    w_ib = w_nb + quat.rotate_t(q, w_ie)
    return r, v, q, f_b, w_nb, w_ib


def euler_rates_to_body(phi: Array, theta: Array, dphi: Array, dtheta: Array, dpsi: Array
                        ) -> Array:
    """ω_nb (rad/s, body) of ZYX Euler angles with rates (φ̇, θ̇, ψ̇), ``(K, 3)``."""
    sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(theta), np.cos(theta)
    return np.stack([dphi - dpsi * st, dtheta * cf + dpsi * sf * ct,
                     -dtheta * sf + dpsi * cf * ct], -1)


# ---------------------------------------------------------------------------- copter

def _ramp(t: Array) -> tuple[Array, Array, Array, Array]:
    """Take-off time warp σ(t) and its first three derivatives: σ̇ = S(t / T_r) rises from
    0 to 1 over the ramp T_r, then σ = t − T_r / 2 (S the septic smoothstep)."""
    tr = COPTER_RAMP_S
    x = np.clip(t / tr, 0.0, 1.0)
    sig = np.where(t < tr, tr * x**5 * (7 - 14 * x + 10 * x**2 - 2.5 * x**3), t - 0.5 * tr)
    d1 = x**4 * (35 - 84 * x + 70 * x**2 - 20 * x**3)
    d2 = 140 * x**3 * (1 - x) ** 3 / tr
    d3 = 420 * x**2 * (1 - x) ** 2 * (1 - 2 * x) / tr**2
    return sig, d1, d2, d3


def _copter(t: Array) -> tuple[Array, Array, Array, Array, Array]:
    om = 2.0 * math.pi / COPTER_PERIOD_S
    sig, e1, e2, e3 = _ramp(t)
    u, u1, u2, u3 = om * sig, om * e1, om * e2, om * e3
    s1, c1, s2, c2 = np.sin(u), np.cos(u), np.sin(2 * u), np.cos(2 * u)
    a_, b_, h_ = COPTER_A_M, COPTER_B_M, COPTER_H_M
    # The path P(u) and its u-derivatives; r_s(t) = P(u(t)).
    p0 = np.stack([a_ * s1, b_ * s2, -h_ * (1.0 - c1)], -1)
    p1 = np.stack([a_ * c1, 2 * b_ * c2, -h_ * s1], -1)
    p2 = np.stack([-a_ * s1, -4 * b_ * s2, -h_ * c1], -1)
    p3 = np.stack([-a_ * c1, -8 * b_ * c2, h_ * s1], -1)
    u1c, u2c, u3c = u1[:, None], u2[:, None], u3[:, None]
    r_s = p0
    v_s = p1 * u1c
    a_s = p2 * u1c**2 + p1 * u2c
    j_s = p3 * u1c**3 + 3 * p2 * u1c * u2c + p1 * u3c

    # Yaw along the path's horizontal tangent P' (the velocity direction once moving),
    # unwrapped about the centre of the heading range.
    tn, te, cn, ce = p1[:, 0], p1[:, 1], p2[:, 0], p2[:, 1]
    cc, sc = math.cos(COPTER_HEADING_CENTRE_RAD), math.sin(COPTER_HEADING_CENTRE_RAD)
    psi = COPTER_HEADING_CENTRE_RAD + np.arctan2(-sc * tn + cc * te, cc * tn + sc * te)
    dpsi = u1 * (tn * ce - te * cn) / (tn**2 + te**2)
    # Body z along the thrust direction τ = g₀ e_D − a_s; roll and pitch from z_b in the
    # yaw frame, z' = Rz(−ψ) z_b = [sin θ cos φ, −sin φ, cos θ cos φ].
    tau = -a_s
    tau[:, 2] += COPTER_G_REF
    n_tau = np.linalg.norm(tau, axis=1, keepdims=True)
    z_b = tau / n_tau
    cy, sy = np.cos(psi), np.sin(psi)
    zx, zy = cy * z_b[:, 0] + sy * z_b[:, 1], -sy * z_b[:, 0] + cy * z_b[:, 1]
    phi = -np.arcsin(zy)
    theta = np.arctan2(zx, z_b[:, 2])
    q_f = quat.from_euler(phi, theta, psi)
    c_f = quat.dcm(q_f)
    tau_dot = -j_s
    zd = (tau_dot - z_b * np.sum(z_b * tau_dot, axis=1, keepdims=True)) / n_tau
    w_x = -np.sum(c_f[:, :, 1] * zd, axis=1)
    w_y = np.sum(c_f[:, :, 0] * zd, axis=1)
    w_z = (dpsi * np.cos(theta) - w_y * np.sin(phi)) / np.cos(phi)
    w_f = np.stack([w_x, w_y, w_z], -1)

    # Coning, faded in with the take-off: Q = Q_f ⊗ exp(ρ), ω = exp(ρ)ᵀ ω_f + J_r(ρ) ρ̇,
    # ρ = ε σ̇ [cos ω_c t, sin ω_c t, 0], J_r(ρ) = I − k1 [ρ×] + k2 [ρ×]².
    wc = 2.0 * math.pi * CONING_HZ
    cs, sn, zero = np.cos(wc * t), np.sin(wc * t), np.zeros_like(t)
    eps = CONING_RAD * e1
    rho = eps[:, None] * np.stack([cs, sn, zero], -1)
    rho_dot = (CONING_RAD * e2)[:, None] * np.stack([cs, sn, zero], -1) \
        + (eps * wc)[:, None] * np.stack([-sn, cs, zero], -1)
    th = eps[:, None]
    small = th < 1e-4  # series: k1 = 1/2 − θ²/24, k2 = 1/6 − θ²/120
    ts = np.where(small, 1.0, th)
    k1 = np.where(small, 0.5 - th**2 / 24, (1.0 - np.cos(ts)) / ts**2)
    k2 = np.where(small, 1 / 6 - th**2 / 120, (ts - np.sin(ts)) / ts**3)
    rxd = np.cross(rho, rho_dot)
    w_c = rho_dot - k1 * rxd + k2 * np.cross(rho, rxd)
    q_c = quat.from_rotvec(rho)
    q = quat.multiply(q_f, q_c)
    w_nb = quat.rotate_t(q_c, w_f) + w_c

    # Vibration, faded in likewise: r_vib = −σ̇ (a_v / ω_v²) sin(ω_v t + ϕ).
    wv = 2.0 * math.pi * VIB_HZ
    ph = wv * t[:, None] + np.asarray(VIB_PHASE_RAD)
    amp = np.asarray(VIB_MPS2) / wv**2
    sv, cv = np.sin(ph), np.cos(ph)
    e1c, e2c, e3c = e1[:, None], e2[:, None], e3[:, None]
    r = r_s - amp * e1c * sv
    v = v_s - amp * (e2c * sv + wv * e1c * cv)
    a = a_s - amp * (e3c * sv + 2 * wv * e2c * cv - wv**2 * e1c * sv)
    return r, v, a, q, w_nb


# ------------------------------------------------------------------------------- car

def _smooth_levels(events: list[tuple[float, float, float]], t_end: float) -> PPoly:
    """Piecewise polynomial that starts at 0 and moves to level ``value`` over
    [t0, t0 + d] by the septic smoothstep, for each ``(t0, d, value)`` in time order."""
    breaks, coefs = [0.0], []
    level = 0.0
    for t0, d, value in events:
        if t0 > breaks[-1]:
            breaks.append(t0)
            coefs.append([0.0] * 7 + [level])
        if t0 < breaks[-1] - 1e-12:
            raise ValueError("profile events overlap")
        dv = value - level
        # level + dv S(τ/d), S(x) = 35x⁴ − 84x⁵ + 70x⁶ − 20x⁷, highest power first
        coefs.append([-20 * dv / d**7, 70 * dv / d**6, -84 * dv / d**5, 35 * dv / d**4,
                      0.0, 0.0, 0.0, level])
        breaks.append(t0 + d)
        level = value
    if t_end > breaks[-1]:
        breaks.append(t_end)
        coefs.append([0.0] * 7 + [level])
    return PPoly(np.array(coefs).T, np.array(breaks))


class _CarProfile:
    """Speed s(t), yaw ψ(t) and their derivatives over one lap, and the lap's positions
    at grid nodes (∫ s [cos ψ, sin ψ] dt by Gauss–Legendre, cell by cell)."""

    def __init__(self) -> None:
        turns = []
        for t0, ramp, plateau, angle in CAR_TURNS:
            rate = angle / (ramp + plateau)
            turns += [(t0, ramp, rate), (t0 + ramp + plateau, ramp, 0.0)]
        self.s = _smooth_levels(list(CAR_SPEED), CAR_LAP_S)
        self.ds, self.dds = self.s.derivative(1), self.s.derivative(2)
        self.dpsi = _smooth_levels(turns, CAR_LAP_S)
        self.psi, self.ddpsi = self.dpsi.antiderivative(1), self.dpsi.derivative(1)
        if abs(float(self.psi(CAR_LAP_S))) > 1e-9:
            raise ValueError("the car's turns must sum to zero over a lap")
        grid = np.union1d(np.arange(0.0, CAR_LAP_S, CAR_GRID_S),
                          np.concatenate([self.s.x, self.dpsi.x]))
        self.grid = grid[grid <= CAR_LAP_S]
        cells = self._gl(self.grid[:-1], self.grid[1:])
        self.r_grid = np.concatenate([np.zeros((1, 2)), np.cumsum(cells, axis=0)])
        self.lap_shift = self.r_grid[-1]

    def velocity(self, t: Array) -> Array:
        psi = self.psi(t)
        return self.s(t)[..., None] * np.stack([np.cos(psi), np.sin(psi)], -1)

    def _gl(self, a: Array, b: Array) -> Array:
        """∫_a^b s [cos ψ, sin ψ] dt per pair (8-point Gauss–Legendre), ``(K, 2)``."""
        half = 0.5 * (b - a)
        nodes = (0.5 * (a + b))[:, None] + half[:, None] * _GL_X
        return half[:, None] * np.einsum("knj,n->kj", self.velocity(nodes), _GL_W)

    def position(self, tau: Array) -> Array:
        k = np.clip(np.searchsorted(self.grid, tau, side="right") - 1, 0, self.grid.size - 2)
        return self.r_grid[k] + self._gl(self.grid[k], tau)


@functools.lru_cache(maxsize=1)
def _car_profile() -> _CarProfile:
    return _CarProfile()


def _car(t: Array) -> tuple[Array, Array, Array, Array, Array]:
    p = _car_profile()
    lap = np.floor(t / CAR_LAP_S)
    tau = np.clip(t - lap * CAR_LAP_S, 0.0, CAR_LAP_S)
    s, ds, dds = p.s(tau), p.ds(tau), p.dds(tau)
    psi, dpsi, ddpsi = p.psi(tau), p.dpsi(tau), p.ddpsi(tau)
    cy, sy = np.cos(psi), np.sin(psi)
    zero = np.zeros_like(t)
    r = np.concatenate([p.position(tau) + lap[:, None] * p.lap_shift, zero[:, None]], 1)
    v = np.stack([s * cy, s * sy, zero], -1)
    a = np.stack([ds * cy - s * dpsi * sy, ds * sy + s * dpsi * cy, zero], -1)
    phi = -CAR_ROLL_RAD_PER_MPS2 * s * dpsi
    dphi = -CAR_ROLL_RAD_PER_MPS2 * (ds * dpsi + s * ddpsi)
    theta, dtheta = CAR_PITCH_RAD_PER_MPS2 * ds, CAR_PITCH_RAD_PER_MPS2 * dds
    q = quat.from_euler(phi, theta, psi)
    return r, v, a, q, euler_rates_to_body(phi, theta, dphi, dtheta, dpsi)
