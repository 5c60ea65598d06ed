"""`Router`: routes every frame an endpoint receives to the endpoints that accept it
(mavlink-router's ``Mainloop::route_msg``, rules in `companion.router`), on one selector.

Before a frame is learned and routed it is admitted (issue 12, "Router" in `companion.router`):
its signature checked when signing is on, its source not owned by another endpoint; toward the
vehicle, unknown message ids are dropped and each endpoint is held to its rate limit."""

from __future__ import annotations

import json
import os
import selectors
import time
from collections.abc import Callable

from companion.router.endpoints import Endpoint, RouterError, open_endpoint
from companion.router.frames import MESSAGE_TABLE, Frame


class Router:
    """Routes frames between endpoints by mavlink-router's rules (module docstring).

    ``clock``: seconds, monotonic (default ``time.monotonic``): when each frame arrived (the
    sequence re-synchronisation after a silence, the expiry of learned sources, the rate
    limits), the stats ticks and the uptime.

    ``vehicle``: the name of the flight controller's endpoint. Its frames may claim any source
    (a source it speaks for is taken from any endpoint that claimed it first); it gets no frame of
    an unknown message id. ``verifier``: a `companion.signing.FrameVerifier` (signing on): every
    frame must carry a valid signature unless its message is in the verifier's unsigned list.
    """

    def __init__(self, endpoints: list[Endpoint], clock: Callable[[], float] = time.monotonic,
                 vehicle: str = "vehicle", verifier=None) -> None:
        names = [e.name for e in endpoints]
        if len(set(names)) != len(names):
            raise RouterError(f"endpoint names must be unique, got {names}")
        self.endpoints = endpoints
        self.vehicle = next((e for e in endpoints if e.name == vehicle), None)
        self.verifier = verifier
        self.msg_to_unknown = 0
        self._owner: dict[tuple[int, int], Endpoint] = {}  # source -> the endpoint that speaks for it
        self._next_expiry_s = -1.0
        self.clock = clock
        self.started_s = clock()
        self._sel = selectors.DefaultSelector()
        for e in endpoints:
            self._sel.register(e.fileno(), selectors.EVENT_READ, e)

    @classmethod
    def from_urls(cls, urls: dict[str, str], clock: Callable[[], float] = time.monotonic, **kw) -> Router:
        opened: list[Endpoint] = []
        try:
            for name, url in urls.items():
                opened.append(open_endpoint(name, url))
        except Exception:
            for e in opened:
                e.close()
            raise
        return cls(opened, clock, **kw)

    def admit(self, frame: Frame, source: Endpoint, now_s: float) -> bool:
        """May ``frame`` (received on ``source``) be learned and routed? Refusals are counted.

        - signing on: signed with the key and not replayed (``badsig_drops``), or of a message
          the verifier accepts unsigned (``unsigned_drops``);
        - a source (sysid, compid) is spoken for by one endpoint at a time: a frame claiming a
          source another endpoint heard within its TTL is dropped (``spoof_drops``), except on the
          vehicle's endpoint, which takes the source over. A stranger's HEARTBEAT as 1/1 on the
          GCS port thus neither reaches the daemon nor makes the GCS endpoint "know" 1/1 (which
          would stop every vehicle frame to it, rule 2).
        """
        if self.verifier is not None:
            verdict = self.verifier.check(frame.raw, frame.msgid, frame.sysid, frame.compid)
            if verdict == "unsigned":
                source.stats.unsigned_drops += 1
                return False
            if verdict == "bad":
                source.stats.badsig_drops += 1
                return False
        src = (frame.sysid, frame.compid)
        owner = self._owner.get(src)
        if owner is not None and owner is not source and owner.knows(src, now_s):
            if source is not self.vehicle:
                source.stats.spoof_drops += 1
                return False
            owner.forget(src)
        return True

    def route(self, frame: Frame, source: Endpoint, now_s: float | None = None) -> None:
        """Rules 2-4 for one frame (``Mainloop::route_msg``), and the vehicle's guards."""
        routed = False
        for e in self.endpoints:
            if e is not source and e.accepts(frame):
                if e is self.vehicle:
                    if frame.msgid not in MESSAGE_TABLE:
                        source.stats.unknown_msgid_drops += 1
                        continue
                    lim = source.rate_limit
                    if lim is not None and not lim.take(len(frame.raw), self.clock() if now_s is None else now_s):
                        source.stats.rate_drops += 1
                        continue
                e.send(frame.raw)
                routed = True
        if not routed and frame.target_system > 0:
            self.msg_to_unknown += 1

    def _expire(self, now_s: float) -> None:
        if now_s < self._next_expiry_s:
            return
        self._next_expiry_s = now_s + 0.5
        for e in self.endpoints:
            for src in e.expire(now_s):
                if self._owner.get(src) is e:
                    del self._owner[src]

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input, route all that arrived, flush pending output."""
        for key, events in self._sel.select(timeout_s):
            e: Endpoint = key.data
            if events & selectors.EVENT_WRITE:
                e.flush()
            if events & selectors.EVENT_READ:
                now_s = self.clock()
                self._expire(now_s)
                for frame in e.read_frames():
                    e.stats.rx_msgs += 1
                    if not self.admit(frame, e, now_s):
                        continue
                    if e.learn(frame, now_s):
                        self._owner[(frame.sysid, frame.compid)] = e
                    self.route(frame, e, now_s)
        for e in self.endpoints:
            want = selectors.EVENT_READ | (selectors.EVENT_WRITE if e.wants_write() else 0)
            if self._sel.get_key(e.fileno()).events != want:
                self._sel.modify(e.fileno(), want, e)

    def run(self, should_stop, on_tick=None, tick_s: float = 1.0) -> None:
        """Poll until ``should_stop()``; call ``on_tick(router)`` every ``tick_s`` seconds."""
        next_tick = self.clock() + tick_s
        while not should_stop():
            self.poll(min(0.1, max(0.0, next_tick - self.clock())))
            if on_tick is not None and self.clock() >= next_tick:
                next_tick += tick_s
                on_tick(self)

    def snapshot(self) -> dict:
        """Counters of every endpoint, JSON-serialisable."""
        return {
            "uptime_s": round(self.clock() - self.started_s, 3),
            "msg_to_unknown": self.msg_to_unknown,
            "signing": None if self.verifier is None else self.verifier.snapshot(),
            "endpoints": {e.name: e.snapshot() for e in self.endpoints},
        }

    def write_stats(self, path: str) -> None:
        """Write the counters to ``path`` as JSON, atomically (tmp file + rename)."""
        tmp = f"{path}.tmp"
        with open(tmp, "w") as fh:
            json.dump(self.snapshot(), fh, indent=1)
        os.replace(tmp, path)

    def close(self) -> None:
        if self.verifier is not None:
            self.verifier.save()
        self._sel.close()
        for e in self.endpoints:
            e.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
