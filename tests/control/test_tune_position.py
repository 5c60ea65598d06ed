"""scripts/tune_position.py: the shipped x/y gains meet the constraints the optimiser imposes (margin
floors, step spec) and reject a steady disturbance better than the gains they replaced; PX4's own
position gains, in the same linear form, miss the 45 deg floor."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import sys

import numpy as np
import pytest

from companion.config import load_controller_config
from companion.control import margins as M
from tests.sim.flight import ROOT

spec = importlib.util.spec_from_file_location("tune_position", ROOT / "scripts" / "tune_position.py")
T = importlib.util.module_from_spec(spec)
sys.modules["tune_position"] = T  # dataclasses look their module up
spec.loader.exec_module(T)


@pytest.fixture(scope="module")
def problem():
    return T.Problem(load_controller_config(ROOT / "configs" / "vehicle.yaml").position, "xy")


def test_shipped_xy_gains_are_feasible_and_beat_the_previous(problem):
    p = problem.p
    shipped = problem.evaluate(float(p.lam[0]), float(p.k2[0]), float(p.rho2[0]))
    d = shipped.detail
    assert shipped.feasible, d
    assert d["pm"] >= 45.0 and d["gm"] >= 6.0 and d["gm_low"] >= 6.0
    assert d["over_10"] <= 10.0 and d["settle_10"] <= 3.0 and d["over_80"] <= 10.0 and d["settle_80"] <= 3.0
    previous = problem.evaluate(1.4, 1.61, 16.0)  # the gains of branch `gains`
    assert shipped.cost < 0.7 * previous.cost, (shipped.cost, previous.cost)


def test_px4_default_gains_miss_the_phase_floor(problem):
    """Without their acceleration term PX4's gains have ~34 deg at the floors; with it (as the sweep flies
    them, MPC_XY_VEL_D_ACC 0.2) ~43: under the 45 deg floor either way."""
    bare = T.Problem(problem.p, "xy", kd=0.0)
    px4 = bare.evaluate_lin(T.Point(math.nan, math.nan, math.nan, T.PX4_XY))
    assert not px4.feasible and px4.detail["pm"] < 40.0, px4.detail
    flown = T.Problem(problem.p, "xy", kd=T.PX4_XY_VEL_D_ACC)
    px4 = flown.evaluate_lin(T.Point(math.nan, math.nan, math.nan, T.PX4_XY))
    assert not px4.feasible and 40.0 < px4.detail["pm"] < 45.0, px4.detail


def test_shipped_xy_gains_hold_the_family_margins_and_the_step_tail():
    """The x/y gains with their K_a (configs/vehicle.yaml) against the PX4 attitude loops of 40 family
    airframes of seed 1 (the tuning family, not the sweep's): PM >= 35 deg, GM >= 5 dB; the 0.5 m step's
    tail 4-6 s after it within 1.2 cm RMS (VO 10 and 80 ms); the disturbance RMSE at PX4's level."""
    fam = T.Problem(load_controller_config(ROOT / "configs" / "vehicle.yaml").position, "xy", family=40)
    p = fam.p
    assert fam.kd == pytest.approx(0.2)
    pt = fam.evaluate(float(p.lam[0]), float(p.k2[0]), float(p.rho2[0]))
    d = pt.detail
    assert pt.feasible and d["family_pm"] >= T.FAMILY_PM_MIN and d["family_gm"] >= T.FAMILY_GM_MIN, d
    for vo in (0.01, 0.08):
        t, x = M.simulate_step(fam.loop(pt.lin, M.Conditions(vo_latency_s=vo)), t_end_s=6.5, dt_s=0.005)
        w = (t >= 4.0) & (t < 6.0)
        assert 0.5 * float(np.sqrt(np.mean((x[w] - 1.0) ** 2))) <= 0.012, vo
    assert d["rmse_step_10_15"] < 0.05 and d["rmse_gust_25_30"] < 0.069, d  # PX4 as flown: 0.037, 0.069 m


def test_disturbance_simulation_settles_to_zero_with_an_integrator(problem):
    """A steady acceleration step is integrated out (position error -> 0), and its size at the
    peak scales with the step (the loop is linear)."""
    lin = M.Linearised(1.0, 1.75, 1.1, 0.17)
    loop = M.Loop(lin, 1.0, M.Conditions().inner_xy(), 0.06, 0.01)
    t, p = T.sim_disturbance(loop, lambda t: 1.0, 60.0)
    t2, p2 = T.sim_disturbance(loop, lambda t: 2.0, 60.0)
    assert abs(p[-1]) < 0.01 * np.abs(p).max()
    assert np.allclose(p2, 2.0 * p, atol=1e-9)


def test_accel_feedback_margins_without_the_term_are_the_margins_of_companion_margins():
    loop = M.Loop(M.Linearised(1.0, 1.73, 1.1, 0.174), 1.0, M.LagModel(0.15), 0.05, 0.01)
    mg, r = M.margins(loop, step=False), T.accel_feedback_margins(loop, 0.0)
    assert r["pm"] == pytest.approx(mg.phase_margin_deg, abs=1e-6)
    assert r["wc"] == pytest.approx(mg.crossover_rad_s, rel=1e-6)
    assert r["gm"] == pytest.approx(mg.gain_margin_db, abs=1e-6)
    assert r["gm_low"] == pytest.approx(mg.gain_margin_low_db, abs=1e-6)


def _growth(loop, kd, w, t_end_s=60.0):
    """Peak |p| over the last 3 periods at ``w`` over the 3 before, after a 0.5 s pulse."""
    t, p = T.sim_disturbance(loop, lambda t: 1.0 if t < 0.5 else 0.0, t_end_s, kd=kd)
    per = 2 * math.pi / w
    late, before = t > t_end_s - 3 * per, (t > t_end_s - 6 * per) & (t <= t_end_s - 3 * per)
    return float(np.abs(p[late]).max() / np.abs(p[before]).max())


def test_px4_defaults_as_flown_with_their_acceleration_term_have_43_deg_at_the_floors():
    """The sweep's PX4-style loop feeds back the measured acceleration (MPC_XY_VEL_D_ACC 0.2): judged
    as flown it has ~43 deg at the floors (34 without the term), still under the 45 deg floor; the
    time simulation of the same loop puts the stability edge at an extra delay of PM / w_c."""
    fl = M.Floors().conditions
    loop = M.Loop(T.PX4_XY, 1.0, M.LagModel(fl.inner_lag_s), fl.vo_latency_s, fl.period_s)
    without, with_d = T.accel_feedback_margins(loop, 0.0), T.accel_feedback_margins(loop, T.PX4_XY_VEL_D_ACC)
    assert without["pm"] < 35.0 and 40.0 < with_d["pm"] < 45.0, (without, with_d)
    edge = math.radians(with_d["pm"]) / with_d["wc"]
    g = {f: _growth(dataclasses.replace(loop, extra_delay_s=f * edge), T.PX4_XY_VEL_D_ACC, with_d["wc"])
         for f in (0.8, 1.0, 1.2)}
    assert g[0.8] < 0.5 and 0.8 < g[1.0] < 1.2 and g[1.2] > 2.0, g
