"""What the MAVLink fuzz found at the daemon's link: a frame cut short by the end of its UDP
datagram stayed in pymavlink's buffer and swallowed the start of the next datagram, so one damaged
datagram also cost the next good frame (a HEARTBEAT here; a vehicle state update, a PARAM_VALUE).
The daemon's link, sitl_mock's links and its VIO port now drop such a partial frame at the
datagram's end and count it (companion.mavlink_datagram.parse_datagram; tests/fuzz/test_fuzz_mock.py
for the mock).
"""

from __future__ import annotations

import asyncio
import os
import socket

os.environ.setdefault("MAVLINK20", "1")

from companion.daemon.link import Link  # noqa: E402
from companion.procs import free_udp_port  # noqa: E402
from tests.fuzz.mavfuzz import mavlink  # noqa: E402


async def _heartbeat_after_a_cut_frame() -> tuple[float, int]:
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}")
    await link.start()
    mav = mavlink.MAVLink(None, 1, 1)
    hb = bytes(mav.heartbeat_encode(2, 12, 0, 0, 3).pack(mav))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.sendto(hb[:8], ("127.0.0.1", port))  # a datagram cut after 8 bytes
        tx.sendto(hb, ("127.0.0.1", port))  # then a whole, valid HEARTBEAT from the vehicle
        while link.conn.mav.total_bytes_received < 8 + len(hb):  # both datagrams read (an event: the count)
            await asyncio.sleep(0.01)
        await asyncio.sleep(0)
        return link.vehicle.heartbeat_t_s, link.conn.mav.total_receive_errors
    finally:
        tx.close()
        await link.close()


def test_a_cut_datagram_does_not_cost_the_next_good_frame():
    heartbeat_t_s, errors = asyncio.run(_heartbeat_after_a_cut_frame())
    assert heartbeat_t_s != float("-inf"), "the whole HEARTBEAT after the cut datagram was not decoded"
    assert errors >= 1  # the cut frame counted
