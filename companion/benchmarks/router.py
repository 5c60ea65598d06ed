"""`companion bench router`: microseconds to route one frame while a flood of invented sources
(sysid x compid, 65,280 by default) has hit the GCS endpoint (issue 12: with every one learned
and `has_system` a scan, 4 ms per frame). Runs the router's own `Router.admit` / `learn` /
`route` on endpoints whose I/O only counts (no sockets), median and p99 after warm-up; the old
linear `has_system` over the same number of sources is timed beside it for scale."""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from companion.router import Endpoint, FrameParser, Router

NAME = "router"
HELP = "us per routed frame after a flood of invented sources (median, p99), beside the old linear has_system"


def add_arguments(parser) -> None:
    parser.add_argument("--sources", type=int, default=65280, help="invented (sysid, compid) sources (default 65280)")
    parser.add_argument("--iterations", type=int, default=20000, help="timed frames (default 20000)")


class _Counted(Endpoint):
    """An endpoint whose I/O only counts what it would send (the benchmark times routing, not UDP)."""

    def __init__(self, name: str) -> None:
        super().__init__(name, f"bench://{name}")
        self.sent = 0

    def send(self, raw: bytes) -> None:
        self.sent += 1

    def close(self) -> None:
        pass


def _frames(n: int) -> list:
    from pymavlink.dialects.v20 import common as m

    out = []
    for i in range(n):
        sysid, compid = 2 + (i // 256) % 254, i % 256
        mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        out += FrameParser().feed(bytes(mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)))
    return out


def _pct(ns: list[int]) -> dict:
    us = np.asarray(ns, float) / 1000.0
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99))}


def run(args) -> dict:
    from pymavlink.dialects.v20 import common as m

    clock = time.perf_counter_ns
    print(f"bench router: {args.sources} sources, {args.iterations} timed frames, load average "
          f"{os.getloadavg()[0]:.2f} ...", file=sys.stderr)
    eps = [_Counted(n) for n in ("vehicle", "daemon", "gcs")]
    vehicle, daemon, gcs = eps
    router = Router.__new__(Router)  # the routing state without a selector (no file descriptors)
    router.endpoints, router.vehicle, router.verifier = eps, vehicle, None
    router.msg_to_unknown, router._owner, router._next_expiry_s, router.clock = 0, {}, -1.0, lambda: 0.0
    for f in _frames(args.sources):  # the flood
        if router.admit(f, gcs, 0.0) and gcs.learn(f, 0.0):
            router._owner[(f.sysid, f.compid)] = gcs
        router.route(f, gcs, 0.0)
    vmav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    (hb,) = FrameParser().feed(bytes(vmav.heartbeat_encode(2, 12, 0, 0, 4).pack(vmav)))
    vehicle.learn(hb, 0.0)
    dmav = m.MAVLink(None, srcSystem=1, srcComponent=191)
    (sp,) = FrameParser().feed(bytes(dmav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.4).pack(dmav)))
    daemon.learn(sp, 0.0)
    ns = []
    for i in range(args.iterations + 1000):
        t0 = clock()
        if router.admit(sp, daemon, 0.0):
            daemon.learn(sp, 0.0)
            router.route(sp, daemon, 0.0)  # targeted 1/1: every endpoint's accepts() / has_system
        t1 = clock()
        if i >= 1000:
            ns.append(t1 - t0)
    known = [(2 + (i // 256) % 254, i % 256) for i in range(args.sources)]
    scan_ns = []
    for _ in range(min(200, args.iterations)):
        t0 = clock()
        any(s == 1 for s, _ in known)  # the old has_system: a scan of every learned source
        scan_ns.append(clock() - t0)
    return {"sources_offered": args.sources, "gcs_learned": len(gcs.known), "gcs_learn_refused": gcs.stats.learn_refused,
            "route_us": _pct(ns), "old_linear_has_system_us": _pct(scan_ns), "vehicle_frames": vehicle.sent}


def report(res: dict) -> str:
    a, b = res["route_us"], res["old_linear_has_system_us"]
    return "\n".join([
        f"flood: {res['sources_offered']} invented sources at the GCS port; learned {res['gcs_learned']}, "
        f"refused {res['gcs_learn_refused']}",
        f"{'':44}{'p50 (us)':>10}{'p99 (us)':>10}",
        f"{'one setpoint admitted, learned and routed':<44}{a['p50']:>10.2f}{a['p99']:>10.2f}",
        f"{'old has_system (scan of every source)':<44}{b['p50']:>10.1f}{b['p99']:>10.1f}",
    ])
