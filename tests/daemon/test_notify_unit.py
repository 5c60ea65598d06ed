"""sd_notify over a real NOTIFY_SOCKET datagram socket, and the shipped systemd unit's contract."""

from __future__ import annotations

import configparser
import pathlib
import socket

from companion.daemon.systemd import sd_notify

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_sd_notify_sends_datagrams(tmp_path, monkeypatch):
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(str(path))
        srv.settimeout(1)
        monkeypatch.setenv("NOTIFY_SOCKET", str(path))
        assert sd_notify("READY=1\nSTATUS=link and VO up")
        assert srv.recv(256) == b"READY=1\nSTATUS=link and VO up"
        assert sd_notify("WATCHDOG=1")
        assert srv.recv(256) == b"WATCHDOG=1"
    monkeypatch.delenv("NOTIFY_SOCKET")
    assert not sd_notify("READY=1")  # not under systemd: nothing sent, no error


def test_unit_file_contract():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str
    unit.read(ROOT / "systemd/companion.service")
    s = unit["Service"]
    assert s["Type"] == "notify" and s["Restart"] == "on-failure"
    assert float(s["RestartSec"]) > 1.0, "longer than COM_OF_LOSS_T (<= 1 s, a preflight rule)"
    assert float(s["WatchdogSec"]) > 0 and s["CPUSchedulingPolicy"] == "fifo"
    assert s["DeviceAllow"].startswith("/dev/ttyTHS1") and "PrivateDevices" not in s
    assert "companion run --config" in s["ExecStart"]
