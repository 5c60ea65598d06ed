"""Scenario files: validation messages, and each disturbance doing what it declares."""

import glob
import math

import numpy as np
import pytest

from sitl_mock.world.body import PlantState
from sitl_mock.world.scenario import Scenario, ScenarioError, load_scenario
from sitl_mock.world.sensors import SensorModel, SensorSpec


@pytest.mark.parametrize("path", sorted(glob.glob("configs/scenarios/*.yaml")))
def test_every_shipped_scenario_loads(path):
    sc = load_scenario(path)
    assert sc.make_plant().on_ground


@pytest.mark.parametrize("data, match", [
    ({"name": "x", "duration_s": -1}, r"duration_s = -1: allowed range \(0"),
    ({"name": "x", "plant": {"model": "quad"}}, r"plant.model = 'quad': allowed values"),
    ({"name": "x", "plant": {"mass": 2}}, r"unknown key 'plant.mass'"),
    ({"name": "x", "payloads": [{"mass_fraction": 0.16, "attach_s": 10, "release_s": 5}]},
     r"payloads\[0\].release_s = 5.0: must be after attach_s = 10.0"),
    ({"name": "x", "payloads": [{"attach_s": 1}]}, r"payloads\[0\].mass_kg = None: give exactly one"),
    ({"name": "x", "disturbances": {"wind": {"mean_enu_m_s": [0, 0, 0], "gusts": {"amplitude_m_s": 2}}}},
     r"disturbances.wind.mean_enu_m_s = \[0.0, 0.0, 0.0\]: must be non-zero"),
    ({"name": "x", "sensor": {"latency_s": 2}}, r"sensor.latency_s = 2: allowed range \[0.0, 1.0\]"),
    ({"name": "x", "camera": {"dropouts": [{"start_s": 1}]}}, r"camera.dropouts\[0\].duration_s = None: required"),
    ({"name": "x", "disturbances": {"dj": {"channels": [7]}}}, r"disturbances.dj.channels = \[7\]"),
    ({"name": "x", "wnd": {}}, r"unknown key 'wnd'"),
])
def test_errors_name_key_value_and_range(data, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict(data, "test.yaml")


def test_payload_attached_and_released_at_the_given_times():
    sc = Scenario.from_dict({"name": "p", "payloads": [{"mass_fraction": 0.16, "offset_flu_m": [0.05, 0, -0.1],
                                                         "attach_s": 0.5, "release_s": 1.0}]})
    plant = sc.make_plant()
    masses = []
    for k in range(1500):
        plant.step(40.0, (0, 0, 0))
        masses.append(plant.mass_kg)
    assert masses[400] == pytest.approx(2.3) and masses[700] == pytest.approx(2.3 * 1.16)
    assert masses[1200] == pytest.approx(2.3)


def test_dj_on_all_six_channels_matches_sec_ivb():
    sc = Scenario.from_dict({"name": "d", "disturbances": {"dj": {}}})
    plant = sc.make_plant()
    hook = plant._hooks[0]
    st = PlantState(np.zeros(3), np.array([1.0, 2.0, 3.0]), np.array([1.0, 0, 0, 0]), np.zeros(3), 0.7)
    w = hook(st, 1e-3)
    d = 0.01 * 3.0 + 0.25 * 1.0 * math.sin(0.7) + 0.1 * 2.0 * math.sin(0.7)
    np.testing.assert_allclose(w.accel_enu_m_s2, [d] * 3)
    np.testing.assert_allclose(w.alpha_flu_rad_s2, [d] * 3)


def test_wind_gusts_are_seeded_and_from_one_side():
    spec = {"name": "w", "seed": 3, "duration_s": 60,
            "disturbances": {"wind": {"mean_enu_m_s": [4, 0, 0], "gusts": {"amplitude_m_s": 3, "duration_s": 1,
                                                                           "mean_interval_s": 3}}}}
    a, b = Scenario.from_dict(spec).make_plant()._hooks[0], Scenario.from_dict(spec).make_plant()._hooks[0]
    assert a.gust_starts == b.gust_starts and len(a.gust_starts) > 5
    winds = np.array([a.wind_enu_m_s(t) for t in np.arange(0, 60, 0.05)])
    assert winds[:, 0].min() >= 4.0 - 1e-12 and winds[:, 0].max() > 5.5 and np.all(winds[:, 1:] == 0)


def test_slosh_mass_moves_the_load():
    sc = Scenario.from_dict({"name": "s", "slosh": [{"mass_kg": 0.1, "container_mass_kg": 0.03,
                                                      "offset_flu_m": [0, 0.05, -0.15], "attach_s": 0.0}]})
    plant = sc.make_plant()
    forces = []
    for k in range(3000):
        plant.step(30.0 if k < 500 else 25.0, (0, 0, 0))
        forces.append(plant._hooks[0](plant.state, 1e-3).force_enu_n[2])
    f = np.array(forces[600:])
    assert f.std() > 0.01  # the spring-mass oscillates after the climb transient
    assert abs(f.mean() + 0.1 * 9.8) < 0.3  # on average it weighs its mass


def test_sensor_latency_and_noise():
    sm = SensorModel(SensorSpec(pos_noise_m=0.0, latency_s=0.01), np.random.default_rng(0))
    outs = [sm.observe(PlantState(np.array([k * 1e-3, 0, 0]), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                                  k * 1e-3)) for k in range(100)]
    assert outs[50].p_enu_m[0] == pytest.approx(0.040)
    noisy = SensorModel(SensorSpec(pos_noise_m=0.01), np.random.default_rng(0))
    ps = np.array([noisy.observe(PlantState(np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3),
                                            k * 1e-3)).p_enu_m for k in range(2000)])
    assert ps.std() == pytest.approx(0.01, rel=0.1)


def test_camera_fault_fields_for_sitl_mock():
    sc = load_scenario("camera_faults")
    assert sc.camera.dropped(15.1) and not sc.camera.dropped(14.9) and sc.camera.dropped(26.0)
    assert sc.camera.relocalisations[0].jump_m == (0.2, -0.1, 0.0)
