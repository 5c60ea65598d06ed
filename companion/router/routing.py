"""`Router`: routes every frame an endpoint receives to the endpoints that accept it
(mavlink-router's ``Mainloop::route_msg``, rules in `companion.router`), on one selector."""

from __future__ import annotations

import json
import os
import selectors
import time
from collections.abc import Callable

from companion.router.endpoints import Endpoint, RouterError, open_endpoint
from companion.router.frames import Frame


class Router:
    """Routes frames between endpoints by mavlink-router's rules (module docstring).

    ``clock``: seconds, monotonic (default ``time.monotonic``): when each frame arrived (the
    sequence re-synchronisation after a silence), the stats ticks and the uptime.
    """

    def __init__(self, endpoints: list[Endpoint], clock: Callable[[], float] = time.monotonic) -> None:
        names = [e.name for e in endpoints]
        if len(set(names)) != len(names):
            raise RouterError(f"endpoint names must be unique, got {names}")
        self.endpoints = endpoints
        self.msg_to_unknown = 0
        self.clock = clock
        self.started_s = clock()
        self._sel = selectors.DefaultSelector()
        for e in endpoints:
            self._sel.register(e.fileno(), selectors.EVENT_READ, e)

    @classmethod
    def from_urls(cls, urls: dict[str, str], clock: Callable[[], float] = time.monotonic) -> Router:
        opened: list[Endpoint] = []
        try:
            for name, url in urls.items():
                opened.append(open_endpoint(name, url))
        except Exception:
            for e in opened:
                e.close()
            raise
        return cls(opened, clock)

    def route(self, frame: Frame, source: Endpoint) -> None:
        """Rules 2-4 for one frame (``Mainloop::route_msg``)."""
        routed = False
        for e in self.endpoints:
            if e is not source and e.accepts(frame):
                e.send(frame.raw)
                routed = True
        if not routed and frame.target_system > 0:
            self.msg_to_unknown += 1

    def poll(self, timeout_s: float) -> None:
        """Wait up to ``timeout_s`` for input, route all that arrived, flush pending output."""
        for key, events in self._sel.select(timeout_s):
            e: Endpoint = key.data
            if events & selectors.EVENT_WRITE:
                e.flush()
            if events & selectors.EVENT_READ:
                now_s = self.clock()
                for frame in e.read_frames():
                    e.stats.rx_msgs += 1
                    e.learn(frame, now_s)
                    self.route(frame, e)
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
            "endpoints": {e.name: e.snapshot() for e in self.endpoints},
        }

    def write_stats(self, path: str) -> None:
        """Write the counters to ``path`` as JSON, atomically (tmp file + rename)."""
        tmp = f"{path}.tmp"
        with open(tmp, "w") as fh:
            json.dump(self.snapshot(), fh, indent=1)
        os.replace(tmp, path)

    def close(self) -> None:
        self._sel.close()
        for e in self.endpoints:
            e.close()

    def __enter__(self) -> Router:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
