"""Fast checks of the mock's pure parts: parameter encoding, modes, TIMESYNC, the EKF2 stand-in,
commander/failsafe rules, camera frames, configuration errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.frames import euler_from_quat, quat_from_euler
from sitl_mock.commander import MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, Commander
from sitl_mock.camera import CameraFaults, VioCamera
from sitl_mock.config import CameraConfig, ConfigError, parse_config
from sitl_mock.estimator import MAV_FRAME_LOCAL_NED, Estimator, VisionSample
from sitl_mock.failsafe import Action
from sitl_mock.flight_modes import FlightModeManager, Sticks
from sitl_mock.nav_states import Nav, custom_mode
from sitl_mock.params import ParamError, ParamStore, decode_value, encode_value
from sitl_mock.world.plant import PlantParams
from sitl_mock.timesync import Timesync


def test_int_params_are_bytewise_and_ranges_are_named():
    store = ParamStore()
    spec = store.spec("COM_OBL_RC_ACT")
    wire, ptype = encode_value(spec, 5)
    assert ptype == 6 and wire != 5.0 and decode_value(spec, wire) == 5  # int32 bytes, not 5.0
    assert encode_value(store.spec("COM_OF_LOSS_T"), 1.5) == (1.5, 9)
    with pytest.raises(ParamError, match=r"COM_OBL_RC_ACT=9 outside \[0, 7\]"):
        store.set("COM_OBL_RC_ACT", 9)
    with pytest.raises(ParamError, match="unknown parameter 'NOPE'"):
        store.spec("NOPE")
    assert list(store.names) == sorted(store.names)


def test_custom_mode_layout_is_px4s():
    assert custom_mode(Nav.OFFBOARD) == 6 << 16
    assert custom_mode(Nav.AUTO_LOITER) == (4 << 16) | (3 << 24)
    assert custom_mode(Nav.DESCEND) == custom_mode(Nav.AUTO_LAND) == (4 << 16) | (6 << 24)


def test_timesync_converges_after_500_samples_and_only_then_stamps():
    ts = Timesync()
    remote_minus_local_us = 1_000_000
    now = 10_000_000
    for i in range(499):
        ts.update(now + 2000, (now + 1000 + remote_minus_local_us) * 1000, now * 1000)
        now += 100_000
    assert not ts.converged and ts.sync_stamp(5_000_000, now) == now  # arrival time before convergence
    ts.update(now + 2000, (now + 1000 + remote_minus_local_us) * 1000, now * 1000)
    assert ts.converged
    assert abs(ts.sync_stamp(now + remote_minus_local_us, 0) - now) < 50


def _estimator(source="vision", decl=0.0, **params):
    store = ParamStore({"EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3, **params} if source == "vision" else params)
    return store, Estimator(store, source, decl, 0.004, np.random.default_rng(0), deadreckon_drift_m_s2=0.0)


def _run(est, t0, t1, v_enu, yaw_true=0.0, ev_yaw_offset=0.0, stamp_error_s=0.0, send=True, reset=0):
    """Truth moving at v_enu from the origin; ODOMETRY in a VIO-like frame rotated by ev_yaw_offset."""
    out = None
    q = quat_from_euler(0, 0, yaw_true)
    for i in range(int(round((t1 - t0) / 0.004))):
        t = t0 + i * 0.004
        p = np.asarray(v_enu) * t
        est.record_truth(t, p, yaw_true)
        if send and i % 5 == 0:
            c, s = math.cos(ev_yaw_offset), math.sin(ev_yaw_offset)
            p_ev = np.array([c * p[0] - s * p[1], s * p[0] + c * p[1], p[2]])
            p_ned = np.array([p_ev[1], p_ev[0], -p_ev[2]])
            yaw_ned = math.pi / 2 - (yaw_true + ev_yaw_offset)
            est.fuse_vision(VisionSample(t + stamp_error_s, p_ned, yaw_ned, MAV_FRAME_LOCAL_NED, reset, 100))
        out = est.update(t, p, np.asarray(v_enu, float), q, np.zeros(3))
    return out


def test_vision_yaw_fused_takes_the_vio_frame_and_mag_carries_the_declination_error():
    _, est = _estimator(decl=5.0)
    e = _run(est, 0.0, 1.0, [0.5, 0, 0], ev_yaw_offset=0.3)
    assert e.xy_valid and e.ev_fusing and e.heading_from_vision
    assert abs(euler_from_quat(e.q_enu_flu)[2] - 0.3) < 1e-3  # heading is the VIO frame's
    store, est = _estimator(decl=5.0, EKF2_EV_CTRL=7)  # yaw bit clear: magnetometer heading
    e = _run(est, 0.0, 1.0, [0.5, 0, 0], ev_yaw_offset=0.3)
    assert abs(euler_from_quat(e.q_enu_flu)[2] - math.radians(5.0)) < 1e-3
    assert abs(est.yaw_misalignment_rad() - (math.radians(5.0) - 0.3)) < 1e-3
    store.set("EKF2_MAG_DECL", 5.0)
    assert abs(est.mag_heading_error_rad()) < 1e-12
    _, gps = _estimator("gps", decl=5.0)
    assert gps.mag_heading_error_rad() == 0.0  # declination looked up with GNSS


def test_vision_time_stamps_matter_and_loss_invalidates_after_noaid_timeout():
    _, est = _estimator(EKF2_NOAID_TOUT=1_000_000)
    good = _run(est, 0.0, 2.0, [1.0, 0, 0])
    _, est_bad = _estimator(EKF2_NOAID_TOUT=1_000_000)
    bad = _run(est_bad, 0.0, 2.0, [1.0, 0, 0], stamp_error_s=-0.1)  # stamped 100 ms too early
    assert abs(good.p_enu_m[0] - 2.0 + 0.004) < 0.02
    assert abs(bad.p_enu_m[0] - good.p_enu_m[0] - 0.1) < 0.03  # 1 m/s x 0.1 s of error
    e = _run(est, 2.0, 2.3, [1.0, 0, 0], send=False)
    assert e.xy_valid and not e.ev_fusing  # dead-reckoning: EV flags dropped after 200 ms
    e = _run(est, 2.3, 3.2, [1.0, 0, 0], send=False)
    assert not e.xy_valid and e.z_valid  # EKF2_NOAID_TOUT passed; baro keeps the height
    e = _run(est, 3.2, 3.4, [1.0, 0, 0], reset=1)
    assert e.xy_valid and e.reset_counter == 1  # reset_counter change: re-aligned


class _Autopilot:
    """The commander and the flight modes wired as sitl_mock.vehicle.Vehicle wires them."""

    def __init__(self, params: dict, texts: list):
        pp = PlantParams()
        store = ParamStore(params)
        self.flight_modes = FlightModeManager(store, pp.inertia_kg_m2, pp.max_torque_nm, pp.thrust_n_from_norm)
        self.commander = Commander(store, lambda sev, text: texts.append(text), on_arm=self.flight_modes.reset)

    def update(self, t_s, est, on_ground):
        fm = self.flight_modes
        self.commander.update(t_s, est, on_ground, fm.last_thrust_norm, fm.hover_thrust_norm)

    def control(self, t_s, est, dt_s, run_position):
        return self.flight_modes.control(t_s, est, dt_s, run_position, self.commander)


def _autopilot(**params):
    texts = []
    ap = _Autopilot(params, texts)
    return ap, ap.commander, texts


def test_arming_and_offboard_loss_chain_follow_px4():
    _, est = _estimator()
    e_none = _run(est, 0.0, 0.1, [0, 0, 0], send=False)
    ap, cmdr, texts = _autopilot(COM_OBL_RC_ACT=5)
    ap.update(0.0, e_none, True)
    assert cmdr.request_arm(0.0, True, False) == MAV_RESULT_TEMPORARILY_REJECTED
    assert texts[-1].startswith("Arming denied: no local position")
    e = _run(est, 0.1, 1.0, [0, 0, 0])
    ap.update(1.0, e, True)
    assert cmdr.request_arm(1.0, True, False) == MAV_RESULT_TEMPORARILY_REJECTED  # Hold needs global
    assert cmdr.request_arm(1.0, True, True) == MAV_RESULT_TEMPORARILY_REJECTED  # external: checks even if forced
    assert cmdr.request_mode(1.0, Nav.POSCTL) == MAV_RESULT_ACCEPTED  # any mode while disarmed
    assert cmdr.request_arm(1.0, True, False) == MAV_RESULT_TEMPORARILY_REJECTED  # POSCTL needs sticks
    assert texts[-1] == "Arming denied: no manual control (Position)"
    cmdr.set_sticks(1.0, Sticks(throttle=0.5))
    assert cmdr.request_arm(1.0, True, False) == MAV_RESULT_ACCEPTED
    cmdr.set_offboard(1.0, kind="attitude", q_d_enu_flu=np.array([1.0, 0, 0, 0]), thrust_norm=0.5)
    assert cmdr.request_mode(1.0, Nav.OFFBOARD) == MAV_RESULT_ACCEPTED
    ap.update(1.1, e, False)
    assert cmdr.nav == Nav.OFFBOARD
    cmdr.set_sticks(2.0, Sticks(throttle=0.5))  # sticks centred: no takeover
    ap.update(2.2, e, False)  # COM_OF_LOSS_T (1 s) passed: Hold wanted, Hold cannot run -> Land
    assert cmdr.failsafe_action == Action.LAND and cmdr.nav == Nav.AUTO_LAND
    assert any("Failsafe" in t for t in texts)
    # while the signal is lost OFFBOARD cannot run: DO_SET_MODE to it is refused while armed
    # (UserModeIntention::change, canRun); the user intended mode stays OFFBOARD throughout
    assert cmdr.request_mode(2.3, Nav.OFFBOARD) == MAV_RESULT_TEMPORARILY_REJECTED
    assert cmdr.user_mode == Nav.OFFBOARD
    # the setpoints come back: the mode fallback clears by itself (failsafe.cpp checkStateAndMode adds it
    # with framework.h's default ClearCondition::WhenConditionClears): PX4 flies OFFBOARD again, no command
    cmdr.set_offboard(2.4, kind="attitude", q_d_enu_flu=np.array([1.0, 0, 0, 0]), thrust_norm=0.5)
    ap.update(2.41, e, False)
    assert cmdr.failsafe_action == Action.NONE and cmdr.nav == Nav.OFFBOARD and cmdr.user_mode == Nav.OFFBOARD


def test_config_errors_name_key_and_range():
    with pytest.raises(ConfigError, match=r"links.api.listen_port = 0: must be an integer in \[1, 65535\]"):
        parse_config({"links": {"api": {"listen_port": 0}}})
    with pytest.raises(ConfigError, match="unknown key 'camera.fps'"):
        parse_config({"camera": {"fps": 10}})
    with pytest.raises(ConfigError, match="position_source"):
        parse_config({"position_source": "lidar"})


def test_camera_world_frame_is_where_tracking_started():
    cam = VioCamera(CameraConfig(pos_noise_m=0.0, att_noise_rad=0.0, vel_noise_m_s=0.0, latency_s=0.01,
                                 mount_rpy_deg=(0.0, 0.0, 0.0), frame_yaw_deg=0.0, clock="monotonic"),
                    CameraFaults(), np.random.default_rng(0))
    q = quat_from_euler(0.0, 0.0, math.pi / 2)  # facing north
    cam.capture(0.0, 0, np.array([3.0, 4.0, 1.0]), np.zeros(3), q, np.zeros(3))
    cam.capture(0.005, 5000, np.array([3.0, 5.0, 1.0]), np.array([0.0, 1.0, 0.0]), q, np.zeros(3))
    assert cam.poll(0.009) == []  # latency
    s0, s1 = cam.poll(0.02)
    assert np.allclose(s0.p_vio_m, 0.0) and np.allclose(s1.p_vio_m, [1.0, 0.0, 0.0])  # north = forward
    assert np.allclose(s1.v_vio_m_s, [1.0, 0.0, 0.0]) and abs(euler_from_quat(s1.q_vio_cam)[2]) < 1e-9
    assert (s0.capture_time_us, s1.capture_time_us) == (0, 5000)  # clock: monotonic


def test_camera_as_separate_hardware_own_clock_and_world_heading():
    """Defaults: the VIO world's x axis is 30 deg off the camera's start heading; stamps on the VIO's
    clock (offset, drift, jitter), restarted by a reboot together with the world."""
    cfg = CameraConfig(pos_noise_m=0.0, att_noise_rad=0.0, vel_noise_m_s=0.0, latency_s=0.0, clock_offset_s=10800.0,
                       clock_drift_ppm=100.0, clock_jitter_us=0.0)
    assert cfg.frame_yaw_deg == 30.0 and cfg.clock == "own"
    cam = VioCamera(cfg, CameraFaults(), np.random.default_rng(0))
    q = quat_from_euler(0.0, 0.0, math.pi / 2)  # facing north
    mono0 = 7_000_000_000
    cam.capture(0.0, mono0, np.array([0.0, 0.0, 1.0]), np.zeros(3), q, np.zeros(3))
    cam.capture(10.0, mono0 + 10_000_000, np.array([0.0, 1.0, 1.0]), np.zeros(3), q, np.zeros(3))
    s0, s1 = cam.poll(10.0)
    assert s0.capture_time_us == 10_800_000_000 and s1.capture_time_us == 10_800_000_000 + 10_001_000  # 100 ppm
    # the camera faces north = 30 deg clockwise of the VIO x axis; 1 m north reads 30 deg right of forward
    assert math.isclose(euler_from_quat(s1.q_vio_cam)[2], -math.radians(30.0), abs_tol=1e-9)
    assert np.allclose(s1.p_vio_m, [math.cos(math.radians(30)), -math.sin(math.radians(30)), 0.0], atol=1e-9)
    cam.reboot(10.0, mono0 + 10_000_000, np.array([0.0, 1.0, 1.0]), np.zeros(3), q, np.zeros(3))
    cam.capture(10.5, mono0 + 10_500_000, np.array([0.0, 1.0, 1.0]), np.zeros(3), q, np.zeros(3))
    (s2,) = cam.poll(10.5)
    assert s2.capture_time_us == 500_050 and s2.reset_counter == s1.reset_counter + 1
    assert np.allclose(s2.p_vio_m, 0.0, atol=1e-9)


@pytest.mark.parametrize("nav", list(Nav))
def test_every_mode_gives_finite_bounded_commands_in_flight(nav):
    _, est = _estimator("gps")
    e = _run(est, 0.0, 0.1, [0.2, 0.0, 0.1])
    ap, cmdr, _ = _autopilot()
    ap.update(0.0, e, True)
    assert cmdr.request_arm(0.0, True, False) == MAV_RESULT_ACCEPTED
    cmdr.set_sticks(0.0, Sticks(pitch=0.5, roll=-0.3, throttle=0.7, yaw=0.2))
    cmdr.set_offboard(0.0, kind="attitude", q_d_enu_flu=quat_from_euler(0.1, -0.1, 0.5), thrust_norm=0.6)
    ap.update(0.02, e, False)  # airborne
    cmdr.user_mode = cmdr.nav = nav
    for i in range(50):
        out = ap.control(0.02 + i * 0.004, e, 0.004, i % 5 == 0)
        assert np.all(np.isfinite(out.torque_flu_nm)) and math.isfinite(out.thrust_n)
        assert 0.0 <= out.thrust_norm <= 1.0 and np.all(np.abs(out.torque_flu_nm) <= 1.0 + 1e-9)


def test_camera_mavlink_odometry_matches_the_datagram_as_the_daemon_reads_both():
    """The camera's optional ODOMETRY output and its datagram describe the same pose (read with
    the daemon's real converters, companion.daemon.vo_sources)."""
    from pymavlink.dialects.v20 import common as mavlink

    from companion import vo
    from companion.daemon.vo_sources import CameraMount, pose_from_datagram, pose_from_odometry
    from sitl_mock.camera import odometry_fields

    sample = vo.VoSample(seq=3, capture_time_us=123456, p_vio_m=np.array([1.0, -0.5, 2.0]),
                         q_vio_cam=quat_from_euler(0.1, -0.2, 0.7), v_vio_m_s=np.array([0.3, 0.2, -0.1]),
                         omega_cam_rad_s=np.array([0.01, -0.02, 0.03]), reset_counter=2, quality=90)
    mav = mavlink.MAVLink(None, 1, 197)
    msg = mav.decode(bytearray(mav.odometry_encode(**odometry_fields(sample)).pack(mav)))
    a = pose_from_datagram(vo.decode(vo.encode(sample)), CameraMount.identity())
    b = pose_from_odometry(msg, CameraMount.identity())
    assert np.allclose(a.p_enu_m, b.p_enu_m, atol=1e-6) and np.allclose(a.v_enu_m_s, b.v_enu_m_s, atol=1e-5)
    assert abs(abs(float(np.dot(a.q_enu_flu, b.q_enu_flu))) - 1.0) < 1e-6
    assert np.allclose(a.omega_flu_rad_s, b.omega_flu_rad_s, atol=1e-6) and b.reset_counter == 2


@pytest.mark.parametrize("ev_delay_ms, expected_error_m", [(0.0, -0.05), (50.0, 0.0)])
def test_ekf2_ev_delay_compensates_samples_stamped_on_arrival(ev_delay_ms, expected_error_m):
    """Each sample shows the pose 50 ms old but is stamped on arrival (timesync not converged):
    at 1 m/s the estimate lags by 5 cm unless EKF2_EV_DELAY says 50 ms."""
    _, est = _estimator(EKF2_EV_DELAY=ev_delay_ms)
    e = None
    for i in range(500):
        t = i * 0.004
        est.record_truth(t, np.array([t, 0.0, 0.0]), 0.0)
        if i % 5 == 0:
            p_old = max(0.0, t - 0.05)
            est.fuse_vision(VisionSample(t, np.array([0.0, p_old, 0.0]), math.pi / 2, MAV_FRAME_LOCAL_NED, 0, 100))
        e = est.update(t, np.array([t, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), quat_from_euler(0, 0, 0), np.zeros(3))
    assert abs((e.p_enu_m[0] - e.t_s) - expected_error_m) < 0.01


def test_camera_mounting_and_relocalisation_as_the_daemon_undoes_them():
    """A camera mounted yawed 90 deg left with a lever arm: the daemon's converter with the same
    mount recovers the body's motion in the VIO world; a scheduled relocalisation jumps the frame
    and bumps reset_counter."""
    from companion.daemon.vo_sources import R_ENU_VIO, CameraMount, pose_from_datagram

    rpy, lever = (0.0, 0.0, 90.0), (0.1, 0.0, 0.05)
    cam = VioCamera(CameraConfig(pos_noise_m=0.0, att_noise_rad=0.0, vel_noise_m_s=0.0, latency_s=0.0,
                                 mount_rpy_deg=rpy, t_body_cam_m=lever, frame_yaw_deg=20.0),
                    CameraFaults(relocalisations=((0.5, (0.3, 0.0, 0.0), 0.0),)), np.random.default_rng(0))
    mount = CameraMount.from_rpy_deg(rpy, lever)
    yaw0 = 0.3
    q = quat_from_euler(0.0, 0.0, yaw0)
    p0, p1 = np.array([1.0, 2.0, 1.0]), np.array([1.5, 2.0, 1.2])
    cam.capture(0.0, 0, p0, np.zeros(3), q, np.zeros(3))
    cam.capture(0.1, 100_000, p1, np.zeros(3), q, np.zeros(3))
    a, b = (pose_from_datagram(s, mount) for s in cam.poll(0.2))
    cam_yaw0 = yaw0 + math.pi / 2 + math.radians(20.0)  # the VIO world's x: the camera's start heading + 20 deg
    c, s = math.cos(-cam_yaw0), math.sin(-cam_yaw0)
    expected = R_ENU_VIO @ (np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ (p1 - p0))
    assert np.allclose(b.p_enu_m - a.p_enu_m, expected, atol=1e-9)
    assert abs(euler_from_quat(b.q_enu_flu)[2] - (yaw0 - cam_yaw0 + math.pi / 2)) < 1e-9
    cam.capture(0.6, 600_000, p1, np.zeros(3), q, np.zeros(3))
    (after,) = cam.poll(0.6)
    assert after.reset_counter == 1 and after.quality < 100
    assert np.allclose(pose_from_datagram(after, mount).p_enu_m - b.p_enu_m, R_ENU_VIO @ np.array(
        [[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ -np.array([0.3, 0.0, 0.0]), atol=1e-9)
