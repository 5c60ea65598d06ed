"""SET_ATTITUDE_TARGET framed without pymavlink's per-message object (the loop's send path).

pymavlink's ``set_attitude_target_send`` builds a message object, its header object and the
frame in several steps (~15 us a send on this machine, a tenth of the loop); the frame itself is
a fixed layout: MAVLink 2 header, the payload in the message's own wire order (its ``unpacker``,
trailing zero bytes stripped as MAVLink 2 does), CRC-16/MCRF4XX over header and payload plus the
message's CRC_EXTRA. `AttitudeTargetSender.send` writes those same bytes through the same
connection and keeps the connection's sequence and counters, as ``MAVLink.send`` does; it hands
the send to pymavlink when it cannot produce the identical frame: outgoing signing on, a send
callback set, MAVLink 1, or a pymavlink whose SET_ATTITUDE_TARGET layout differs from the one
known here (tests/daemon/test_link_tx.py: byte for byte against pymavlink's own frame).
"""

from __future__ import annotations

import struct

#: SET_ATTITUDE_TARGET's wire order (pymavlink ``ordered_fieldnames``): time_boot_ms, q[4], body
#: roll/pitch/yaw rate, thrust, target_system, target_component, type_mask.
PAYLOAD_FORMAT = "<I4fffffBBB"
_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)
_CRC = struct.Struct("<H")
MAVLINK2_MAGIC = 0xFD


class AttitudeTargetSender:
    """Sends SET_ATTITUDE_TARGET on ``mav`` (a pymavlink ``MAVLink``; ``dialect``: its generated module)."""

    def __init__(self, mav, dialect) -> None:
        self.mav = mav
        msg = dialect.MAVLink_set_attitude_target_message
        self._payload = msg.unpacker if msg.unpacker.format == PAYLOAD_FORMAT else None
        self._msgid, self._extra = msg.id, bytes((msg.crc_extra,))
        self._x25crc = dialect.x25crc
        self._v2 = float(dialect.WIRE_PROTOCOL_VERSION) == 2.0

    def framed_here(self) -> bool:
        """Would the next send be framed here (True) or handed to pymavlink (False)?"""
        m = self.mav
        return (self._payload is not None and self._v2 and not m.signing.sign_outgoing
                and m.send_callback is None)

    def send(self, time_boot_ms: int, target_system: int, target_component: int, type_mask: int, q, body_roll_rate: float,
             body_pitch_rate: float, body_yaw_rate: float, thrust: float) -> None:
        """The arguments of pymavlink's ``set_attitude_target_send``, in its order."""
        m = self.mav
        if not self.framed_here():
            m.set_attitude_target_send(time_boot_ms, target_system, target_component, type_mask, q, body_roll_rate,
                                       body_pitch_rate, body_yaw_rate, thrust)
            return
        payload = self._payload.pack(time_boot_ms, q[0], q[1], q[2], q[3], body_roll_rate, body_pitch_rate,
                                     body_yaw_rate, thrust, target_system, target_component, type_mask)
        payload = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2: trailing zeros are not sent
        msgid = self._msgid
        head = _HEADER.pack(MAVLINK2_MAGIC, len(payload), 0, 0, m.seq, m.srcSystem, m.srcComponent, msgid & 0xFFFF,
                            msgid >> 16)
        body = head[1:] + payload
        crc = self._x25crc(body)
        crc.accumulate(self._extra)
        buf = head[:1] + body + _CRC.pack(crc.crc)
        m.file.write(buf)
        m.seq = (m.seq + 1) % 256
        m.total_packets_sent += 1
        m.total_bytes_sent += len(buf)
