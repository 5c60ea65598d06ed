"""FixedRateScheduler on the real clock with each wake-up (companion.daemon.wakeup): never early,
deadlines on the absolute grid t0 + k * period, skipped deadlines as whole steps; no timing bounds
(the figures are `companion bench loop`'s)."""

from __future__ import annotations

import asyncio
import time

import pytest

from companion.daemon.loop import FixedRateScheduler
from companion.daemon.wakeup import make_waiter, set_timer_slack, timer_slack_ns


@pytest.mark.parametrize("wake", ["timerfd", "thread", "sleep"])
def test_wakes_on_the_deadline_grid_never_early(wake):
    seen, missed_before = [], []  # missed_before: the scheduler's count when each step starts

    def step(seq, deadline_ns, period_s):
        seen.append((seq, deadline_ns, time.monotonic_ns()))
        missed_before.append(sched.stats.missed_deadlines)
        if seq == 5:
            time.sleep(0.013)  # an overrun: the next deadlines are skipped, never bunched

    set_timer_slack(50_000)  # the kernel's default, for the check below
    sched = FixedRateScheduler(250.0, step, wake=wake)
    asyncio.run(sched.run(max_loops=12))
    assert sched.wake_kind == wake and sched.wake_fallback == ""
    # PR_SET_TIMERSLACK 1 ns on the real-clock wake-ups (a real-time thread has none: 0)
    assert timer_slack_ns() in ((0, 1) if wake != "sleep" else (0, 50_000))
    period = sched.period_ns
    d0 = seen[0][1]
    assert all((d - d0) % period == 0 for _, d, _ in seen)
    assert all(now >= d for _, d, now in seen), "woke before its deadline"
    steps = [(b[1] - a[1]) // period for a, b in zip(seen, seen[1:])]
    assert steps[5] >= 4  # 13 ms at a 4 ms period: at least 3 deadlines skipped after loop 5
    # the deadlines skipped between the steps seen are the ones counted (a late last step, under
    # load, counts its own skips after it, which no step shows)
    assert sum(s - 1 for s in steps) == missed_before[-1] and sched.stats.overruns >= 1


def test_injected_clock_uses_sleep_and_unknown_wake_is_refused():
    with pytest.raises(ValueError, match="timerfd, thread, sleep"):
        FixedRateScheduler(100.0, lambda *a: None, wake="spin")
    assert FixedRateScheduler(100.0, lambda *a: None, clock_ns=lambda: 0, wake="timerfd").wake == "sleep"
    w = make_waiter("timerfd", time.monotonic_ns)
    assert w.kind == "timerfd"
    w.close()


def _grid_ok(seen, period):
    d0 = seen[0][1]
    return all((d - d0) % period == 0 for _, d, _ in seen) and all(now >= d for _, d, now in seen)


@pytest.mark.parametrize("spin_s", [0.0, 0.001])
@pytest.mark.parametrize("kind", ["sync", "async", "sync returning a coroutine"])
def test_timerfd_runs_sync_steps_from_the_selector_and_async_ones_too(kind, spin_s):
    """A sync step runs straight from the loop's selector (``direct_wake``); an async step, or a
    sync one returning a coroutine, still gets the grid, the skips and never-early (with the
    yield-spin too)."""
    seen = []

    def record(seq, deadline_ns):
        seen.append((seq, deadline_ns, time.monotonic_ns()))
        if seq == 3:
            time.sleep(0.011)  # overrun at 250 Hz: deadlines skipped

    async def co(seq, deadline_ns):
        record(seq, deadline_ns)
        await asyncio.sleep(0)

    if kind == "sync":
        def step(seq, deadline_ns, period_s):
            record(seq, deadline_ns)
    elif kind == "async":
        async def step(seq, deadline_ns, period_s):
            await co(seq, deadline_ns)
    else:
        def step(seq, deadline_ns, period_s):
            return co(seq, deadline_ns)

    sched = FixedRateScheduler(250.0, step, spin_s=spin_s)
    asyncio.run(sched.run(max_loops=8))
    assert sched.wake_kind == "timerfd" and sched.direct_wake == (kind != "async")
    assert [s for s, _, _ in seen] == list(range(8)) and _grid_ok(seen, sched.period_ns)
    steps = [(b[1] - a[1]) // sched.period_ns for a, b in zip(seen, seen[1:])]
    assert steps[3] >= 3 and sum(s - 1 for s in steps) == sched.stats.missed_deadlines


def test_two_timerfd_schedulers_on_one_loop_the_second_by_its_reader_callback():
    """One selector hook per loop: a second scheduler on the same loop runs its step from the
    fd's reader callback (``direct_wake`` False); both keep their grids and never wake early."""
    seen = {"a": [], "b": []}

    def stepper(name):
        def step(seq, deadline_ns, period_s):
            seen[name].append((seq, deadline_ns, time.monotonic_ns()))
        return step

    a, b = FixedRateScheduler(250.0, stepper("a")), FixedRateScheduler(100.0, stepper("b"))

    async def both():
        ta = asyncio.create_task(a.run(max_loops=20))
        await asyncio.sleep(0)  # a hooks the selector first
        await asyncio.gather(ta, b.run(max_loops=8))

    asyncio.run(both())
    assert a.direct_wake and not b.direct_wake
    assert len(seen["a"]) == 20 and len(seen["b"]) == 8
    assert _grid_ok(seen["a"], a.period_ns) and _grid_ok(seen["b"], b.period_ns)


def test_stop_ends_the_run_without_another_step_and_a_step_error_ends_it_with_the_error():
    seen = []

    def step(seq, deadline_ns, period_s):
        seen.append(seq)
        if seq == 2:
            sched.stop()  # from inside the step: this one finishes, no other starts

    sched = FixedRateScheduler(250.0, step)
    asyncio.run(sched.run())
    assert seen == [0, 1, 2] and sched.stats.loops == 3

    waiting = FixedRateScheduler(20.0, lambda *a: seen.append("late"))

    async def stop_while_waiting():
        task = asyncio.create_task(waiting.run())
        await asyncio.sleep(0.07)  # after the first step (at t0), in the 50 ms wait for the second... or third
        n = waiting.stats.loops
        waiting.stop()
        await task  # returns at once: no step for the pending deadline
        return n

    seen.clear()
    n = asyncio.run(stop_while_waiting())
    assert seen == ["late"] * n and waiting.stats.loops == n >= 1

    def boom(seq, deadline_ns, period_s):
        if seq == 1:
            raise RuntimeError("step failed")

    with pytest.raises(RuntimeError, match="step failed"):
        asyncio.run(FixedRateScheduler(250.0, boom).run(max_loops=5))
