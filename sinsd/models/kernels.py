"""The navigation model's inner loops, compiled: pre-integration of an epoch's samples and the
per-state operations (propagation, ⊕, ⊖, manifold mean, the EKF's transition and noise
factor, the second-order moments) on batches of states.

The loops are C (``_navkernels.c``, built with the package; each function there is the
scalar form of an equation documented where it is used: :mod:`sinsd.models.preintegration`,
:mod:`sinsd.models.nav`, :mod:`sinsd.filters.ekf_nav`). They are plain ahead-of-time code —
no JIT, so they run under ``MemoryDenyWriteExecute=`` — and release the GIL. Where the
extension could not be built (no C compiler at install), or with ``SINSD_KERNELS=numpy``,
the model runs its numpy implementation of the same equations instead (:data:`BACKEND` says
which); the two agree to rounding (``tests/models/test_kernels.py``).

The wrappers below allocate the outputs and pass C-contiguous float64 arrays.
"""

from __future__ import annotations

import os

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

BACKENDS = ("c", "numpy")


def _choose() -> tuple[str, object | None]:
    want = os.environ.get("SINSD_KERNELS", "c").strip().lower() or "c"
    if want not in BACKENDS:
        raise ValueError(f"SINSD_KERNELS={want!r}: expected one of {', '.join(BACKENDS)}")
    if want == "numpy":
        return "numpy", None
    try:
        from sinsd.models import _navkernels  # type: ignore[attr-defined]
    except ImportError:
        return "numpy", None
    return "c", _navkernels


BACKEND, _c = _choose()
#: Whether the compiled kernels are in use (else the numpy implementation).
FAST = BACKEND == "c"


def _f(a: object) -> Array:
    return np.ascontiguousarray(a, dtype=np.float64)


def preintegrate(tt: Array, gyro: Array, accel: Array, start0: Array, lin_g: Array,
                 lin_a: Array, gpsd: Array, apsd: Array, point: bool
                 ) -> tuple[Array, Array, Array, Array, Array, Array, Array, Array]:
    """(ΔR (3, 3), its quaternion (4,) with q₀ ≥ 0, Δv, Δp, Δm, Δn (3,), J (5, 3, 6) =
    (J^R_g, J^v_g, J^v_a, J^p_g, J^p_a), Σ (9, 9)) of the samples ``gyro``/``accel`` (K, 3)
    at the times ``tt[1:]`` (``tt`` (K + 1,) starts at t_0); ``start0`` (6,) the corrected
    (ω̂, â) at t_0; ``lin_g``/``lin_a`` (6,) the linearisation point (b, s); ``gpsd``/``apsd``
    (3,) the white-noise PSDs; ``point``: instantaneous samples (else interval means)."""
    K = gyro.shape[0]
    dR, dq = np.empty((3, 3)), np.empty(4)
    dv, dp, dm, dn = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    J, cov = np.empty((5, 3, 6)), np.empty((9, 9))
    _c.preintegrate(K, _f(tt), _f(gyro), _f(accel), _f(start0), _f(lin_g), _f(lin_a),  # type: ignore[union-attr]
                    _f(gpsd), _f(apsd), bool(point), dR, dq, dv, dp, dm, dn, J, cov)
    return dR, dq, dv, dp, dm, dn, J, cov


def propagate(x: Array, lin: Array, Jg: Array, Ja: Array, inc: Array, q_dR: Array,
              q_e: Array, w_ie: Array, T: float, gm_mean: Array, decay: Array, grav: Array
              ) -> tuple[Array, Array, Array, Array, Array, Array]:
    """(x⁺ (N, 22), R_i (N, 3, 3), Δv' (N, 3), Δp' (N, 3), φ_g (N, 3), γ (N,)) for the rows
    of ``x`` (N, 22) over one epoch: ``lin`` (12,) the increments' linearisation point
    (b_g, s_g, b_a, s_a); ``Jg`` (6, 9), ``Ja`` (6, 6) the stacked Jacobians
    [J^R_g J^v_g J^p_g]ᵀ, [J^v_a J^p_a]ᵀ; ``inc`` (4, 3) the rows Δv, Δp, Δm, Δn; the
    quaternions of ΔR and Exp(−ω_ie T); ω_ie (3,); T s; the Gauss–Markov mean and decay
    e^(−T/τ) (12,); ``grav`` (γ₀, k, h₀, a, h_min, h_max) of the gravity model."""
    N = x.shape[0]
    out, Ri = np.empty((N, 22)), np.empty((N, 3, 3))
    dv, dp, pg, gam = np.empty((N, 3)), np.empty((N, 3)), np.empty((N, 3)), np.empty(N)
    _c.propagate(N, _f(x), _f(lin), _f(Jg), _f(Ja), _f(inc), _f(q_dR), _f(q_e),  # type: ignore[union-attr]
                 _f(w_ie), float(T), _f(gm_mean), _f(decay), _f(grav), out, Ri, dv, dp, pg,
                 gam)
    return out, Ri, dv, dp, pg, gam


def retract(x: Array, dx: Array) -> Array:
    """x ⊕ ξ for the rows of ``x`` (N, 22) and ``dx`` (N, 21), either with one row
    (broadcast); the quaternion is not renormalised."""
    out = np.empty((max(x.shape[0], dx.shape[0]), 22))
    _c.retract(x.shape[0], _f(x), dx.shape[0], _f(dx), out)  # type: ignore[union-attr]
    return out


def difference(x: Array, y: Array) -> Array:
    """x ⊖ y for the rows of ``x`` and ``y`` (N, 22), either with one row (broadcast)."""
    out = np.empty((max(x.shape[0], y.shape[0]), 21))
    _c.difference(x.shape[0], _f(x), y.shape[0], _f(y), out)  # type: ignore[union-attr]
    return out


def mean(X: Array, w: Array, deviations: bool) -> tuple[Array, Array]:
    """(x̄ (22,), X ⊖ x̄ (N, 21) or (0, 21)): the weighted manifold mean of the rows of X."""
    N = X.shape[0]
    out, D = np.empty(22), np.empty((N if deviations else 0, 21))
    _c.mean(N, _f(X), _f(w), bool(deviations), out, D)  # type: ignore[union-attr]
    return out, D


def transition_noise(x: Array, lin: Array, Jg: Array, Ja: Array, inc: Array, q_dR: Array,
                     q_e: Array, w_ie: Array, T: float, gm_mean: Array, decay: Array,
                     grav: Array, dR: Array, J_R_g: Array, Jp_e: Array, Jv_e: Array,
                     L: Array, msd: Array, dgam: float) -> tuple[Array, Array, Array]:
    """(x⁺ (22,), F (21, 21), G (21, 21)) of one state: :func:`propagate`, the transition in
    the left-invariant tangent and the noise factor Q_d = G Gᵀ; ``dR`` (3, 3), ``J_R_g``
    (3, 6), ``Jp_e``/``Jv_e`` (3, 12) of the increments, ``L`` (9, 9) their noise factor,
    ``msd`` (12,) the Gauss–Markov SDs, ``dgam`` ∂γ/∂p_D."""
    out, F, G = np.empty(22), np.empty((21, 21)), np.empty((21, 21))
    _c.transition_noise(_f(x), _f(lin), _f(Jg), _f(Ja), _f(inc), _f(q_dR), _f(q_e),  # type: ignore[union-attr]
                        _f(w_ie), float(T), _f(gm_mean), _f(decay), _f(grav), _f(dR),
                        _f(J_R_g), _f(Jp_e), _f(Jv_e), _f(L), _f(msd), float(dgam), out, F, G)
    return out, F, G


def bch2_moments(idx: Array, val: Array, Saa: Array, Sac: Array, Scc: Array
                 ) -> tuple[Array, Array]:
    """(μ (9,), Q (9, 9)) of b_i = M_ijk a_j c_k from the nonzero entries of M (``idx``
    (n, 3), ``val`` (n,)): μ_i = M_ijk S_ac[j, k],
    Q[i, l] = M_ijk M_lmn (S_aa[j, m] S_cc[k, n] + S_ac[j, n] S_ac[m, k])."""
    mu, Q = np.empty(9), np.empty((9, 9))
    _c.bch2_moments(idx.shape[0], _f(idx), _f(val), _f(Saa), _f(Sac), _f(Scc), mu, Q)  # type: ignore[union-attr]
    return mu, Q


__all__ = ["BACKEND", "BACKENDS", "FAST", "bch2_moments", "difference", "mean", "preintegrate",
           "propagate", "retract", "transition_noise"]
