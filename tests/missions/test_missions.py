"""Mission files: every shipped mission loads; bad ones fail naming file, key, value and rule."""

from __future__ import annotations

import copy
import math
import pathlib

import pytest
import yaml

from companion.missions import MissionError, load_mission, mission_from_dict

from ._util import REPO

MISSIONS = sorted(pathlib.Path(REPO, "configs", "missions").glob("*.yaml"))


def test_the_paper_missions_are_shipped():
    assert {p.stem for p in MISSIONS} >= {"hover", "jumps", "circle", "helix", "clelia", "demo"}


@pytest.mark.parametrize("path", MISSIONS, ids=lambda p: p.stem)
def test_shipped_missions_load(path):
    m = load_mission(path)
    assert m.legs and m.duration_s > m.takeoff.ramp_s
    assert all(leg.duration_s > 0 for leg in m.legs)


def test_paper_geometry():
    circle = load_mission(pathlib.Path(REPO, "configs/missions/circle.yaml")).legs[0].trajectory
    assert circle["radius_m"] == 0.9 and circle["center_enu_m"][2] == 1  # Sec V-D
    helix = load_mission(pathlib.Path(REPO, "configs/missions/helix.yaml")).legs[0].trajectory
    assert helix["radius_m"] == 1.2 and helix["center_enu_m"][2] + helix["climb_m"] == 3  # Sec V-E
    jumps = load_mission(pathlib.Path(REPO, "configs/missions/jumps.yaml"))
    assert jumps.legs[0].duration_s == 7 * len(jumps.legs[0].trajectory["points_enu_m"])  # Sec V-A


GOOD = {
    "name": "t",
    "takeoff": {"ramp_s": 4.0},
    "legs": [{"name": "c", "duration_s": 10,
              "trajectory": {"type": "circle", "center_enu_m": [0, 0, 1], "radius_m": 0.9, "period_s": 10}}],
}


def _with(path: str, value):
    data = copy.deepcopy(GOOD)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node.setdefault(k, {})
    node[keys[-1]] = value
    return data


@pytest.mark.parametrize(
    "path, value, words",
    [
        ("takeoff.ramp_s", 90, ["takeoff.ramp_s = 90", "[0.5, 60.0]"]),
        ("takeoff.settle_s", "long", ["takeoff.settle_s = 'long'", "finite number"]),
        ("takeoff.altitude_m", 1, ["unknown key 'takeoff.altitude_m'"]),
        ("legs.0.duration_s", -1, ["legs[0].duration_s = -1"]),
        ("legs.0.trajectory.type", "square", ["legs[0].trajectory.type = 'square'", "circle"]),
        ("legs.0.trajectory.radius_m", 0, ["legs[0].trajectory.radius_m = 0"]),
        ("legs.0.trajectory.center_enu_m", [0, 1], ["legs[0].trajectory.center_enu_m", "three numbers"]),
        ("legs.0.trajectory.takeoff_s", 2, ["legs[0].trajectory.takeoff_s", "not allowed"]),
        ("legs.0.trajectory.center_enu_m", [0, 0, 6], ["legs[0] (c)", "z = 6.00 m", "limits.max_altitude_m = 4.0"]),
        ("legs.0.trajectory.period_s", 1, ["legs[0] (c)", "5.65 m/s", "limits.max_speed_m_s = 2.5"]),
        ("legs.0.trajectory.center_enu_m", [0, 0, 0.1], ["z = 0.10 m", "legs stay >= 0.2 m"]),
        ("legs.0.speed", 3, ["unknown key 'legs[0].speed'"]),
        ("limits.max_error_m", 0, ["limits.max_error_m = 0"]),
        ("legs", [], ["legs = []", "non-empty list"]),
    ],
)
def test_bad_missions_name_key_value_and_rule(path, value, words):
    with pytest.raises(MissionError) as err:
        mission_from_dict(_with(path, value), "m.yaml")
    text = str(err.value)
    assert text.startswith("m.yaml: ")
    for w in words:
        assert w in text, text


def test_steps_between_legs_and_inside_jumps_are_limited():
    data = copy.deepcopy(GOOD)
    data["legs"].append({"duration_s": 5, "trajectory": {"type": "setpoint", "p_enu_m": [-1, 0, 1]}})
    with pytest.raises(MissionError, match=r"legs\[1\] \(setpoint-1\): the reference steps 1.90 m"):
        mission_from_dict(data, "m.yaml")
    data["limits"] = {"max_step_m": 2.0}
    assert len(mission_from_dict(data, "m.yaml").legs) == 2
    jumps = {"trajectory": {"type": "jumps", "points_enu_m": [[0, 0, 1], [1.5, 0, 1]], "hold_s": 3}}
    with pytest.raises(MissionError, match="steps 1.50 m"):
        mission_from_dict({**GOOD, "legs": [jumps]}, "m.yaml")


def test_takeoff_ramps_to_the_first_point_of_the_first_leg():
    m = mission_from_dict(GOOD, "m.yaml")
    assert m.takeoff_spec() == {"type": "setpoint", "p_enu_m": [0.9, 0.0, 1.0], "yaw_enu_rad": math.pi / 2, "takeoff_s": 4.0}
    m = mission_from_dict({**GOOD, "yaw_enu_rad": 0.5}, "m.yaml")
    assert m.legs[0].trajectory["yaw_enu_rad"] == 0.5 and m.takeoff_spec()["yaw_enu_rad"] == 0.5


def test_leg_without_duration_is_rejected_unless_jumps():
    data = _with("legs.0.duration_s", None)
    del data["legs"][0]["duration_s"]
    with pytest.raises(MissionError, match=r"legs\[0\]\.duration_s is required for a 'circle' leg"):
        mission_from_dict(data, "m.yaml")


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(MissionError, match="cannot read"):
        load_mission(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(MissionError, match="bad.yaml: not valid YAML"):
        load_mission(bad)
    bad.write_text(yaml.safe_dump(_with("takeoff.ramp_s", 0.1)))
    with pytest.raises(MissionError, match=r"bad.yaml: takeoff.ramp_s = 0.1"):
        load_mission(bad)


def test_fly_says_what_it_could_not_reach(tmp_path):
    import subprocess

    from companion.procs import free_udp_ports

    from ._util import PYTHON

    (port,) = free_udp_ports(1)
    out = subprocess.run([PYTHON, "-m", "companion", "fly", str(pathlib.Path(REPO, "configs/missions/hover.yaml")),
                          "--mavlink", f"udpin://127.0.0.1:{port}", "--daemon", "tcp://127.0.0.1:1",
                          "--connect-timeout", "1", "--json"], capture_output=True, text=True, cwd=REPO, timeout=60)
    assert out.returncode == 1
    result = __import__("json").loads(out.stdout)
    assert result["ok"] is False and result["phases"] == []
    assert f"no autopilot heard on udpin://127.0.0.1:{port} within 1.0 s" in result["error"]
