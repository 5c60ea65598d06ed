"""Closed-loop behaviour of the offline simulator (sitl_mock.world.offline) on the scenarios.

Every run starts at rest on the ground with eps_hat = 0; Neural-FxSMC is never given m or g
(PositionCascade has no such parameter). Gains: configs/sim.yaml + configs/tuned/.
Thresholds are physical: 5 cm hover band, the 16 % payload's weight, 0.5 m in wind.
"""

import numpy as np
import pytest

from sitl_mock.world import offline as sim
from sitl_mock.world.scenario import load_scenario

HOVER_N = 22.54


def _at(tr, t0, t1):
    return (tr.t_s >= t0) & (tr.t_s < t1)


@pytest.fixture(scope="module")
def payload_runs():
    return {c: sim.run("hover_payload", sim.SimOptions(controller=c)) for c in ("neural-fxsmc", "fxsmc")}


@pytest.fixture(scope="module")
def wind_run():
    return sim.run("hover_wind")


def test_takeoff_from_rest_without_mass_or_gravity():
    res = sim.run("hover", sim.SimOptions(duration_s=14.0))
    tr = res.trace
    assert tr.p_enu_m[0, 2] == 0.0 and np.all(tr.eps_hat[0] == 0.0)  # on the ground, nothing learned
    late = _at(tr, 10.0, 14.0)
    assert np.max(np.abs(tr.p_enu_m[late, 2] - 1.0)) < 0.05
    assert np.max(np.linalg.norm(tr.p_enu_m[late, :2], axis=1)) < 0.02
    # eps_hat[z] learned the hover thrust in newtons (ENU sign: minus the weight)
    assert -tr.eps_hat[-1, 2] == pytest.approx(HOVER_N, rel=0.08)
    assert res.real_time_factor > 0 and not res.metrics.diverged  # speed: a benchmark, not a bound


def test_setpoint_jumps_settle_at_every_point():
    sc = load_scenario("hover_jumps")
    res = sim.run(sc)
    tr = res.trace
    points = sc.trajectory["points_enu_m"]
    hold, t0 = sc.trajectory["hold_s"], sc.trajectory["takeoff_s"]
    prev = points[0]
    for i, p in enumerate(points):
        end = t0 + (i + 1) * hold
        window = _at(tr, end - 1.0, end)
        err = np.linalg.norm(tr.p_enu_m[window] - p, axis=1)
        tol = max(0.05, 0.1 * float(np.linalg.norm(np.subtract(p, prev))))  # 5 cm or 10 % of the jump
        assert err.max() < tol, f"jump {i} to {p}: error {err.max():.3f} m (> {tol:.3f}) in the last second of its hold"
        prev = p


def test_payload_16pct_neural_fxsmc_holds_altitude_where_fxsmc_sags(payload_runs):
    n, f = payload_runs["neural-fxsmc"].trace, payload_runs["fxsmc"].trace
    before, attached, after = _at(n, 12, 15), _at(n, 24, 30), _at(n, 40, 45)
    payload_n = 0.16 * 2.3 * 9.8
    # Neural-FxSMC: altitude held, eps_hat[z] rose by about the payload's weight, then returned
    assert np.max(np.abs(n.p_enu_m[attached, 2] - 1.0)) < 0.05
    rise = -n.eps_hat[attached, 2].mean() - (-n.eps_hat[before, 2].mean())
    assert rise == pytest.approx(payload_n, rel=0.3)
    assert np.max(np.abs(n.p_enu_m[after, 2] - 1.0)) < 0.05
    assert -n.eps_hat[after, 2].mean() == pytest.approx(HOVER_N, rel=0.08)
    # FxSMC (nominal m, g, no thrust update): sags while the payload hangs, recovers after
    sag_f = 1.0 - f.p_enu_m[attached, 2].mean()
    sag_n = 1.0 - n.p_enu_m[attached, 2].mean()
    assert sag_f > 0.05 and sag_f > 4 * abs(sag_n)
    assert abs(1.0 - f.p_enu_m[after, 2].mean()) < 0.05


def test_bounded_error_in_wind_and_gusts(wind_run):
    res = wind_run
    tr = res.trace
    windy = _at(tr, 8.0, tr.t_s[-1] + 1)
    err = np.linalg.norm(tr.p_enu_m[windy] - tr.p_ref_enu_m[windy], axis=1)
    assert not res.metrics.diverged and err.max() < 0.5
    # eps_hat[x] leans into the wind (blowing toward +x): a force toward -x, so eps_hat[x] > 0
    assert tr.eps_hat[-1, 0] > 0.5


@pytest.mark.parametrize("scenario", ["hover_payload", "hover_wind"])
def test_ablation_network_off_still_flies_and_reports_contribution(scenario, payload_runs, wind_run, capsys):
    full = payload_runs["neural-fxsmc"] if scenario == "hover_payload" else wind_run
    off = sim.run(scenario, sim.SimOptions(network=False))
    assert np.all(off.trace.w_norm == 0.0)  # W_hat held at zero for the whole flight
    assert np.any(off.trace.eps_hat[:, 2] != 0.0)  # eps_hat still adapts
    assert not off.metrics.diverged
    with capsys.disabled():
        print(f"\n  ablation {scenario}: MSE with network {full.metrics.mse_m2:.5f} m^2, without {off.metrics.mse_m2:.5f};"
              f" thrust chatter {full.metrics.chatter_thrust_per_s:.1f} vs {off.metrics.chatter_thrust_per_s:.1f} N/s;"
              f" torque chatter {full.metrics.chatter_torque_per_s:.1f} vs {off.metrics.chatter_torque_per_s:.1f} N m/s")


def test_deterministic_for_a_seed():
    a = sim.run("hover_payload", sim.SimOptions(duration_s=3.0))
    b = sim.run("hover_payload", sim.SimOptions(duration_s=3.0))
    c = sim.run("hover_payload", sim.SimOptions(duration_s=3.0, seed=7))
    np.testing.assert_array_equal(a.trace.p_enu_m, b.trace.p_enu_m)
    assert not np.array_equal(a.trace.p_enu_m, c.trace.p_enu_m)  # the seed drives the sensor noise


def test_px4_style_cascade_flies_the_payload_scenario():
    res = sim.run("hover_payload", sim.SimOptions(controller="px4"))
    tr = res.trace
    assert np.max(np.abs(tr.p_enu_m[_at(tr, 40, 45), 2] - 1.0)) < 0.05
    assert tr.hover_thrust[-1] == pytest.approx(HOVER_N, rel=0.03)  # its hover-thrust estimator converged
