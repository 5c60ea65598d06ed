"""SET_ATTITUDE_TARGET and ODOMETRY framed without pymavlink's per-message objects (the loop's send path).

pymavlink's ``*_send`` builds a message object, its header object and the frame in several steps
(~15 us a SET_ATTITUDE_TARGET, ~20 us an ODOMETRY with its two 21-float covariances on this
machine, a tenth of the loop); the frame itself is a fixed layout: MAVLink 2 header, the payload in
the message's own wire order (its ``unpacker``, trailing zero bytes stripped as MAVLink 2 does),
CRC-16/MCRF4XX over header and payload plus the message's CRC_EXTRA. `FrameWriter.write` writes
those same bytes through the same connection and keeps the connection's sequence and counters, as
``MAVLink.send`` does; the senders hand the send to pymavlink when it cannot produce the identical
frame: outgoing signing on, a send callback set, MAVLink 1, or a pymavlink whose layout of the
message differs from the one known here (tests/daemon/test_link_tx.py: byte for byte against
pymavlink's own frame).
"""

from __future__ import annotations

import struct

#: SET_ATTITUDE_TARGET's wire order (pymavlink ``ordered_fieldnames``): time_boot_ms, q[4], body
#: roll/pitch/yaw rate, thrust, target_system, target_component, type_mask.
PAYLOAD_FORMAT = "<I4fffffBBB"
#: ODOMETRY's wire order: time_usec, x, y, z, q[4], vx, vy, vz, roll/pitch/yaw speed,
#: pose_covariance[21], velocity_covariance[21], frame_id, child_frame_id, reset_counter,
#: estimator_type, quality.
ODOMETRY_FORMAT = "<Qfff4fffffff21f21fBBBBb"
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)
_CRC = struct.Struct("<H")
MAVLINK2_MAGIC = 0xFD


class FrameWriter:
    """One message type framed here on ``mav`` (a pymavlink ``MAVLink``; ``dialect``: its generated
    module), if the dialect's layout of ``msg_class`` is ``payload_format``."""

    def __init__(self, mav, dialect, msg_class: str, payload_format: str) -> None:
        self.mav = mav
        msg = getattr(dialect, msg_class)
        self.payload = msg.unpacker if msg.unpacker.format == payload_format else None
        self._msgid, self._extra = msg.id, bytes((msg.crc_extra,))
        self._x25crc = dialect.x25crc
        self._mcrf4xx = getattr(dialect, "mcrf4xx", None)  # pymavlink's C CRC (fastcrc), None without it
        self._v2 = float(dialect.WIRE_PROTOCOL_VERSION) == 2.0

    def framed_here(self) -> bool:
        """Would the next send be framed here (True) or handed to pymavlink (False)?"""
        m = self.mav
        return (self.payload is not None and self._v2 and not m.signing.sign_outgoing
                and m.send_callback is None)

    def write(self, payload: bytes) -> None:
        """Frame ``payload`` (packed by `payload`) and write it as ``MAVLink.send`` does."""
        m = self.mav
        payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2: trailing zeros are not sent
        msgid = self._msgid
        head = _HEADER.pack(MAVLINK2_MAGIC, len(payload), 0, 0, m.seq, m.srcSystem, m.srcComponent, msgid & 0xFFFF,
                            msgid >> 16)
        body = head[1:] + payload
        if self._mcrf4xx is not None:  # one call over header, payload and CRC_EXTRA (x25crc's arithmetic)
            crc = self._mcrf4xx(body + self._extra, 0xFFFF)
        else:
            c = self._x25crc(body)
            c.accumulate(self._extra)
            crc = c.crc
        buf = head[:1] + body + _CRC.pack(crc)
        m.file.write(buf)
        m.seq = (m.seq + 1) % 256
        m.total_packets_sent += 1
        m.total_bytes_sent += len(buf)


class AttitudeTargetSender(FrameWriter):
    """Sends SET_ATTITUDE_TARGET on ``mav``."""

    def __init__(self, mav, dialect) -> None:
        super().__init__(mav, dialect, "MAVLink_set_attitude_target_message", PAYLOAD_FORMAT)

    def send(self, time_boot_ms: int, target_system: int, target_component: int, type_mask: int, q, body_roll_rate: float,
             body_pitch_rate: float, body_yaw_rate: float, thrust: float) -> None:
        """The arguments of pymavlink's ``set_attitude_target_send``, in its order."""
        if not self.framed_here():
            self.mav.set_attitude_target_send(time_boot_ms, target_system, target_component, type_mask, q, body_roll_rate,
                                              body_pitch_rate, body_yaw_rate, thrust)
            return
        self.write(self.payload.pack(time_boot_ms, q[0], q[1], q[2], q[3], body_roll_rate, body_pitch_rate,
                                     body_yaw_rate, thrust, target_system, target_component, type_mask))


class OdometrySender(FrameWriter):
    """Sends ODOMETRY on ``mav``."""

    def __init__(self, mav, dialect) -> None:
        super().__init__(mav, dialect, "MAVLink_odometry_message", ODOMETRY_FORMAT)

    def send(self, time_usec: int, frame_id: int, child_frame_id: int, x: float, y: float, z: float, q, vx: float,
             vy: float, vz: float, rollspeed: float, pitchspeed: float, yawspeed: float, pose_covariance,
             velocity_covariance, reset_counter: int, estimator_type: int, quality: int) -> None:
        """The arguments of pymavlink's ``odometry_send``, in its order (the covariances: 21 floats each)."""
        if not self.framed_here() or len(pose_covariance) != 21 or len(velocity_covariance) != 21 or len(q) != 4:
            self.mav.odometry_send(time_usec, frame_id, child_frame_id, x, y, z, q, vx, vy, vz, rollspeed, pitchspeed,
                                   yawspeed, pose_covariance, velocity_covariance, reset_counter, estimator_type, quality)
            return
        self.write(self.payload.pack(time_usec, x, y, z, *q, vx, vy, vz, rollspeed, pitchspeed, yawspeed,
                                     *pose_covariance, *velocity_covariance, frame_id, child_frame_id, reset_counter,
                                     estimator_type, quality))
