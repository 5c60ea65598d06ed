"""sitl_mock signs as PX4 does (sitl_mock/sign_control.py, PX4's mavlink_sign_control.cpp): a real
mock process, a pymavlink client on its offboard-API link. The mock is not flown."""

from __future__ import annotations

import os
import stat
import struct

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion import signing as sg  # noqa: E402
from companion.procs import wait_until  # noqa: E402

KEY = bytes(range(101, 133))
OTHER = bytes(range(1, 33))


class Party:
    """A program on the mock's API link (udpin where the mock sends), optionally signing."""

    def __init__(self, port: int, key: bytes | None = None, sysid: int = 255, link_id: int = 3, mode: str = "udpin"):
        # udpin: where the mock sends (it answers whoever spoke last); udpout: to the mock's port
        self.conn = mavutil.mavlink_connection(f"{mode}:127.0.0.1:{port}", source_system=sysid,
                                               source_component=190, dialect="common")
        self.signing = None
        if key is not None:
            self.signing = sg.Signing(key, link_id=link_id, allow_unsigned=sg.message_ids(["HEARTBEAT"]))
            self.signing.attach(self.conn.mav)
        self.msgs: list = []

    def pump(self) -> None:
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            if msg.get_type() != "BAD_DATA":
                self.msgs.append(msg)

    def heard(self, mtype: str, cond=lambda m: True):
        self.pump()
        return next((m for m in reversed(self.msgs) if m.get_type() == mtype and cond(m)), None)

    def close(self):
        self.conn.close()


def signed_with(key: bytes):
    checker = sg.StreamTimestamps(key)

    def ok(msg) -> bool:
        buf = msg.get_msgbuf()  # (get_signed() is pymavlink's verdict, False without a key of its own)
        return bool(buf[0] == 0xFD and buf[2] & 1) and checker.verify(buf, msg.get_srcSystem(), msg.get_srcComponent())
    return ok


def _status(mp) -> dict:
    return mp.control("status")


def test_mock_signs_like_px4_and_rejects_unsigned_or_forged_commands_setpoints_and_odometry(start_mock, tmp_path):
    sd_key = tmp_path / "sd" / "mavlink-signing-key.bin"
    sd_key.parent.mkdir()
    mp = start_mock("--vision", "--signing-key-file", str(sd_key))
    gcs = Party(mp.api_remote)
    try:
        # No key on the SD card: signing off, the vehicle's HEARTBEAT unsigned.
        hb = wait_until(lambda: gcs.heard("HEARTBEAT", lambda m: m.get_srcComponent() == 1), 60, "a HEARTBEAT",
                        watch=mp.proc)
        assert not hb.get_msgbuf()[2] & 1 and _status(mp)["signing"]["active"] is False
        # Provision (what `companion signing provision` sends): the key is stored, then used.
        gcs.conn.mav.setup_signing_send(1, 1, list(KEY), sg.now_timestamp())
        wait_until(lambda: gcs.heard("HEARTBEAT", signed_with(KEY)), 60, "a HEARTBEAT signed with the key",
                   watch=mp.proc)
        data = sd_key.read_bytes()
        assert len(data) == 40 and data[:32] == KEY and struct.unpack("<Q", data[32:])[0] > 0
        assert stat.S_IMODE(sd_key.stat().st_mode) == 0o600
        # A third party, unsigned or with another key: setpoint, arm, odometry, a key change.
        for key in (None, OTHER):
            p = Party(mp.api_port, key, mode="udpout", link_id=5)
            cov = [float("nan")] * 21
            p.conn.mav.set_attitude_target_send(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.9)
            p.conn.mav.command_long_send(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0)  # force-arm
            p.conn.mav.odometry_send(1, 1, 8, 5.0, 5.0, -3.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, cov, cov, 0, 0, 100)
            p.conn.mav.setup_signing_send(1, 1, [0] * 32, 0)  # "signing off"
            p.close()
        want = {"unsigned_rejected": 8, "bad_signature": 4}
        st = wait_until(lambda: (s := _status(mp)["signing"]) and all(s[k] >= v for k, v in want.items()) and s,
                        60, "the mock to count the 8 refused frames", watch=mp.proc)
        assert st["active"] is True and not _status(mp)["armed"]
        assert not gcs.heard("COMMAND_ACK", lambda m: m.command == 400)
        # Unsigned HEARTBEAT still passes (PX4's unsigned_messages); a signed command is answered.
        owner = Party(mp.api_port, KEY, link_id=4, mode="udpout")
        owner.conn.mav.command_long_send(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)  # REQUEST_MESSAGE AUTOPILOT_VERSION
        ack = wait_until(lambda: owner.heard("COMMAND_ACK", lambda m: m.command == 512), 60, "the ACK of a signed command",
                         watch=mp.proc)
        assert signed_with(KEY)(ack)
        # A signed blank key turns signing off (PX4 main), and the SD card says so.
        owner.conn.mav.setup_signing_send(1, 1, [0] * 32, 0)
        wait_until(lambda: _status(mp)["signing"]["active"] is False, 60, "signing off", watch=mp.proc)
        assert sd_key.read_bytes() == bytes(40)
        owner.close()
    finally:
        gcs.close()


def test_a_provisioned_key_survives_a_restart_and_setup_signing_is_refused_while_armed(start_mock, tmp_path):
    sd_key = tmp_path / "mavlink-signing-key.bin"
    fd = os.open(sd_key, os.O_WRONLY | os.O_CREAT, 0o600)
    os.write(fd, KEY + struct.pack("<Q", sg.now_timestamp()))
    os.close(fd)
    mp = start_mock("--signing-key-file", str(sd_key))  # GPS mode: it arms on the ground
    owner = Party(mp.api_remote, KEY)
    try:
        wait_until(lambda: owner.heard("HEARTBEAT", signed_with(KEY)), 60, "a signed HEARTBEAT from boot",
                   watch=mp.proc)
        before = struct.unpack("<Q", sd_key.read_bytes()[32:])[0]
        wait_until(lambda: _status(mp)["t_s"] > 8.0, 60, "GPS and home (the mock's EKF needs a few seconds)",
                   watch=mp.proc)
        owner.conn.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        wait_until(lambda: _status(mp)["armed"], 60, "armed by a signed command", watch=mp.proc)
        owner.conn.mav.setup_signing_send(1, 1, list(OTHER), sg.now_timestamp())
        wait_until(lambda: _status(mp)["signing"]["requests"]["rejected_armed"] == 1, 60, "the refusal", watch=mp.proc)
        assert sd_key.read_bytes()[:32] == KEY
        assert mp.stop() == 0
        assert struct.unpack("<Q", sd_key.read_bytes()[32:])[0] > before  # the timestamp was stored at stop
    finally:
        owner.close()


def test_companion_signing_provision_installs_and_rotates_the_key(start_mock, tmp_path):
    import subprocess
    import sys

    from companion.procs import REPO

    sd_key = tmp_path / "mavlink-signing-key.bin"
    mp = start_mock("--vision", "--signing-key-file", str(sd_key))
    keys = [tmp_path / f"k{i}" for i in range(3)]
    for k in keys:
        sg.write_new_key(k)

    def provision(key, *extra, timeout="30"):
        return subprocess.run([sys.executable, "-m", "companion", "signing", "provision", "--key", str(key),
                               "--mavlink", f"udpin:127.0.0.1:{mp.api_remote}", "--timeout", timeout, *extra],
                              capture_output=True, text=True, cwd=REPO, timeout=120)

    out = provision(keys[0])
    assert out.returncode == 0 and "provisioned: 1/1" in out.stdout, out.stderr
    assert sd_key.read_bytes()[:32] == sg.read_key(keys[0])
    # A key change unsigned is refused (PX4: only signed with the current key) ...
    out = provision(keys[1], timeout="5")
    assert out.returncode == 1 and "--current-key" in out.stderr
    assert sd_key.read_bytes()[:32] == sg.read_key(keys[0])
    assert _status(mp)["signing"]["unsigned_rejected"] >= 1
    # ... and accepted signed with it.
    out = provision(keys[1], "--current-key", str(keys[0]))
    assert out.returncode == 0, out.stderr
    assert sd_key.read_bytes()[:32] == sg.read_key(keys[1])
