"""The batch simulator's compiled Neural-FxSMC (sitl_mock/world/law_kernel.py, ``batch_law="numba"``,
the default) against companion/control's numpy batch (``PositionCascadeBatch``, ``batch_law="numpy"``,
the reference): every trace field (the plant's and the controller's: S, eps_hat, |W_hat|, the
attitude target, thrust, saturation) and every metric to <= 1e-9, on the robustness family
(vehicle.yaml: normalised thrust, gains in acceleration units, feed-forward, acceleration
feedback, anti-windup, payloads, wind, VO) and on hover_payload (sim.yaml: newtons, noisy delayed
sensor), with the network on and held at zero; the sweep's verdicts the same on both."""

from dataclasses import fields, replace

import numpy as np
import pytest

from companion.config import load_controller_config
from companion.control.neural_fxsmc import G_M_S2
from companion.robustness import family, judge, sweep
from sitl_mock.world import law_kernel, offline
from sitl_mock.world.results import SimTrace
from sitl_mock.world.scenario import Scenario, load_scenario

TRACE = [f.name for f in fields(SimTrace)]


def _assert_equal(a, b, tol=1e-9):
    assert a.metrics.stopped == b.metrics.stopped and a.duration_s == b.duration_s
    for f in TRACE:
        x, y = np.asarray(getattr(a.trace, f), float), np.asarray(getattr(b.trace, f), float)
        assert x.shape == y.shape and x.size > 0, f
        assert float(np.max(np.abs(x - y))) <= tol, f
    for f in fields(a.metrics):
        x, y = np.asarray(getattr(a.metrics, f.name)), np.asarray(getattr(b.metrics, f.name))
        if x.dtype.kind in "fc":
            assert np.allclose(x, y, rtol=1e-9, atol=1e-12, equal_nan=True), f.name
        else:
            assert np.array_equal(x, y), f.name


def _both(scs, opts, cfg=None):
    return (offline.run_batch(scs, replace(opts, batch_law="numpy"), config=cfg),
            offline.run_batch(scs, opts, config=cfg))


@pytest.mark.parametrize("network", [True, False])
def test_compiled_law_equals_numpy_batch_on_the_family(network):
    cfg = load_controller_config(sweep.DEFAULT_CONFIG)
    assert cfg.output.thrust_unit == "normalized" and cfg.position.accel_feedforward  # the branches covered
    assert any(np.asarray(cfg.position.accel_feedback) != 0) and cfg.position.gain_unit == "acceleration"
    scs = [Scenario.from_dict(family.case_scenario(0, i), f"case {i}") for i in range(8)]
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", divergence_m=judge.DIVERGENCE_M,
                              stop_on_crash=True, duration_s=8.0, network=network)
    ref, jit = _both(scs, opts, cfg)
    for a, b in zip(ref, jit):
        _assert_equal(a, b)
        assert b.trace.p_enu_m[-1, 2] > 0.5  # airborne: the comparison covers a flight
    w = np.array([b.trace.w_norm[-1] for b in jit])
    assert (w > 0).all() if network else (w == 0).all()


def test_compiled_law_equals_numpy_batch_at_the_limits():
    """A 3 deg tilt limit and thrust_max 0.6: both anti-windup branches, a divergence and a
    vehicle that never takes off, stopped at the same step as the reference, the rest flying on."""
    cfg = load_controller_config(sweep.DEFAULT_CONFIG)
    cfg = replace(cfg, output=replace(cfg.output, tilt_max_deg=3.0, thrust_max=0.6))
    scs = [Scenario.from_dict(family.case_scenario(0, i), f"case {i}") for i in range(4)]
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", divergence_m=judge.DIVERGENCE_M,
                              stop_on_crash=True, duration_s=8.0)
    ref, jit = _both(scs, opts, cfg)
    for a, b in zip(ref, jit):
        _assert_equal(a, b)
    assert {b.metrics.stopped for b in jit} == {"", "diverged", "no take-off"}
    assert all(b.trace.saturated.any() for b in jit) and any(b.trace.thrust.max() == 0.6 for b in jit)
    inside = lambda tr: tr.saturated & (tr.thrust > 0.05) & (tr.thrust < 0.6)  # noqa: E731 (tilt-limited, thrust not clamped)
    assert any(inside(b.trace).any() for b in jit)


def test_compiled_law_equals_numpy_batch_on_hover_payload():
    sc = load_scenario("hover_payload")
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=6.0)  # sim.yaml: newtons
    (a,), (b,) = _both([sc], opts)
    assert b.trace.p_enu_m[-1, 2] > 0.8
    _assert_equal(a, b)


def test_a_diverging_vehicle_stops_alike_and_the_rest_fly_on():
    scs = [load_scenario("hover_payload")] * 2
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=3.0, divergence_m=0.02)
    ref, jit = _both(scs, opts)
    for a, b in zip(ref, jit):
        assert b.metrics.stopped == "diverged"
        _assert_equal(a, b)


def test_sweep_verdicts_equal_on_both_batch_laws():
    jit = sweep.run_case_group(0, [2, 3], ("neural-fxsmc",), duration_s=6.0)
    ref = sweep.run_case_group(0, [2, 3], ("neural-fxsmc",), duration_s=6.0, batch_law="numpy")
    assert [c["results"] for c in jit] == [c["results"] for c in ref]


def test_constants_and_options():
    assert law_kernel.G_M_S2 == G_M_S2
    with pytest.raises(ValueError, match="batch_law"):
        offline.run_batch([load_scenario("hover")], offline.SimOptions(controller="neural-fxsmc", inner="px4",
                                                                       duration_s=0.1, batch_law="fortran"))
