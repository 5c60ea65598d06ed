"""Issue 10 end to end: the daemon flies with VO from a VIO board's ODOMETRY stamped on the board's
own clock (3 h off, 100 ppm fast, jittered), world heading 30 deg off, judged by the mock's truth.

1. ODOMETRY (MAV_FRAME_LOCAL_FRD, 50 Hz) from 1/197 on the *vehicle* link, which does not answer
   TIMESYNC: mapped one way; the heading aligned to PX4's; take-off, hover; then the VIO board
   reboots mid-flight (its clock restarts at 0, its world re-based) while samples keep coming:
   re-acquired, no failsafe, the hover goes on.
2. ODOMETRY on the VIO's *own* port, where it answers TIMESYNC (requested at 50 Hz here, so PX4's
   500-sample filter converges in ~10 s): mapped by TIMESYNC; take-off, hover.

(Camera datagrams on the camera's own clock are flown by tests/daemon/test_e2e.py.)
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from companion.frames import euler_from_quat
from companion.daemon.recorder import read_mcap
from tests.daemon.harness import Daemon, Mock, free_udp_port, rmse, truth_window, wait_for, try_or_none

pytestmark = pytest.mark.e2e

PARAMS = {"EKF2_HGT_REF": 3, "COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 0.5, "COM_DISARM_LAND": 2.0}
DAEMON_EXTRA = ["--set", "failsafe.vo_stale_s=0.35", "--set", "failsafe.vo_grace_s=1.0", "--set", "vo.source=mavlink"]
VIO_BOARD = """camera:
  clock_offset_s: 10800      # booted 3 h before the mock
  clock_drift_ppm: 100
  clock_jitter_us: 100
  odometry_rate_hz: 50
  odometry_on_api: {on_api}
"""



def _diag(d, mock):
    return lambda: f"daemon: {try_or_none(d.status)}\nmock: {try_or_none(mock.status)}\ndaemon log:\n{d.proc.text()[-2500:]}"


def _rig(tmp, on_api: bool, extra_daemon: list[str], extra_mock: list[str] = ()):
    cfg = tmp / "vio_board.yaml"
    cfg.write_text(VIO_BOARD.format(on_api="true" if on_api else "false"))
    mock = Mock(tmp, PARAMS, config=cfg, extra=list(extra_mock))
    wait_for("mock up", lambda: try_or_none(mock.status), 15)
    d = Daemon(tmp, mock, DAEMON_EXTRA + extra_daemon)
    d.wait_socket()
    return mock, d


def _fly_hover(d, mock, hold_s=3.0):
    """Engage with a take-off to 1 m; returns (RMSE of the truth against the hover point, plant target)."""
    r = d.request({"cmd": "preflight"})["preflight"]
    assert r["ok"], r
    st, ms = d.status(), mock.status()
    # where the daemon's frame sits in the plant's: its yaw alignment made it PX4's (true north, no
    # declination here), with its origin where the VIO world started; check that from the truth
    a = float(euler_from_quat(ms["q_enu_flu"])[2]) - _yaw_of(d)
    assert abs(math.degrees(math.atan2(math.sin(a), math.cos(a)))) < 3.0, "daemon frame heading = PX4's = true"
    offset = np.array(ms["p_enu_m"]) - np.array(st["p_enu_m"])  # plant = mission + offset (frame not rotated)
    r = d.request({"cmd": "engage", "takeoff": {"altitude_m": 1.0, "ramp_s": 3.0}})
    assert r["ok"], r
    wait_for("take-off done", lambda: (lambda s: s["mode"] == "engaged" and s["takeoff"] is None)(d.status()), 20,
             diag=_diag(d, mock))
    time.sleep(2.0)
    target = offset + np.array([st["p_enu_m"][0], st["p_enu_m"][1], st["p_enu_m"][2] + 1.0])
    return rmse(truth_window(mock, hold_s), target), target


def _yaw_of(d) -> float:
    """The daemon's heading estimate (mission-frame ENU yaw)."""
    return float(d.status()["yaw_enu_rad"])


def _land(d, mock):
    assert d.request({"cmd": "land"})["ok"]
    wait_for("landed and disarmed", lambda: (lambda s: s["landed"] and not s["armed"])(mock.status()), 25,
             period_s=0.5, diag=_diag(d, mock))


def test_odometry_on_vehicle_link_own_clock_one_way_with_reboot_in_flight(tmp_path):
    mock, d = _rig(tmp_path, on_api=True, extra_daemon=[])
    try:
        st = wait_for("VO mapped and fresh", lambda: (lambda s: s if s["vo_ok"] and s["vo_clock"]["converged"]
                                                       and s["vo_clock"]["yaw_align_deg"] is not None else None)(
            d.status()), 20, diag=_diag(d, mock))
        wait_for("VO fused by the vehicle", lambda: mock.status()["estimate"]["ev_fusing"], 10, diag=_diag(d, mock))
        c, cam = d.status()["vo_clock"], mock.status()["camera"]
        print(f"vehicle-link ODOMETRY clock mapping: {c}; mock camera {cam}")
        assert c["method"] == "one-way" and c["sender"] == "1/197"
        assert -0.001 < c["offset_s"] + cam["clock_offset_now_s"] < 0.03, (c, cam)  # 3 h off, mapped
        assert 45 <= st["vo_rate_hz"] <= 55 and st["vo_stale_samples"] == 0
        hover_rmse, target = _fly_hover(d, mock)
        print(f"hover RMSE (truth) {hover_rmse:.4f} m")
        assert hover_rmse < 0.1

        resets0 = d.status()["vo_resets"]
        assert mock.request({"cmd": "camera_reboot"})["ok"]  # the VIO board restarts: clock from 0
        wait_for("re-acquired", lambda: d.status()["vo_clock"]["reacquisitions"] >= 1, 5, diag=_diag(d, mock))
        time.sleep(2.0)
        st = d.status()
        print(f"after the reboot: {st['vo_clock']}, failsafe {st['failsafe']}, resets {st['vo_resets']}")
        assert st["mode"] == "engaged" and st["failsafe"] == "none" and st["vo_ok"], st
        assert st["vo_resets"] == resets0 + 1 and mock.status()["camera"]["clock_reboots"] == 1
        assert abs(st["vo_clock"]["offset_s"] + mock.status()["camera"]["clock_offset_now_s"]) < 0.03
        after_rmse = rmse(truth_window(mock, 2.0), target)
        print(f"hover RMSE (truth) after the reboot {after_rmse:.4f} m")
        assert after_rmse < 0.1
        _land(d, mock)
        text = d.proc.text()
        assert "failsafe_vo_stale" not in text and "vo_clock" in text
        # the /vo records carry the sender's stamp and the mapping (real MCAP, read back)
        path = d.status()["recording"]
        d.proc.stop()
        vo_recs = [m for _, m in read_mcap(path).messages["/vo"] if m.get("accepted")]
        stamps = [m["stamp_us"] for m in vo_recs]
        assert min(stamps) < 60e6 < 3 * 3600e6 < max(stamps), "stamps before (3 h+) and after the reboot (from 0)"
        assert all(m["capture_time_us"] - m["stamp_us"] == pytest.approx(m["clock"]["offset_s"] * 1e6, abs=50e3)
                   for m in vo_recs[-100:])
        assert {m["clock"]["method"] for m in vo_recs} == {"one-way"} and vo_recs[-1]["clock"]["reacquisitions"] == 1
    finally:
        d.proc.stop()
        mock.proc.stop()


def test_odometry_on_own_link_own_clock_timesync(tmp_path):
    odo_port = free_udp_port()
    mock, d = _rig(tmp_path, on_api=False,
                   extra_daemon=["--set", f"vo.mavlink.url=udpin:127.0.0.1:{odo_port}",
                                 "--set", "vo.mavlink.timesync_hz=50"],
                   extra_mock=["--odometry-port", str(odo_port)])
    try:
        st = wait_for("TIMESYNC converged", lambda: (lambda s: s if s["vo_clock"]["method"] == "timesync"
                                                      and s["vo_ok"] else None)(d.status()), 60, period_s=0.5,
                      diag=_diag(d, mock))
        c, cam = st["vo_clock"], mock.status()["camera"]
        print(f"own-link ODOMETRY clock mapping: {c}; mock camera {cam}")
        # TIMESYNC measures the offset itself (half the round trip removed): within a few ms
        assert abs(c["offset_s"] + cam["clock_offset_now_s"]) < 0.005, (c, cam)
        hover_rmse, _ = _fly_hover(d, mock)
        c = d.status()["vo_clock"]
        print(f"hover RMSE (truth) {hover_rmse:.4f} m, status {c}")
        assert hover_rmse < 0.1
        assert c["method"] == "timesync" and d.status()["vo_stale_samples"] == 0
        _land(d, mock)
        # the drift line spans more than 20 s by now (10 s to converge at 50 Hz, then the flight)
        c = d.status()["vo_clock"]
        print(f"after landing: {c}")
        assert c["drift_ppm"] is not None and abs(c["drift_ppm"] - 100.0) < 30.0, c
    finally:
        d.proc.stop()
        mock.proc.stop()
