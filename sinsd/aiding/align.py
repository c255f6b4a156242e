"""Heading alignment in motion: a Gaussian sum over yaw (docs/aiding.md).

A MEMS gyro cannot find north (its bias is tens of times the Earth rate), so a vehicle with
no heading source aligns while it moves. :class:`YawBank` runs K extended Kalman filters of
the nav model, identical but for their initial yaw ψ_k = ψ₀ + 2πk/K, each with a yaw SD
of half the spacing; each is propagated with the same IMU epochs (the pre-integrated
increments are shared) and updated with the same GNSS measurements. Their weights follow the
measurements' likelihoods::

    log w_k ← log w_k − ½ (ν_kᵀ S_k⁻¹ ν_k + log det S_k),   then normalised

The bank's yaw is the weighted circular mean ψ̄ = atan2(Σ w_k sin ψ_k, Σ w_k cos ψ_k) and its
SD σ_ψ² = Σ w_k (wrap(ψ_k − ψ̄)² + σ_k²). The heading is decided when σ_ψ stays below
``accept_sd_rad`` (15° by default) for ``accept_updates`` consecutive updates; the main filter
then starts from the most probable member. At rest the GNSS velocity carries no heading and
the weights stay where they are; acceleration and turns decide it.

The initial attitude covariance of member k is that of roll/pitch errors ``tilt_sd_rad`` and
a yaw error σ_yaw about the NED down axis, expressed in the body frame of the nav model's
right-perturbation: P_θ = Rᵀ diag(σ_t², σ_t², σ_yaw²) R. Position and velocity come from
``initial_belief`` (NED SDs, held in the tangent's body-frame blocks as Rᵀ diag(σ²) R).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from sinsd import quat
from sinsd.filters.base import Filter, Gaussian
from sinsd.filters.registry import make_filter
from sinsd.models.base import Measurement
from sinsd.models.nav import DTH, ImuEpoch, NavModel

Array = NDArray[np.float64]


def wrap(a: Array | float) -> Array | float:
    """Angle(s) wrapped to [−π, π)."""
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class YawBankSettings:
    """Members, acceptance SD (rad) and the number of consecutive updates below it."""

    members: int = 8
    accept_sd_rad: float = math.radians(15.0)
    accept_updates: int = 5
    tilt_sd_rad: float = math.radians(2.0)


class YawBank:
    """A Gaussian sum over yaw of nav-model EKFs (see the module docstring)."""

    def __init__(self, model: NavModel, *, r_ned: Array, v_ned: Array, roll: float,
                 pitch: float, pos_sd: float, vel_sd: float, yaw0: float = 0.0,
                 settings: YawBankSettings | None = None) -> None:
        self.model = model
        self.settings = s = settings or YawBankSettings()
        if s.members < 2:
            raise ValueError(f"members must be ≥ 2 (got {s.members})")
        self.filter: Filter = make_filter("ekf", model)
        spacing = 2 * math.pi / s.members
        self.yaw_sd0 = spacing / 2
        self.beliefs: list[Gaussian] = []
        for k in range(s.members):
            q = quat.from_euler(roll, pitch, float(wrap(yaw0 + k * spacing)))
            x, P = model.initial_belief(r_ned=r_ned, v_ned=v_ned, q=q, pos_sd=pos_sd,
                                        vel_sd=vel_sd, att_sd_rad=s.tilt_sd_rad)
            R = quat.dcm(q)
            P[DTH, DTH] = R.T @ np.diag([s.tilt_sd_rad**2, s.tilt_sd_rad**2,
                                         self.yaw_sd0**2]) @ R
            self.beliefs.append(self.filter.initialize(x, P))
        self.log_weights = np.full(s.members, -math.log(s.members))
        self._below = 0

    @property
    def weights(self) -> Array:
        return np.exp(self.log_weights)

    def yaws(self) -> Array:
        """Each member's yaw (rad)."""
        return np.array([float(quat.to_euler(b.x[6:10])[2]) for b in self.beliefs])

    def yaw(self) -> tuple[float, float]:
        """(ψ̄, σ_ψ) of the bank, rad (module docstring)."""
        w, psi = self.weights, self.yaws()
        mean = math.atan2(float(w @ np.sin(psi)), float(w @ np.cos(psi)))
        var_k = np.array([_yaw_var(b) for b in self.beliefs])
        var = float(w @ (np.asarray(wrap(psi - mean)) ** 2 + var_k))
        return mean, math.sqrt(var)

    def predict(self, u: ImuEpoch) -> None:
        """Every member over the epoch ``u``."""
        self.beliefs = [self.filter.predict(b, u.duration, u=u) for b in self.beliefs]

    def update(self, y: Array, R: Array, measurement: Measurement) -> None:
        """Every member with one measurement; weights by its likelihood."""
        out, ll = [], np.empty(len(self.beliefs))
        for k, b in enumerate(self.beliefs):
            nb, d = self.filter.update(b, y, R, measurement=measurement)
            out.append(nb)
            _, logdet = np.linalg.slogdet(d.innovation_cov)
            ll[k] = -0.5 * (d.nis + logdet)
        self.beliefs = out
        lw = self.log_weights + ll
        lw -= lw.max()
        lw -= math.log(float(np.exp(lw).sum()))
        self.log_weights = lw
        _, sd = self.yaw()
        self._below = self._below + 1 if sd < self.settings.accept_sd_rad else 0

    @property
    def decided(self) -> bool:
        """The heading SD has stayed below the acceptance SD long enough."""
        return self._below >= self.settings.accept_updates

    def best(self) -> Gaussian:
        """The most probable member's belief."""
        return self.beliefs[int(np.argmax(self.log_weights))]


def _yaw_var(b: Gaussian) -> float:
    """Variance (rad²) of the yaw of a nav belief: the down component of R δθ."""
    R = quat.dcm(b.x[6:10])
    d = R[2]
    return float(d @ b.P[DTH, DTH] @ d)


@dataclass(frozen=True, eq=False)
class BankBelief:
    """The bank's belief: one Gaussian per member, their normalised log weights, and how many
    consecutive updates the heading SD has stayed below the acceptance SD."""

    members: tuple
    log_weights: Array
    below: int = 0

    @property
    def best(self) -> Gaussian:
        return self.members[int(np.argmax(self.log_weights))]

    @property
    def mean(self) -> Array:
        return self.best.x

    @property
    def cov(self) -> Array:
        return self.best.P


class YawBankFilter(Filter):
    """The Gaussian sum over yaw behind the :class:`~sinsd.filters.base.Filter` interface, so
    the runtime's GNSS fusion drives it like any filter while the heading is unknown.

    ``initialize(x0, P0)`` spreads the members' yaw evenly around x0's (the rest of x0 and
    P0 kept, the attitude block replaced by P_θ = Rᵀ diag(σ_t², σ_t², σ_yaw²) R with σ_t
    from P0's tilt and σ_yaw half the spacing); ``predict`` and ``update`` act on every member
    (the update reweighting them by the likelihood N(ν; 0, S)); ``mean_cov`` and the
    diagnostics are the most probable member's. :meth:`decided` says when the heading SD has
    stayed below the acceptance SD for ``accept_updates`` updates."""

    name = "yaw_bank"

    def __init__(self, model: NavModel, settings: YawBankSettings | None = None) -> None:
        super().__init__(model)
        self.settings = settings or YawBankSettings()
        if self.settings.members < 2:
            raise ValueError(f"members must be ≥ 2 (got {self.settings.members})")
        self.ekf = make_filter("ekf", model)

    def initialize(self, x0: Array, P0: Array, *, rng: np.random.Generator | None = None
                   ) -> BankBelief:
        s = self.settings
        x0 = np.asarray(x0, float)
        P0 = np.asarray(P0, float)
        roll, pitch, yaw0 = (float(a) for a in quat.to_euler(x0[6:10]))
        R0 = quat.dcm(x0[6:10])
        tilt = math.sqrt(max(float(np.mean((R0 @ P0[DTH, DTH] @ R0.T).diagonal()[:2])),
                             s.tilt_sd_rad**2))
        spacing = 2 * math.pi / s.members
        members = []
        for k in range(s.members):
            q = quat.from_euler(roll, pitch, float(wrap(yaw0 + k * spacing)))
            x = x0.copy()
            x[6:10] = q
            P = P0.copy()
            R = quat.dcm(q)
            P[DTH, :] = 0.0
            P[:, DTH] = 0.0
            P[DTH, DTH] = R.T @ np.diag([tilt**2, tilt**2, (spacing / 2) ** 2]) @ R
            members.append(self.ekf.initialize(x, P))
        return BankBelief(tuple(members), np.full(s.members, -math.log(s.members)))

    def predict(self, belief: BankBelief, dt: float, *, u: object = None,
                rng: np.random.Generator | None = None) -> BankBelief:
        return BankBelief(tuple(self.ekf.predict(b, dt, u=u) for b in belief.members),
                          belief.log_weights, belief.below)

    def update(self, belief: BankBelief, y: Array, R: Array, *,
               rng: np.random.Generator | None = None,
               measurement: Measurement | None = None):
        out, ll, diags = [], np.empty(len(belief.members)), []
        for k, b in enumerate(belief.members):
            nb, d = self.ekf.update(b, y, R, measurement=measurement)
            out.append(nb)
            diags.append(d)
            _, logdet = np.linalg.slogdet(d.innovation_cov)
            ll[k] = -0.5 * (d.nis + logdet)
        lw = belief.log_weights + ll
        lw = lw - lw.max()
        lw = lw - math.log(float(np.exp(lw).sum()))
        nb = BankBelief(tuple(out), lw)
        _, sd = self.yaw(nb)
        below = belief.below + 1 if sd < self.settings.accept_sd_rad else 0
        nb = BankBelief(nb.members, lw, below)
        return nb, diags[int(np.argmax(lw))]

    @staticmethod
    def mean_cov(belief: BankBelief) -> tuple[Array, Array]:
        return belief.best.x, belief.best.P

    @staticmethod
    def yaw(belief: BankBelief) -> tuple[float, float]:
        """(ψ̄, σ_ψ) of the bank, rad (module docstring)."""
        w = np.exp(belief.log_weights)
        psi = np.array([float(quat.to_euler(b.x[6:10])[2]) for b in belief.members])
        mean = math.atan2(float(w @ np.sin(psi)), float(w @ np.cos(psi)))
        var_k = np.array([_yaw_var(b) for b in belief.members])
        return mean, math.sqrt(float(w @ (np.asarray(wrap(psi - mean)) ** 2 + var_k)))

    def decided(self, belief: BankBelief) -> bool:
        return belief.below >= self.settings.accept_updates
