"""A flood of valid MAVLink frames at a UDP port from a stranger's socket (issue 12's finding:
"a flood of valid frames (3 s) let 77 of ~300 loops run"): SYSTEM_TIME from system 42, as fast as it can
up to ``--rate``, for ``--seconds``. Runs as its own process at normal (SCHED_OTHER) priority
so that it competes for the CPU as a misbehaving local process would, without the real-time
priority the fault tests run at.

``python -m companion.benchmarks.faults.flood --port P --seconds 3 [--rate 100000]``; prints the
number of frames sent.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import sys
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--port", type=int, required=True)
    p.add_argument("--seconds", type=float, default=3.0)
    p.add_argument("--rate", type=float, default=100000.0, help="frames per second at most (default 100000)")
    a = p.parse_args(argv)
    with contextlib.suppress(OSError, AttributeError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as m

    mav = m.MAVLink(None, srcSystem=42, srcComponent=1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    # one frame per sequence number, packed once (packing each costs more than sending it)
    frames = [mav.system_time_encode(int(time.time() * 1e6), k).pack(mav) for k in range(256)]
    addr = ("127.0.0.1", a.port)
    t0 = time.monotonic()
    sent = 0
    batch = 256
    while (now := time.monotonic()) - t0 < a.seconds:
        due = int((now - t0) * a.rate)
        if sent >= due:
            time.sleep(batch / a.rate)
            continue
        for frame in frames[: min(batch, due - sent)]:
            with contextlib.suppress(OSError):
                s.sendto(frame, addr)
        sent += min(batch, due - sent)
    print(f"flood: {sent} frames in {time.monotonic() - t0:.2f} s to port {a.port}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
