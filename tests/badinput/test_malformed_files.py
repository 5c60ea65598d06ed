"""Bad input everywhere (issue 12, item 5): malformed daemon configs, controller configs, mock
configs, missions and scenarios, each refused with one ``ConfigError`` whose message names the
file, the key and what is allowed (the range, the choices, the type).

Each case is a shipped file (tests/badinput/_files.py ``BASE``) with one key changed, removed or
added, or a whole file's text (YAML syntax, not a mapping, empty, duplicate keys), read with the
project's own loader. ``companion run`` / ``preflight`` / ``sim`` / ``fly`` and ``sitl-mock``
refusing such files as processes: tests/badinput/test_cli_refuses.py.
"""

from __future__ import annotations

import math

import pytest

from companion.validate import ConfigError
from tests.badinput._files import DELETE, base_data, load, write_case

NAN, INF = math.nan, math.inf


class Text(str):
    """A case given as the file's whole text."""


# (family, the change (a mapping of dotted keys) or Text, the key the message names, what it says is allowed)
CASES = [
    # ---- every family: the file itself
    *[(fam, Text("a: [1, 2\n"), "line 2", "not valid YAML") for fam in ("daemon", "controller", "mock", "mission", "scenario")],
    *[(fam, Text("- 1\n- 2\n"), "", "mapping") for fam in ("daemon", "controller", "mock", "mission", "scenario")],
    *[(fam, Text("loop: {rate_hz: 100}\nloop: {rate_hz: 400}\n"), "'loop'", "allowed each key once")
      for fam in ("daemon", "controller", "mock", "mission", "scenario")],
    ("daemon", Text(""), "controller", "required"),
    ("daemon", Text("42\n"), "<top>", "allowed a mapping"),
    ("daemon", Text("key: value\n  bad: indent\n"), "line 2", "not valid YAML"),
    ("daemon", Text("\t- x\n"), "line 1", "not valid YAML"),
    ("controller", Text(""), "output", "required"),
    ("mission", Text(""), "name", "required"),
    ("scenario", Text("# only a comment\n"), "name", "required"),
    # ---- daemon (configs/daemon/*.yaml)
    ("daemon", {"loop.rate_hz": 400}, "loop.rate_hz = 400", "allowed range [20, 250]"),
    ("daemon", {"loop.rate_hz": "fast"}, "loop.rate_hz = 'fast'", "allowed a finite number in [20, 250]"),
    ("daemon", {"loop.rate_hz": NAN}, "loop.rate_hz = nan", "allowed a finite number in [20, 250]"),
    ("daemon", {"loop.rate_hz": -100}, "loop.rate_hz = -100", "allowed range [20, 250]"),
    ("daemon", {"loop.rate_hz": True}, "loop.rate_hz = True", "allowed a finite number in [20, 250]"),
    ("daemon", {"loop": [1, 2]}, "loop = [1, 2]", "allowed a mapping"),
    ("daemon", {"loop.spin_s": -0.001}, "loop.spin_s = -0.001", "allowed range [0.0, 0.002]"),
    ("daemon", {"loop.typo_hz": 100}, "loop.typo_hz", "unknown key 'loop.typo_hz'"),
    ("daemon", {"link.url": DELETE}, "link.url = None", "required"),
    ("daemon", {"link.url": 42}, "link.url = 42", "allowed a non-empty string"),
    ("daemon", {"link.url": "bogus"}, "link.url = 'bogus'", "allowed udpin:HOST:PORT, udpout:HOST:PORT"),
    ("daemon", {"link.url": "udpin:127.0.0.1:99999"}, "link.url = 'udpin:127.0.0.1:99999'", "out of range 1..65535"),
    ("daemon", {"link.sysid": 0}, "link.sysid = 0", "allowed an integer in [1, 255]"),
    ("daemon", {"link.sysid": 1.5}, "link.sysid = 1.5", "allowed an integer in [1, 255]"),
    ("daemon", {"link.odometry_rate_hz": INF}, "link.odometry_rate_hz = inf", "allowed a finite number in [10, 100]"),
    ("daemon", {"link.attitude_rate_hz": 1}, "link.attitude_rate_hz = 1", "allowed range [2, 250] or null"),
    ("daemon", {"link.local_position_rate_hz": "x"}, "link.local_position_rate_hz = 'x'",
     "allowed a finite number in [2, 250] or null"),
    ("daemon", {"link.origin.lat_deg": 91}, "link.origin.lat_deg = 91", "allowed range [-90, 90]"),
    ("daemon", {"vo.source": "lidar"}, "vo.source = 'lidar'", "one of udp, mavlink, replay"),
    ("daemon", {"vo.udp.port": 70000}, "vo.udp.port = 70000", "allowed an integer in [0, 65535]"),
    ("daemon", {"vo.mount.rpy_deg": [0, 0]}, "vo.mount.rpy_deg = [0, 0]", "a list of 3 numbers"),
    ("daemon", {"vo.mount.rpy_deg": [0, 0, "x"]}, "vo.mount.rpy_deg[2] = 'x'", "in [-180, 180]"),
    ("daemon", {"vo.gate.max_jump_m": 0}, "vo.gate.max_jump_m = 0", "allowed range [0.01, 10]"),
    ("daemon", {"vo.gate.max_speed_m_s": -INF}, "vo.gate.max_speed_m_s = -inf", "in [0.1, 50]"),
    ("daemon", {"vo.source": "replay"}, "vo.replay.path = None", "a path to an MCAP file"),
    ("daemon", {"failsafe.vo_stale_s": -0.2}, "failsafe.vo_stale_s = -0.2", "allowed range [0.01, 1.0]"),
    ("daemon", {"failsafe.vo_action": "panic"}, "failsafe.vo_action = 'panic'", "one of land, none"),
    ("daemon", {"failsafe.geofence.min_enu_m": [5, 5, 5]}, "failsafe.geofence.min_enu_m[0] = 5.0", "allowed < max_enu_m[0]"),
    ("daemon", {"failsafe.geofence.max_enu_m": [NAN, 5, 4]}, "failsafe.geofence.max_enu_m[0] = nan", "a finite number"),
    ("daemon", {"failsafe.thrust_max_norm": 1.5}, "failsafe.thrust_max_norm = 1.5", "allowed range [0.1, 1.0]"),
    ("daemon", {"failsafe.tilt_max_deg": 90}, "failsafe.tilt_max_deg = 90", "allowed range [5.0, 60.0]"),
    ("daemon", {"failsafe.heartbeat_timeout_s": 0}, "failsafe.heartbeat_timeout_s = 0", "allowed range [0.5, 30]"),
    ("daemon", {"failsafe.vo_grace": 0.5}, "failsafe.vo_grace", "unknown key 'failsafe.vo_grace'"),
    ("daemon", {"preflight.override": "yes"}, "preflight.override = 'yes'", "allowed true or false"),
    ("daemon", {"preflight.params.EKF2_HGT_REF": 3}, "preflight.params.EKF2_HGT_REF = 3", "{eq: N}, {bits: MASK}"),
    ("daemon", {"margins.phase_min_deg": 120}, "margins.phase_min_deg = 120", "allowed range [0.0, 90.0]"),
    ("daemon", {"mode": "acro"}, "mode.kind = 'acro'", "one of normal, shadow"),
    ("daemon", {"engage.stream_s": 0}, "engage.stream_s = 0", "allowed range [0.2, 5.0]"),
    ("daemon", {"recorder.rotate_mb": 0}, "recorder.rotate_mb = 0", "allowed range [0.0625, 65536]"),
    ("daemon", {"recorder.queue": 1e9}, "recorder.queue = 1000000000.0", "allowed an integer in [16, 1000000]"),
    ("daemon", {"socket.unix": None}, "socket", "socket.unix (a path) or socket.tcp_port"),
    ("daemon", {"checkpoint.interval_s": -1}, "checkpoint.interval_s = -1", "allowed range [0.1, 60]"),
    ("daemon", {"systemd.watchdog": 1}, "systemd.watchdog = 1", "allowed true or false"),
    ("daemon", {"controller": 5}, "controller = 5", "allowed a non-empty string"),
    ("daemon", {"controller": "/nonexistent/vehicle.yaml"}, "/nonexistent/vehicle.yaml", "cannot read the file"),
    # ---- controller (configs/*.yaml)
    ("controller", {"output.thrust_max": 2}, "output.thrust_max = 2", "thrust_min < thrust_max <= 1"),
    ("controller", {"output.tilt_max_deg": NAN}, "output.tilt_max_deg = nan", "(0, 89] degrees"),
    ("controller", {"output.torque_max_nm": [1, 1]}, "output.torque_max_nm = [1, 1]", "a list of 3 numbers"),
    ("controller", {"output": DELETE}, "output = None", "required"),
    ("controller", {"position.k1": "x"}, "position.k1 = 'x'", "a number or a list of 3 numbers"),
    ("controller", {"position.r1": 0.5}, "position.r1 = 0.5", "1 < r2 < r1 < 2"),
    ("controller", {"position.lambda": [-1, 1, 1]}, "position.lambda[0] = -1", "> 0"),
    ("controller", {"position.rho1": 0}, "position.rho1[0] = 0", "> 0"),
    ("controller", {"position.rho2": [INF, 1, 1]}, "position.rho2[0] = inf", "a finite number (> 0)"),
    ("controller", {"position.rbf.neurons": 2.5}, "position.rbf.neurons = 2.5", "an integer in [1, 10000]"),
    ("controller", {"position.gain_unit": "furlong"}, "position.gain_unit = 'furlong'", "one of output, acceleration"),
    ("controller", {"position.hover_thrust_range": [0.9, 0.1]}, "position.hover_thrust_range[0] = 0.9", "0 < lo < hi"),
    ("controller", {"position": 3}, "position = 3", "allowed a mapping"),
    ("controller", {"attitude.m": [1, 1, 1]}, "attitude.m[0] = 1", "> 1/tanh(1)"),
    ("controller", {"position.extra": 1}, "position.extra", "unknown key 'position.extra'"),
    # ---- mock (configs/mock/*)
    ("mock", {"camera.rate_hz": 0}, "camera.rate_hz = 0", "must be a number in [1.0, 1000.0]"),
    ("mock", {"camera.rate_hz": NAN}, "camera.rate_hz = nan", "must be a number in [1.0, 1000.0]"),
    ("mock", {"camera.latency_s": INF}, "camera.latency_s = inf", "must be a number in [0.0, 1.0]"),
    ("mock", {"camera.port": 0}, "camera.port = 0", "must be an integer in [1, 65535]"),
    ("mock", {"camera.enabled": "no"}, "camera.enabled = 'no'", "must be true or false"),
    ("mock", {"camera.fps": 10}, "camera.fps", "unknown key 'camera.fps'"),
    ("mock", {"links.api.listen_port": "x"}, "links.api.listen_port = 'x'", "must be an integer in [1, 65535]"),
    ("mock", {"links.api.mode": "weird"}, "links.api.mode = 'weird'", "one of onboard, normal"),
    ("mock", {"links": [1]}, "links", "must be a mapping"),
    ("mock", {"position_source": "lidar"}, "position_source = 'lidar'", "one of gps, vision"),
    ("mock", {"params.EKF2_EV_CTRL": "x"}, "params.EKF2_EV_CTRL = 'x'", "must be an integer in [0, 15]"),
    ("mock", {"params.EKF2_EV_CTRL": 99999}, "params.EKF2_EV_CTRL = 99999", "must be an integer in [0, 15]"),
    ("mock", {"params.NOPE": 1}, "params.NOPE", "not a parameter the mock honours"),
    ("mock", {"physics.tick_s": -0.004}, "physics.tick_s = -0.004", "must be a number in [0.001, 0.05]"),
    ("mock", {"seed": 1.5}, "seed = 1.5", "must be an integer in [0, 2147483648]"),
    ("mock", {"home.lat_deg": 100}, "home.lat_deg = 100", "must be a number in [-89.0, 89.0]"),
    ("mock", {"control_port": 70000}, "control_port = 70000", "must be an integer in [0, 65535]"),
    ("mock", {"airframe": "nope"}, "airframe", "must be a mapping"),
    # ---- missions (configs/missions/*)
    ("mission", {"name": ""}, "name = ''", "a non-empty string"),
    ("mission", {"legs": []}, "legs = []", "a non-empty list of legs"),
    ("mission", {"legs[0].duration_s": -30}, "legs[0].duration_s = -30", "allowed range (0.0, 3600.0]"),
    ("mission", {"legs[0].duration_s": NAN}, "legs[0].duration_s = nan", "a finite number in (0.0, 3600.0]"),
    ("mission", {"legs[0].duration_s": DELETE}, "legs[0].duration_s", "required for a 'circle' leg (seconds, > 0)"),
    ("mission", {"legs[0].trajectory.period_s": -10}, "legs[0].trajectory.period_s = -10", "allowed range (0.0, 3600]"),
    ("mission", {"legs[0].trajectory.period_s": 0.001}, "legs[0] (circle)", "above limits.max_speed_m_s = 2.5"),
    ("mission", {"legs[0].trajectory.radius_m": INF}, "legs[0].trajectory.radius_m = inf", "a finite number in (0, 100]"),
    ("mission", {"legs[0].trajectory.center_enu_m": [9000, 0, 500]}, "legs[0] (circle)", "above limits.max_altitude_m"),
    ("mission", {"legs[0].trajectory.type": "spiral"}, "legs[0].trajectory.type = 'spiral'", "one of circle, clelia"),
    ("mission", {"legs[0].trajectory": None}, "legs[0].trajectory = None", "a mapping with a 'type'"),
    ("mission", {"legs[0]": "hover"}, "legs[0] = 'hover'", "allowed a mapping"),
    ("mission", {"legs[0].bogus": 1}, "legs[0].bogus", "unknown key 'legs[0].bogus'"),
    ("mission", {"takeoff.ramp_s": 90}, "takeoff.ramp_s = 90", "allowed range [0.5, 60.0]"),
    ("mission", {"limits.max_error_m": "big"}, "limits.max_error_m = 'big'", "a finite number in (0.0, 10.0]"),
    # ---- scenarios (configs/scenarios/*)
    ("scenario", {"duration_s": -40}, "duration_s = -40", "allowed range (0.0, 3600.0]"),
    ("scenario", {"duration_s": INF}, "duration_s = inf", "a finite number in (0.0, 3600.0]"),
    ("scenario", {"dt_s": -0.004}, "dt_s = -0.004", "allowed range (0.0, 0.02]"),
    ("scenario", {"seed": "x"}, "seed = 'x'", "an integer in [0, inf)"),
    ("scenario", {"plant.model": "nope"}, "plant.model = 'nope'", "one of eq13, rigid"),
    ("scenario", {"disturbances.wind.mean_enu_m_s": [6, 0]}, "disturbances.wind.mean_enu_m_s = [6, 0]", "three numbers"),
    ("scenario", {"disturbances.wind.gusts.amplitude_m_s": NAN}, "gusts.amplitude_m_s = nan", "in [0.0, 60.0]"),
    ("scenario", {"disturbances.wind.gusts.mean_interval_s": 0}, "gusts.mean_interval_s = 0", "(0.0, 3600.0]"),
    ("scenario", {"disturbances.wind.stop_s": 4}, "disturbances.wind.stop_s = 4", "allowed range [8.0, inf)"),
    ("scenario", {"sensor.latency_s": 2}, "sensor.latency_s = 2", "allowed range [0.0, 1.0]"),
    ("scenario", {"camera.dropouts": [{"start_s": 1, "duration_s": -1}]}, "camera.dropouts[0].duration_s = -1", "(0.0, inf)"),
    ("scenario", {"payloads": [{"mass_kg": 100, "attach_s": 1}]}, "payloads[0].mass_kg = 100", "(0.0, 50.0]"),
    ("scenario", {"trajectory.type": "warp"}, "trajectory.type = 'warp'", "one of circle, clelia"),
    ("scenario", {"trajectory.p_enu_m": [0, 0, NAN]}, "trajectory.p_enu_m[2] = nan", "a finite number"),
    ("scenario", {"trajectory.takeoff_s": -4}, "trajectory.takeoff_s = -4", "allowed range [0.0, 600]"),
    ("scenario", {"trajectory": 5}, "trajectory = 5", "must be a mapping"),
]


def _id(case) -> str:
    fam, change, key, _ = case
    what = "text:" + change.strip()[:16] if isinstance(change, Text) else ",".join(change)
    return f"{fam}-{what}-{key}"[:80]


def test_the_table_covers_every_family_with_at_least_60_cases():
    assert len(CASES) >= 60
    assert {c[0] for c in CASES} == {"daemon", "controller", "mock", "mission", "scenario"}


def test_every_base_file_loads_unchanged(tmp_path):
    """The cases differ from a good file by their change only."""
    for fam in ("daemon", "controller", "mock", "mission", "scenario"):
        load(fam, write_case(tmp_path, fam, {}))


@pytest.mark.parametrize("family, change, key, allowed", CASES, ids=[_id(c) for c in CASES])
def test_malformed_file_is_refused_naming_file_key_and_what_is_allowed(tmp_path, family, change, key, allowed):
    path = write_case(tmp_path, family, text=change) if isinstance(change, Text) else write_case(tmp_path, family, change)
    with pytest.raises(ConfigError) as err:  # and nothing else: no TypeError, KeyError, ...
        load(family, path)
    msg = str(err.value)
    named = "/nonexistent/vehicle.yaml" if "/nonexistent/" in key else str(path)
    assert msg.startswith(f"{named}: "), msg
    assert key in msg and allowed in msg, msg
    assert "\n" not in msg and "Traceback" not in msg


def test_the_base_data_is_not_shared_between_cases():
    a = base_data("daemon")
    a["loop"]["rate_hz"] = 1
    assert base_data("daemon")["loop"]["rate_hz"] != 1
