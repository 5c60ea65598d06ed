"""MAVLink in: the vehicle's handlers for what a companion or GCS sends, as PX4's MavlinkReceiver.

Handled messages follow src/modules/mavlink/mavlink_receiver.cpp (cited per handler; commands as
Commander::handle_command, parameters as mavlink_parameters.cpp); the conformance table in the
README ("sitl_mock is not PX4") lists what is and is not handled. Every handler converts MAVLink's
NED/FRD to the mock's ENU/FLU once, here, and hands the result to the commander, the estimator or
the parameter store of the :class:`sitl_mock.vehicle.Vehicle` it serves. Bad input never stops the
vehicle: a handler that raises is counted (``Vehicle.dropped_bad``) and logged to ``/events``.
"""

from __future__ import annotations

import math
import sys
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import common as m

from companion.frames import (
    euler_from_quat,
    frd_to_flu,
    ned_to_enu,
    q_enu_flu_from_q_ned_frd,
    quat_normalize,
    yaw_ned_to_enu,
)
from sitl_mock import telemetry
from sitl_mock.commander import (
    FORCE_MAGIC,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
)
from sitl_mock.estimator import MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_NED, VisionSample
from sitl_mock.flight_modes import Sticks
from sitl_mock.links import MavlinkInstance, interval_us
from sitl_mock.nav_states import Nav, nav_from_request
from sitl_mock.params import ParamError, decode_value, encode_value
from sitl_mock.sign_control import SignControl

if TYPE_CHECKING:
    from sitl_mock.vehicle import Vehicle

SYSID, COMPID = 1, 1
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32  # MAVLink common; missing from older pymavlink
PARAMS_PER_TICK = 20  # PARAM_REQUEST_LIST answers sent per physics tick


class MavlinkReceiver:
    """Dispatches each decoded message to ``_on_<message name>``; also serves the parameter list."""

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self._param_queue: list[tuple[MavlinkInstance, str]] = []
        self.sign_control = SignControl(vehicle.cfg.signing_key_file, vehicle.statustext)

    def link_counters(self) -> dict:
        """Per link: frames handled, and refused (BAD_DATA: a bad CRC, or signing: unsigned / forged / replayed)."""
        return {lk.name: {"rx": lk.rx, "rx_errors": lk.rx_errors, "tx": lk.tx} for lk in self.vehicle.links}

    def send_queued_params(self) -> None:
        """PARAM_REQUEST_LIST is answered a few PARAM_VALUEs per tick (PX4 also spreads the list over time)."""
        for _ in range(min(PARAMS_PER_TICK, len(self._param_queue))):
            link, name = self._param_queue.pop(0)
            self.send_param(link, name)

    def send_param(self, link: MavlinkInstance, name: str) -> None:
        v = self.vehicle
        spec = v.params.spec(name)
        value, ptype = encode_value(spec, v.params[name])
        link.send(link.mav.param_value_encode(name.encode(), value, ptype, len(v.params.names),
                                              v.params.index(name)))

    def on_message(self, link: MavlinkInstance, msg) -> None:
        v = self.vehicle
        handler = getattr(self, "_on_" + msg.get_type().lower(), None)
        if handler is None:
            return
        try:
            handler(link, msg)
        except Exception as exc:  # bad input never stops the vehicle; it is counted and logged
            v.dropped_bad += 1
            v.event("bad_input", f"{msg.get_type()}: {type(exc).__name__}: {exc}")
            if v.verbose:
                print(f"sitl-mock: rejected {msg.get_type()}: {type(exc).__name__}: {exc}", file=sys.stderr)

    @staticmethod
    def _for_us(msg) -> bool:
        return msg.target_system in (0, SYSID) and msg.target_component in (0, COMPID)

    def _on_setup_signing(self, link, msg) -> None:
        """mavlink_sign_control.cpp check_for_signing (sitl_mock.sign_control)."""
        if msg.target_system not in (0, SYSID):
            return
        what = self.sign_control.setup_signing(msg, self.vehicle.commander.armed)
        self.vehicle.event("signing", f"SETUP_SIGNING from {msg.get_srcSystem()}/{msg.get_srcComponent()}: {what}")

    def _on_set_attitude_target(self, link, msg) -> None:
        """mavlink_receiver.cpp handle_message_set_attitude_target: q + thrust, or rates + thrust."""
        v = self.vehicle
        if not self._for_us(msg):
            return
        mask = msg.type_mask
        attitude = not mask & m.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        rates = not mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE and not (
            mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        # thrust is 0 when ignored (PX4 publishes a zero-initialised setpoint); THRUST_BODY_SET uses
        # the body thrust vector instead (multicopter: collective = -thrust_body[2], FRD)
        if mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET and attitude:
            thrust = -float(msg.thrust_body[2])
        else:
            thrust = 0.0 if mask & m.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE else float(msg.thrust)
        if not math.isfinite(thrust):
            raise ValueError(f"thrust {msg.thrust!r} is not finite")
        if attitude:
            q = np.asarray(msg.q, float)
            if not np.all(np.isfinite(q)):
                raise ValueError(f"q {list(q)} is not finite")
            yaw_rate = 0.0 if mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else float(msg.body_yaw_rate)
            v.commander.set_offboard(v.t_s, kind="attitude", q_d_enu_flu=q_enu_flu_from_q_ned_frd(
                quat_normalize(q)), thrust_norm=thrust, yaw_rate_enu_rad_s=-yaw_rate if math.isfinite(yaw_rate) else 0.0)
        elif rates:
            w = np.array([msg.body_roll_rate, msg.body_pitch_rate,
                          0.0 if mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else msg.body_yaw_rate])
            if not np.all(np.isfinite(w)):
                raise ValueError(f"body rates {list(w)} not finite")
            v.commander.set_offboard(v.t_s, kind="rates", rates_flu_rad_s=frd_to_flu(w), thrust_norm=thrust)

    def _on_set_position_target_local_ned(self, link, msg) -> None:
        """handle_message_set_position_target_local_ned, MAV_FRAME_LOCAL_NED only."""
        v = self.vehicle
        if not self._for_us(msg) or msg.coordinate_frame != m.MAV_FRAME_LOCAL_NED:
            return
        mask = msg.type_mask
        pos = None if mask & 0b111 else ned_to_enu(np.array([msg.x, msg.y, msg.z], float))
        vel = None if mask & 0b111000 else ned_to_enu(np.array([msg.vx, msg.vy, msg.vz], float))
        if pos is None and vel is None:
            return
        yaw = float("nan") if mask & 1024 else yaw_ned_to_enu(float(msg.yaw))
        v.commander.set_offboard(v.t_s, kind="position" if pos is not None else "velocity", p_enu_m=pos,
                                    v_enu_m_s=vel, yaw_enu_rad=yaw)

    def _on_manual_control(self, link, msg) -> None:
        """handle_message_manual_control: x pitch, y roll, z throttle (0..1000), r yaw."""
        v = self.vehicle
        if msg.target not in (0, SYSID) or int(v.params["COM_RC_IN_MODE"]) in (0, 4):
            return  # RcInMode: 0 = RC only (the mock has no RC), 4 = stick input disabled
        vals = [msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0]
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("non-finite stick value")
        x, y, z, r = (max(-1.0, min(1.0, v)) for v in vals)
        v.commander.set_sticks(v.t_s, Sticks(pitch=x, roll=y, throttle=max(0.0, z), yaw=r))

    def _on_odometry(self, link, msg) -> None:
        """handle_message_odometry: LOCAL_NED / LOCAL_FRD pose, stamped through TIMESYNC."""
        v = self.vehicle
        if msg.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            v.event("odometry_rejected", f"Local frame {msg.frame_id} not supported")
            return
        if msg.estimator_type not in (m.MAV_ESTIMATOR_TYPE_UNKNOWN, m.MAV_ESTIMATOR_TYPE_VISION,
                                      m.MAV_ESTIMATOR_TYPE_VIO):
            # MOCAP goes to mocap_odometry, which EKF2 does not fuse; anything else is an error
            v.event("odometry_rejected", f"Estimator source {msg.estimator_type} not supported")
            return
        q = np.asarray(msg.q, float)
        yaw = None
        if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
            yaw = float(euler_from_quat(quat_normalize(q))[2])
        t_vehicle_us = v.timesync.sync_stamp(int(msg.time_usec), v.t_us)
        v.estimator.fuse_vision(VisionSample(t_vehicle_us * 1e-6, np.array([msg.x, msg.y, msg.z], float), yaw,
                                                msg.frame_id, msg.reset_counter, int(msg.quality)))

    def _on_set_gps_global_origin(self, link, msg) -> None:
        """handle_message_set_gps_global_origin: sets the EKF origin (vision-only set-ups)."""
        v = self.vehicle
        if msg.target_system not in (0, SYSID) or v.cfg.position_source == "gps":
            return
        v.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        v.estimator.set_origin()
        v.event("origin", f"global origin set to {v.origin}")
        for lk in v.links:
            lk.send(telemetry.gps_global_origin(lk.mav, v))

    def _on_timesync(self, link, msg) -> None:
        """MavlinkTimesync: answer requests with our clock; filter answers to ours."""
        v = self.vehicle
        if msg.tc1 == 0:
            link.send(link.mav.timesync_encode(v.t_us * 1000, msg.ts1))
        elif msg.tc1 > 0:
            v.timesync.update(v.t_us, msg.tc1, msg.ts1)

    def _on_param_request_list(self, link, msg) -> None:
        v = self.vehicle
        if msg.target_system in (0, SYSID):
            self._param_queue.extend((link, n) for n in v.params.names)

    def _on_param_request_read(self, link, msg) -> None:
        v = self.vehicle
        if msg.target_system not in (0, SYSID):
            return
        names = v.params.names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self.send_param(link, names[msg.param_index])
        elif msg.param_id in names:
            self.send_param(link, msg.param_id)

    def _on_param_set(self, link, msg) -> None:
        """mavlink_parameters.cpp: value bytes reinterpreted for int32; echoed by PARAM_VALUE."""
        v = self.vehicle
        if msg.target_system not in (0, SYSID):
            return
        name = msg.param_id
        try:
            spec = v.params.spec(name)
        except ParamError:
            v.statustext(3, f"[pm] unknown param: {name}")
            return
        try:
            value = v.params.set(name, decode_value(spec, msg.param_value))
            v.flight_modes.param_changed(name)
            v.event("param", f"{name} = {value}")
        except ParamError as exc:
            v.statustext(4, f"[pm] {exc}")
        for lk in v.links:
            self.send_param(lk, name)

    def _on_set_mode(self, link, msg) -> None:
        v = self.vehicle
        if msg.target_system in (0, SYSID) and msg.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            nav = nav_from_request((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            if nav is not None:
                v.commander.request_mode(v.t_s, nav)

    def _on_command_long(self, link, msg) -> None:
        self._command(link, msg, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7])

    def _on_command_int(self, link, msg) -> None:
        self._command(link, msg, [msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z])

    def _command(self, link: MavlinkInstance, msg, p: list[float]) -> None:
        """Commander::handle_command + MavlinkReceiver (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL)."""
        v = self.vehicle
        if msg.target_system not in (0, SYSID) or msg.target_component not in (0, COMPID):
            return
        cmd, ap, t = msg.command, v.commander, v.t_s
        pi = [int(round(x)) if math.isfinite(x) and abs(x) < 2**31 else 0 for x in p]  # NaN = "unset"
        result = MAV_RESULT_UNSUPPORTED
        after = None
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            result = ap.request_arm(t, pi[0] == 1, pi[1] == FORCE_MAGIC)
        elif cmd == m.MAV_CMD_DO_SET_MODE:
            nav = nav_from_request(pi[1], pi[2]) if pi[0] & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
            if nav is None:
                v.statustext(4, f"Mode main={pi[1]} sub={pi[2]} not supported by sitl_mock")
                result = MAV_RESULT_DENIED
            else:
                result = ap.request_mode(t, nav)
        elif cmd == m.MAV_CMD_NAV_TAKEOFF:
            alt = None
            if math.isfinite(p[6]) and ap.home_enu_m is not None:
                alt = p[6] - (v.origin[2] + ap.home_enu_m[2])
            result = ap.request_takeoff(t, alt)
        elif cmd == m.MAV_CMD_NAV_LAND:
            result = ap.request_mode(t, Nav.AUTO_LAND)
        elif cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = ap.request_mode(t, Nav.AUTO_RTL)
        elif cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = MAV_RESULT_ACCEPTED, "AUTOPILOT_VERSION"
        elif cmd == m.MAV_CMD_REQUEST_MESSAGE:
            name = next((k for k in telemetry.ENCODERS if getattr(m, f"MAVLINK_MSG_ID_{k}") == pi[0]), None)
            if name is None:
                result = MAV_RESULT_UNSUPPORTED
            elif telemetry.ENCODERS[name](link.mav, v) is None:
                result = MAV_RESULT_FAILED  # e.g. HOME_POSITION before there is a home
            else:
                result, after = MAV_RESULT_ACCEPTED, name
        elif cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = MAV_RESULT_ACCEPTED if link.set_interval(pi[0], p[1] if math.isfinite(p[1]) else 0) else MAV_RESULT_UNSUPPORTED
        elif cmd == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            link.send(link.mav.message_interval_encode(pi[0], int(interval_us(link, pi[0]))))
            result = MAV_RESULT_ACCEPTED
        link.send(link.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if after:
            link.send(telemetry.ENCODERS[after](link.mav, v))

    # ------------------------------------------------------------------ control endpoint
