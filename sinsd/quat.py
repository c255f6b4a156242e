"""Quaternion and rotation helpers (Hamilton, scalar first, body → nav), batched on axis 0.

``C(Q)`` and ``Ω(ω)`` are the matrices printed under eq. (1) of the paper; ``Ξ(Q)`` is the
4×3 matrix with ``Q̇ = ½ Ω(ω) Q = ½ Ξ(Q) ω``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def dcm(q: ArrayLike) -> NDArray:
    """C(Q): body → nav rotation matrix, ``(..., 3, 3)``; exact for a unit quaternion."""
    q = np.asarray(q, dtype=float)
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)], -1),
        np.stack([2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)], -1),
        np.stack([2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3], -1),
    ], -2)


def rotate(q: NDArray, v: NDArray) -> NDArray:
    """C(Q) v for batched ``q (..., 4)`` and ``v (..., 3)``: row i is Σⱼ C_ij v_j."""
    C = dcm(q)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([C[..., i, 0]*x + C[..., i, 1]*y + C[..., i, 2]*z for i in range(3)], -1)


def rotate_t(q: NDArray, v: NDArray) -> NDArray:
    """C(Q)ᵀ v (nav → body)."""
    qc = np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)
    return rotate(qc, v)


def omega_matrix(w: ArrayLike) -> NDArray:
    """Ω(ω) of eq. (1), ``(..., 4, 4)``."""
    w = np.asarray(w, dtype=float)
    x, y, z = w[..., 0], w[..., 1], w[..., 2]
    o = np.zeros_like(x)
    return np.stack([
        np.stack([o, -x, -y, -z], -1),
        np.stack([x, o, z, -y], -1),
        np.stack([y, -z, o, x], -1),
        np.stack([z, y, -x, o], -1),
    ], -2)


def xi_matrix(q: ArrayLike) -> NDArray:
    """Ξ(Q), ``(..., 4, 3)``: Ω(ω) Q = Ξ(Q) ω, Ξ = [−q_vᵀ; q0 I + [q_v×]]."""
    q = np.asarray(q, dtype=float)
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([-q1, -q2, -q3], -1),
        np.stack([q0, -q3, q2], -1),
        np.stack([q3, q0, -q1], -1),
        np.stack([-q2, q1, q0], -1),
    ], -2)


def multiply(p: ArrayLike, q: ArrayLike) -> NDArray:
    """Hamilton product p ⊗ q, batched."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    p0, p1, p2, p3 = (p[..., i] for i in range(4))
    q0, q1, q2, q3 = (q[..., i] for i in range(4))
    return np.stack([
        p0*q0 - p1*q1 - p2*q2 - p3*q3,
        p0*q1 + p1*q0 + p2*q3 - p3*q2,
        p0*q2 - p1*q3 + p2*q0 + p3*q1,
        p0*q3 + p1*q2 - p2*q1 + p3*q0,
    ], -1)


def conjugate(q: ArrayLike) -> NDArray:
    q = np.asarray(q, dtype=float)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def from_rotvec(phi: ArrayLike) -> NDArray:
    """Quaternion of the rotation vector φ (rad): [cos(|φ|/2), sin(|φ|/2) φ/|φ|]."""
    phi = np.asarray(phi, dtype=float)
    th = np.linalg.norm(phi, axis=-1, keepdims=True)
    half = 0.5 * th
    # sin(x)/x written with np.sinc to stay exact at 0: sin(half)/th = 0.5 sinc(half/π).
    k = 0.5 * np.sinc(half / np.pi)
    return np.concatenate([np.cos(half), k * phi], axis=-1)


def to_rotvec(q: ArrayLike) -> NDArray:
    """Rotation vector (rad) of a unit quaternion, shortest rotation."""
    q = np.asarray(q, dtype=float)
    q = np.where(q[..., :1] < 0, -q, q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    th = 2.0 * np.arctan2(s, q[..., :1])
    k = np.where(s > 1e-12, th / np.where(s > 1e-12, s, 1.0), 2.0)
    return k * v


def from_euler(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> NDArray:
    """Quaternion body → NED from ZYX Euler angles (rad): C = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (0.5 * np.asarray(v, dtype=float) for v in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cr*cp*cy + sr*sp*sy, sr*cp*cy - cr*sp*sy,
                     cr*sp*cy + sr*cp*sy, cr*cp*sy - sr*sp*cy], -1)


def to_euler(q: ArrayLike) -> NDArray:
    """ZYX Euler angles [roll, pitch, yaw] (rad) of a quaternion body → NED."""
    q = np.asarray(q, dtype=float)
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2*(q0*q1 + q2*q3), 1 - 2*(q1*q1 + q2*q2))
    pitch = np.arcsin(np.clip(2*(q0*q2 - q3*q1), -1.0, 1.0))
    yaw = np.arctan2(2*(q0*q3 + q1*q2), 1 - 2*(q2*q2 + q3*q3))
    return np.stack([roll, pitch, yaw], -1)


def attitude_error(q_est: ArrayLike, q_true: ArrayLike) -> NDArray:
    """Small-angle attitude error δθ (rad, body axes) with q_true = q_est ⊗ exp(δθ/2)."""
    return to_rotvec(multiply(conjugate(q_est), q_true))
