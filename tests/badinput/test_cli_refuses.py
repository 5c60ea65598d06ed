"""The real command lines refuse a malformed file before they start anything: exit code 2, one
line on stderr naming the file, the key and what is allowed, no traceback, nothing started
(``companion run`` never prints its "running at" line, ``sitl-mock`` never opens its ports).

Each is a process (``companion`` / ``sitl-mock`` from the venv), as systemd or a shell starts it.
"""

from __future__ import annotations

import math
import pathlib
import subprocess
import sys

import pytest

from tests.badinput._files import ROOT, write_case

BIN = pathlib.Path(sys.executable).parent


def _cli(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / argv[0]), *argv[1:]], capture_output=True, text=True, cwd=ROOT,
                          stdin=subprocess.DEVNULL)


def _assert_refused(cp: subprocess.CompletedProcess, *fragments: str) -> None:
    err = cp.stderr
    assert cp.returncode == 2, (cp.returncode, cp.stdout, err)
    assert "Traceback" not in err, err
    for f in fragments:
        assert f in err, (f, err)
    assert "running at" not in err and cp.stdout == "", (cp.stdout, err)


# (family, the change, the command line with {f} for the file, what stderr must say)
REFUSALS = [
    ("daemon", {"loop.rate_hz": 400}, ["companion", "run", "--config", "{f}"], ["loop.rate_hz = 400", "allowed range [20, 250]"]),
    ("daemon", {"failsafe.vo_stale_s": -0.2}, ["companion", "run", "--config", "{f}"],
     ["failsafe.vo_stale_s = -0.2", "allowed range [0.01, 1.0]"]),
    ("daemon", {"failsafe.geofence.max_enu_m": [math.nan, 5, 4]}, ["companion", "run", "--config", "{f}"],
     ["failsafe.geofence.max_enu_m[0] = nan", "a finite number"]),
    ("daemon", {"link.urll": "udpin:127.0.0.1:14540"}, ["companion", "preflight", "--config", "{f}"],
     ["unknown key 'link.urll'"]),
    ("daemon", {"vo.udp.port": 70000}, ["companion", "preflight", "--config", "{f}"],
     ["vo.udp.port = 70000", "allowed an integer in [0, 65535]"]),
    ("mock", {"camera.rate_hz": -200}, ["sitl-mock", "--config", "{f}"], ["camera.rate_hz = -200", "must be a number in [1.0, 1000.0]"]),
    ("mock", {"params.EKF2_EV_CTRL": "x"}, ["sitl-mock", "--config", "{f}"], ["params.EKF2_EV_CTRL = 'x'", "[0, 15]"]),
    ("scenario", {"duration_s": -40}, ["sitl-mock", "--scenario", "{f}"], ["duration_s = -40", "(0.0, 3600.0]"]),
    ("scenario", {"trajectory.p_enu_m": [0, 0, math.nan]}, ["sitl-mock", "--scenario", "{f}"], ["trajectory.p_enu_m[2] = nan"]),
    ("scenario", {"sensor.latency_s": 2}, ["companion", "sim", "{f}"], ["sensor.latency_s = 2", "allowed range [0.0, 1.0]"]),
    ("scenario", {"trajectory.type": "warp"}, ["companion", "sim", "{f}"], ["trajectory.type = 'warp'", "one of circle"]),
    ("mission", {"legs[0].trajectory.period_s": -10}, ["companion", "fly", "{f}", "--check"],
     ["legs[0].trajectory.period_s = -10", "(0.0, 3600]"]),
]


@pytest.mark.parametrize("family, change, argv, says", REFUSALS, ids=[f"{r[2][0]}-{r[2][1]}-{next(iter(r[1]))}" for r in REFUSALS])
def test_the_command_refuses_to_start(tmp_path, family, change, argv, says):
    f = write_case(tmp_path, family, change)
    _assert_refused(_cli(*(a.format(f=f) for a in argv)), str(f), *says)


def test_run_refuses_a_bad_override_and_a_yaml_syntax_error(tmp_path):
    good = write_case(tmp_path, "daemon", {})
    _assert_refused(_cli("companion", "run", "--config", str(good), "--set", "loop.rate_hz=.nan"),
                    str(good), "loop.rate_hz = nan", "[20, 250]")
    broken = tmp_path / "broken.yaml"
    broken.write_text("loop: {rate_hz: 100\n")
    _assert_refused(_cli("companion", "run", "--config", str(broken)), str(broken), "not valid YAML (line 2")


def test_run_names_the_controller_file_when_that_is_the_bad_one(tmp_path):
    ctrl = write_case(tmp_path, "controller", {"position.r1": 0.5})
    daemon = write_case(tmp_path, "daemon", {"controller": str(ctrl)}, name="daemon.yaml")
    _assert_refused(_cli("companion", "run", "--config", str(daemon)), str(ctrl), "position.r1 = 0.5", "1 < r2 < r1 < 2")
