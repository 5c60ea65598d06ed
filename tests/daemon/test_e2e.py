"""End to end: sitl_mock (vision-only) + the daemon as separate processes, judged by the mock's truth.

The tests of this module share one mock, one scripted pilot and the daemon, and run in order;
each flight ends landed and disarmed. What they show (issue 5, "Done when"):

1. VO forwarded and fused, origin set; preflight passes; OFFBOARD entered by the daemon; a
   take-off, hover and a setpoint jump (RMSE after settling measured on the truth, asserted in
   its own test); pilot takeover with sticks and re-engage; a reference outside the geofence refused,
   the pilot climbing out of it and handing back to OFFBOARD -> LAND; one loop record
   per period, contiguous sequence numbers.
2. A VO relocalisation (reset forwarded, estimate re-based, no failsafe); VO stopped for less
   than the grace (held, recovered); then VO NaN -> LAND; no NaN reaches the vehicle.
3. SIGKILL of the daemon in flight -> PX4's offboard loss with COM_OBL_RC_ACT = Land; the
   restarted daemon stays passive; the killed daemon's MCAP is readable.
4. Shadow mode while the pilot flies Position mode: every loop computed and recorded, nothing sent.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from companion.frames import euler_from_quat
from companion.daemon.recorder import read_mcap
from tests.daemon.harness import mission_to_plant, piloted_stack, rmse, truth_window, wait_for

pytestmark = pytest.mark.e2e

DAEMON_EXTRA = ["--set", "failsafe.geofence={min_enu_m: [-3, -3, -1], max_enu_m: [3, 3, 2.2]}"]


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("e2e")
    # the camera as separate hardware: its clock 3 h off and 100 ppm fast (its world 30 deg off, the default)
    (tmp / "camera.yaml").write_text("camera: {clock_offset_s: 10800, clock_drift_ppm: 100, clock_jitter_us: 100}\n")
    with piloted_stack(tmp, DAEMON_EXTRA, mock_config=tmp / "camera.yaml") as stack:
        st0 = stack.mock.status()
        # the VIO world's x axis is the camera's heading at start turned by the camera's frame_yaw_deg
        yield {"tmp": tmp, "mock": stack.mock, "pilot": stack.pilot, "daemon": stack.daemon, "stack": stack,
               "p0": np.array(st0["p_enu_m"]),
               "yaw0": float(euler_from_quat(st0["q_enu_flu"])[2]) + math.radians(st0["camera"]["frame_yaw_deg"])}


def _diag(rig):
    return rig["stack"].diag


def _engage_takeoff(rig, alt=1.0):
    d, mock = rig["daemon"], rig["mock"]
    r = d.request({"cmd": "engage", "takeoff": {"altitude_m": alt, "ramp_s": 3.0}})
    assert r["ok"], r
    wait_for("OFFBOARD, armed", lambda: mock.status()["nav_state"] == "Offboard" and mock.status()["armed"], 10,
             diag=_diag(rig))
    wait_for("take-off done", lambda: d.status()["mode"] == "engaged" and d.status()["takeoff"] is None, 15,
             diag=_diag(rig))


def _landed(rig, timeout_s=25.0):
    mock = rig["mock"]
    wait_for("landed and disarmed", lambda: (lambda s: s["landed"] and not s["armed"])(mock.status()), timeout_s,
             period_s=0.5, diag=_diag(rig))
    wait_for("daemon idle", lambda: rig["daemon"].status()["mode"] == "idle", 5, diag=_diag(rig))


def _plant(rig, p_mission):
    return mission_to_plant(p_mission, rig["p0"], rig["yaw0"])


def test_flight_hover_jumps_takeover_geofence(rig):
    d, mock, pilot = rig["daemon"], rig["mock"], rig["pilot"]
    # VO forwarded to the vehicle from boot, fused by its estimator; origin set once fused
    wait_for("VO fused and origin set", lambda: (lambda e: e["ev_fusing"] and e["xy_valid"] and e["global_valid"])(
        mock.status()["estimate"]), 15, diag=_diag(rig))
    wait_for("VO clock mapping converged", lambda: d.status()["vo_clock"]["converged"], 10, diag=_diag(rig))
    st = d.status()
    assert st["vo_ok"] and st["odometry_sent"] > 0 and st["setpoints_sent"] == 0 and st["mode"] == "idle"
    assert 30 <= st["vo_rate_hz"] <= 250
    # the camera stamps on its own clock (3 h off, 100 ppm fast): mapped one way
    c, cam = st["vo_clock"], mock.status()["camera"]
    print(f"camera clock mapping: {c}")
    assert c["method"] == "one-way" and c["converged"] and st["vo_stale_samples"] == 0, c
    # our offset (ours - its) plus its offset now (its - ours) is the latency floor inside the one-way offset
    assert -0.001 < c["offset_s"] + cam["clock_offset_now_s"] < 0.02, (c, cam)
    pre = d.request({"cmd": "preflight"})["preflight"]
    assert pre["ok"], pre

    _engage_takeoff(rig)
    hover = [0.0, 0.0, 1.0]
    time.sleep(3.0)  # settle
    rig["rmse"] = {"hover": rmse(truth_window(mock, 3.0), _plant(rig, hover))}
    jump = [0.4, 0.0, 1.0]
    r = d.request({"cmd": "upload", "trajectory": {"type": "setpoint", "p_enu_m": jump, "yaw_enu_rad": math.pi / 2}})
    assert r["ok"] and r["started"], r
    time.sleep(4.0)  # settle after the step
    rig["rmse"]["jump"] = rmse(truth_window(mock, 2.0), _plant(rig, jump))
    print(f"RMSE after settling (truth): {rig['rmse']}")
    assert d.request({"cmd": "hold"})["ok"]
    assert d.status()["mode"] == "engaged" and mock.status()["nav_state"] == "Offboard"

    # pilot takeover with sticks: PX4 switches to Position; the daemon keeps streaming, adaptation frozen
    pilot.sticks = (0.0, 0.6, 0.5, 0.0)
    wait_for("Position mode", lambda: mock.status()["nav_state"] == "Position", 5, diag=_diag(rig))
    pilot.sticks = (0.0, 0.0, 0.5, 0.0)
    wait_for("daemon taken_over", lambda: d.status()["mode"] == "taken_over", 3, diag=_diag(rig))
    st = d.status()
    sent0, eps_before = st["setpoints_sent"], st["eps_hat"]
    time.sleep(2.0)
    st = d.status()
    assert st["setpoints_sent"] - sent0 > 150, "bumpless setpoints keep streaming at the loop rate"
    assert st["eps_hat"] == eps_before, "adaptation frozen while the pilot flies (eps_hat kept, not reset)"
    assert mock.status()["nav_state"] == "Position", "no re-engage without a request"
    r = d.request({"cmd": "engage"})
    assert r["ok"], r
    wait_for("OFFBOARD again", lambda: mock.status()["nav_state"] == "Offboard", 6, diag=_diag(rig))
    wait_for("engaged", lambda: d.status()["mode"] == "engaged", 3, diag=_diag(rig))

    # geofence: the daemon refuses a reference above the fence top (2.2 m) ...
    r = d.request({"cmd": "upload", "trajectory": {"type": "setpoint", "p_enu_m": [0.0, 0.0, 2.7],
                                                    "yaw_enu_rad": math.pi / 2}})
    assert not r["ok"] and "geofence" in r["error"] and "z by 0.50 m" in r["error"], r
    # ... so the vehicle leaves it another way: the pilot climbs above it in Position mode and hands back to
    # OFFBOARD, where PX4 flies the daemon's stream and the daemon's failsafes apply again -> LAND
    pilot.sticks = (0.0, 0.6, 0.5, 0.0)  # roll, pitch or yaw take over (COM_RC_STICK_OV), not throttle
    wait_for("Position mode", lambda: mock.status()["nav_state"] == "Position", 5, diag=_diag(rig))
    pilot.sticks = (0.0, 0.0, 0.85, 0.0)  # climb
    wait_for("above the fence", lambda: d.status()["p_enu_m"][2] > 2.3, 20, diag=_diag(rig))
    pilot.sticks = (0.0, 0.0, 0.5, 0.0)
    assert d.status()["mode"] == "taken_over" and d.status()["failsafe"] == "none"  # the pilot flies: not ours
    pilot.command(176, 1, 6)  # MAV_CMD_DO_SET_MODE: custom mode, PX4 main mode OFFBOARD
    wait_for("geofence failsafe -> Land", lambda: mock.status()["nav_state"] == "Land", 10, diag=_diag(rig))
    assert d.status()["failsafe"] == "geofence"
    _landed(rig)

    # the record: one /loop message per period, contiguous sequence numbers
    path = d.status()["recording"]
    loops = [m for _, m in read_mcap(path).messages["/loop"]]
    seqs = [m["seq"] for m in loops]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), "contiguous sequence numbers"
    t = np.array([m["t_mono_ns"] for m in loops]) * 1e-9
    span, st = t[-1] - t[0], d.status()
    expected = span * 100.0  # periods elapsed; each is a record or a counted missed deadline (overrun)
    assert abs(len(loops) + st["missed_deadlines"] - expected) <= 0.01 * expected + 2, (
        len(loops), expected, st["missed_deadlines"])
    periods = np.diff(t)
    print(f"{len(loops)} loops over {span:.1f} s, period p50 {np.median(periods) * 1e3:.2f} ms, "
          f"overruns {st['overruns']} ({st['missed_deadlines']} deadlines missed), record drops {st['record_drops']}")
    assert abs(np.median(periods) - 0.01) < 0.0005
    assert st["record_drops"] == 0
    events = [m["kind"] for _, m in read_mcap(path).messages["/events"]]
    for kind in ("ready", "failsafe_geofence", "mission_start", "takeoff_done", "hold", "upload_refused"):
        assert kind in events, events

    # the log replays exactly: every recorded command comes out of the controller again
    from companion.replay import replay

    r = replay(path)
    print(f"replay: {r}")
    assert r["steps"] > 1000 and all(v == 0.0 for v in r["max_abs_diff"].values()), r


def test_tracking_rmse_after_settling(rig):
    """Issue 5: hover and setpoint jumps with position RMSE < 0.1 m after settling (mock truth)."""
    assert "rmse" in rig, "the flight test did not get as far as measuring"
    assert rig["rmse"]["hover"] < 0.1 and rig["rmse"]["jump"] < 0.1, rig["rmse"]


def test_vo_gap_held_then_vo_nan_lands(rig):
    d, mock = rig["daemon"], rig["mock"]
    _engage_takeoff(rig)
    time.sleep(2.0)
    # a relocalisation (reset_counter change): not a failsafe; the estimate re-bases, the reset is
    # forwarded (PX4's estimator takes the new reset_counter), the vehicle does not move
    resets0 = mock.status()["estimate"]["reset_counter"]
    assert mock.request({"cmd": "camera_reset"})["ok"]
    wait_for("reset forwarded to the vehicle", lambda: mock.status()["estimate"]["reset_counter"] > resets0, 3,
             diag=_diag(rig))
    time.sleep(1.0)
    st = d.status()
    assert st["mode"] == "engaged" and st["vo_resets"] >= 1 and st["failsafe"] == "none", st

    # a gap shorter than stale + grace: the last estimate is held, the flight goes on
    assert mock.request({"cmd": "camera_cut", "duration_s": 0.8})["ok"]
    time.sleep(2.0)
    st = d.status()
    assert st["mode"] == "engaged" and st["vo_ok"] and mock.status()["nav_state"] == "Offboard", st
    # VO turns to NaN: the camera itself sends NaN samples (from its own, pinned, port; a second
    # local sender's datagrams would be dropped before they are decoded: tests/daemon/test_vo_edges.py)
    assert mock.request({"cmd": "camera_nan"})["ok"]
    t_end = time.monotonic() + 5.0
    landed_cmd = False
    while time.monotonic() < t_end:
        if not landed_cmd and mock.status()["nav_state"] in ("Land", "Descend"):
            landed_cmd = True
        time.sleep(0.005)
    assert landed_cmd or mock.status()["nav_state"] in ("Land", "Descend"), _diag(rig)()
    assert d.status()["mode"] == "landing"
    assert mock.request({"cmd": "camera_restore"})["ok"]
    _landed(rig)
    c = read_mcap(d.status()["recording"])
    kinds = [m["kind"] for _, m in c.messages["/events"]]
    assert "failsafe_vo_stale" in kinds and "vo_recovered" in kinds and "vo_reset" in kinds
    # the re-base keeps the mission-frame estimate continuous across the VO frame's jump
    (t_reset,) = [t for t, m in c.messages["/events"] if m["kind"] == "vo_reset"][:1]
    around = [m for t, m in c.messages["/loop"] if abs(t - t_reset) < 3e7]
    step = max(np.linalg.norm(np.subtract(b["p_enu_m"], a["p_enu_m"])) for a, b in zip(around, around[1:]))
    assert step < 0.05, f"estimate jumped {step:.3f} m in one loop at the VO reset"
    rejected = [m for _, m in c.messages["/vo"] if m.get("reason") == "non-finite"]
    assert len(rejected) > 100
    sent_q = [m["q_d_ned_frd"] for _, m in c.messages["/loop"] if m.get("sent")]
    assert sent_q and all(all(x is not None and math.isfinite(x) for x in q) for q in sent_q), "no NaN ever sent"
    assert "bad_input" not in mock.proc.text(), "the vehicle never received a non-finite command"
    from companion.replay import replay

    # exact also through the VO grace (held, levelled inputs) and the VO reset with the acceleration
    # feedback on: replay restarts its filter where the daemon's VelocityContinuity did (vo_hold, vo_resets)
    r = replay(d.status()["recording"])
    assert any(m.get("vo_hold") for _, m in c.messages["/loop"])
    assert r["steps"] > 500, r
    assert all(v == 0.0 for v in r["max_abs_diff"].values()), r


def test_sigkill_in_flight_lands_and_restart_stays_passive(rig):
    d, mock = rig["daemon"], rig["mock"]
    _engage_takeoff(rig, alt=1.8)
    time.sleep(1.5)  # long enough for an adaptation checkpoint (every 1 s)
    killed_path = d.status()["recording"]
    d.proc.kill9()
    t_kill = time.monotonic()
    d.start()  # what systemd's Restart=on-failure does (the new process takes a few seconds to start)
    wait_for("offboard loss -> Land/Descend", lambda: mock.status()["nav_state"] in ("Land", "Descend"), 5)
    print(f"offboard loss action {time.monotonic() - t_kill:.2f} s after SIGKILL: {mock.status()['nav_state']}")
    d.wait_socket()
    st = wait_for("restarted daemon passive", lambda: (lambda s: s if s["mode"] == "passive" else None)(d.status()),
                  5, diag=_diag(rig))
    assert mock.status()["armed"], "the restart happened while the vehicle was still in the air"
    modes = set()
    while mock.status()["armed"]:
        modes.add(mock.status()["nav_state"])
        st = d.status()
        assert st["setpoints_sent"] == 0 and st["mode"] == "passive", st
        time.sleep(0.2)
    assert "Offboard" not in modes, modes
    assert d.status()["odometry_sent"] > 0, "VO forwarded again from the restart"
    assert "checkpoint_restored" in d.proc.text()
    _landed(rig, 30)
    truth_z = mock.status()["p_enu_m"][2]
    assert truth_z < 0.1
    contents = read_mcap(killed_path)
    assert not contents.complete and len(contents.messages["/loop"]) > 300


def test_shadow_mode_records_while_pilot_flies_position(rig):
    d, mock, pilot = rig["daemon"], rig["mock"], rig["pilot"]
    d.proc.stop()
    d.args += ["--set", "mode=shadow"]
    d.start()
    d.wait_socket()
    wait_for("shadow", lambda: d.status()["mode"] == "shadow", 5, diag=_diag(rig))
    from pymavlink.dialects.v20 import common as m

    pilot.sticks = (0.0, 0.0, 0.5, 0.0)
    pilot.command(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0)  # POSCTL
    wait_for("Position", lambda: mock.status()["nav_state"] == "Position", 5, diag=_diag(rig))
    pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    wait_for("armed", lambda: mock.status()["armed"], 5, diag=_diag(rig))
    pilot.sticks = (0.0, 0.0, 0.8, 0.0)  # climb
    wait_for("airborne", lambda: mock.status()["p_enu_m"][2] > 0.7, 8, diag=_diag(rig))
    pilot.sticks = (0.3, 0.0, 0.5, 0.0)  # forward
    time.sleep(1.5)
    pilot.sticks = (0.0, 0.0, 0.5, 0.0)
    time.sleep(1.0)
    pilot.sticks = (0.0, 0.0, 0.0, 0.0)  # descend
    wait_for("landed", lambda: mock.status()["landed"], 15, diag=_diag(rig))
    pilot.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    st = d.status()
    assert st["mode"] == "shadow" and st["setpoints_sent"] == 0, st
    loops = [m for _, m in read_mcap_closed(d) if m["mode"] == "shadow"]
    computed = [m for m in loops if "u_p" in m]
    assert len(computed) > 500 and not any(m["sent"] for m in loops)
    ground_z = computed[0]["p_enu_m"][2]  # the VO frame's origin height depends on the camera's last reset
    # (vehicle_mode follows PX4's 1 Hz HEARTBEAT, so the first second of the flight may show the old mode)
    flying = [m for m in computed if m["p_enu_m"][2] > ground_z + 0.5 and m["vehicle_mode"] == "POSCTL"]
    assert len(flying) > 100, "computed and recorded while the pilot flew Position mode"


def read_mcap_closed(d):
    d.proc.stop()  # SIGTERM: a clean stop finishes the file (footer, summary)
    files = sorted(d.rec_dir.glob("*.mcap"))
    contents = read_mcap(files[-1])
    assert contents.complete, "SIGTERM must finish the MCAP file"
    return contents.messages["/loop"]
