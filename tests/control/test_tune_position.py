"""scripts/tune_position.py: the shipped x/y gains meet the constraints the optimiser imposes (margin
floors, step spec) and reject a steady disturbance better than the gains they replaced; PX4's own
position gains, in the same linear form, miss the 45 deg floor."""

from __future__ import annotations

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
    px4 = problem.evaluate_lin(T.Point(math.nan, math.nan, math.nan, M.Linearised(0.95, 1.0, 1.8, 0.4)))
    assert not px4.feasible and px4.detail["pm"] < 40.0, px4.detail


def test_disturbance_simulation_settles_to_zero_with_an_integrator(problem):
    """A steady acceleration step is integrated out (position error -> 0), and its size at the
    peak scales with the step (the loop is linear)."""
    lin = M.Linearised(1.0, 1.75, 1.1, 0.17)
    loop = M.Loop(lin, 1.0, M.Conditions().inner_xy(), 0.06, 0.01)
    t, p = T.sim_disturbance(loop, lambda t: 1.0, 60.0)
    t2, p2 = T.sim_disturbance(loop, lambda t: 2.0, 60.0)
    assert abs(p[-1]) < 0.01 * np.abs(p).max()
    assert np.allclose(p2, 2.0 * p, atol=1e-9)
