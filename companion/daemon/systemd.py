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


MCL_CURRENT, MCL_FUTURE = 1, 2  # <sys/mman.h> on Linux (x86_64, aarch64)


def _memlock_limit_text() -> str:
    import resource  # noqa: PLC0415 (POSIX only; only the failure message needs it)

    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    return "unlimited" if soft == resource.RLIM_INFINITY else f"{soft} bytes"


def lock_memory() -> tuple[bool, str]:
    """``mlockall(MCL_CURRENT | MCL_FUTURE)``: the daemon's pages stay in RAM, so a page fault
    never stalls the control loop (``companion run --mlockall``, as systemd/companion.service
    starts it with ``LimitMEMLOCK=infinity``). Returns ``(locked, the line to log)``; never raises.

    Refused up front, without calling mlockall, when RLIMIT_MEMLOCK is finite and the process is
    not root: with MCL_FUTURE a finite limit would make later allocations fail (MemoryError in the
    loop) once the locked memory reaches it; mlockall's own failure (EPERM, ENOMEM) is reported."""
    import ctypes  # noqa: PLC0415
    import resource  # noqa: PLC0415

    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if soft != resource.RLIM_INFINITY and os.geteuid() != 0:
        return False, (f"memory not locked: RLIMIT_MEMLOCK is {_memlock_limit_text()} (needs unlimited: "
                       "LimitMEMLOCK=infinity in the unit, or `ulimit -l unlimited`); running unlocked")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        rc = libc.mlockall(MCL_CURRENT | MCL_FUTURE)
    except (OSError, AttributeError) as exc:
        return False, f"memory not locked: mlockall unavailable ({exc}); running unlocked"
    if rc != 0:
        err = ctypes.get_errno()
        return False, (f"memory not locked: mlockall(MCL_CURRENT | MCL_FUTURE) failed: {os.strerror(err)} "
                       f"(errno {err}; RLIMIT_MEMLOCK {_memlock_limit_text()}); running unlocked")
    return True, f"memory locked: mlockall(MCL_CURRENT | MCL_FUTURE), RLIMIT_MEMLOCK {_memlock_limit_text()}"

