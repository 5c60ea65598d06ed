"""Controller configuration: the shipped files load; bad values are rejected with key, value, range."""

import math

import pytest
import yaml

from companion.config import ConfigError, load_controller_config, parse_controller_config

from .conftest import SIM_YAML, VEHICLE_YAML


def test_shipped_configs(sim_cfg, vehicle_cfg):
    assert sim_cfg.output.thrust_unit == "newton" and sim_cfg.output.thrust_max == 56.35
    assert sim_cfg.output.torque_max_nm == (1.0, 1.0, 1.0)
    assert sim_cfg.position.lam == (1.0, 1.0, 1.0) and sim_cfg.position.alpha == 10 and sim_cfg.position.m == (1.5,) * 3
    assert sim_cfg.position.rbf.neurons == 70 and sim_cfg.position.rbf.weight_init == 0.01
    assert vehicle_cfg.output.thrust_unit == "normalized" and vehicle_cfg.output.thrust_max <= 1.0
    with pytest.raises(ValueError):
        sim_cfg.position.rho1[0] = 1.0  # read-only


def _raw():
    return yaml.safe_load(SIM_YAML.read_text())


def _set(d, dotted, value):
    *head, last = dotted.split(".")
    for k in head:
        d = d[k]
    if value is _DEL:
        del d[last]
    else:
        d[last] = value


_DEL = object()


@pytest.mark.parametrize("key, value, allowed", [
    ("position.r2", 2.5, "1 < r2 < r1 < 2"),
    ("position.r2", 1.0, "1 < r2 < r1 < 2"),
    ("position.r1", 1.05, "1 < r2 < r1 < 2"),
    ("attitude.r1", 2.0, "1 < r2 < r1 < 2"),
    ("position.m", [1.5, 1.2, 1.5], f"> 1/tanh(1) = {1 / math.tanh(1):.4f}"),
    ("position.lambda", 0.0, "> 0 (Lambda positive definite, Appendix B)"),
    ("position.gain_unit", "newton", "one of output, acceleration"),
    ("position.hover_thrust_range", [30.0, 20.0], "lo = 30 < hi"),
    ("position.hover_thrust_range", [0.0, 20.0], "0 < lo < hi < output.thrust_max"),
    ("attitude.gain_unit", "acceleration", "only in the position subsystem"),
    ("position.k1", [0.2, -1.0, 0.2], "> 0"),
    ("position.k2", "fast", "a number or a list of 3 numbers"),
    ("position.rho1", 0.0, "> 0"),
    ("position.alpha", 1.0, "> 1"),
    ("position.varsigma", 0.0, "> 0 (the leak of eq 19 bounds W_hat"),
    ("position.xi_floor", float("nan"), "a finite number"),
    ("position.rbf.width", 0, "> 0"),
    ("position.rbf.neurons", 2.5, "an integer"),
    ("position.rbf.input_scale.ref", -25, "> 0"),
    ("output.thrust_unit", "kgf", "one of newton, normalized"),
    ("output.thrust_max", -1.0, "thrust_min < thrust_max"),
    ("output.tilt_max_deg", 95, "(0, 89] degrees"),
    ("output.torque_max_nm", [1, 1], "a number or a list of 3 numbers"),
])
def test_rejection_names_key_value_and_range(key, value, allowed):
    raw = _raw()
    _set(raw, key, value)
    with pytest.raises(ConfigError) as err:
        parse_controller_config(raw, source="x.yaml")
    msg = str(err.value)
    assert msg.startswith(f"x.yaml: {key}") and err.value.key.startswith(key)
    assert allowed in msg
    if not isinstance(value, list):
        assert f" = {value!r}: allowed " in msg


def test_normalized_thrust_max_above_one_rejected():
    raw = yaml.safe_load(VEHICLE_YAML.read_text())
    raw["output"]["thrust_max"] = 1.5
    with pytest.raises(ConfigError, match=r"output.thrust_max = 1.5: allowed .*<= 1 \(normalized\)"):
        parse_controller_config(raw)


@pytest.mark.parametrize("key", ["position.k1", "attitude", "output.thrust_max", "position.rbf.input_scale.e"])
def test_missing_key_is_named(key):
    raw = _raw()
    _set(raw, key, _DEL)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.") + r" = None: allowed a value \(the key is required\)"):
        parse_controller_config(raw)


def test_unknown_key_is_named():
    raw = _raw()
    raw["position"]["rho3"] = 1.0
    with pytest.raises(ConfigError, match=r"position\.rho3 = 1\.0: allowed a known key"):
        parse_controller_config(raw)


def test_yaml_syntax_and_missing_file(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("output: [1, 2\nposition: {}\n")
    with pytest.raises(ConfigError, match="bad.yaml.*valid YAML"):
        load_controller_config(bad)
    with pytest.raises(ConfigError, match="readable file"):
        load_controller_config(tmp_path / "absent.yaml")


def test_lambda_below_half_is_allowed_when_the_loop_is_stable():
    """The paper's k3 > 0.5 is not a condition of the proof (Appendix B needs Lambda > 0): a
    Lambda of 0.3 N/m loads when the linearised loop is Routh-Hurwitz stable (rho2 larger)."""
    raw = _raw()
    raw["position"]["lambda"] = [0.3, 0.3, 0.3]
    raw["position"]["rho2"] = [50.0, 50.0, 50.0]
    cfg = parse_controller_config(raw)
    assert cfg.position.lam == (0.3, 0.3, 0.3)


def test_routh_hurwitz_rejection_names_axis_condition_and_operating_point():
    raw = _raw()
    raw["position"]["lambda"] = [1.0, 1.0, 0.3]  # z: rho2 = 0.1, a fast integrator against a soft Lambda
    with pytest.raises(ConfigError) as err:
        parse_controller_config(raw, source="x.yaml")
    msg = str(err.value)
    assert msg.startswith("x.yaml: position.lambda[2] = 0.3: allowed ") and "Routh-Hurwitz" in msg
    assert "a2 a1 = " in msg and "<= a3 a0" in msg and "|e_dot| = 0.25 m/s" in msg
    assert "hover_thrust_range[1] / g" in msg


def test_acceleration_unit_checks_the_loop_in_physical_units():
    """gain_unit acceleration: the loop is m = 1 whatever the hover range; a Lambda that is stable
    in (m/s^2)/m loads, one that is not is refused."""
    raw = yaml.safe_load(VEHICLE_YAML.read_text())
    raw["position"]["gain_unit"] = "acceleration"
    raw["position"]["hover_thrust_range"] = [0.2, 0.85]
    raw["position"]["lambda"] = [2.0, 2.0, 4.0]
    raw["position"]["k2"] = [1.0, 1.0, 1.0]
    raw["position"]["rho2"] = [10.0, 10.0, 1.0]
    cfg = parse_controller_config(raw)
    assert cfg.position.gain_unit == "acceleration" and cfg.position.hover_thrust_range == (0.2, 0.85)
    raw["position"]["lambda"] = [2.0, 2.0, 0.5]
    raw["position"]["rho2"] = [10.0, 10.0, 0.01]  # Ki = 100 /s^2 on z against Lambda K2'^2 < c1: a2 a1 < a3 a0
    with pytest.raises(ConfigError, match=r"position\.lambda\[2\] = 0\.5: allowed .*Routh-Hurwitz.*m = 1"):
        parse_controller_config(raw)
