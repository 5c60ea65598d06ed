"""Margin floors (daemon file ``margins.*``): `companion margins` prints every shipped configuration;
`companion run` / `companion preflight` refuse a controller whose margins fall below the floors,
saying which margin, on which channel and by how much; preflight shows the rows in its table."""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys

import pytest

from companion.daemon import preflight as pf
from companion.config import ConfigError
from companion.daemon.config import load_daemon_config

ROOT = pathlib.Path(__file__).resolve().parents[2]
SITL = ROOT / "configs/daemon/sitl.yaml"
SHIPPED = ["configs/vehicle.yaml", "configs/sim.yaml", "configs/daemon/sitl.yaml", "configs/daemon/vehicle.yaml"]


def _cli(*args, timeout=120):
    return subprocess.run([sys.executable, "-m", "companion", *args], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)


def test_margins_prints_every_shipped_configuration():
    p = _cli("margins")
    assert p.returncode == 0, p.stderr
    for name in SHIPPED:
        assert name in p.stdout, name
    assert p.stdout.count("PASS") == 2  # the two daemon files' floors
    j = _cli("margins", "--json")
    res = json.loads(j.stdout)
    assert [pathlib.Path(r["config"]).relative_to(ROOT).as_posix() for r in res] == SHIPPED
    veh = res[0]
    assert veh["gain_unit"] == "acceleration" and set(veh["channels"]) == {"xy", "z"}
    for ch in veh["channels"].values():
        assert ch["stable"] and ch["phase_margin_deg"] >= 45 and ch["gain_margin_db"] >= 6
        assert ch["step_overshoot_pct"] <= 10 and ch["step_settling_s"] <= 3
    assert res[2]["floors"]["ok"] and res[2]["floors"]["phase_min_deg"] == 45 and res[2]["floors"]["gain_min_db"] == 6


def test_margins_inner_lag_and_latency_options_change_the_margins():
    base = json.loads(_cli("margins", "--config", "configs/vehicle.yaml", "--json").stdout)[0]["channels"]["xy"]
    slow = json.loads(_cli("margins", "--config", "configs/vehicle.yaml", "--json", "--inner-lag", "0.3",
                           "--vo-latency", "0.1").stdout)[0]["channels"]["xy"]
    assert slow["phase_margin_deg"] < base["phase_margin_deg"] - 10


def test_preflight_rows_and_run_refusal_name_channel_margin_and_shortfall():
    cfg = load_daemon_config(SITL)
    rows = pf.margin_checks(cfg)
    assert [r.name for r in rows] == ["margins xy", "margins z"] and all(r.ok for r in rows), rows
    assert "margins xy" in pf.table(rows)
    strict = load_daemon_config(SITL, {"margins.phase_min_deg": 60})
    bad = [r for r in pf.margin_checks(strict) if not r.ok]
    assert [r.name for r in bad] == ["margins xy", "margins z"]
    assert "phase margin 47.0 deg < 60 deg floor (short by 13.0 deg)" in bad[0].value, bad[0].value
    p = _cli("run", "--config", str(SITL), "--set", "margins.phase_min_deg=60", "--check")
    assert p.returncode == 2
    assert "refusing" in p.stderr and "margins xy" in p.stderr and "short by 13.0 deg" in p.stderr, p.stderr
    ok = _cli("run", "--config", str(SITL), "--check")
    assert ok.returncode == 0, ok.stderr


def test_old_vehicle_gains_are_refused(tmp_path):
    """The gains this retune replaced (normalized Lambda 0.51, K2 0.45: 4-14 deg of phase margin)."""
    old = tmp_path / "old.yaml"
    text = (ROOT / "configs/vehicle.yaml").read_text()
    import yaml

    raw = yaml.safe_load(text)
    raw["position"].update({"gain_unit": "output", "accel_feedforward": False, "k1": [0.02, 0.02, 0.2],
                            "k2": [0.45, 0.45, 0.45], "r1": 1.05, "r2": 1.02, "lambda": [0.51, 0.51, 0.6],
                            "rho1": 500.0, "rho2": [100.0, 100.0, 0.5], "varsigma": 50.0, "xi_floor": 0.2})
    del raw["position"]["hover_thrust_range"]
    del raw["position"]["accel_feedback"], raw["position"]["accel_lpf_hz"]  # (they came with issue 9's re-check)
    old.write_text(yaml.safe_dump(raw))
    daemon = tmp_path / "d.yaml"
    daemon.write_text((SITL.read_text()).replace("controller: ../vehicle.yaml", f"controller: {old}"))
    p = _cli("run", "--config", str(daemon), "--check")
    assert p.returncode == 2 and "margins xy: PM 10.2 deg" in p.stderr and "(short by 34.8 deg)" in p.stderr, p.stderr
    m = _cli("margins", "--config", str(daemon))
    assert m.returncode == 1 and "FAIL" in m.stdout


@pytest.mark.parametrize("key, value", [("margins.phase_min_deg", 120), ("margins.inner_lag_s", -1),
                                        ("margins.gain_db", 6)])
def test_margin_keys_are_validated(key, value):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_daemon_config(SITL, {key: value})
