"""A small pymavlink client for the tests: one thread pumps messages, streams setpoints, answers
TIMESYNC and (in vision mode) forwards the camera's datagrams as ODOMETRY, as a companion does."""

from __future__ import annotations

import math
import os
import socket
import struct
import time

import numpy as np
os.environ.setdefault("MAVLINK20", "1")  # MAVLink 2 (ODOMETRY has id 331) before mavutil loads a dialect
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m

from companion import vo
from companion.frames import enu_to_ned, q_ned_frd_from_q_enu_flu
from companion.daemon.vo_clock import VoClock
from companion.daemon.vo_sources import CameraMount, pose_from_datagram


class Client:
    """Listens where the mock sends (udpin), as MAVSDK/QGC do; sysid 255."""

    def __init__(self, listen_port: int, camera_port: int | None = None, sysid: int = 255,
                 camera_clock: str = "sender"):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{listen_port}", source_system=sysid,
                                               source_component=190, dialect="common")
        self.last: dict[str, object] = {}
        self.statustexts: list[str] = []
        self.acks: list[object] = []
        self.setpoint = None  # callable() -> (q_ned_frd, thrust) or None
        self.alt_hold_m: float | None = None
        self.hover = 0.4
        self.cam = None
        self.forwarding = camera_port is not None
        self.odometry_sent = 0
        # the mock's camera stamps on its own clock (mapped onto ours), or with --camera-clock monotonic on ours
        self.vo_clock = VoClock("identity" if camera_clock == "monotonic" else "sender")
        if camera_port is not None:
            self.cam = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.cam.bind(("127.0.0.1", camera_port))
            self.cam.setblocking(False)
        self._next_sp = 0.0

    # -------------------------------------------------------------- pump
    def pump(self, seconds: float, until=None) -> bool:
        """Run the client for ``seconds`` (or until ``until()`` is true); True if ``until`` hit."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = self.conn.recv_match(blocking=True, timeout=0.005)
            while msg is not None:
                self._on(msg)
                msg = self.conn.recv_match(blocking=False)
            self._forward_camera()
            now = time.monotonic()
            if now >= self._next_sp:
                self._next_sp = now + 0.02  # 50 Hz, as a companion streams
                self._send_setpoint()
            if until is not None and until():
                return True
        return until is not None and bool(until())

    def _on(self, msg) -> None:
        t = msg.get_type()
        self.last[t] = msg
        if t == "STATUSTEXT":
            self.statustexts.append(msg.text)
        elif t == "COMMAND_ACK":
            self.acks.append(msg)
        elif t == "TIMESYNC" and msg.tc1 == 0:  # answer the vehicle's requests with our clock
            self.conn.mav.timesync_send(time.monotonic_ns(), msg.ts1)

    def _send_setpoint(self) -> None:
        if self.alt_hold_m is not None and "LOCAL_POSITION_NED" in self.last:
            lp = self.last["LOCAL_POSITION_NED"]
            thrust = self.hover + 0.12 * (self.alt_hold_m + lp.z) + 0.15 * lp.vz  # NED: z, vz down
            self.conn.mav.set_attitude_target_send(0, 1, 1, 0b111, [1, 0, 0, 0], 0, 0, 0,
                                                   min(0.8, max(0.05, thrust)))
        elif self.setpoint is not None:
            q, thrust = self.setpoint()
            self.conn.mav.set_attitude_target_send(0, 1, 1, 0b111, list(q), 0, 0, 0, thrust)

    def _forward_camera(self) -> None:
        if self.cam is None:
            return
        while True:
            try:
                data = self.cam.recv(2048)
            except BlockingIOError:
                return
            if not self.forwarding:
                continue
            pose = pose_from_datagram(vo.decode(data), CameraMount.identity())
            t_cap_us, _ = self.vo_clock.map(pose.capture_time_us, time.monotonic_ns() // 1000)
            p = enu_to_ned(pose.p_enu_m)
            q = q_ned_frd_from_q_enu_flu(pose.q_enu_flu)
            nan21 = [math.nan] + [0.0] * 20
            self.conn.mav.odometry_send(t_cap_us, m.MAV_FRAME_LOCAL_NED, m.MAV_FRAME_BODY_FRD,
                                        *p.tolist(), q.tolist(), *[math.nan] * 3, *[math.nan] * 3, nan21, nan21,
                                        pose.reset_counter, m.MAV_ESTIMATOR_TYPE_VIO, pose.quality)
            self.odometry_sent += 1

    # -------------------------------------------------------------- requests
    def wait(self, msg_type: str, timeout: float = 5.0, cond=None):
        self.last.pop(msg_type, None)
        ok = self.pump(timeout, lambda: msg_type in self.last and (cond is None or cond(self.last[msg_type])))
        return self.last.get(msg_type) if ok else None

    def command(self, command: int, *params: float, timeout: float = 3.0) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        n = len(self.acks)
        self.conn.mav.command_long_send(1, 1, command, 0, *p)
        if self.pump(timeout, lambda: any(a.command == command for a in self.acks[n:])):
            return next(a.result for a in self.acks[n:] if a.command == command)
        return None

    def set_mode(self, main: int, sub: int = 0) -> int | None:
        return self.command(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def arm(self, arm: bool = True) -> int | None:
        return self.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def set_param_int(self, name: str, value: int):
        """PARAM_SET with PX4's bytewise int32 encoding; returns the echoed PARAM_VALUE."""
        (f,) = struct.unpack("<f", struct.pack("<i", value))
        self.last.pop("PARAM_VALUE", None)
        self.conn.mav.param_set_send(1, 1, name.encode(), f, m.MAV_PARAM_TYPE_INT32)
        return self.wait("PARAM_VALUE", 3.0, lambda p: p.param_id == name)

    def custom_mode(self) -> tuple[int, int]:
        hb = self.last.get("HEARTBEAT")
        return ((hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF) if hb else (0, 0)

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return bool(hb and hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)

    def altitude_m(self) -> float:
        return -self.last["LOCAL_POSITION_NED"].z

    def close(self) -> None:
        self.conn.close()
        if self.cam is not None:
            self.cam.close()


def param_int(msg) -> int:
    """Decode PX4's bytewise int32 PARAM_VALUE."""
    return struct.unpack("<i", struct.pack("<f", msg.param_value))[0]


def truth_z(rows, t0: float, t1: float) -> np.ndarray:
    return np.array([r["p_enu_m"][2] for r in rows if t0 <= r["t_s"] <= t1])
