"""Which /loop record carries which VO sample (wire version 3, companion.daemon.record_vo): the
recorder's writer thread holds each /vo sample offered until the next /loop record, which takes
in every sample held (``companion/VoSample[] vo``: one message per control loop). Nothing is lost
when no /loop record comes: a sample held longer than `HOLD_NS` (before the loop starts, after
it stops, a loop that writes no record), one of more than `MAX_HELD`, one whose receive time is
too far from the /loop record's log time for the wire's int32 of ns, and every sample held when
the recorder closes, is written as a /vo message of its own (the same type).
"""

from __future__ import annotations

from typing import Any

from companion.daemon.record_vo import REL_NS_MAX, VoWriteState

#: a sample held this long (ns of the producer's clock) without a /loop record is written alone
#: (the loop runs at >= 20 Hz: two periods at the slowest)
HOLD_NS = 100_000_000
#: at most this many samples are held (a 1 kHz camera and a 20 Hz loop: 50)
MAX_HELD = 64


class VoBundler:
    """The samples held for the next /loop record, and the file's VO clock as last written
    (``state``: reset when a file or a chunk begins, so each chunk carries the clock it needs)."""

    def __init__(self, hold_ns: int = HOLD_NS, max_held: int = MAX_HELD) -> None:
        self.hold_ns, self.max_held = int(hold_ns), int(max_held)
        self.held: list[tuple[int, Any]] = []
        self.state = VoWriteState()

    def hold(self, t_ns: int, obj: Any) -> list[tuple[int, Any]]:
        """Hold a sample received at ``t_ns``; returns the samples to write alone now (the held
        ones, oldest first, when they are too old or too many)."""
        out = self.held if self.held and (t_ns - self.held[0][0] > self.hold_ns or len(self.held) >= self.max_held) else []
        if out:
            self.held = []
        self.held.append((int(t_ns), obj))
        return out

    def take_for(self, log_time_ns: int) -> tuple[list, list]:
        """(samples to write alone first, samples the /loop record logged at ``log_time_ns`` carries)."""
        held, self.held = self.held, []
        if not held:
            return [], held
        if all(abs(t - log_time_ns) <= REL_NS_MAX for t, _ in held):
            return [], held
        return held, []  # one too far for the record's int32 of ns: all alone (the file keeps their order)

    def due(self, now_ns: int) -> list[tuple[int, Any]]:
        """The held samples to write alone when no record came: all of them once the oldest is older
        than `HOLD_NS` at ``now_ns`` (the recorder's clock, on a turn without anything queued)."""
        if self.held and now_ns - self.held[0][0] > self.hold_ns:
            out, self.held = self.held, []
            return out
        return []

    def take_all(self) -> list[tuple[int, Any]]:
        out, self.held = self.held, []
        return out
