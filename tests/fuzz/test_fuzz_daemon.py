"""Seeded fuzzing of the running daemon (issue 12, item 5): damaged MAVLink on its vehicle link
and hostile requests on its control socket, with sitl_mock as the vehicle (real processes).

The daemon's link is reached through a UDP relay (``Relay``: mock <-> daemon, one socket each
way) that also injects the fuzz datagrams into the vehicle -> daemon direction, as a noisy link
would: the daemon sees one sender, its vehicle, so the test is about parsing, not about who is
allowed to send (tests/daemon/test_link_* pin the vehicle's address).

Budgets: 3000 MAVLink datagrams (seed 7, never from sysid 1, the vehicle's) in batches of 100,
each batch waited for on the daemon's status (its link parser's byte count, an event); then 300
control-socket lines (seed 3, tests/fuzz/jsonfuzz.py) and one 1 MiB line. Asserted: the daemon
never exits; every byte reaches its parser and the bad frames are counted (``link_rx_errors``);
no message handler raised (``link_errors``) and no loop step failed (``step_errors``); the
vehicle link and VO stay up; at most ``MAX_MISSED_FRACTION`` of the loops during the fuzz
missed their deadline; every control-socket line is answered with an ``ok`` object or ends the
connection (the client reconnects), never engages, and leaves no traceback in the log.
"""

from __future__ import annotations

import json
import selectors
import socket
import threading

import pytest

from companion.local_stack import daemon_argv, daemon_overrides, daemon_request
from companion.procs import free_tcp_port, free_udp_port, start, wait_until
from tests.daemon.harness import ROOT, Mock
from tests.fuzz import jsonfuzz
from tests.fuzz.mavfuzz import Fuzzer, pymavlink_reference

MAV_SEED, MAV_COUNT, BATCH = 7, 3000, 100
JSON_SEED, JSON_COUNT = 3, 300
MAX_MISSED_FRACTION = 0.02  # of the loops run while the fuzz is on (100 Hz, 2-core CI machine)

pytestmark = pytest.mark.e2e


class Relay:
    """``vehicle_port`` (where the mock sends) <-> ``daemon_port`` (the daemon's udpin), with
    :meth:`inject` putting extra datagrams into the vehicle -> daemon direction."""

    def __init__(self, vehicle_port: int, mock_port: int, daemon_port: int) -> None:
        self.a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the mock's remote
        self.a.bind(("127.0.0.1", vehicle_port))
        self.b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # towards the daemon
        self.b.bind(("127.0.0.1", 0))
        self.mock, self.daemon = ("127.0.0.1", mock_port), ("127.0.0.1", daemon_port)
        self.to_daemon_bytes = 0
        self.lock = threading.Lock()
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _send_daemon(self, data: bytes) -> None:
        with self.lock:
            self.b.sendto(data, self.daemon)
            self.to_daemon_bytes += len(data)

    def inject(self, data: bytes) -> None:
        self._send_daemon(data)

    def _run(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.a, selectors.EVENT_READ)
        sel.register(self.b, selectors.EVENT_READ)
        while not self.stop:
            for key, _ in sel.select(0.2):
                data, _addr = key.fileobj.recvfrom(65536)
                if key.fileobj is self.a:
                    self._send_daemon(data)
                else:
                    self.a.sendto(data, self.mock)

    def close(self) -> None:
        self.stop = True
        self.thread.join()
        self.a.close()
        self.b.close()


def _status(port: int) -> dict | None:
    try:
        r = daemon_request(port, {"cmd": "status"}, 5.0)
    except (OSError, ValueError):
        return None
    return r["status"] if r.get("ok") else None


def _socket_fuzz(port: int, lines: list[bytes]) -> dict:
    """Send each line on a connection (a new one after the daemon closed the last); returns the
    counts of answers and of closed connections."""
    out = {"answered": 0, "closed": 0, "ok_true": 0}
    conn = reader = None
    for line in lines:
        if conn is None:
            conn = socket.create_connection(("127.0.0.1", port), timeout=30)
            reader = conn.makefile("rb")
        try:
            conn.sendall(line + b"\n")
            reply = reader.readline()
        except (ConnectionError, socket.timeout):
            reply = b""
        if not reply:
            out["closed"] += 1
            conn.close()
            conn = None
            continue
        resp = json.loads(reply)
        assert isinstance(resp, dict) and isinstance(resp.get("ok"), bool), (line[:200], reply[:200])
        out["answered"] += 1
        out["ok_true"] += resp["ok"]
    if conn is not None:
        conn.close()
    return out


def test_daemon_survives_fuzzed_link_and_control_socket(tmp_path):
    mock = Mock(tmp_path, {})
    daemon_port, tcp = free_udp_port(), free_tcp_port()
    relay = Relay(mock.api_remote, mock.api_port, daemon_port)
    overrides = daemon_overrides(link_port=daemon_port, camera_port=mock.camera_port, socket_port=tcp,
                                 rec_dir=tmp_path / "rec", checkpoint=tmp_path / "adaptation.json")
    daemon = start("daemon", daemon_argv(ROOT / "configs/daemon/sitl.yaml", {**overrides, "systemd.watchdog": False}),
                   tmp_path / "daemon.log")
    try:
        up = lambda: (lambda s: s if s and s["vehicle_link_ok"] and s["vo_ok"] else None)(_status(tcp))  # noqa: E731
        s0 = wait_until(up, 120, "the daemon's link and VO", watch=[daemon, mock.proc], interval_s=0.2,
                        diag=lambda: daemon.text()[-3000:])
        fuzz = Fuzzer(MAV_SEED, sysids=range(2, 256))
        sent: list[bytes] = []
        for _ in range(MAV_COUNT // BATCH):
            for d in fuzz.take(BATCH):
                relay.inject(d.data)
                sent.append(d.data)
            target = relay.to_daemon_bytes
            wait_until(lambda: (_status(tcp) or {}).get("link_rx_bytes", 0) >= target, 120,
                       "the daemon to read the batch", watch=[daemon, mock.proc], diag=lambda: daemon.text()[-3000:])
        s1 = wait_until(up, 120, "the daemon's link and VO after the MAVLink fuzz", watch=[daemon, mock.proc])
        _good, bad = pymavlink_reference(sent)
        errors = s1["link_rx_errors"] - s0["link_rx_errors"]
        assert errors >= 0.5 * bad and bad > 500, (errors, bad)  # how pymavlink splits runs of junk depends on reads
        assert s1["link_errors"] == s0["link_errors"] == 0 and s1["step_errors"] == s0["step_errors"] == 0
        loops = s1["loops"] - s0["loops"]
        missed = s1["missed_deadlines"] - s0["missed_deadlines"]
        print(f"daemon MAVLink fuzz: {len(sent)} datagrams, {errors} errors counted (reference {bad}), "
              f"{missed} of {loops} loops missed their deadline, {s1['overruns'] - s0['overruns']} overruns")
        assert loops > 0 and missed <= MAX_MISSED_FRACTION * loops, (missed, loops)

        lines = jsonfuzz.lines(JSON_SEED, JSON_COUNT) + [b'{"cmd": "status", "pad": "' + b"x" * 2**20 + b'"}']
        counts = _socket_fuzz(tcp, lines)
        print(f"daemon control-socket fuzz: {counts}")
        assert counts["answered"] + counts["closed"] == len(lines) and counts["answered"] > JSON_COUNT // 2, counts
        s2 = wait_until(up, 120, "the daemon's link and VO after the socket fuzz", watch=[daemon, mock.proc])
        assert s2["mode"] not in ("engaging", "engaged") and not s2["armed"], s2["mode"]
        assert s2["step_errors"] == 0 and s2["link_errors"] == 0
        assert daemon.popen.poll() is None and mock.proc.popen.poll() is None
    finally:
        rc = daemon.stop()
        relay.close()
        mock.proc.stop()
    log = daemon.text()
    assert rc == 0 and "Traceback" not in log, log[-4000:]
