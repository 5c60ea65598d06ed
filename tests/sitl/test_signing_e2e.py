"""Signing end to end (issue 12): sitl_mock (provisioned, as PX4 with a key on its SD card), the
router and the daemon, all with the key; third parties without it. Real processes over UDP
loopback; nothing flies (the daemon streams ODOMETRY from boot, which the mock's EKF fuses)."""

from __future__ import annotations

import json
import os
import socket
import struct

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as m  # noqa: E402

from companion import signing as sg  # noqa: E402
from companion.local_stack import Ports, daemon_request, mock_request, start_stack  # noqa: E402
from companion.procs import REPO, Stack, wait_until  # noqa: E402

pytestmark = pytest.mark.e2e


def _frames(mav):
    cov = [float("nan")] * 21
    out = []
    for msg in (mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9),
                mav.command_long_encode(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),  # force-arm
                mav.odometry_encode(1, 1, 8, 5.0, 5.0, -3.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, cov, cov, 0, 0, 100)):
        out.append(bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256
    return out


def test_signed_stack_runs_and_third_parties_without_the_key_are_refused_and_counted(tmp_path):
    key_file = tmp_path / "mavlink.key"
    key = sg.write_new_key(key_file)
    sd = tmp_path / "mavlink-signing-key.bin"  # the vehicle, provisioned with the same key
    fd = os.open(sd, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, key + struct.pack("<Q", sg.now_timestamp()))
    os.close(fd)
    ports = Ports.choose()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a ground station without the key
    gcs.bind(("127.0.0.1", ports.gcs))
    gcs.settimeout(30)
    stack = Stack(tmp_path)
    try:
        start_stack(stack, ports, REPO / "configs" / "daemon" / "sitl.yaml",
                    mock_extra={"signing": {"key_file": str(sd)}},
                    daemon_extra={"link.signing.key_file": str(key_file)},
                    router_extra=("--signing-key", str(key_file)))
        status = lambda: daemon_request(ports.daemon_socket, {"cmd": "status"})["status"]  # noqa: E731
        mock = lambda: mock_request(ports.mock.control_port, {"cmd": "status"})  # noqa: E731
        # The signed stack works: the daemon hears the vehicle; the mock fuses the daemon's ODOMETRY.
        wait_until(lambda: status()["vehicle_link_ok"], 60, "the daemon to accept the vehicle's signed HEARTBEAT",
                   watch=stack)
        wait_until(lambda: mock()["estimate"]["ev_fusing"], 60, "the mock to fuse the daemon's signed ODOMETRY",
                   watch=stack)
        assert status()["signing"]["signed_ok"] > 0 and mock()["signing"]["signed_ok"] > 0
        # The GCS without the key: its setpoint, arm and odometry stop at the router.
        _, router_addr = gcs.recvfrom(65536)  # the router's client endpoint sends from here
        stranger = m.MAVLink(None, srcSystem=255, srcComponent=190)
        for raw in _frames(stranger):
            gcs.sendto(raw, router_addr)
        stats = tmp_path / "router.json"
        wait_until(lambda: json.loads(stats.read_text())["endpoints"]["gcs"]["unsigned_drops"] >= 3, 60,
                   "the router to drop the GCS's 3 unsigned frames", watch=stack)
        # The same (and forged ones) sent to the vehicle's GCS link directly: PX4's rules refuse them.
        forger = m.MAVLink(None, srcSystem=255, srcComponent=191)
        forger.signing.secret_key, forger.signing.sign_outgoing = bytes(32 * [5]), True
        forger.signing.link_id, forger.signing.timestamp = 7, sg.now_timestamp()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for raw in _frames(m.MAVLink(None, srcSystem=255, srcComponent=192)) + _frames(forger):
                s.sendto(raw, ("127.0.0.1", ports.mock.gcs_port))
        wait_until(lambda: (sig := mock()["signing"])["unsigned_rejected"] >= 6 and sig["bad_signature"] >= 3, 60,
                   "the mock to refuse 3 unsigned and 3 forged frames", watch=stack)
        assert mock()["armed"] is False
        # A stranger's HEARTBEAT as the vehicle (1/1, armed, OFFBOARD) straight at the daemon from another
        # port: refused, by the vehicle pin (companion.daemon.link_rx: dropped unparsed) before signing sees it.
        fake = m.MAVLink(None, srcSystem=1, srcComponent=1)

        def refused() -> int:
            st = status()
            return st["link_rejected"] + st["link_rx"]["foreign_datagrams"]

        before = refused()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(bytes(fake.heartbeat_encode(2, 12, 0x81 | 0x80, 6 << 16, 4).pack(fake)),
                     ("127.0.0.1", ports.daemon_link))
        wait_until(lambda: refused() > before, 60, "the daemon to refuse it", watch=stack)
        st = status()
        assert st["armed"] is False and st["in_offboard"] is False and st["signing"] is not None
    finally:
        stack.stop_all()
        gcs.close()
    # Stopped cleanly, the daemon and the router left their timestamps (mode 0600) for the next run.
    for f in (f"{key_file}.daemon-ts", f"{key_file}.router-ts"):
        d = json.loads(open(f).read())
        assert d["timestamp"] > 0 and d["streams"] and (os.stat(f).st_mode & 0o077) == 0
