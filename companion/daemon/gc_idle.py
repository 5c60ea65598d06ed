"""The garbage collector kept out of the control step (issue 14: the loop's tail).

What was measured (`companion bench loop`, gc.callbacks, README "Speed"): in a step, CPython's
automatic collector runs a generation-0 collection whenever the net count of new container objects
passes 700 (the queued /loop and /vo records, the per-loop tuples), ~170-400 us each on this
machine in the middle of whatever step crossed the count, i.e. between the control step and the
send; and a full collection of the daemon's start-up heap (~60,000 objects: numpy, pymavlink,
mcap, the config) took ~33 ms, eight 250 Hz periods, whenever CPython's heuristic judged the old
generation worth a look.

So, two things:

- `freeze_start_up`: once the daemon is up (`Daemon.run`, after `Daemon.start`), one full collection
  and ``gc.freeze()``: the start-up heap moves to the permanent generation, which no later
  collection traverses (nothing of it is freed later: it is the program);
- `IdleCollector.after_step`: called by `Daemon._guarded_step` after each step, i.e. after the send
  and the step's records, in the period's idle time: when generation 0 holds ``at`` new objects
  (``threshold0 / 4``) it collects, the oldest generation whose count passed its threshold first
  (as CPython's ``collect_generations`` does, without its "long-lived pending" test for generation
  2, which exists for big heaps: the heap left after the freeze is small). The automatic collector
  stays on as the backstop (a step that allocates more than ``threshold0 - at`` objects, another
  thread); it rarely fires, since the count is brought back to zero well before its threshold.

Each idle collection's duration is counted per generation (`IdleCollector.stats`, reported by
`companion bench loop`).
"""

from __future__ import annotations

import gc
import time


def freeze_start_up() -> int:
    """Collect once, then move every object tracked so far to the permanent generation
    (``gc.freeze``); returns how many objects were frozen."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class IdleCollector:
    """Generational collection run between steps (module docstring).

    ``at``: the generation-0 count that triggers a collection here (default a quarter of CPython's
    threshold0, 175 with the default 700)."""

    def __init__(self, at: int | None = None) -> None:
        self.at = max(1, int(gc.get_threshold()[0] // 4 if at is None else at))
        self.collections = [0, 0, 0]
        self.total_us = [0.0, 0.0, 0.0]
        self.max_us = [0.0, 0.0, 0.0]

    def after_step(self) -> int:
        """Collect if generation 0 holds ``at`` objects; returns the generation collected, -1 if none."""
        c0, c1, c2 = gc.get_count()
        if c0 < self.at:
            return -1
        _, t1, t2 = gc.get_threshold()
        gen = 2 if c2 > t2 else 1 if c1 > t1 else 0  # as collect_generations (gcmodule.c) picks it
        t0 = time.perf_counter_ns()
        gc.collect(gen)
        us = (time.perf_counter_ns() - t0) * 1e-3
        self.collections[gen] += 1
        self.total_us[gen] += us
        if us > self.max_us[gen]:
            self.max_us[gen] = us
        return gen

    def stats(self) -> dict:
        """Idle collections per generation, their total and longest duration (us), and the frozen count."""
        return {"at": self.at, "collections": list(self.collections), "total_us": [round(x, 1) for x in self.total_us],
                "max_us": [round(x, 1) for x in self.max_us], "frozen": gc.get_freeze_count()}
