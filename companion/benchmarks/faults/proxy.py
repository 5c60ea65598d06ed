"""A UDP fault proxy: a real process between sitl_mock and the daemon that drops, duplicates,
reorders, silences and rewrites their datagrams on request (`companion bench faults`, tests/faults).

Routes (each a pair of loopback sockets, one thread for all):

- ``link``: both directions of the vehicle's MAVLink link. It listens on the port the mock sends
  to (the mock's API ``remote_port``) and forwards from its own ephemeral socket to the daemon's
  ``udpin`` port; what the daemon answers goes back to the mock's last address.
- ``vo``: the camera's VIO datagrams (`companion.vo`), mock -> daemon only. VO faults rewrite the
  datagram (decode, change, encode with a new CRC): NaN / inf values, a position offset with or
  without a new ``reset_counter``, a capture time repeated / moved back / moved ahead, a rate cap.
  A ``spoof`` is a second sender on another local port: samples copied from the last real one,
  stamped ``ahead_s`` in the future and moving ``step_m`` per sample (issue 12's finding).

Control: one JSON object per datagram to ``--control-port`` (127.0.0.1), answered with
``{"ok": true, ...}``. ``{"cmd": "fault", "route": R, "kind": K, "duration_s": D, ...}`` arms a
fault now for D seconds (``null``: until ``clear``) and answers its onset ``t_on_ns`` on
CLOCK_MONOTONIC (the clock every process on the machine shares); ``{"cmd": "active"}`` lists the
faults still running; ``{"cmd": "clear"}`` ends them all; ``{"cmd": "reset_vo"}`` also drops the persistent VO offset
(a new camera); ``{"cmd": "stats"}`` counts datagrams;
``{"cmd": "shutdown"}``. Fault kinds: ``loss`` (``p``), ``silence``, ``dup``, ``reorder``,
``nan``, ``inf``, ``offset`` (``offset_m``, ``reset``: persistent, it stays after ``duration_s``
only when ``persist`` is true), ``stamp_repeat``, ``stamp_back`` (``back_s``), ``stamp_future``
(``ahead_s``), ``rate`` (``hz``), ``spoof`` (``rate_hz``, ``ahead_s``, ``step_m``).

Run: ``python -m companion.benchmarks.faults.proxy --control-port P --link LISTEN:DAEMON --vo LISTEN:DAEMON
[--seed N]``. Randomness (loss) comes from ``numpy.random.default_rng(seed)``: a run is repeatable
up to the timing of the datagrams themselves.
"""

from __future__ import annotations

import argparse
import json
import math
import select
import socket
import sys
import time
from dataclasses import dataclass, field, replace

import numpy as np

from companion import vo

LINK_KINDS = {"loss", "silence", "dup", "reorder"}
VO_KINDS = LINK_KINDS | {"nan", "inf", "offset", "stamp_repeat", "stamp_back", "stamp_future", "rate", "spoof"}
#: a reordered datagram is held at most this long for a successor to overtake it
REORDER_HOLD_S = 0.03


def _now_ns() -> int:
    return time.monotonic_ns()


@dataclass
class Fault:
    kind: str
    t_on_ns: int
    t_off_ns: float  # math.inf: until cleared
    args: dict
    state: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        return {"kind": self.kind, "t_on_ns": self.t_on_ns,
                "t_off_ns": None if math.isinf(self.t_off_ns) else int(self.t_off_ns), **self.args}


@dataclass
class Route:
    """One route's sockets, counters and faults."""

    name: str
    front: socket.socket  # where the mock sends
    back: socket.socket  # ephemeral: forwards to the daemon, receives its answers
    daemon_addr: tuple[str, int]
    mock_addr: tuple[str, int] | None = None
    faults: list[Fault] = field(default_factory=list)
    counts: dict = field(default_factory=lambda: {"in": 0, "out": 0, "dropped": 0, "duplicated": 0, "reordered": 0,
                                                  "rewritten": 0, "spoofed": 0})
    held: list = field(default_factory=list)  # (release_ns, sock, data, addr) for reorder
    offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # persistent VO offset
    reset_add: int = 0  # persistent reset_counter increment
    last_sample: vo.VoSample | None = None
    last_rate_ns: int = 0

    def active(self, kind: str) -> Fault | None:
        return next((f for f in self.faults if f.kind == kind), None)


class Proxy:
    def __init__(self, control_port: int, routes: dict[str, tuple[int, int]], seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)
        self.ctl = self._bind(control_port)
        self.routes: dict[str, Route] = {}
        for name, (listen, daemon_port) in routes.items():
            self.routes[name] = Route(name, self._bind(listen), self._bind(0), ("127.0.0.1", daemon_port))
        self.spoof_sock = self._bind(0)
        self.running = True

    @staticmethod
    def _bind(port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", port))
        s.setblocking(False)
        return s

    # ------------------------------------------------------------------ control
    def control(self, req: dict) -> dict:
        cmd = req.get("cmd")
        now = _now_ns()
        if cmd == "fault":
            route = self.routes[req["route"]]
            kind = req["kind"]
            allowed = VO_KINDS if route.name == "vo" else LINK_KINDS
            if kind not in allowed:
                raise ValueError(f"fault kind {kind!r} not allowed on route {route.name!r} (allowed: {sorted(allowed)})")
            d = req.get("duration_s")
            args = {k: v for k, v in req.items() if k not in ("cmd", "route", "kind", "duration_s")}
            f = Fault(kind, now, math.inf if d is None else now + float(d) * 1e9, args)
            route.faults = [g for g in route.faults if g.kind != kind] + [f]
            if kind == "offset":
                route.offset_m = route.offset_m + np.asarray(args.get("offset_m", [0, 0, 0]), float)
                route.reset_add += 1 if args.get("reset") else 0
            return {"ok": True, "t_on_ns": now, "fault": f.as_json()}
        if cmd == "active":
            return {"ok": True, "now_ns": now, "active": [{"route": r.name, **f.as_json()} for r in self.routes.values()
                                                          for f in r.faults]}
        if cmd == "clear":
            for r in self.routes.values():
                r.faults = []
            return {"ok": True, "now_ns": now}
        if cmd == "reset_vo":  # a new camera (the mock restarted): no persistent offset any more
            for r in self.routes.values():
                r.offset_m, r.reset_add, r.last_sample = np.zeros(3), 0, None
            return {"ok": True, "now_ns": now}
        if cmd == "stats":
            return {"ok": True, "now_ns": now, "routes": {r.name: r.counts for r in self.routes.values()}}
        if cmd == "shutdown":
            self.running = False
            return {"ok": True}
        raise ValueError(f"unknown cmd {cmd!r}; known: fault, active, clear, reset_vo, stats, shutdown")

    # ------------------------------------------------------------------ datagrams
    def _expire(self, now: int) -> None:
        for r in self.routes.values():
            for f in [f for f in r.faults if now >= f.t_off_ns]:
                r.faults.remove(f)
                if f.kind == "offset" and not f.args.get("persist"):
                    r.offset_m = r.offset_m - np.asarray(f.args.get("offset_m", [0, 0, 0]), float)

    def _send(self, r: Route, sock: socket.socket, data: bytes, addr, now: int) -> None:
        """The link-level faults (both routes, both directions), then the datagram out."""
        if r.active("silence") is not None:
            r.counts["dropped"] += 1
            return
        loss = r.active("loss")
        if loss is not None and self.rng.random() < float(loss.args.get("p", 0.0)):
            r.counts["dropped"] += 1
            return
        copies = 2 if r.active("dup") is not None else 1
        r.counts["duplicated"] += copies - 1
        if r.active("reorder") is not None:
            mine = [h for h in r.held if h[1] is sock]
            if not mine:  # hold this one; the next datagram in this direction overtakes it
                r.held.append((now + int(REORDER_HOLD_S * 1e9), sock, data, addr, copies))
                return
            self._out(r, sock, data, addr, copies)
            for h in mine:
                r.held.remove(h)
                r.counts["reordered"] += 1
                self._out(r, h[1], h[2], h[3], h[4])
            return
        self._out(r, sock, data, addr, copies)

    def _out(self, r: Route, sock: socket.socket, data: bytes, addr, copies: int) -> None:
        for _ in range(copies):
            try:
                sock.sendto(data, addr)
                r.counts["out"] += 1
            except OSError:  # nobody listening (a restarted peer): as a wire would, lose it
                r.counts["dropped"] += 1

    def _flush_held(self, now: int) -> None:
        for r in self.routes.values():
            for h in [h for h in r.held if now >= h[0] or r.active("reorder") is None]:
                r.held.remove(h)
                self._out(r, h[1], h[2], h[3], h[4])

    def _rewrite_vo(self, r: Route, data: bytes, now: int) -> bytes | None:
        """The VO faults on one camera datagram: the datagram to forward, None to drop it."""
        try:
            s = vo.decode(data)
        except vo.VoDecodeError:
            return data  # not ours to judge: the daemon counts it
        r.last_sample = s
        rate = r.active("rate")
        if rate is not None:
            if now - r.last_rate_ns < 1e9 / float(rate.args.get("hz", 10.0)):
                r.counts["dropped"] += 1
                return None
            r.last_rate_ns = now
        out = s
        if np.any(r.offset_m != 0) or r.reset_add:
            out = replace(out, p_vio_m=out.p_vio_m + r.offset_m, reset_counter=(out.reset_counter + r.reset_add) & 0xFF)
        for kind, value in (("nan", math.nan), ("inf", math.inf)):
            if r.active(kind) is not None:
                bad = np.full(3, value)
                out = replace(out, p_vio_m=bad, v_vio_m_s=bad, omega_cam_rad_s=bad,
                              q_vio_cam=np.full(4, value) if kind == "nan" else out.q_vio_cam)
        f = r.active("stamp_repeat")
        if f is not None:
            out = replace(out, capture_time_us=f.state.setdefault("t_us", out.capture_time_us))
        f = r.active("stamp_back")
        if f is not None:
            out = replace(out, capture_time_us=out.capture_time_us - int(float(f.args.get("back_s", 0.5)) * 1e6))
        f = r.active("stamp_future")
        if f is not None:
            out = replace(out, capture_time_us=out.capture_time_us + int(float(f.args.get("ahead_s", 0.19)) * 1e6))
        if out is s:
            return data
        r.counts["rewritten"] += 1
        return vo.encode(out)

    def _spoof(self, now: int) -> float:
        """Send the spoofer's samples that are due; returns the seconds until the next one."""
        r = self.routes.get("vo")
        f = r.active("spoof") if r is not None else None
        if f is None or r.last_sample is None:
            return 0.05
        period_ns = 1e9 / float(f.args.get("rate_hz", 50.0))
        st = f.state
        if "base" not in st:
            st.update(base=r.last_sample, t0_ns=now, n=0)
        if now < st["t0_ns"] + st["n"] * period_ns:
            return (st["t0_ns"] + st["n"] * period_ns - now) * 1e-9
        base: vo.VoSample = st["base"]
        n = st["n"]
        step = np.asarray(f.args.get("step_m", [0.02, 0.0, 0.0]), float)
        elapsed_us = int((now - st["t0_ns"]) // 1000)
        fake = replace(base, seq=(base.seq + 1000 + n) & 0xFFFFFFFF, p_vio_m=base.p_vio_m + r.offset_m + step * (n + 1),
                       capture_time_us=base.capture_time_us + elapsed_us + int(float(f.args.get("ahead_s", 0.19)) * 1e6),
                       reset_counter=(base.reset_counter + r.reset_add) & 0xFF)
        try:
            self.spoof_sock.sendto(vo.encode(fake), r.daemon_addr)
            r.counts["spoofed"] += 1
        except OSError:
            pass
        st["n"] = n + 1
        return period_ns * 1e-9

    def serve(self) -> None:
        socks = [self.ctl] + [s for r in self.routes.values() for s in (r.front, r.back)]
        owner = {id(s): r for r in self.routes.values() for s in (r.front, r.back)}
        while self.running:
            now = _now_ns()
            self._expire(now)
            self._flush_held(now)
            timeout = min(0.01, self._spoof(now))
            readable, _, _ = select.select(socks, [], [], max(0.0, timeout))
            for s in readable:
                while True:
                    try:
                        data, addr = s.recvfrom(1 << 16)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:  # ICMP port unreachable from a peer that is gone
                        break
                    now = _now_ns()
                    if s is self.ctl:
                        self._answer(data, addr)
                        continue
                    r = owner[id(s)]
                    r.counts["in"] += 1
                    if s is r.front:  # mock -> daemon
                        r.mock_addr = addr
                        if r.name == "vo":
                            data = self._rewrite_vo(r, data, now)
                            if data is None:
                                continue
                        self._send(r, r.back, data, r.daemon_addr, now)
                    elif r.mock_addr is not None:  # daemon -> mock
                        self._send(r, r.front, data, r.mock_addr, now)

    def _answer(self, data: bytes, addr) -> None:
        try:
            reply = self.control(json.loads(data))
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        self.ctl.sendto(json.dumps(reply).encode(), addr)


def _pair(text: str) -> tuple[int, int]:
    a, b = text.split(":")
    return int(a), int(b)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--control-port", type=int, required=True)
    p.add_argument("--link", type=_pair, metavar="LISTEN:DAEMON", help="MAVLink route: mock sends to LISTEN, daemon listens on DAEMON")
    p.add_argument("--vo", type=_pair, metavar="LISTEN:DAEMON", help="VIO route: camera sends to LISTEN, daemon listens on DAEMON")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    routes = {k: v for k, v in (("link", a.link), ("vo", a.vo)) if v is not None}
    proxy = Proxy(a.control_port, routes, a.seed)
    print(f"fault proxy: control {a.control_port}, routes {routes}", file=sys.stderr, flush=True)
    proxy.serve()
    return 0


if __name__ == "__main__":
    sys.exit(main())
