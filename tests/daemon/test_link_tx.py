"""companion.daemon.link_tx: SET_ATTITUDE_TARGET and ODOMETRY framed by hand are pymavlink's own frames, byte for byte.

Real pymavlink on both sides: the reference frame is pymavlink's ``set_attitude_target_send`` on a
second connection object with the same ids and sequence; the receiver is pymavlink's parser."""

from __future__ import annotations

import math
import struct

from pymavlink.dialects.v20 import common as m

from companion.daemon.link_tx import AttitudeTargetSender, OdometrySender


class _Wire:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf) -> None:
        self.frames.append(bytes(buf))


def _pair(seq: int = 0):
    ours, ref = m.MAVLink(_Wire(), srcSystem=1, srcComponent=191), m.MAVLink(_Wire(), srcSystem=1, srcComponent=191)
    ours.seq = ref.seq = seq
    return ours, ref


CASES = [
    (0, 1, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5),
    (123456, 1, 1, 7, [0.96, 0.01, -0.02, 0.2797], 0.0, 0.0, 0.0, 0.05),
    (0xFFFFFFFF, 255, 0, 7, [math.sqrt(0.5), 0.0, 0.0, -math.sqrt(0.5)], 0.0, 0.0, 0.0, 1.0),
    (42, 1, 1, 0, [0.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0),  # trailing zero bytes: MAVLink 2 strips them
]


def test_frames_equal_pymavlinks_and_parse_back_with_sequence_and_counters():
    ours, ref = _pair(seq=250)
    tx = AttitudeTargetSender(ours, m)
    assert tx.framed_here()
    rx = m.MAVLink(None)
    for args in CASES * 3:  # the sequence wraps past 255
        tx.send(*args)
        ref.set_attitude_target_send(*args)
        assert ours.file.frames[-1] == ref.file.frames[-1]
        msg = rx.parse_char(ours.file.frames[-1])
        assert msg is not None and msg.get_type() == "SET_ATTITUDE_TARGET"
        assert (msg.time_boot_ms, msg.target_system, msg.target_component, msg.type_mask) == args[:4]
        assert msg.thrust == struct.unpack("<f", struct.pack("<f", args[8]))[0]
    assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == (ref.seq, ref.total_packets_sent,
                                                                          ref.total_bytes_sent)
    assert rx.total_receive_errors == 0


def test_signing_and_send_callbacks_go_through_pymavlink():
    ours, ref = _pair()
    for mav in (ours, ref):
        mav.signing.secret_key, mav.signing.sign_outgoing = bytes(range(32)), True
        mav.signing.link_id, mav.signing.timestamp = 1, 1000
    tx = AttitudeTargetSender(ours, m)
    assert not tx.framed_here()
    tx.send(*CASES[1])
    ref.set_attitude_target_send(*CASES[1])
    assert ours.file.frames[-1] == ref.file.frames[-1] and len(ours.file.frames[-1]) > 13 + 39  # signed: 13 more bytes
    seen = []
    plain, _ = _pair()
    plain.set_send_callback(lambda msg: seen.append(msg.get_type()))
    tx = AttitudeTargetSender(plain, m)
    assert not tx.framed_here()
    tx.send(*CASES[0])
    assert seen == ["SET_ATTITUDE_TARGET"]


NAN21 = [math.nan] * 21
ODOMETRY_CASES = [  # as Link.forward_odometry sends them: NaN covariances, or a pose variance on the diagonal
    (1_700_000_123_456, 1, 12, 1.5, -2.25, -0.75, [0.96, 0.01, -0.02, 0.2797], 0.1, -0.2, 0.05, 0.01, -0.02, 0.3,
     NAN21, NAN21, 3, 3, 80),
    (0, 1, 12, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
     [0.01 if i in (0, 6, 11) else math.nan for i in range(21)], NAN21, 255, 3, 0),
    (2**64 - 1, 1, 12, 1e6, -1e-6, 3.0, [0.5, 0.5, 0.5, 0.5], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
     [0.0] * 21, [0.0] * 21, 0, 0, 0),  # trailing zeros stripped, down to the last non-zero byte
]


def test_odometry_frames_equal_pymavlinks_and_parse_back():
    ours, ref = _pair(seq=254)
    tx = OdometrySender(ours, m)
    assert tx.framed_here()
    rx = m.MAVLink(None)
    for args in ODOMETRY_CASES * 2:
        tx.send(*args)
        ref.odometry_send(*args)
        assert ours.file.frames[-1] == ref.file.frames[-1]
        msg = rx.parse_char(ours.file.frames[-1])
        assert msg is not None and msg.get_type() == "ODOMETRY"
        assert (msg.time_usec, msg.frame_id, msg.child_frame_id, msg.reset_counter, msg.estimator_type,
                msg.quality) == (args[0], args[1], args[2], args[15], args[16], args[17])
    assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == (ref.seq, ref.total_packets_sent,
                                                                          ref.total_bytes_sent)
    assert rx.total_receive_errors == 0
    signed, ref = _pair()
    for mav in (signed, ref):
        mav.signing.secret_key, mav.signing.sign_outgoing = bytes(range(32)), True
        mav.signing.link_id, mav.signing.timestamp = 1, 1000
    tx = OdometrySender(signed, m)
    assert not tx.framed_here()
    tx.send(*ODOMETRY_CASES[0])
    ref.odometry_send(*ODOMETRY_CASES[0])
    assert signed.file.frames[-1] == ref.file.frames[-1]


def test_the_pure_python_crc_gives_the_same_frames():
    ours, ref = _pair()
    tx = OdometrySender(ours, m)
    att = AttitudeTargetSender(ours, m)
    tx._mcrf4xx = att._mcrf4xx = None  # as without pymavlink's fastcrc
    for args in ODOMETRY_CASES:
        tx.send(*args)
        ref.odometry_send(*args)
        assert ours.file.frames[-1] == ref.file.frames[-1]
    att.send(*CASES[1])
    ref.set_attitude_target_send(*CASES[1])
    assert ours.file.frames[-1] == ref.file.frames[-1]
