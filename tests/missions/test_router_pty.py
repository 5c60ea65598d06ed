"""The router's serial path for real: a pseudo-terminal at 921600 baud under a flight's load.

The vehicle side of the pty pair is a pymavlink peer sending PX4-like telemetry; the daemon
side sends setpoints at 250 Hz and ODOMETRY at 50 Hz over UDP; a ground station listens. The
router runs as its own process (`companion router`). Every frame sent must arrive, byte for
byte, and the router's counters must show no loss.
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
import select
import socket
import threading
import time
import tty

from pymavlink.dialects.v20 import common as mavlink2

from companion.router import FrameParser

from companion.procs import free_udp_ports, start, wait_until

from ._util import PYTHON

BAUD = 921600
LOAD_S = 6.0


class Sender(threading.Thread):
    """Sends messages on absolute deadlines: ``schedule`` is [(rate_hz, make_msg)]."""

    def __init__(self, mav, write, schedule, duration_s):
        super().__init__(daemon=True)
        self.mav, self.write, self.schedule, self.duration_s = mav, write, schedule, duration_s
        self.sent = collections.Counter()
        self.raw: list[bytes] = []

    def run(self):
        t0 = time.monotonic()
        next_t = [t0] * len(self.schedule)
        while True:
            now = time.monotonic()
            if now - t0 >= self.duration_s:
                return
            for i, (rate, make) in enumerate(self.schedule):
                while next_t[i] <= now:
                    msg = make(now - t0)
                    raw = bytes(msg.pack(self.mav))
                    self.mav.seq = (self.mav.seq + 1) % 256
                    self.write(raw)
                    self.sent[msg.get_type()] += 1
                    self.raw.append(raw)
                    next_t[i] += 1.0 / rate
            time.sleep(max(0.0, min(next_t) - time.monotonic()))


class Receiver(threading.Thread):
    def __init__(self, read):
        super().__init__(daemon=True)
        self.read = read
        self.parser = FrameParser()
        self.got = collections.Counter()
        self.raw: list[bytes] = []
        self.stop = False

    def run(self):
        while not self.stop:
            data = self.read()
            if data:
                for f in self.parser.feed(data):
                    self.got[mavlink2.mavlink_map[f.msgid].msgname] += 1
                    self.raw.append(f.raw)


def _udp_reader(sock):
    def read():
        try:
            data, addr = sock.recvfrom(65536)
        except socket.timeout:
            return b""
        read.peer = addr
        return data

    read.peer = None
    return read


def test_serial_pty_at_921600_under_flight_load_loses_nothing(tmp_path):
    master, slave = os.openpty()
    tty.setraw(slave)  # the line discipline must never echo or translate, even before the router opens it
    slave_path = os.ttyname(slave)
    p_daemon, p_gcs = free_udp_ports(2)
    socks = {}
    for name, port in (("daemon", p_daemon), ("gcs", p_gcs)):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", port))
        s.settimeout(0.05)
        socks[name] = s
    stats_path = tmp_path / "router.json"
    router = start(
        "router", [PYTHON, "-m", "companion", "router", "--vehicle", f"serial:{slave_path}:{BAUD}",
         "--endpoint", f"daemon=udp://127.0.0.1:{p_daemon}", "--endpoint", f"gcs=udp://127.0.0.1:{p_gcs}",
         "--stats-file", str(stats_path), "--stats-interval", "0.5", "--json"],
        tmp_path / "router.log",
    )
    receivers = []
    try:
        wait_until(stats_path.exists, 60, "the router to start", watch=router)
        os.set_blocking(master, False)

        def read_master():
            if not select.select([master], [], [], 0.05)[0]:  # until bytes arrive (or a tick, to see r.stop)
                return b""
            try:
                return os.read(master, 65536)
            except BlockingIOError:
                return b""

        def write_master(raw):
            view = memoryview(raw)
            while view:
                try:
                    view = view[os.write(master, view):]
                except BlockingIOError:
                    select.select([], [master], [], 0.05)  # until the pty can take more

        readers = {"daemon": _udp_reader(socks["daemon"]), "gcs": _udp_reader(socks["gcs"])}
        receivers = {"vehicle": Receiver(read_master), **{n: Receiver(r) for n, r in readers.items()}}
        for r in receivers.values():
            r.start()

        veh = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        vehicle = Sender(veh, write_master, [
            (1, lambda t: veh.heartbeat_encode(2, 12, 0x81, 6 << 16, 4)),
            (100, lambda t: veh.attitude_encode(int(t * 1e3), 0.01, -0.02, 1.5, 0, 0, 0)),
            (50, lambda t: veh.local_position_ned_encode(int(t * 1e3), 1, 2, -1, 0, 0, 0)),
            (50, lambda t: veh.highres_imu_encode(int(t * 1e6), 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 1013, 0, 0, 25, 0xFFFF, 0)),
            (50, lambda t: veh.attitude_target_encode(int(t * 1e3), 7, [1, 0, 0, 0], 0, 0, 0, 0.4)),
            (2, lambda t: veh.sys_status_encode(0, 0, 0, 500, 16000, -1, 90, 0, 0, 0, 0, 0, 0)),
            (10, lambda t: veh.estimator_status_encode(int(t * 1e6), 0x7FF, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1)),
        ], LOAD_S)
        vehicle.start()
        # The daemon (and the GCS) reply to whoever sent to them, as pymavlink udpin does.
        wait_until(lambda: readers["daemon"].peer and readers["gcs"].peer, 60, "telemetry at the daemon and GCS",
                   watch=router)

        dmav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=191)
        q = [1.0, 0.0, 0.0, 0.0]
        cov = [float("nan")] * 21
        daemon = Sender(dmav, lambda raw: socks["daemon"].sendto(raw, readers["daemon"].peer), [
            (1, lambda t: dmav.heartbeat_encode(18, 8, 0, 0, 4)),
            (250, lambda t: dmav.set_attitude_target_encode(int(t * 1e3), 1, 1, 0b111, q, 0, 0, 0, 0.41)),
            (50, lambda t: dmav.odometry_encode(int(t * 1e6), 1, 8, 1.0, 2.0, -1.0, q, 0.1, 0.0, 0.0,
                                                 0, 0, 0, cov, cov, 0, 0, 90)),
        ], LOAD_S - 1.0)
        gmav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        gcs = Sender(gmav, lambda raw: socks["gcs"].sendto(raw, readers["gcs"].peer), [
            (1, lambda t: gmav.heartbeat_encode(6, 8, 0, 0, 4)),
            (5, lambda t: gmav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1)),
        ], LOAD_S - 1.0)
        daemon.start()
        gcs.start()
        for s in (vehicle, daemon, gcs):
            s.join()
        # Until the last frames are through: each side has received as many as were sent to it
        # (a lost frame ends the wait at its bound and fails the comparisons below).
        expected = {"vehicle": sum((daemon.sent + gcs.sent).values()),
                    "daemon": sum(vehicle.sent.values()) + gcs.sent["HEARTBEAT"],
                    "gcs": sum(vehicle.sent.values()) + daemon.sent["HEARTBEAT"] + daemon.sent["ODOMETRY"]}
        with contextlib.suppress(TimeoutError):
            wait_until(lambda: all(sum(receivers[n].got.values()) >= k for n, k in expected.items()), 30,
                       "every frame through the router", watch=router, interval_s=0.02)
        for r in receivers.values():
            r.stop = True
            r.join(5)
    finally:
        code = router.stop()
        os.close(master)
        os.close(slave)
        for s in socks.values():
            s.close()
    assert code == 0, (tmp_path / "router.log").read_text()[-2000:]
    stats = json.loads(stats_path.read_text())["endpoints"]

    # Everything each side sent arrived, byte for byte.
    to_vehicle = daemon.sent + gcs.sent
    assert receivers["vehicle"].got == to_vehicle
    assert sorted(receivers["vehicle"].raw) == sorted(daemon.raw + gcs.raw)
    assert daemon.sent["SET_ATTITUDE_TARGET"] >= 250 * (LOAD_S - 1.0) * 0.95
    assert daemon.sent["ODOMETRY"] >= 50 * (LOAD_S - 1.0) * 0.95
    # The daemon and the GCS each got all the vehicle's telemetry and the other's broadcasts
    # (HEARTBEAT; ODOMETRY has no target field); targeted frames (SET_ATTITUDE_TARGET and
    # PARAM_REQUEST_READ, to 1/1) went to the vehicle only.
    c = collections.Counter
    assert receivers["daemon"].got == vehicle.sent + c(HEARTBEAT=gcs.sent["HEARTBEAT"])
    assert receivers["gcs"].got == vehicle.sent + c(HEARTBEAT=daemon.sent["HEARTBEAT"], ODOMETRY=daemon.sent["ODOMETRY"])
    assert [r for r in receivers["gcs"].raw if r in set(vehicle.raw)] == vehicle.raw
    # The router counted no loss anywhere.
    for name, s in stats.items():
        assert s["seq_lost"] == 0 and s["tx_drops"] == 0 and s["crc_errors"] == 0, (name, s)
    assert stats["vehicle"]["rx_msgs"] == sum(vehicle.sent.values())
    assert stats["vehicle"]["tx_msgs"] == sum(to_vehicle.values())
    # The load fits the link: each direction under 80 % of 921600 baud (10 bits per byte).
    for key in ("rx_bytes", "tx_bytes"):
        assert stats["vehicle"][key] / LOAD_S < 0.8 * BAUD / 10, (key, stats["vehicle"][key])
