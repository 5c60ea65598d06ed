"""Telemetry encoders: one function per stream, the vehicle's state -> a pymavlink message.

Each follows the PX4 stream of the same name (src/modules/mavlink/streams/*.hpp): estimator
output (not the truth) in NED/FRD; SYS_STATUS bits as SYS_STATUS.hpp sets them from the health
report (present / enabled / healthy; PX4 never sets the vision-position bits, so MAVSDK's
``is_local_position_ok`` stays false on a vision-only vehicle, and so it does here); the
ESTIMATOR_STATUS flags are EKF2's ``solution_status_flags`` (ESTIMATOR_STATUS.hpp).
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as m

from companion.frames import enu_to_ned, euler_from_quat, flu_to_frd, q_ned_frd_from_q_enu_flu, quat_to_rot
from sitl_mock.nav_states import Nav, custom_mode

EARTH_RADIUS_M = 6371000.0
# PX4 v1.15.0 official: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE_OFFICIAL
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
CAPABILITIES = (m.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT | m.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                | m.MAV_PROTOCOL_CAPABILITY_MISSION_INT | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | m.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2)  # AUTOPILOT_VERSION.hpp, without FTP/missions


def latlon_from_local(lat0_deg: float, lon0_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Flat-earth projection around the origin (good to centimetres over a flying field)."""
    lat = lat0_deg + math.degrees(north_m / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon


def heartbeat(mav, v) -> m.MAVLink_message:
    ap = v.commander
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if ap.armed:
        base |= m.MAV_MODE_FLAG_SAFETY_ARMED
    if ap.nav in (Nav.POSCTL, Nav.ALTCTL, Nav.STAB, Nav.MANUAL):
        base |= m.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if ap.nav != Nav.TERMINATION:
        base |= m.MAV_MODE_FLAG_STABILIZE_ENABLED
    if ap.nav in (Nav.AUTO_LOITER, Nav.AUTO_RTL, Nav.AUTO_TAKEOFF, Nav.AUTO_LAND, Nav.DESCEND, Nav.OFFBOARD):
        base |= m.MAV_MODE_FLAG_AUTO_ENABLED | m.MAV_MODE_FLAG_GUIDED_ENABLED
    if ap.failsafe_action > 1:
        status = m.MAV_STATE_CRITICAL
    else:
        status = m.MAV_STATE_ACTIVE if ap.armed else m.MAV_STATE_STANDBY
    return mav.heartbeat_encode(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_PX4, base, custom_mode(ap.nav), status)


def _att(v):
    e = v.est
    q = q_ned_frd_from_q_enu_flu(e.q_enu_flu)
    rpy = euler_from_quat(q)
    w = flu_to_frd(e.omega_flu_rad_s)
    return q, rpy, w


def attitude(mav, v):
    _, rpy, w = _att(v)
    return mav.attitude_encode(v.t_ms, *[float(a) for a in rpy], *[float(a) for a in w])


def attitude_quaternion(mav, v):
    q, _, w = _att(v)
    return mav.attitude_quaternion_encode(v.t_ms, *[float(a) for a in q], *[float(a) for a in w], [0.0] * 4)


def attitude_target(mav, v):
    c = v.control
    q = q_ned_frd_from_q_enu_flu(c.q_d_enu_flu)
    w = flu_to_frd(c.rate_sp_flu_rad_s)
    return mav.attitude_target_encode(v.t_ms, 0, [float(a) for a in q], *[float(a) for a in w], float(c.thrust_norm))


def local_position_ned(mav, v):
    if not v.est.xy_valid:  # LOCAL_POSITION_NED.hpp: only while xy_valid && v_xy_valid
        return None
    p = enu_to_ned(v.est.p_enu_m)
    vel = enu_to_ned(v.est.v_enu_m_s)
    return mav.local_position_ned_encode(v.t_ms, *[float(a) for a in p], *[float(a) for a in vel])


def odometry(mav, v):
    q, _, w = _att(v)
    p = enu_to_ned(v.est.p_enu_m)
    r = quat_to_rot(q)
    v_body = r.T @ enu_to_ned(v.est.v_enu_m_s)
    nan_cov = [float("nan")] + [0.0] * 20
    return mav.odometry_encode(v.t_us, m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD, *[float(a) for a in p],
                               [float(a) for a in q], *[float(a) for a in v_body], *[float(a) for a in w],
                               nan_cov, nan_cov, v.est.reset_counter & 0xFF, m.MAV_ESTIMATOR_TYPE_VIO
                               if v.cfg.position_source == "vision" else m.MAV_ESTIMATOR_TYPE_GPS_INS, 100)


def highres_imu(mav, v):
    acc = flu_to_frd(v.specific_force_flu)
    w = flu_to_frd(v.truth.omega_flu_rad_s)
    # Earth field (gauss): 0.2 horizontal towards magnetic north (true north + declination, east
    # positive), 0.4 down; seen in the true body frame (FRD)
    d = math.radians(v.cfg.mag_declination_deg)
    r_ned_frd = quat_to_rot(q_ned_frd_from_q_enu_flu(v.truth.q_enu_flu))
    mag = tuple(float(a) for a in r_ned_frd.T @ np.array([0.2 * math.cos(d), 0.2 * math.sin(d), 0.4]))
    alt = v.cfg.home_alt_m + v.truth.p_enu_m[2]
    pressure_hpa = 1013.25 * (1 - 2.25577e-5 * alt) ** 5.25588
    return mav.highres_imu_encode(v.t_us, *[float(a) for a in acc], *[float(a) for a in w], *mag,
                                  float(pressure_hpa), 0.0, float(alt), 25.0, 0x1FFF)


def global_position_int(mav, v):
    if not v.est.global_valid:
        return None
    n, e, d = enu_to_ned(v.est.p_enu_m)
    lat, lon = latlon_from_local(v.origin[0], v.origin[1], n, e)
    vel = enu_to_ned(v.est.v_enu_m_s)
    home_z = v.commander.home_enu_m[2] if v.commander.home_enu_m is not None else 0.0
    yaw_ned = float(euler_from_quat(q_ned_frd_from_q_enu_flu(v.est.q_enu_flu))[2])
    return mav.global_position_int_encode(v.t_ms, int(lat * 1e7), int(lon * 1e7), int((v.origin[2] - d) * 1000),
                                          int((v.est.p_enu_m[2] - home_z) * 1000), *[int(a * 100) for a in vel],
                                          int(math.degrees(yaw_ned) % 360 * 100))


def gps_raw_int(mav, v):
    if v.cfg.position_source != "gps":
        return None
    n, e, d = enu_to_ned(v.truth.p_enu_m)
    lat, lon = latlon_from_local(v.cfg.home_lat_deg, v.cfg.home_lon_deg, n, e)
    speed = float(np.hypot(*v.truth.v_enu_m_s[:2]))
    return mav.gps_raw_int_encode(v.t_us, 3, int(lat * 1e7), int(lon * 1e7), int((v.cfg.home_alt_m - d) * 1000),
                                  70, 90, int(speed * 100), 65535, 12)


def home_position(mav, v):
    h = v.commander.home_enu_m
    if h is None or not v.est.global_valid:
        return None
    n, e, d = enu_to_ned(h)
    lat, lon = latlon_from_local(v.origin[0], v.origin[1], n, e)
    return mav.home_position_encode(int(lat * 1e7), int(lon * 1e7), int((v.origin[2] - d) * 1000),
                                    float(n), float(e), float(d), [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, v.t_us)


def sys_status(mav, v):
    ap = v.commander
    present = (m.MAV_SYS_STATUS_SENSOR_3D_GYRO | m.MAV_SYS_STATUS_SENSOR_3D_ACCEL | m.MAV_SYS_STATUS_SENSOR_3D_MAG
               | m.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | m.MAV_SYS_STATUS_SENSOR_BATTERY
               | m.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | m.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
               | m.MAV_SYS_STATUS_AHRS | m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
    unhealthy = 0
    if v.cfg.position_source == "gps":
        present |= m.MAV_SYS_STATUS_SENSOR_GPS
    if ap.sticks_ever:
        present |= m.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
        if ap.manual_control_lost(v.t_s):
            unhealthy |= m.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
    if not v.est.xy_valid:
        unhealthy |= m.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    health = present & ~unhealthy
    # "Set as enabled if present or unhealthy (required, but missing)"
    enabled = present | unhealthy
    if ap.can_arm_now(v.t_s):
        health |= m.MAV_SYS_STATUS_PREARM_CHECK
    b = v.battery
    return mav.sys_status_encode(present, enabled, health, int(v.cpu_load * 1000), int(b.voltage_v * 1000),
                                 int(b.current_a * 100), int(math.ceil(b.remaining * 100)), 0, 0, 0, 0, 0, 0)


def battery_status(mav, v):
    b = v.battery
    cells = [int(b.voltage_v / 4 * 1000)] * 4 + [65535] * 6
    return mav.battery_status_encode(0, m.MAV_BATTERY_FUNCTION_ALL, m.MAV_BATTERY_TYPE_LIPO, 2500, cells,
                                     int(b.current_a * 100), int(b.consumed_mah), -1, int(math.ceil(b.remaining * 100)))


def estimator_status(mav, v):
    e = v.est
    return mav.estimator_status_encode(v.t_us, e.flags, 0.1, 0.1 if e.ev_fusing or v.cfg.position_source == "gps"
                                       else 0.0, 0.1, 0.1, 0.0, 0.0, float(e.eph_m), float(e.epv_m))


def extended_sys_state(mav, v):
    ap = v.commander
    if ap.landed:
        state = m.MAV_LANDED_STATE_ON_GROUND
    elif ap.nav == Nav.AUTO_TAKEOFF:
        state = m.MAV_LANDED_STATE_TAKEOFF
    elif ap.nav in (Nav.AUTO_LAND, Nav.DESCEND):
        state = m.MAV_LANDED_STATE_LANDING
    else:
        state = m.MAV_LANDED_STATE_IN_AIR
    return mav.extended_sys_state_encode(m.MAV_VTOL_STATE_UNDEFINED, state)


def vfr_hud(mav, v):
    vel = v.est.v_enu_m_s
    yaw_ned = float(euler_from_quat(q_ned_frd_from_q_enu_flu(v.est.q_enu_flu))[2])
    gs = float(np.hypot(vel[0], vel[1]))
    return mav.vfr_hud_encode(gs, gs, int(math.degrees(yaw_ned) % 360), int(v.control.thrust_norm * 100),
                              float(v.cfg.home_alt_m + v.est.p_enu_m[2]), float(vel[2]))


def autopilot_version(mav, v):
    return mav.autopilot_version_encode(CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                        0, 0, 0x5349544C4D4F434B)


def gps_global_origin(mav, v):
    """GPS_GLOBAL_ORIGIN.hpp: sent when the EKF origin is set (MAVSDK waits for it)."""
    if not v.estimator.origin_set:
        return None
    return mav.gps_global_origin_encode(int(v.origin[0] * 1e7), int(v.origin[1] * 1e7), int(v.origin[2] * 1000),
                                        v.t_us)


def timesync_request(mav, v):
    return mav.timesync_encode(0, v.t_us * 1000)


ENCODERS = {
    "HEARTBEAT": heartbeat, "ATTITUDE": attitude, "ATTITUDE_QUATERNION": attitude_quaternion,
    "ATTITUDE_TARGET": attitude_target, "LOCAL_POSITION_NED": local_position_ned, "ODOMETRY": odometry,
    "HIGHRES_IMU": highres_imu, "GLOBAL_POSITION_INT": global_position_int, "GPS_RAW_INT": gps_raw_int,
    "HOME_POSITION": home_position, "SYS_STATUS": sys_status, "BATTERY_STATUS": battery_status,
    "ESTIMATOR_STATUS": estimator_status, "EXTENDED_SYS_STATE": extended_sys_state, "VFR_HUD": vfr_hud,
    "TIMESYNC": timesync_request, "AUTOPILOT_VERSION": autopilot_version, "GPS_GLOBAL_ORIGIN": gps_global_origin,
}
