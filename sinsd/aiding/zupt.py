"""Pseudo-measurements of a vehicle at rest (docs/aiding.md): zero velocity and zero rate.

At rest the velocity is zero, z = 0 = v + n_v (∂v/∂ρ_v = R in the model's left-invariant
tangent, v' = v + R J_l(δθ) ρ_v), and the gyros measure the Earth's rate through
their errors, so the epoch's mean gyro reading ω̄ (K samples) measures the gyro bias::

    ω̄ = (1 + s_g) ⊙ Rᵀ ω_ie + b_g + n,   Cov n = σ_g² / K

with Jacobians (right attitude perturbation, (R Exp δθ)ᵀ ω = (I − [δθ×]) Rᵀ ω)::

    ∂ω̄/∂δb_g = I,   ∂ω̄/∂δs_g = diag(Rᵀ ω_ie),   ∂ω̄/∂δθ = diag(1 + s_g) [(Rᵀ ω_ie)×]

The paper model carries the velocity and the body's rate relative to the NED frame ω as
states, so at rest both are measured directly, z = v = 0 (:class:`PaperZeroVelocity`) and
z = ω = 0 (:class:`PaperZeroRate`), each with H a selection of the state; the epoch's IMU
observation then ties the gyro bias to the rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.models.nav import BG, DBG, DSG, DTH, DV, N_TANGENT, SG, V
from sinsd.models.nav import Q as QUAT
from sinsd.models.preintegration import skew
from sinsd.state import V as PV
from sinsd.state import W as PW

Array = NDArray[np.float64]


@dataclass(frozen=True)
class ZeroVelocity:
    """z = v (NED, m/s), measured as 0 at rest; ∂z/∂ρ_v = R = C(q)."""

    dim: int = 3

    def observe(self, x: Array) -> Array:
        return np.asarray(x, float)[..., V]

    def jacobian(self, x: Array) -> Array:
        H = np.zeros((3, N_TANGENT))
        H[:, DV] = quat.dcm(np.asarray(x, float)[QUAT])
        return H


@dataclass(frozen=True)
class ZeroRate:
    """z = the gyro reading at rest, (1 + s_g) ⊙ Rᵀ ω_ie + b_g (rad/s); ``w_ie_ned`` (3,)."""

    w_ie_ned: Array
    dim: int = 3

    def observe(self, x: Array) -> Array:
        x = np.asarray(x, float)
        R = quat.dcm(x[..., QUAT])
        w_b = np.einsum("...ji,j->...i", R, self.w_ie_ned)
        return (1.0 + x[..., SG]) * w_b + x[..., BG]

    def jacobian(self, x: Array) -> Array:
        x = np.asarray(x, float)
        w_b = quat.dcm(x[QUAT]).T @ self.w_ie_ned
        H = np.zeros((3, N_TANGENT))
        H[:, DBG] = np.eye(3)
        H[:, DSG] = np.diag(w_b)
        H[:, DTH] = (1.0 + x[SG])[:, None] * skew(w_b)
        return H


class _PaperSelection:
    """z = x[block] of the paper model's state, ∂z/∂x the selection of that block."""

    block: slice
    dim = 3

    def observe(self, x: Array) -> Array:
        return np.asarray(x, float)[..., self.block]

    def jacobian(self, x: Array) -> Array:
        x = np.asarray(x, float)
        H = np.zeros((*x.shape[:-1], self.dim, x.shape[-1]))
        i = np.arange(self.dim)
        H[..., i, self.block.start + i] = 1.0
        return H


class PaperZeroVelocity(_PaperSelection):
    """z = v (NED, m/s) of the paper state, measured as 0 at rest."""

    block = PV


class PaperZeroRate(_PaperSelection):
    """z = ω (body rate relative to NED, rad/s) of the paper state, measured as 0 at rest."""

    block = PW
