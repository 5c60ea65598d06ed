"""MAVLink 1 and 2 frames as bytes: where each frame ends, who sent it, whom it targets.

`FrameParser` splits a byte stream into `Frame` objects by their headers and checks each CRC
with the message's CRC_EXTRA (from pymavlink's common dialect); a frame's ``raw`` bytes are what
the router forwards, never re-encoded. A message id the dialect does not know is passed through
without its CRC checked, its target unknown (-1).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as _dialect
from pymavlink.generator.mavcrc import x25crc

MAVLINK1_STX = 0xFE
MAVLINK2_STX = 0xFD
_SIGNED_FLAG = 0x01
_SIGNATURE_LEN = 13


def _target_offsets(cls) -> tuple[int, int, int]:
    """Payload offsets of ``target_system`` and ``target_component`` (-1: none), and CRC_EXTRA.

    The wire order is pymavlink's ``ordered_fieldnames``; each field's size comes from the
    tokens of the message's struct format (``<I4fffffBBB``), one token per ordered field.
    """
    tokens = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    offsets = {}
    offset = 0
    for name, (count, code) in zip(cls.ordered_fieldnames, tokens):
        offsets[name] = offset
        offset += struct.calcsize(f"<{count}{code}")
    return offsets.get("target_system", -1), offsets.get("target_component", -1), cls.crc_extra


#: msgid -> (target_system offset, target_component offset, CRC_EXTRA)
MESSAGE_TABLE: dict[int, tuple[int, int, int]] = {
    msgid: _target_offsets(cls) for msgid, cls in _dialect.mavlink_map.items()
}


@dataclass(frozen=True)
class Frame:
    """One MAVLink frame as received: ``raw`` is forwarded unchanged.

    ``target_system`` / ``target_component`` are -1 when the message has no such field.
    """

    raw: bytes
    msgid: int
    seq: int
    sysid: int
    compid: int
    target_system: int
    target_component: int


class FrameParser:
    """Splits a byte stream into MAVLink 1 and 2 frames, checking each frame's CRC.

    Bytes before a start marker, and frames whose CRC fails, are skipped (the parser resyncs on
    the next start marker) and counted in ``crc_errors`` / ``skipped_bytes``.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.crc_errors = 0
        self.skipped_bytes = 0

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        frames: list[Frame] = []
        buf = self._buf
        i = 0
        n = len(buf)
        while i < n:
            stx = buf[i]
            if stx != MAVLINK2_STX and stx != MAVLINK1_STX:
                j1 = buf.find(b"\xfd", i)
                j2 = buf.find(b"\xfe", i)
                j = min(x for x in (j1, j2, n) if x >= 0)
                self.skipped_bytes += j - i
                i = j
                continue
            if n - i < 3:
                break
            plen = buf[i + 1]
            if stx == MAVLINK2_STX:
                hlen = 10
                signed = buf[i + 2] & _SIGNED_FLAG
                flen = hlen + plen + 2 + (_SIGNATURE_LEN if signed else 0)
            else:
                hlen = 6
                flen = hlen + plen + 2
            if n - i < flen:
                break
            if stx == MAVLINK2_STX:
                seq, sysid, compid = buf[i + 4], buf[i + 5], buf[i + 6]
                msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            else:
                seq, sysid, compid, msgid = buf[i + 2], buf[i + 3], buf[i + 4], buf[i + 5]
            entry = MESSAGE_TABLE.get(msgid)
            if entry is not None:
                crc = x25crc(bytes(buf[i + 1 : i + hlen + plen]))
                crc.accumulate(bytes([entry[2]]))
                got = buf[i + hlen + plen] | (buf[i + hlen + plen + 1] << 8)
                if crc.crc != got:
                    self.crc_errors += 1
                    self.skipped_bytes += 1
                    i += 1
                    continue
                payload = buf[i + hlen : i + hlen + plen]
                # MAVLink 2 trims trailing zero bytes: a target beyond the payload is 0.
                ts = payload[entry[0]] if 0 <= entry[0] < plen else (0 if entry[0] >= 0 else -1)
                tc = payload[entry[1]] if 0 <= entry[1] < plen else (0 if entry[1] >= 0 else -1)
            else:
                ts = tc = -1
            frames.append(Frame(bytes(buf[i : i + flen]), msgid, seq, sysid, compid, ts, tc))
            i += flen
        del buf[:i]
        return frames

    def reset(self) -> None:
        """Drop any partial frame (a UDP datagram never continues in the next one)."""
        self.skipped_bytes += len(self._buf)
        self._buf.clear()
