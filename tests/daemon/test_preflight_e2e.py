"""`companion preflight` against sitl_mock: a wrong parameter and a VO/PX4 yaw misalignment fail."""

from __future__ import annotations

import json
import math
import subprocess

import pytest

from tests.daemon.harness import PY, ROOT, Mock, _try_status

pytestmark = pytest.mark.e2e


def test_preflight_fails_on_wrong_param_and_yaw_misalignment(tmp_path):
    # PX4 fusing the magnetometer's heading (EKF2_EV_CTRL without the yaw bit; a true declination of
    # 20 deg that EKF2_MAG_DECL = 0 ignores): PX4's yaw is a compass heading, the VO's is where
    # tracking started. The mock reports the misalignment it simulates; preflight must measure it.
    cfg = tmp_path / "mock.yaml"
    cfg.write_text("position_source: vision\nmag: {declination_deg: 20.0}\n")
    mock = Mock(tmp_path, {"EKF2_HGT_REF": 0, "EKF2_EV_CTRL": 7, "COM_OBL_RC_ACT": 4, "COM_RC_IN_MODE": 4}, config=cfg)
    try:
        _try_status(mock)
        args = [PY, "-m", "companion", "preflight", "--config", str(ROOT / "configs/daemon/sitl.yaml"), "--json",
                "--listen-s", "3",
                "--set", f"link.url=udpin:127.0.0.1:{mock.api_remote}", "--set", f"vo.udp.port={mock.camera_port}",
                "--set", "socket.unix=null", "--set", "socket.tcp_port=0", "--set", "socket.tcp_allow=true",
                # the EV_CTRL rule is relaxed here so that the yaw check is what catches the mag heading
                "--set", "preflight.params={EKF2_EV_CTRL: {bits: 3}}"]
        out = subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=ROOT)
        mis_deg = abs(math.degrees(mock.status()["estimate"]["yaw_misalignment_rad"]))
    finally:
        mock.proc.stop()
    assert out.returncode == 1, out.stderr
    result = json.loads(out.stdout)
    checks = {c["name"]: c for c in result["checks"]}
    assert not result["ok"]
    assert not checks["EKF2_HGT_REF"]["ok"] and checks["EKF2_HGT_REF"]["value"] == "0"
    assert not checks["COM_RC_IN_MODE"]["ok"] and checks["COM_RC_IN_MODE"]["value"] == "4"
    yaw = checks["VO/PX4 yaw"]
    assert not yaw["ok"] and abs(float(yaw["value"].split()[0]) - mis_deg) < 3.0, (yaw, mis_deg)
    passing = {n for n, c in checks.items() if c["ok"]}
    assert {"EKF2_EV_CTRL", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_PRFLT", "VO rate", "link rate",
            "link loss"} <= passing, checks
