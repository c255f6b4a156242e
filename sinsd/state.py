"""The paper model's 28-state layout, named once (``docs/model.md`` for the equations).

Each block is a slice into the state vector ``x`` (shape ``(..., 28)``):

====== ==== =====================================================================
block  size meaning
====== ==== =====================================================================
R      3    position, NED, m
V      3    velocity relative to Earth, NED, m/s
Q      4    attitude quaternion body→NED, Hamilton, scalar first (unitless)
A      3    true specific force, body, m/s²
W      3    true angular rate of body relative to nav, body, rad/s
SA     3    accelerometer scale-factor errors (dimensionless)
SW     3    gyro scale-factor errors (dimensionless)
BA     3    accelerometer biases, m/s²
BW     3    gyro biases, rad/s
====== ==== =====================================================================
"""

from __future__ import annotations

R = slice(0, 3)  # position NED, m
V = slice(3, 6)  # velocity NED, m/s
Q = slice(6, 10)  # quaternion body->NED, scalar first
A = slice(10, 13)  # specific force, body, m/s^2
W = slice(13, 16)  # angular rate body rel. nav, body, rad/s
SA = slice(16, 19)  # accelerometer scale-factor errors, 1
SW = slice(19, 22)  # gyro scale-factor errors, 1
BA = slice(22, 25)  # accelerometer biases, m/s^2
BW = slice(25, 28)  # gyro biases, rad/s

N_STATE = 28
N_OBS = 6  # [accel (3) m/s^2, gyro (3) rad/s]

BLOCKS: dict[str, slice] = {
    "r": R, "v": V, "q": Q, "a": A, "w": W, "s_a": SA, "s_w": SW, "b_a": BA, "b_w": BW,
}
UNITS: dict[str, str] = {
    "r": "m", "v": "m/s", "q": "1", "a": "m/s^2", "w": "rad/s",
    "s_a": "1", "s_w": "1", "b_a": "m/s^2", "b_w": "rad/s",
}
# Dimension of the error space: the quaternion's 4 components carry 3 attitude degrees of
# freedom, so NEES is computed on 27 error components (attitude as a rotation vector).
N_ERROR = 27
