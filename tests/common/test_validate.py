"""companion.validate: one error type, one reader, every setting declared once.

The shipped files' values and the per-family messages are checked by each loader's own tests
(tests/control/test_config_loader.py, tests/daemon/test_loop_config.py, tests/missions,
tests/plant/test_scenario.py, tests/sitl); here: what holds across them.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import math
import pathlib

import pytest
import yaml

from companion import validate
from companion.validate import ConfigError, Num, Reader, default_of, settings_of, spec_of

ROOT = pathlib.Path(__file__).resolve().parents[2]
SITL = ROOT / "configs/daemon/sitl.yaml"


def _sources():
    for pkg in ("companion", "sitl_mock"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            yield path, ast.parse(path.read_text(), str(path))


def test_one_config_error_type():
    import companion.config
    import companion.missions
    import sitl_mock.config
    import sitl_mock.world.scenario

    assert companion.config.ConfigError is ConfigError
    assert companion.missions.MissionError is ConfigError
    assert sitl_mock.world.scenario.ScenarioError is ConfigError
    assert sitl_mock.config.ConfigError is ConfigError
    errors = [f"{p.relative_to(ROOT)}:{n.name}" for p, tree in _sources() for n in ast.walk(tree)
              if isinstance(n, ast.ClassDef) and any(w in n.name for w in ("Config", "Mission", "Scenario"))
              and n.name.endswith("Error")]
    assert errors == ["companion/validate.py:ConfigError"], errors


def test_no_second_reader_and_no_file_read_outside_validate():
    """No module but validate.py defines a reader class or parses a YAML file itself (yaml.safe_dump
    for writing and yaml.safe_load of a string that is then validated are fine)."""
    readers, loads = [], []
    for path, tree in _sources():
        rel = str(path.relative_to(ROOT))
        if rel == "companion/validate.py":
            continue
        readers += [f"{rel}:{n.name}" for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and "Reader" in n.name]
        for n in ast.walk(tree):
            if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr in ("safe_load", "load") \
                    and getattr(n.func.value, "id", "") == "yaml":
                arg = ast.unparse(n.args[0]) if n.args else ""
                if "read_text" in arg or "open(" in arg:
                    loads.append(f"{rel}:{n.lineno}")
    assert readers == [] and loads == [], (readers, loads)


def _setting_classes():
    from companion.daemon import config as daemon_config
    from companion import missions
    from sitl_mock import config as mock_config
    from sitl_mock.world import loop_settings, sensors

    return [daemon_config.LinkConfig, daemon_config.VoConfig, daemon_config.FailsafeConfig,
            daemon_config.PreflightConfig, daemon_config.DaemonConfig, missions.Takeoff, missions.Limits,
            mock_config.CameraConfig, mock_config.MockConfig, sensors.VoSettings, loop_settings.LoopSettings]


@pytest.mark.parametrize("cls", _setting_classes(), ids=lambda c: c.__name__)
def test_each_declared_default_lies_in_its_declared_range(cls):
    fields = settings_of(cls)
    assert fields, f"{cls.__name__} declares no settings"
    for f in fields:
        if f.default in (dataclasses.MISSING, None):
            continue
        spec = f.metadata["spec"]
        assert spec.check(f.name, f.default) == f.default, f"{cls.__name__}.{f.name}"


def test_the_two_inconsistent_ranges_are_one_declaration_each():
    """odometry_rate_hz was [10, 100] in the daemon file and [1, 100] in the link; rate_hz [20, 250]
    in the file and [1, 1000] in the scheduler. The narrower (the file's) is the one declaration."""
    from companion.daemon.config import DaemonConfig, LinkConfig

    assert spec_of(LinkConfig, "odometry_rate_hz").range_text() == "[10, 100]"
    assert spec_of(DaemonConfig, "rate_hz").range_text() == "[20, 250]"


def _config_rule(key, value):
    from companion.daemon.config import load_daemon_config

    with pytest.raises(ConfigError) as err:
        load_daemon_config(SITL, {key: value})
    return err.value.rule


@pytest.mark.parametrize("rate, ok", [(19.9, False), (20, True), (250, True), (250.5, False), (1000, False)])
def test_scheduler_reads_its_limits_from_the_declaration(rate, ok):
    from companion.daemon.loop import FixedRateScheduler

    if ok:
        assert FixedRateScheduler(rate, lambda *a: None).period_ns == int(round(1e9 / rate))
    else:
        with pytest.raises(ConfigError) as err:
            FixedRateScheduler(rate, lambda *a: None)
        assert err.value.key == "loop.rate_hz" and err.value.rule == _config_rule("loop.rate_hz", rate)


@pytest.mark.parametrize("rate", [1.0, 9.5, 100.5])
def test_link_reads_its_limits_and_defaults_from_the_declaration(rate):
    from companion.daemon.config import LinkConfig
    from companion.daemon.link import Link

    with pytest.raises(ConfigError) as err:
        Link("udpin:127.0.0.1:9", odometry_rate_hz=rate)  # refused before any socket opens
    assert err.value.key == "link.odometry_rate_hz"
    assert err.value.rule == _config_rule("link.odometry_rate_hz", rate) == "allowed range [10, 100]"
    params = inspect.signature(Link.__init__).parameters
    for name in ("sysid", "compid", "target_sysid", "target_compid", "odometry_rate_hz", "origin_lat_lon_alt"):
        assert params[name].default == default_of(LinkConfig, name), name


def test_omitted_keys_read_as_the_declared_defaults(tmp_path):
    """A daemon file with only the required keys loads to the dataclasses' declared defaults."""
    from companion.daemon.config import FailsafeConfig, LinkConfig, VoConfig, load_daemon_config

    minimal = tmp_path / "d.yaml"
    minimal.write_text(yaml.safe_dump({"controller": str(ROOT / "configs/vehicle.yaml"),
                                       "link": {"url": "udpin:127.0.0.1:14540"}, "socket": {"tcp_port": 0, "tcp_allow": True}}))
    cfg = load_daemon_config(minimal)
    assert cfg.vo == VoConfig() and cfg.failsafe == FailsafeConfig()
    assert cfg.link == LinkConfig(url="udpin:127.0.0.1:14540")
    assert cfg.rate_hz == default_of(type(cfg), "rate_hz") == 100.0


@pytest.mark.parametrize("loader, text, where, fragments", [
    ("daemon", "loop: {rate_hz: 400}", "loop.rate_hz = 400", ["allowed range [20, 250]"]),
    ("mission", "takeoff: {ramp_s: 90}", "takeoff.ramp_s = 90", ["allowed range [0.5, 60.0]"]),
    ("scenario", "sensor: {latency_s: 2}", "sensor.latency_s = 2", ["allowed range [0.0, 1.0]"]),
    ("mock", "physics: {tick_s: 1}", "physics.tick_s = 1", ["must be a number in [0.001, 0.05]"]),
    ("controller", "", "output.tilt_max_deg = 95", ["allowed (0, 89] degrees"]),
    ("scenario", "camera: {dropouts: [{start_s: 1}]}", "camera.dropouts[0].duration_s = None", ["required"]),
    ("daemon", "failsafe: {vo_grace: 1}", "failsafe.vo_grace = 1", ["allowed a known key", "unknown key"]),
])
def test_every_family_names_file_key_value_and_range(tmp_path, loader, text, where, fragments):
    from companion.config import load_controller_config
    from companion.daemon.config import load_daemon_config
    from companion.missions import load_mission
    from sitl_mock.config import load_config
    from sitl_mock.world.scenario import load_scenario

    base = {"daemon": SITL, "mission": ROOT / "configs/missions/hover.yaml",
            "scenario": ROOT / "configs/scenarios/hover.yaml", "mock": ROOT / "configs/mock/default.yaml",
            "controller": ROOT / "configs/sim.yaml"}[loader]
    data = yaml.safe_load(base.read_text())
    for key, value in (yaml.safe_load(text) or {"output": {"tilt_max_deg": 95}}).items():
        data[key] = {**(data.get(key) or {}), **value} if isinstance(value, dict) else value
    path = tmp_path / base.name
    path.write_text(yaml.safe_dump(data))
    if loader == "daemon":
        path.write_text(path.read_text().replace("../vehicle.yaml", str(ROOT / "configs/vehicle.yaml")))
    load = {"daemon": load_daemon_config, "mission": load_mission, "scenario": load_scenario, "mock": load_config,
            "controller": load_controller_config}[loader]
    with pytest.raises(ConfigError) as err:
        load(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: {where}: ") or msg.startswith(f"{path}: {where.split(' = ')[0]}"), msg
    assert where in msg and all(f in msg for f in fragments), msg
    assert err.value.source == str(path)


def test_reader_refuses_unread_keys_in_every_sub_mapping():
    r = Reader({"a": {"b": 1, "typo": 2}, "c": 3}, "f.yaml")
    assert r.sub("a").get("b", Num(0, 5)) == 1.0
    r.get("c", Num(0, 5))
    with pytest.raises(ConfigError, match=r"f\.yaml: a\.typo = 2: allowed a known key \(b\); unknown key 'a\.typo'"):
        r.done()


def test_num_bounds_and_messages():
    assert Num(0, 1, lo_open=True).range_text() == "(0, 1]" and Num().range_text() == "(-inf, inf)"
    with pytest.raises(ConfigError, match=r"x = 0: allowed range \(0, 1\]"):
        Num(0, 1, lo_open=True).check("x", 0)
    with pytest.raises(ConfigError, match=r"x = nan: allowed a finite number"):
        Num().check("x", math.nan)
    with pytest.raises(ConfigError, match=r"x = True: allowed a finite number"):
        Num().check("x", True)  # a bool is not a number
    with pytest.raises(ConfigError, match=r"x = 2\.5: must be an integer in \[0, 9\]"):
        Num(0, 9, integer=True).check("x", 2.5, validate.MOCK)
    assert Num(0, 9, integer=True).check("x", 4.0, validate.MOCK) == 4  # the mock's files accept 4.0 for a port


def test_free_text_and_source_forms():
    e = ConfigError("--speed 99: allowed range [0.05, 20]")
    assert str(e) == "--speed 99: allowed range [0.05, 20]" and e.key == ""
    e = ConfigError("a.b", 3, "> 4").at("f.yaml")
    assert str(e) == "f.yaml: a.b = 3: allowed > 4" and e.allowed == "> 4" and e.source == "f.yaml"
    assert e.at("other.yaml") is e  # the first file named stays


def test_a_nullable_rate_takes_null_as_px4s_own_rate():
    """link.attitude_rate_hz / local_position_rate_hz: null keeps PX4's stream rate (no request)."""
    from companion.daemon.config import load_daemon_config

    cfg = load_daemon_config(SITL, {"link.attitude_rate_hz": None, "link.local_position_rate_hz": 50})
    assert cfg.link.attitude_rate_hz is None and cfg.link.local_position_rate_hz == 50.0
