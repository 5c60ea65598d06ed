"""companion.daemon.gc_idle: the collector runs after the step, in the period's idle time, by
CPython's generational policy, and the start-up heap can be frozen out of it."""

from __future__ import annotations

import asyncio
import gc
import weakref

from companion.daemon.gc_idle import IdleCollector, freeze_start_up
from tests.daemon.offline import offline_daemon, vehicle


class _Node:
    def __init__(self) -> None:
        self.other = self  # a reference cycle: only the cyclic collector frees it


def _cycle():
    n = _Node()
    return weakref.ref(n)


def test_collects_only_past_its_count_and_picks_generations_as_cpython():
    gc.collect()
    c = IdleCollector(at=50)
    keep = [[] for _ in range(10)]  # < 50 new containers: below the count
    assert c.after_step() == -1
    dead = _cycle()
    keep += [[] for _ in range(60)]
    assert dead() is not None
    assert c.after_step() == 0 and dead() is None  # generation 0 collected: the cycle is gone
    assert gc.get_count()[0] < 50
    gens = []
    for _ in range(30):  # every collection of generation 0 counts one for generation 1, and so on
        keep += [[] for _ in range(60)]
        gens.append(c.after_step())
    t1 = gc.get_threshold()[1]
    assert 1 in gens and gens.count(0) >= t1 * gens.count(1) - 1
    assert c.collections[0] == gens.count(0) + 1 and c.collections[1] == gens.count(1)
    st = c.stats()
    assert st["at"] == 50 and st["max_us"][0] > 0 and st["total_us"][0] >= st["max_us"][0]
    del keep


def test_freeze_moves_the_heap_to_the_permanent_generation():
    try:
        n = freeze_start_up()
        assert n == gc.get_freeze_count() > 1000  # the interpreter, numpy, pymavlink, ...
        assert len(gc.get_objects()) < n
    finally:
        gc.unfreeze()


def test_the_daemon_collects_after_its_step():
    async def go():
        t = [10_000_000_000]
        with offline_daemon(t, p_enu_m=(0.0, 0.0, 1.0)) as (d, events):
            d.link.vehicle = vehicle(t[0], armed=True, in_offboard=True)
            d.gc_idle.at = 1
            gc.collect()
            dead = _cycle()
            before = d.gc_idle.collections[0] + d.gc_idle.collections[1]
            t[0] += 10_000_000
            d._guarded_step(0, t[0], 0.01)
            assert dead() is None  # collected by the step's idle collection, not by CPython's threshold
            assert d.gc_idle.collections[0] + d.gc_idle.collections[1] == before + 1

    asyncio.run(go())
