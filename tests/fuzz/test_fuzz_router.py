"""Seeded fuzzing of the router (issue 12, item 5): random and mutated MAVLink frames (built with
the real pymavlink codec, then damaged) at its vehicle endpoint, the router a real process.

Budget: 3000 datagrams (seed 12), sent in batches of 100; after each batch the test waits (on
the router's stats file, an event) until the router has read them. Asserted: the router never
exits or stalls; every byte is read; the frames it finds (``rx_msgs``) include every valid frame
the fuzzer built and none of the known-message frames whose CRC the damage broke; every damaged
frame is counted (``crc_errors``, ``skipped_bytes`` equal a reference parse of the same
datagrams); it forwards to the GCS endpoint exactly the untargeted ones, byte-identical and in
order (a frame for a system nobody announced is counted in ``msg_to_unknown``); and a real
HEARTBEAT sent after the fuzz still goes through.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

os.environ.setdefault("MAVLINK20", "1")

from companion.procs import free_udp_ports, start, wait_until  # noqa: E402
from tests.fuzz.mavfuzz import Fuzzer, mavlink, router_reference  # noqa: E402

SEED, COUNT, BATCH = 12, 3000, 100


def _stats(path):
    try:
        return json.loads(path.read_text())["endpoints"]
    except (OSError, ValueError, KeyError):
        return None


def _known_with_bad_crc(frame: bytes) -> bool:
    """A whole MAVLink 2 frame of a known message id whose CRC does not match."""
    from companion.router.frames import MESSAGE_TABLE
    from pymavlink.generator.mavcrc import x25crc

    plen, flags = frame[1], frame[2]
    if len(frame) != 12 + plen + (13 if flags & 1 else 0):
        return False
    entry = MESSAGE_TABLE.get(int.from_bytes(frame[7:10], "little"))
    if entry is None:
        return False
    crc = x25crc(frame[1:10 + plen])
    crc.accumulate(bytes([entry[2]]))
    return crc.crc != int.from_bytes(frame[10 + plen:12 + plen], "little")


def test_router_survives_and_counts_every_bad_frame(tmp_path):
    vehicle_port, gcs_port = free_udp_ports(2)
    stats = tmp_path / "router.json"
    router = start("router", [sys.executable, "-m", "companion", "router", "--vehicle", f"udpin://127.0.0.1:{vehicle_port}",
                              "--endpoint", f"gcs=udp://127.0.0.1:{gcs_port}", "--stats-file", str(stats),
                              "--stats-interval", "0.05", "--quiet"], tmp_path / "router.log")
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", gcs_port))
    gcs.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    fuzz = Fuzzer(SEED)
    sent: list = []
    received: list[bytes] = []

    def drain() -> None:
        gcs.setblocking(False)
        try:
            while True:
                received.append(gcs.recv(65536))
        except BlockingIOError:
            pass

    try:
        wait_until(lambda: _stats(stats), 120, "the router's first stats (its sockets bound)", watch=router)
        for _ in range(COUNT // BATCH):
            batch = fuzz.take(BATCH)
            for d in batch:
                tx.sendto(d.data, ("127.0.0.1", vehicle_port))
            sent += batch
            n_bytes = sum(len(d.data) for d in sent)
            wait_until(lambda: (_stats(stats) or {}).get("vehicle", {}).get("rx_bytes", 0) >= n_bytes, 120,
                       "the router to read the batch", watch=router, diag=lambda: router.text()[-2000:])
            drain()
        frames, crc_errors, skipped = router_reference([d.data for d in sent])
        # to the GCS (which has announced no system): the untargeted frames (target_system <= 0,
        # or an unknown message id); a frame for a system nobody announced is counted, not sent
        to_gcs = [f.raw for f in frames if f.target_system <= 0]
        final = wait_until(lambda: (lambda s: s if s and s["gcs"]["tx_msgs"] >= len(to_gcs) else None)(_stats(stats)),
                           120, "the router's counters to settle", watch=router)
        drain()
        v = final["vehicle"]
        assert v["rx_bytes"] == sum(len(d.data) for d in sent)
        assert (v["crc_errors"], v["skipped_bytes"], v["rx_msgs"]) == (crc_errors, skipped, len(frames))
        assert crc_errors > 100 and skipped > 1000  # the damage reached the parser
        full = json.loads(stats.read_text())
        assert full["msg_to_unknown"] == len(frames) - len(to_gcs) and final["gcs"]["tx_msgs"] == len(to_gcs)
        assert b"".join(received) == b"".join(to_gcs)  # byte-identical, in order (a datagram may carry several)
        valid = [d.data for d in sent if d.kind == "valid"]
        raws = {f.raw for f in frames}
        assert fuzz.counts["valid"] == len(valid) > 500 and all(f in raws for f in valid)
        broken = [d.data for d in sent if d.kind == "mutated" and d.data[:1] == b"\xfd" and len(d.data) > 12
                  and _known_with_bad_crc(d.data)]
        assert len(broken) > 100 and not any(b in raws for b in broken)
        # after the fuzz, a real vehicle HEARTBEAT still goes through
        mav = mavlink.MAVLink(None, 1, 1)
        hb = bytes(mav.heartbeat_encode(2, 12, 0, 0, 0).pack(mav))
        gcs.setblocking(True)
        gcs.settimeout(None)

        def heartbeat_through() -> bool:
            tx.sendto(hb, ("127.0.0.1", vehicle_port))
            gcs.settimeout(0.5)
            try:
                return gcs.recv(65536) == hb
            except socket.timeout:
                return False

        wait_until(heartbeat_through, 60, "a HEARTBEAT through the router after the fuzz", watch=router)
        assert router.popen.poll() is None
    finally:
        rc = router.stop()
        gcs.close()
        tx.close()
    assert rc == 0 and "Traceback" not in router.text(), router.text()[-3000:]
