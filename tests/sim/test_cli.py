"""`companion sim` from the command line: JSON on stdout, clear errors, exit codes."""

import json
import subprocess
import sys


def _run(*args):
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True, timeout=120)


def test_sim_json_summary(tmp_path):
    p = _run("sim", "configs/scenarios/hover.yaml", "--duration", "3", "--json", "--plot", str(tmp_path))
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["scenario"] == "hover" and out["controller"] == "neural-fxsmc"
    assert out["real_time_factor"] > 0  # reported (speed is a benchmark, not a test bound)
    assert {"mse_m2", "thrust_mean", "chatter_thrust_per_s", "saturated_fraction"} <= set(out["metrics"])
    assert list(tmp_path.glob("*.png"))


def test_sim_bad_scenario_names_the_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nsensor: {latency_s: 5}\n")
    p = _run("sim", str(bad))
    assert p.returncode == 2
    assert "sensor.latency_s = 5" in p.stderr and "allowed range" in p.stderr


def test_margins_prints_each_shipped_config_and_json():
    p = _run("margins")
    assert p.returncode in (0, 1), p.stderr  # 1: a daemon file's floors not met
    for name in ("configs/vehicle.yaml", "configs/sim.yaml", "configs/daemon/sitl.yaml", "configs/daemon/vehicle.yaml"):
        assert name in p.stdout
    res = json.loads(_run("margins", "--config", "configs/sim.yaml", "--json").stdout)
    ch = res[0]["channels"]
    assert set(ch) == {"xy", "z"} and {"phase_margin_deg", "gain_margin_db", "crossover_rad_s", "step_overshoot_pct",
                                       "step_settling_s", "stable"} <= set(ch["xy"])


def test_margins_bad_option_is_an_error():
    p = _run("margins", "--config", "configs/sim.yaml", "--vo-latency", "-1")
    assert p.returncode == 2 and "--vo-latency = -1.0" in p.stderr
