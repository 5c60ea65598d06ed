"""The mock's second airframe (configs/mock/light_quad.yaml), its validation, and run-time wind
(the control endpoint's set_wind). Pure parts, no real time: the flights are in
tests/daemon/test_airframe_e2e.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl_mock.config import ConfigError, load_config, parse_config
from sitl_mock.world.plant import PlantParams
from sitl_mock.world.disturbances import GustSpec, WindDisturbance, WindSpec
from sitl_mock.world.scenario import Scenario
from sitl_mock.control_endpoint import control_request
from sitl_mock.vehicle import DEFAULT_SCENARIO, Vehicle


def _vehicle(cfg, scenario=None) -> Vehicle:
    return Vehicle(cfg, scenario or Scenario.from_dict(DEFAULT_SCENARIO, plant_overrides=dict(cfg.airframe) or None))


def test_light_quad_is_the_field_reports_vehicle():
    cfg = load_config("light_quad")
    assert cfg.position_source == "vision" and cfg.airframe_name == "light_quad"
    v = _vehicle(cfg)
    pp = v.plant.params
    base = PlantParams()
    assert 1.2 <= pp.mass_kg <= 1.5 and pp.mass_kg < base.mass_kg
    assert 0.5 <= pp.thrust_model_factor <= 0.7 and base.thrust_model_factor == 0.0
    assert 0.05 <= pp.motor_tau_s <= 0.06 and base.motor_tau_s == 0.0
    assert pp.inertia_kg_m2 != base.inertia_kg_m2
    assert all(a / pp.mass_kg > b / base.mass_kg for a, b in zip(pp.drag_xyz_n_s_m, base.drag_xyz_n_s_m))
    hover = pp.thrust_norm_from_n(pp.hover_thrust_n)
    assert abs(hover - 0.63) < 0.01, hover
    assert abs(pp.thrust_n_from_norm(hover) - pp.mass_kg * pp.gravity_m_s2) < 1e-9
    assert pp.rotor_inertia_kg_m2 == 6e-6  # the airframe's, not the default scenario's 1.2e-5
    # PX4's MPC_THR_HOVER stays at its default: the user has not tuned it (the daemon learns the rest)
    assert v.params["MPC_THR_HOVER"] == 0.5
    st = control_request(v, {"cmd": "status"})
    assert st["airframe"] == "light_quad" and abs(st["hover_thrust_norm"] - hover) < 1e-12 and st["wind"] is None


def test_without_an_airframe_the_mock_is_unchanged():
    cfg = load_config("vision")
    assert cfg.airframe == {} and cfg.airframe_name == ""
    v = _vehicle(cfg)
    assert v.plant.params == PlantParams(rotor_inertia_kg_m2=1.2e-5)
    assert v.params["MPC_THR_HOVER"] == 0.4  # the plant's hover thrust, as before
    assert control_request(v, {"cmd": "status"})["airframe"] == "scenario"


def test_airframe_replaces_the_scenarios_plant_keys_and_payload_fractions_follow():
    cfg = parse_config({"airframe": {"mass_kg": 1.4, "max_thrust_n": 30.0}}, "af.yaml")
    sc = Scenario.from_dict({"name": "p", "plant": {"model": "rigid", "mass_kg": 3.0, "rotor_inertia_kg_m2": 1e-5},
                             "payloads": [{"mass_fraction": 0.25, "offset_flu_m": [0.06, 0.03, -0.03]}]},
                            plant_overrides=cfg.airframe)
    assert sc.plant.mass_kg == 1.4 and sc.plant.max_thrust_n == 30.0 and sc.plant.rotor_inertia_kg_m2 == 1e-5
    assert sc.payloads[0].mass_kg == pytest.approx(0.35)
    # a Vehicle given a scenario built without the airframe still flies the airframe
    v = Vehicle(cfg, Scenario.from_dict(DEFAULT_SCENARIO))
    assert v.plant.params.mass_kg == 1.4 and v.plant.params.max_thrust_n == 30.0


@pytest.mark.parametrize("airframe, match", [
    ({"mass_kg": -1}, r"af.yaml: airframe.mass_kg = -1: must be a number in \[0.1, 50.0\]"),
    ({"mass_kg": "heavy"}, r"af.yaml: airframe.mass_kg = 'heavy': must be a number in \[0.1, 50.0\]"),
    ({"thrust_model_factor": 1.5}, r"airframe.thrust_model_factor = 1.5: must be a number in \[0.0, 1.0\]"),
    ({"motor_tau_s": float("nan")}, r"airframe.motor_tau_s = nan: must be a number in \[0.0, 0.5\]"),
    ({"inertia_kg_m2": [0.01, 0.01]}, r"airframe.inertia_kg_m2 = \[0.01, 0.01\]: must be a list of three numbers"),
    ({"inertia_kg_m2": [0.01, 0.0, 0.01]}, r"airframe.inertia_kg_m2\[1\] = 0.0: must be a number in \[1e-05, 10.0\]"),
    ({"drag_xyz_n_s_m": [0.1, 0.1, -0.1]}, r"airframe.drag_xyz_n_s_m\[2\] = -0.1: must be a number in \[0.0, 100.0\]"),
    ({"mass": 1.3}, r"af.yaml: unknown key 'airframe.mass'"),
    ({"gravity_m_s2": 3.7}, r"unknown key 'airframe.gravity_m_s2'"),
    ({"name": 7}, r"airframe.name = 7: must be a string"),
    ({"mass_kg": 1.35, "max_thrust_n": 13.0},
     r"airframe.max_thrust_n = 13.0: the airframe would hover at thrust inf .*allowed hover thrust range \[0.1, 0.8\]"),
    ({"mass_kg": 1.35, "max_thrust_n": 16.0},
     r"airframe.max_thrust_n = 16.0: the airframe would hover at thrust 0.827 .*range \[0.1, 0.8\]"),
    ({"mass_kg": 0.5}, r"airframe.mass_kg = 0.5: the airframe would hover at thrust 0.087"),
])
def test_airframe_errors_name_file_key_value_and_range(airframe, match):
    with pytest.raises(ConfigError, match=match):
        parse_config({"airframe": airframe}, "af.yaml")


def test_airframe_section_must_be_a_mapping():
    with pytest.raises(ConfigError, match="af.yaml: airframe must be a mapping, got list"):
        parse_config({"airframe": [1, 2]}, "af.yaml")


def test_run_time_wind_is_the_scenario_wind_model_drawn_lazily():
    spec = WindSpec((2.0, -1.0, 0.0), 0.35, 3.0, math.inf, GustSpec(1.5, 2.0, 4.0))
    pre = WindDisturbance(spec, np.random.default_rng([5, 12]), 120.0)
    lazy = WindDisturbance(spec, np.random.default_rng([5, 12]), math.inf)
    assert lazy.gust_starts == [] and len(pre.gust_starts) > 10
    ts = np.arange(0.0, 120.0, 0.013)
    assert all(pre.wind_enu_m_s(t) == lazy.wind_enu_m_s(t) for t in ts)
    assert lazy.gust_starts == pre.gust_starts[:len(lazy.gust_starts)] and len(lazy.gust_starts) >= len(pre.gust_starts) - 1


def test_set_wind_validates_and_pushes_the_plant():
    v = _vehicle(load_config("light_quad"))
    for req, match in [
        ({"force_enu_n": [1.0, 0.0]}, r"set_wind: force_enu_n = \[1.0, 0.0\]: must be a list of three numbers"),
        ({"force_enu_n": [1.0, 0.0, 0.0], "gust_n": -0.5}, r"set_wind: gust_n = -0.5: allowed range \[0.0, 50.0\]"),
        ({"force_enu_n": [0.0, 0.0, 0.0], "gust_n": 0.5}, "must be non-zero when gust_n > 0"),
        ({"force_enu_n": [1.0, 0.0, 0.0], "drag_n_s_m": 0}, r"drag_n_s_m = 0: allowed range \(0.0, 100.0\]"),
        ({"force_enu_n": [1.0, 0.0, 0.0], "seed": 1.5}, r"seed = 1.5: must be an integer"),
        ({"force": 1.0}, "set_wind: unknown key 'force'"),
    ]:
        with pytest.raises(ValueError, match=match):
            control_request(v, {"cmd": "set_wind", **req})
    assert control_request(v, {"cmd": "status"})["wind"] is None and not v.wind.hooked

    plant = v.plant
    g = plant.params.gravity_m_s2
    plant.set_state([0.0, 0.0, 5.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    f = np.array([0.6, -0.8, 0.0])  # 1 N
    r = control_request(v, {"cmd": "set_wind", "force_enu_n": f.tolist(), "gust_n": 0.5, "seed": 3})
    assert r["ok"]
    w = control_request(v, {"cmd": "status"})["wind"]
    assert w["force_enu_n"] == f.tolist() and w["gust_n"] == 0.5 and w["since_s"] == v.t_s
    for _ in range(100):  # 0.1 s hovering in the air: the wind accelerates the vehicle by F / m
        plant.step(plant.mass_kg * g, (0.0, 0.0, 0.0), 1e-3)
    force = np.array(v.wind.force_at_rest_enu_n(v.t_s))
    assert np.linalg.norm(force) >= 1.0 - 1e-9 and abs(np.linalg.norm(force[:2] / np.linalg.norm(force[:2])) - 1) < 1e-9
    a = plant.state.v_enu_m_s[:2] / 0.1
    assert np.allclose(a, force[:2] / plant.mass_kg, rtol=0.05), (a, force[:2] / plant.mass_kg)
    # the gusts: 1-cos, peak 0.5 N along the steady force, seeded (the same command gives the same wind)
    t = np.arange(v.t_s, v.t_s + 200.0, 0.01)
    mags = np.array([np.linalg.norm(v.wind.force_at_rest_enu_n(x)) for x in t])
    starts = np.array(v.wind.active.gust_starts)
    active = np.array([np.count_nonzero((starts <= x) & (x < starts + 2.0)) for x in t])  # gusts overlap and add
    assert mags.min() == pytest.approx(1.0) and np.all(mags <= 1.0 + 0.5 * active + 1e-9)
    assert mags[active == 1].max() == pytest.approx(1.5, abs=1e-3) and np.all(mags[active == 0] == pytest.approx(1.0))
    v2 = _vehicle(load_config("light_quad"))
    control_request(v2, {"cmd": "set_wind", "force_enu_n": f.tolist(), "gust_n": 0.5, "seed": 3})
    assert all(v2.wind.force_at_rest_enu_n(x) == v.wind.force_at_rest_enu_n(x) for x in t[::50])
    # off again
    assert control_request(v, {"cmd": "set_wind", "force_enu_n": [0, 0, 0]})["ok"]
    assert control_request(v, {"cmd": "status"})["wind"] is None and v.wind.force_at_rest_enu_n(v.t_s) == [0.0, 0.0, 0.0]
