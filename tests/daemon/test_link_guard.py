"""The link's last line of the NaN rule: nothing non-finite or out of range goes on the wire."""

import math
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.daemon.link import Link


@pytest.fixture()
def peer():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.5)
    yield sock
    sock.close()


def _received(sock) -> list:
    mav = mavlink2.MAVLink(None)
    msgs = []
    try:
        while True:
            data = sock.recv(2048)
            msgs += mav.parse_buffer(data) or []
            sock.settimeout(0.1)
    except socket.timeout:
        return msgs


@pytest.mark.parametrize("q, thrust", [
    ([1.0, 0.0, 0.0, 0.0], math.nan),
    ([math.nan, 0.0, 0.0, 0.0], 0.4),
    ([1.0, 0.0, 0.0, math.inf], 0.4),
    ([1.0, 0.0, 0.0, 0.0], 1.2),
    ([1.0, 0.0, 0.0, 0.0], -0.1),
    ([0.5, 0.0, 0.0, 0.0], 0.4),
])
def test_bad_setpoint_never_sent(peer, q, thrust):
    link = Link(f"udpout:127.0.0.1:{peer.getsockname()[1]}")
    try:
        assert link.send_attitude_target(np.array(q), thrust) is False
        assert link.stats.setpoints_refused == 1 and link.stats.setpoints_sent == 0
        assert not [m for m in _received(peer) if m.get_type() == "SET_ATTITUDE_TARGET"]
    finally:
        link.conn.close()


def test_good_setpoint_sent(peer):
    link = Link(f"udpout:127.0.0.1:{peer.getsockname()[1]}")
    try:
        assert link.send_attitude_target(np.array([1.0, 0.0, 0.0, 0.0]), 0.4) is True
        sent = [m for m in _received(peer) if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert len(sent) == 1 and sent[0].thrust == pytest.approx(0.4) and list(sent[0].q) == [1.0, 0.0, 0.0, 0.0]
    finally:
        link.conn.close()
