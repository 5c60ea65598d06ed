"""pymavlink flies the mock as a companion would, in both position modes; PX4's rules bite.

Each test is one real-time flight of the mock process over UDP loopback; the ground truth MCAP
written by the mock is read back with the mcap reader to score it.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from sitl_mock.truth import read_truth
from tests.sitl.pymav import Client, param_int

pytestmark = pytest.mark.e2e
MAIN_AUTO, SUB_LOITER, SUB_LAND, MAIN_OFFBOARD = 4, 3, 6, 6
TEMP_REJECTED = m.MAV_RESULT_TEMPORARILY_REJECTED


def _failsafe_times(path, action: str) -> list[float]:
    """Simulation times of /status records while the given failsafe action was active."""
    return [s["t_s"] for s in read_truth(path, "/status") if s["failsafe"] == action and s["armed"]]


def test_gps_offboard_flight_refusal_params_and_loss_to_hold(start_mock):
    mp = start_mock()
    c = Client(mp.api_remote)
    try:
        hb = c.wait("HEARTBEAT", 10)
        assert hb is not None, mp.stderr()
        assert (hb.type, hb.autopilot) == (m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not c.armed()
        assert c.custom_mode() == (MAIN_AUTO, SUB_LOITER)  # boots disarmed in Hold
        att = c.wait("ATTITUDE", 2)
        lpos = c.wait("LOCAL_POSITION_NED", 2)
        assert att is not None and abs(att.roll) < 0.01 and lpos is not None and abs(lpos.z) < 0.1
        assert c.command(31000) == m.MAV_RESULT_UNSUPPORTED  # never ignored
        nan = float("nan")
        c.conn.mav.set_attitude_target_send(0, 1, 1, 0b111, [nan, 0, 0, 0], 0, 0, 0, 0.5)  # bad input
        c.conn.mav.set_attitude_target_send(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0, nan)
        c.pump(0.2)
        assert mp.control("status")["ok"]  # still running, and the NaN setpoints were not taken

        pv = c.set_param_int("COM_OBL_RC_ACT", 5)  # offboard loss -> Hold, set explicitly
        assert pv is not None and pv.param_type == m.MAV_PARAM_TYPE_INT32 and param_int(pv) == 5

        assert c.arm() == m.MAV_RESULT_ACCEPTED
        assert c.pump(2, c.armed)
        # PX4: OFFBOARD needs a fresh setpoint stream (offboardCheck.cpp)
        assert c.set_mode(MAIN_OFFBOARD) == TEMP_REJECTED
        assert any("Offboard" in t for t in c.statustexts)

        c.alt_hold_m = 2.0
        c.pump(0.5)
        assert c.set_mode(MAIN_OFFBOARD) == m.MAV_RESULT_ACCEPTED
        assert c.pump(10, lambda: "LOCAL_POSITION_NED" in c.last and c.altitude_m() > 1.8), "did not climb"
        c.pump(2.0)
        assert c.custom_mode() == (MAIN_OFFBOARD, 0) and 1.6 < c.altitude_m() < 2.4

        c.alt_hold_m = None  # the companion dies: no more setpoints
        assert c.pump(3.0, lambda: c.custom_mode() == (MAIN_AUTO, SUB_LOITER)), "no Hold after offboard loss"
        assert any("Failsafe" in t for t in c.statustexts)
        c.pump(1.0)  # holding
        assert mp.control("attach_payload", mass_kg=0.3, offset_flu_m=[0.0, 0.0, -0.1])["ok"]
        assert abs(mp.control("status")["mass_kg"] - 2.6) < 1e-9
        c.pump(2.0)  # still holding with the payload (the hover-thrust estimate adapts)
        assert mp.control("release_payload")["ok"]
        assert c.command(m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_ACCEPTED
        assert c.pump(20, lambda: not c.armed()), "no auto-disarm after landing"
    finally:
        c.close()
        mp.stop()
    truth = read_truth(mp.truth)
    hold_t = _failsafe_times(mp.truth, "HOLD")
    z_hold = np.array([r["p_enu_m"][2] for r in truth if hold_t and hold_t[0] + 0.5 <= r["t_s"] <= hold_t[-1]])
    assert max(r["p_enu_m"][2] for r in truth) > 1.7
    assert len(z_hold) > 100 and np.all(np.abs(z_hold - z_hold[0]) < 0.5), "Hold did not hold altitude"
    assert truth[-1]["on_ground"] and abs(truth[-1]["p_enu_m"][2]) < 0.05
    statuses = read_truth(mp.truth, "/status")
    assert statuses[-1]["armed"] is False
    assert sum(e["kind"] == "bad_input" for e in read_truth(mp.truth, "/events")) == 2
    assert any(s["failsafe"] == "HOLD" for s in statuses)


def test_vision_only_arming_rules_flight_and_loss_to_land(start_mock):
    mp = start_mock("--vision")
    c = Client(mp.api_remote, camera_port=mp.camera_port)
    c.forwarding = False
    try:
        assert c.wait("HEARTBEAT", 10) is not None, mp.stderr()
        assert c.arm() == TEMP_REJECTED  # no position yet
        assert any("Arming denied" in t and "local position" in t for t in c.statustexts)
        c.forwarding = True  # the companion starts forwarding the camera as ODOMETRY
        est = c.wait("ESTIMATOR_STATUS", 5, lambda e: e.flags & m.ESTIMATOR_POS_HORIZ_REL)
        assert est is not None, "vision not fused"
        sys_status = c.wait("SYS_STATUS", 2)
        assert not sys_status.onboard_control_sensors_present & m.MAV_SYS_STATUS_SENSOR_VISION_POSITION
        assert not sys_status.onboard_control_sensors_present & m.MAV_SYS_STATUS_SENSOR_GPS
        # Hold needs a global position: still refused until the companion sets an origin
        assert c.arm() == TEMP_REJECTED
        assert "GLOBAL_POSITION_INT" not in c.last
        c.conn.mav.set_gps_global_origin_send(1, int(47.3977 * 1e7), int(8.5456 * 1e7), 488000)
        assert c.wait("GLOBAL_POSITION_INT", 3) is not None
        # The commander (PX4's and the mock's) sees the new global position on its next tick, not
        # when the stream sends it: arming right after GLOBAL_POSITION_INT can still be denied with
        # "no global position" (a race PX4 has too). HOME_POSITION is sent only once the commander
        # has set home from the global position, so it is the event to wait for.
        assert c.wait("HOME_POSITION", 10) is not None
        assert c.arm() == m.MAV_RESULT_ACCEPTED, (c.statustexts, mp.control("status"))
        assert param_int(c.set_param_int("COM_OBL_RC_ACT", 4)) == 4  # offboard loss -> Land

        c.alt_hold_m = 1.5
        c.pump(0.5)
        assert c.set_mode(MAIN_OFFBOARD) == m.MAV_RESULT_ACCEPTED, c.statustexts
        assert c.pump(10, lambda: c.altitude_m() > 1.3), "did not climb"
        c.pump(2.0)
        status = mp.control("status")
        assert status["estimate"]["ev_fusing"] and abs(status["p_enu_m"][2] - c.altitude_m()) < 0.2

        c.alt_hold_m = None
        assert c.pump(3.0, lambda: c.custom_mode() == (MAIN_AUTO, SUB_LAND)), "no Land after offboard loss"
        assert c.pump(20, lambda: not c.armed()), "no auto-disarm after landing"
        assert c.odometry_sent > 1000
    finally:
        c.close()
        mp.stop()
    truth = read_truth(mp.truth)
    assert max(r["p_enu_m"][2] for r in truth) > 1.3
    assert truth[-1]["on_ground"]
    land_t = _failsafe_times(mp.truth, "LAND")
    z_land = np.array([r["p_enu_m"][2] for r in truth if land_t and land_t[0] <= r["t_s"] <= land_t[-1]])
    assert z_land[0] > 1.0 and z_land[-1] < 0.05  # it really landed


def test_paper_attitude_neural_fxsmc_inner_loop_flies_offboard(start_mock):
    """The selectable inner loop (eq 20-22, AttitudeNeuralFxSMC) holds attitude under the same
    offboard stream; thrust cut on the ground -> landed -> disarm accepted."""
    mp = start_mock("--attitude-controller", "neural_fxsmc")
    c = Client(mp.api_remote)
    try:
        assert c.wait("HEARTBEAT", 10) is not None, mp.stderr()
        assert c.arm() == m.MAV_RESULT_ACCEPTED
        c.alt_hold_m = 1.5
        c.pump(0.5)
        assert c.set_mode(MAIN_OFFBOARD) == m.MAV_RESULT_ACCEPTED
        assert c.pump(10, lambda: c.altitude_m() > 1.3), "did not climb"
        c.pump(2.0)
        c.alt_hold_m = 0.3
        assert c.pump(10, lambda: c.altitude_m() < 0.4)
        c.alt_hold_m = None
        c.setpoint = lambda: ([1, 0, 0, 0], 0.05)  # idle on the ground
        for _ in range(16):  # "Disarming denied: not landed" until the land detector agrees
            if c.arm(False) == m.MAV_RESULT_ACCEPTED:
                break
            c.pump(0.5)
        assert c.pump(2, lambda: not c.armed()), "no disarm after touchdown"
        assert any("Disarming denied" in t for t in c.statustexts)
    finally:
        c.close()
        mp.stop()
    truth = read_truth(mp.truth)
    airborne = [r for r in truth if r["p_enu_m"][2] > 1.0]
    tilt = [max(abs(a) for a in euler_rp(r["q_enu_flu"])) for r in airborne]
    assert len(airborne) > 100 and max(tilt) < 0.1  # level targets tracked within ~6 deg
    assert truth[-1]["on_ground"]


def euler_rp(q) -> tuple[float, float]:
    from companion.frames import euler_from_quat

    roll, pitch, _ = euler_from_quat(np.asarray(q))
    return roll, pitch
