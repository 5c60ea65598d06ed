"""Trust on the link's receive side (issue 12): the vehicle pinned to its first address and ids,
strangers counted and dropped and never sent to, PARAM_VALUE kept only for names asked for, the read
drain bounded per event-loop turn. A real `Link` on loopback, real UDP sockets as the vehicle and
the strangers, frames through the real pymavlink codec."""

from __future__ import annotations

import asyncio
import socket

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.config import ConfigError
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link
from companion.procs import free_udp_port
from tests.daemon.test_loop_config import SITL

mav = mavlink2
ARMED = mav.MAV_MODE_FLAG_SAFETY_ARMED | mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
OFFBOARD = 6 << 16
POSCTL = 3 << 16


class Peer:
    """A UDP socket speaking MAVLink as ``sysid/compid`` (the vehicle, or a stranger claiming to be it)."""

    def __init__(self, sysid: int = 1, compid: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mav.MAVLink(None)

    def frame(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def heartbeat(self, armed: bool, custom_mode: int, status: int = mav.MAV_STATE_STANDBY) -> bytes:
        return self.frame(mav.MAVLink_heartbeat_message(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                                        ARMED if armed else mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                        custom_mode, status, 3))

    def param(self, name: str, value: float) -> bytes:
        return self.frame(mav.MAVLink_param_value_message(name.encode(), value, mav.MAV_PARAM_TYPE_REAL32, 1000, 0))

    def send(self, port: int, data: bytes) -> None:
        self.sock.sendto(data, ("127.0.0.1", port))

    def pending(self) -> list:
        """Whatever has arrived (non-blocking: loopback delivers within the sender's sendto)."""
        out = []
        while True:
            try:
                out += self.rx.parse_buffer(self.sock.recv(65535)) or []
            except BlockingIOError:
                return out

    def close(self) -> None:
        self.sock.close()


async def _until(cond) -> None:
    """Wait (no time bound: the suite's own timeout applies) until ``cond()`` holds."""
    while not cond():
        await asyncio.sleep(0.002)


async def _link(**kw) -> tuple[Link, int]:
    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}", **kw)
    await link.start()
    return link, port


def test_spoofed_heartbeat_from_another_port_is_dropped_and_never_sent_to():
    async def run():
        link, port = await _link()
        vehicle, stranger = Peer(), Peer()
        armed_seen = []
        link.on_message.append(lambda m: armed_seen.append(link.vehicle.armed or link.vehicle.in_offboard))
        try:
            vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            await _until(lambda: link.stats.rx_msgs >= 1)
            for _ in range(20):  # the repro: HEARTBEAT 1/1 armed in OFFBOARD from another local port
                stranger.send(port, stranger.heartbeat(True, OFFBOARD))
            vehicle.send(port, vehicle.heartbeat(False, POSCTL, mav.MAV_STATE_ACTIVE))  # after the strangers' in the queue
            await _until(lambda: link.vehicle.system_status == mav.MAV_STATE_ACTIVE)
            assert not any(armed_seen) and not link.vehicle.armed and link.vehicle.mode == "POSCTL"
            rx = link.rx_stats()
            assert rx["foreign_datagrams"] == 20 and rx["vehicle_address"] == f"127.0.0.1:{vehicle.sock.getsockname()[1]}"
            vehicle.pending(), stranger.pending()
            link.send_heartbeat()
            assert link.send_attitude_target([1.0, 0.0, 0.0, 0.0], 0.5)
            assert [m.get_type() for m in vehicle.pending()] == ["HEARTBEAT", "SET_ATTITUDE_TARGET"]
            assert stranger.pending() == []  # nothing goes to the stranger
        finally:
            await link.close()
            vehicle.close()
            stranger.close()

    asyncio.run(run())


def test_many_strangers_grow_no_peer_set_and_bounded_counters():
    async def run():
        link, port = await _link()
        vehicle = Peer()
        strangers = [Peer() for _ in range(100)]
        events = []
        link.on_event = lambda kind, detail: events.append(kind)
        try:
            vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            for s in strangers:
                s.send(port, s.heartbeat(True, OFFBOARD))
            vehicle.send(port, vehicle.heartbeat(False, POSCTL, mav.MAV_STATE_ACTIVE))
            await _until(lambda: link.vehicle.system_status == mav.MAV_STATE_ACTIVE)
            assert link.conn.clients == {("127.0.0.1", vehicle.sock.getsockname()[1])}  # one address sent to
            rx = link.rx_stats()
            assert rx["foreign_datagrams"] == 100 and len(rx["foreign"]) <= 17 and sum(rx["foreign"].values()) == 100
            assert events.count("link_vehicle_pinned") == 1 and events.count("link_foreign_sender") == 1  # rate-limited
        finally:
            await link.close()
            for p in (vehicle, *strangers):
                p.close()

    asyncio.run(run())


def test_configured_vehicle_address_ignores_an_earlier_impostor():
    async def run():
        vehicle, impostor = Peer(), Peer()
        link, port = await _link(vehicle_address=f"127.0.0.1:{vehicle.sock.getsockname()[1]}")
        armed_seen = []
        link.on_message.append(lambda m: armed_seen.append(link.vehicle.armed))
        try:
            impostor.send(port, impostor.heartbeat(True, OFFBOARD))  # speaks first, with the vehicle's ids
            vehicle.send(port, vehicle.heartbeat(False, POSCTL, mav.MAV_STATE_ACTIVE))
            await _until(lambda: link.vehicle.system_status == mav.MAV_STATE_ACTIVE)
            assert not any(armed_seen) and link.rx_stats()["foreign_datagrams"] == 1
        finally:
            await link.close()
            vehicle.close()
            impostor.close()

    asyncio.run(run())


def test_frames_before_the_vehicle_spoke_do_not_pin_and_other_ids_do_not_set_state():
    async def run():
        link, port = await _link()
        gcs, vehicle = Peer(255, 190), Peer()
        armed_seen = []
        link.on_message.append(lambda m: armed_seen.append(link.vehicle.armed))
        try:
            gcs.send(port, gcs.heartbeat(True, OFFBOARD))  # not the vehicle's ids: no pin, dropped
            vehicle.send(port, vehicle.heartbeat(False, POSCTL, mav.MAV_STATE_ACTIVE))
            await _until(lambda: link.vehicle.system_status == mav.MAV_STATE_ACTIVE)
            rx = link.rx_stats()
            assert rx["unpinned_dropped"] == 1 and rx["vehicle_address"].endswith(f":{vehicle.sock.getsockname()[1]}")
            other_ids = Peer(1, 1)  # a vehicle frame claiming 1/1 from a third address after the pin
            other_ids.send(port, other_ids.heartbeat(True, OFFBOARD))
            vehicle.send(port, vehicle.heartbeat(False, POSCTL, mav.MAV_STATE_CRITICAL))
            await _until(lambda: link.vehicle.system_status == mav.MAV_STATE_CRITICAL)
            assert not any(armed_seen)
            other_ids.close()
        finally:
            await link.close()
            gcs.close()
            vehicle.close()

    asyncio.run(run())


def test_param_value_kept_only_for_names_asked_for():
    async def run():
        link, port = await _link()
        vehicle = Peer()
        try:
            vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            await _until(lambda: link.stats.rx_msgs >= 1)
            read = asyncio.create_task(link.read_param("EKF2_HGT_REF", timeout_s=60.0, retries=1))
            await _until(lambda: any(m.get_type() == "PARAM_REQUEST_READ" for m in vehicle.pending()))
            for batch in range(200):  # 20,000 spoofed names (the repro), 100 frames a datagram
                vehicle.send(port, b"".join(vehicle.param(f"X{batch:03d}_{i:03d}", 1.0) for i in range(100)))
                await _until(lambda: link.stats.rx_msgs >= 1 + (batch + 1) * 100)
            vehicle.send(port, vehicle.param("EKF2_HGT_REF", 3.0))
            assert await read == 3.0
            assert link.params == {"EKF2_HGT_REF": 3.0} and link.stats.params_ignored == 20_000
            vehicle.send(port, vehicle.param("EKF2_HGT_REF", 1.0))  # a name asked for before: updated
            await _until(lambda: link.params["EKF2_HGT_REF"] == 1.0)
        finally:
            await link.close()
            vehicle.close()

    asyncio.run(run())


@pytest.mark.parametrize("budget", [None, 1, 8])
def test_read_drain_yields_to_the_loop_after_its_budget(budget):
    """A queue of valid vehicle frames (a flood): the timer due at the same turn runs after at most
    ``rx_budget`` of them (None: the default, 64), not after the whole queue; nothing is lost, it is
    read on later turns."""
    n = 150

    async def run():
        link, port = await (_link() if budget is None else _link(rx_budget=budget))
        vehicle = Peer()
        link.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 2**20)
        try:
            vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            await _until(lambda: link.stats.rx_msgs >= 1)
            for _ in range(n):  # queued while this task holds the loop
                vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            seen = asyncio.get_running_loop().create_future()
            asyncio.get_running_loop().call_later(0, lambda: seen.set_result(link.stats.rx_msgs - 1))
            handled_when_timer_ran = await seen
            await _until(lambda: link.stats.rx_msgs == 1 + n)
            return handled_when_timer_ran, getattr(link.stats, "rx_yields", 0)  # (absent before the budget)
        finally:
            await link.close()
            vehicle.close()

    handled, yields = asyncio.run(run())
    budget = 64 if budget is None else budget
    assert handled <= budget, handled
    assert yields >= n // budget - 1


def test_read_drain_time_budget():
    """The same with a clock that moves 1 ms per read: ``rx_budget_ms`` cuts the drain."""
    t = [0]

    def clock():
        t[0] += 1_000_000
        return t[0]

    async def run():
        link, port = await _link(rx_budget=10_000, rx_budget_ms=5.0, clock_ns=clock)
        vehicle = Peer()
        try:
            vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            await _until(lambda: link.stats.rx_msgs >= 1)
            for _ in range(100):
                vehicle.send(port, vehicle.heartbeat(False, POSCTL))
            seen = asyncio.get_running_loop().create_future()
            asyncio.get_running_loop().call_later(0, lambda: seen.set_result(link.stats.rx_msgs - 1))
            handled = await seen
            await _until(lambda: link.stats.rx_msgs == 101)
            return handled
        finally:
            await link.close()
            vehicle.close()

    assert asyncio.run(run()) <= 5


@pytest.mark.parametrize("key, value, words", [
    ("link.vehicle_address", "vehicle.local:14580", "HOST:PORT"),
    ("link.rx_budget", 0, "[1, 10000]"),
    ("link.rx_budget_ms", 500, "[0.1, 100.0]"),
])
def test_link_trust_keys_are_validated(key, value, words):
    with pytest.raises(ConfigError) as exc:
        load_daemon_config(SITL, {key: value})
    text = str(exc.value)
    assert key in text and words in text and "sitl.yaml" in text, text


def test_udpout_is_pinned_to_the_address_it_sends_to():
    async def run():
        vehicle, stranger = Peer(), Peer()
        link = Link(f"udpout:127.0.0.1:{vehicle.sock.getsockname()[1]}")
        armed_seen = []
        link.on_message.append(lambda m: armed_seen.append(link.vehicle.armed))
        await link.start()
        try:
            link.send_heartbeat()  # the vehicle learns our port from it, as PX4 does
            (hb,) = [m for m in vehicle.pending() if m.get_type() == "HEARTBEAT"]
            our_port = link.conn.port.getsockname()[1]
            stranger.send(our_port, stranger.heartbeat(True, OFFBOARD))
            vehicle.send(our_port, vehicle.heartbeat(False, POSCTL, mav.MAV_STATE_ACTIVE))
            await _until(lambda: link.vehicle.system_status == mav.MAV_STATE_ACTIVE)
            assert not any(armed_seen) and link.rx_stats()["foreign_datagrams"] == 1
        finally:
            await link.close()
            vehicle.close()
            stranger.close()

    asyncio.run(run())
