"""Helpers for the mission/router tests (processes, ports and waiting are `companion.procs`')."""

from __future__ import annotations

import os
import select
import socket
import sys
import threading
import tty

from companion.procs import REPO  # noqa: F401 (the tests' working directory)

PYTHON = sys.executable


class PtyUdpBridge(threading.Thread):
    """The vehicle's UART, simulated: a pty pair whose master side carries a UDP vehicle's bytes.

    UDP datagrams from the vehicle (sent to ``udp_port``) are written to the pty master; bytes
    read from the master are split into MAVLink frames and sent to the vehicle, one per datagram,
    at the address it sends from. The slave side (``slave_path``) is what the router opens as a
    serial port.
    """

    def __init__(self, udp_port: int):
        super().__init__(daemon=True)
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo or translation, even before the router configures it
        os.set_blocking(self.master, False)
        self.slave_path = os.ttyname(self.slave)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", udp_port))
        self.sock.setblocking(False)
        self.peer = None
        self.stop = False
        self.to_serial = self.from_serial = 0

    def run(self):
        from companion.router import FrameParser

        parser = FrameParser()
        pending = bytearray()
        while not self.stop:
            want_write = [self.master] if pending else []
            r, w, _ = select.select([self.sock, self.master], want_write, [], 0.05)
            if self.sock in r:
                for _ in range(64):
                    try:
                        data, self.peer = self.sock.recvfrom(65536)
                    except BlockingIOError:
                        break
                    pending += data
                    self.to_serial += 1
            if pending:
                try:
                    del pending[: os.write(self.master, pending)]
                except BlockingIOError:
                    pass
            if self.master in r:
                try:
                    data = os.read(self.master, 65536)
                except (BlockingIOError, OSError):
                    data = b""
                for frame in parser.feed(data):
                    if self.peer is not None:
                        self.sock.sendto(frame.raw, self.peer)
                        self.from_serial += 1

    def close(self):
        self.stop = True
        self.join(2)
        self.sock.close()
        os.close(self.master)
        os.close(self.slave)
