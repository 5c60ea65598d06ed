"""systemd integration without a dependency: ``sd_notify`` (READY, STATUS, WATCHDOG) and the
watchdog's period in loops, from the environment systemd gives a ``Type=notify`` service."""

from __future__ import annotations

import os
import socket


def sd_notify(state: str) -> bool:
    """Send ``state`` to systemd's NOTIFY_SOCKET (a datagram; '@' = abstract namespace). False when
    not under systemd or the socket is gone; never raises."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.connect(addr)
            s.sendall(state.encode())
        return True
    except OSError:
        return False


def watchdog_every_loops(rate_hz: float, enabled: bool) -> int:
    """Loops between two ``WATCHDOG=1`` (twice per ``WATCHDOG_USEC``), 0 when there is no watchdog."""
    wd_usec = int(os.environ.get("WATCHDOG_USEC", "0") or 0)
    if not enabled or wd_usec <= 0:
        return 0
    return max(1, int(wd_usec * 1e-6 * rate_hz / 2))


class Notifier:
    """READY once the link and VO are up, then ``WATCHDOG=1`` every ``every`` loops."""

    def __init__(self) -> None:
        self.ready_sent = False
        self.every = 0

    def loop(self, seq: int, link_and_vo_up: bool) -> bool:
        """Called once per loop; True when READY was sent just now."""
        ready_now = False
        if not self.ready_sent and link_and_vo_up:
            self.ready_sent = True
            ready_now = True
            sd_notify("READY=1\nSTATUS=link and VO up")
        if self.every and seq % self.every == 0:
            sd_notify("WATCHDOG=1")
        return ready_now
