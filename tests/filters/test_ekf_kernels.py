"""The EKF's float kernels for the paper model (and its span-mean variant) give the model's
batched reference to the bit."""

from __future__ import annotations

import numpy as np
import pytest

from sinsd.filters import ekf_paper
from sinsd.models.paper import SinsModel
from sinsd.models.paper_span import SpanSinsModel
from sinsd.sim.truth import trajectory


def _states(m: SinsModel, rng: np.random.Generator, n: int) -> np.ndarray:
    truth = trajectory("circle", np.linspace(0.0, 60.0, n))
    X = np.zeros((n, 28))
    X[:, :16] = truth.state()[:, :16]
    X[:, 2] = rng.normal(0.0, 5.0, n)  # heights in and beyond the gravity clamp below
    X[:5, 2] = [-200_000.0, 20_000.0, 0.0, -1e5 - 150.0, 1e4 - 150.0]
    X[:, 10:16] += rng.normal(0.0, 0.3, (n, 6))  # rates up to several sub-steps
    X[:, 16:] = m.params.sensor.mean_vector() + rng.normal(0.0, 1e-2, (n, 12))
    X[:, 6:10] += rng.normal(0.0, 1e-3, (n, 4))  # |Q| slightly off 1, as after an RK4 stage
    return X


@pytest.mark.parametrize("dt", [1.0, 0.5, 3.0])
def test_float_kernels_equal_the_reference_bit_for_bit(dt):
    m = SinsModel()
    for x in _states(m, np.random.default_rng(11), 200):
        xr, Fr = m.propagate_jacobian(x, dt)
        xk, Fk = ekf_paper.propagate_jacobian(m, x, dt)
        np.testing.assert_array_equal(xk, xr)
        np.testing.assert_array_equal(Fk, Fr)
        np.testing.assert_array_equal(ekf_paper.observe_jacobian(m, x), m.observe_jacobian(x))


def test_span_kernels_equal_the_span_model_bit_for_bit():
    m = SpanSinsModel()
    rng = np.random.default_rng(12)
    for x in _states(m, rng, 50):
        xs = np.concatenate([x, x[10:16] + rng.normal(0.0, 0.1, 6)])
        xr, Fr = m.propagate_jacobian(xs, 0.1)
        xk, Fk = ekf_paper.span_propagate_jacobian(m, xs, 0.1)
        np.testing.assert_array_equal(xk, xr)
        np.testing.assert_array_equal(Fk, Fr)
        np.testing.assert_array_equal(ekf_paper.span_observe_jacobian(m, xs),
                                      m.observe_jacobian(xs))


def test_inputs_are_refused_as_by_the_model():
    m = SinsModel()
    with pytest.raises(ValueError):
        ekf_paper.propagate_jacobian(m, np.zeros(28) + [0] * 6 + [1] + [0] * 21, 1.0, object())
