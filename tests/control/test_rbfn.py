"""RBF network (eq 11): centres, features by hand, input normalisation, update law (eq 19)."""

import math

import numpy as np
import pytest

from companion.config import RbfParams
from companion.control.rbfn import RBFN, update_weights

PARAMS = RbfParams(neurons=70, width=1.0, weight_init=0.01, centre_half_range=0.5, seed=3, input_scale=(5.0, 2.0, 25.0))


def test_network_shape_init_and_seeded_centres():
    net = RBFN(PARAMS, seed=3)
    assert net.centres.shape == (70, 9)
    assert np.all(np.abs(net.centres) <= 0.5)
    assert np.array_equal(net.centres, RBFN(PARAMS, seed=3).centres)
    assert not np.array_equal(net.centres, RBFN(PARAMS, seed=4).centres)
    w = net.initial_weights()
    assert w.shape == (70, 3) and np.all(w == 0.01)


def test_features_hand_value():
    net = RBFN(PARAMS, seed=3)
    e, ed, ref = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.0, -1.0]), np.array([10.0, 5.0, 25.0])
    kn = np.tanh(np.concatenate([e / 5.0, ed / 2.0, ref / 25.0]))
    expected = np.exp(-np.sum((kn - net.centres) ** 2, axis=1) / 2.0)  # eq (11), h = 1
    assert net.features(e, ed, ref) == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("target", [(5, 5, 5), (10, 15, 10), (15, 10, 20), (10, 5, 25)])
def test_normalised_network_is_useful_on_sec4_setpoints(target):
    """At the start of each Sec IV-A setpoint (error = -target, at rest) the network is active;
    fed raw, the same inputs leave every Gaussian at ~0."""
    net = RBFN(PARAMS, seed=3)
    ref = np.array(target, dtype=float)
    phi = net.features(-ref, np.zeros(3), ref)
    assert phi.max() > 0.1 and math.log(phi.max()) > -2.5
    raw = np.exp(-np.sum((np.concatenate([-ref, np.zeros(3), ref]) - net.centres) ** 2, axis=1) / 2.0)
    assert raw.max() < 1e-20


def test_features_bounded_below_for_any_input():
    net = RBFN(PARAMS, seed=3)
    huge = np.full(3, 1e6)
    assert net.features(huge, -huge, huge).max() > math.exp(-9 * 1.5**2 / 2)


def test_update_weights_hand_value():
    w = np.full((2, 3), 0.5)
    phi = np.array([0.2, 0.8])
    s_xi = np.array([1.0, -2.0, 0.0])
    dt, rho1, vs = 0.01, 4.0, 0.5
    out = update_weights(w, phi, s_xi, dt / rho1, vs)
    expected = w + dt / rho1 * (np.outer(phi, s_xi) - vs * w)  # eq (19)
    assert out == pytest.approx(expected)
    assert np.all(w == 0.5)  # not modified in place


def test_features_of_floats_equal_features_raw():
    """The single vehicle's path (9 Python floats, the exponent as one augmented mat-vec) is eq (11) to rounding."""
    net = RBFN(PARAMS, seed=3)
    rng = np.random.default_rng(0)
    for kappa in [rng.normal(scale=s, size=9) for s in (0.01, 1.0, 30.0) for _ in range(20)]:
        phi = net.features_of(kappa.tolist())
        assert phi.shape == (70,)
        np.testing.assert_allclose(phi, net.features_raw(kappa), rtol=1e-13, atol=0)
