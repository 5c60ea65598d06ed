"""Bounded per-sender counters and a rate limiter for events about untrusted senders. Pure.

A sender the daemon does not trust picks its own address, port or MAVLink ids, so whatever is
kept per sender must be bounded (a flood of source ports or sysids must not grow the daemon's
memory or its status reply), and what is said about them must be rate-limited (the event log and
stderr are not theirs to fill).
"""

from __future__ import annotations

#: Per-sender counters kept by name: later senders are added up under "other".
MAX_COUNTED_SENDERS = 16
#: At most one event about untrusted senders this often, per kind (the first one at once).
FOREIGN_EVENT_INTERVAL_S = 5.0


class BoundedCounts(dict):
    """``key -> count`` for at most `MAX_COUNTED_SENDERS` keys (+ "other", the sum of the rest)."""

    def add(self, key: str) -> int:
        if key not in self and len(self) >= MAX_COUNTED_SENDERS:
            key = "other"
        self[key] = self.get(key, 0) + 1
        return self[key]


class EventLimiter:
    """`due` is True at the first call and then at most once every ``interval_s`` (times in us)."""

    def __init__(self, interval_s: float = FOREIGN_EVENT_INTERVAL_S) -> None:
        self.interval_us = int(interval_s * 1e6)
        self._last_us: int | None = None
        self.suppressed = 0  # calls answered False since the start

    def due(self, now_us: int) -> bool:
        if self._last_us is None or now_us - self._last_us >= self.interval_us:
            self._last_us = now_us
            return True
        self.suppressed += 1
        return False
