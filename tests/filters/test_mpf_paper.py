"""The MPF's structure for the paper model: its block kernels equal the model's reference
F and H, its predict and proposal equal the MPF's general path."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import MPF, Partition
from sinsd.filters.mpf.paper import SINS_PARTITION, PaperStructure, observe_blocks, tangent_blocks
from sinsd.filters.mpf.structure import structure_for
from sinsd.filters.pf_kernels import per_state
from sinsd.models.paper import ModelParams, SinsModel
from sinsd.sim.scenario import make_run
from sinsd.state import SA, SW, A, Q, W
from tests.filters.affine import PART, AffineModel
from tests.filters.test_pf_kernels import _cloud


def test_structure_is_declared_by_model_type() -> None:
    assert isinstance(structure_for(SinsModel()), PaperStructure)
    assert structure_for(AffineModel(coupled=True)) is None
    m = SinsModel()
    assert MPF(m).structured and MPF(m).partition == SINS_PARTITION
    assert not MPF(m, structured=False).structured
    assert not MPF(AffineModel(coupled=True), partition=PART, roughening=0.0).structured
    with pytest.raises(ValueError, match="partition"):
        MPF(AffineModel(coupled=True))
    with pytest.raises(ValueError, match="roughening=0"):
        MPF(AffineModel(coupled=True), partition=Partition((0,), (1, 2, 3), static=(0,)))


def test_tangent_blocks_equal_the_reference_jacobian() -> None:
    m = SinsModel()
    X = _cloud(12, seed=5)
    X[:, W] *= 2.0  # several RK4 sub-steps
    for dt in (1.0, 0.25):
        Xp = tangent_blocks(m, X, dt)[0]
        np.testing.assert_allclose(Xp, m.propagate(X, dt), rtol=1e-14, atol=1e-12)
        # one state at a time: the RK4 sub-steps follow the fastest rate of the batch
        blocks = [tangent_blocks(m, x[None], dt) for x in X]
        T, Jq = (np.concatenate([b[i] for b in blocks]) for i in (1, 2))
        F = per_state(lambda x, h: m.propagate_jacobian(x, h)[1], X, dt)
        rv_aw = np.r_[0:6, 10:16]
        np.testing.assert_allclose(T, F[:, 0:6][:, :, rv_aw], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(Jq, F[:, 6:10, 13:16], rtol=1e-9, atol=1e-14)
        # the structure the blocks leave out
        np.testing.assert_array_equal(F[:, 6:10][:, :, np.r_[0:6, 10:13, 16:28]], 0.0)
        np.testing.assert_array_equal(F[:, 10:16, 10:16], np.broadcast_to(np.eye(6),
                                                                          (12, 6, 6)))


def test_observe_blocks_equal_the_reference_jacobian() -> None:
    X = _cloud(9, seed=6)
    for params in (ModelParams(), ModelParams(earth_rate_in_obs=False)):
        m = SinsModel(params)
        da, a, dw, wib, Hq = observe_blocks(m, X)
        H = m.observe_jacobian(X)
        i3 = np.arange(3)
        np.testing.assert_allclose(H[:, i3, A.start + i3], da, rtol=1e-15)
        np.testing.assert_allclose(H[:, i3, SA.start + i3], a, rtol=1e-15)
        np.testing.assert_allclose(H[:, 3 + i3, W.start + i3], dw, rtol=1e-15)
        np.testing.assert_allclose(H[:, 3 + i3, SW.start + i3], wib, rtol=1e-13)
        np.testing.assert_allclose(H[:, 3:, Q], Hq, rtol=1e-13, atol=1e-18)
        assert np.all(H[:, :3, Q] == 0.0)


def test_static_prior_is_left_invariant_by_the_dynamics() -> None:
    m = SinsModel()
    idx, mean, sd = PaperStructure(m).static_prior()
    x = _cloud(1, seed=7)[0]
    x[idx] = mean
    np.testing.assert_allclose(m.propagate(x, 3.0)[idx], mean, rtol=1e-15)
    _, F = m.propagate_jacobian(x, 3.0)
    G = m.process_noise_factor(x, 3.0)
    phi = np.diagonal(F)[idx]
    np.testing.assert_allclose(phi**2 * sd**2 + (G @ G.T)[idx, idx], sd**2, rtol=1e-12)


def test_structured_predict_equals_general_predict() -> None:
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(2), duration_s=3)
    fast, ref = MPF(m, particles=8), MPF(m, particles=8, structured=False)
    b = fast.initialize(run.x0, run.P0, rng=np.random.default_rng(1))
    b, _ = fast.update(b, run.y[0], run.R, rng=np.random.default_rng(2))
    pf, pr = (f.predict(b, 1.0, rng=np.random.default_rng(3)) for f in (fast, ref))
    assert pf.joint is not None and pr.joint is None
    np.testing.assert_allclose(pf.X, pr.X, rtol=1e-13, atol=1e-12)
    scale = np.sqrt(np.abs(np.diagonal(pr.P, axis1=-2, axis2=-1)))
    np.testing.assert_allclose(pf.P / (scale[:, :, None] * scale[:, None, :]),
                               pr.P / (scale[:, :, None] * scale[:, None, :]), atol=1e-9)


def test_mpf_structured_path_equals_general_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """The structured predict/propose/update (block Jacobians, sparse H, written-out
    triangular solves, the jitter and the tangent-plane projection) changes nothing but
    rounding: same draws, weights, resamplings. The weights now stay flat for tens of
    epochs, so the resampling threshold is raised to make both resample-moves run."""
    monkeypatch.setattr("sinsd.filters.mpf.filter.ESS_FRACTION", 0.98)
    m = SinsModel()
    run = make_run(m, "circle", np.random.default_rng(3), duration_s=14)
    fast, ref = MPF(m, particles=60), MPF(m, particles=60, structured=False)
    assert fast.structured and not ref.structured
    out = []
    for f in (fast, ref):
        g = np.random.default_rng(5)
        b = f.initialize(run.x0, run.P0, rng=g)
        b, _ = f.update(b, run.y[0], run.R, rng=g)
        rec = []
        for k in range(1, run.t.size):
            if k == 6:  # two predicts in a row: the pending blocks are drawn without y
                b = f.predict(b, 0.5, rng=g)
                rec.append((b.mean, b.cov))
                b = f.predict(b, 0.5, rng=g)
                b, d = f.update(b, run.y[k], run.R, rng=g)
            else:
                b, d = f.step(b, 1.0, run.y[k], run.R, rng=g)
            rec.append((b.X, b.P, b.log_weights, b.mean, b.cov, np.array([d.ess, d.nis])))
        out.append(rec)
    resampled = 0
    for a, r in zip(*out, strict=True):
        for u, v in zip(a, r, strict=True):
            np.testing.assert_allclose(u, v, rtol=1e-9, atol=1e-9 * np.abs(v).max())
        resampled += len(a) > 2 and bool(np.all(a[2] == a[2][0]))
    assert resampled >= 2



#####ANTI
