"""The control step (no I/O, no clock) and the fixed-rate asyncio scheduler.

`control_step` turns the estimate and the reference into the vehicle command: position
Neural-FxSMC + Sec III conversion with its limits (``companion.control.cascade.PositionCascade``,
built with the daemon's failsafe limits folded in: the one place limits are applied), then the
one conversion to PX4's frame: q_d is rotated from the mission frame into the VO frame PX4 fuses
(``EstimateState.yaw_vo_from_mission_rad``) and from ENU/FLU to NED/FRD. Finiteness is checked
once, here, on everything the command is built from: a non-finite value anywhere makes it
``finite = False`` (NaN values) and the caller never sends it (the link's refusal of a bad
setpoint stays as the last line, companion.daemon.link).

`FixedRateScheduler` runs a callback on absolute deadlines ``t0 + k * period`` of one injected
clock (no drift); a callback that ends after the next deadline counts an overrun and the missed
deadlines are skipped, never bunched. The step sends the command it has just computed, so the
latest value is the only one there is: nothing queues, nothing goes stale.
"""

from __future__ import annotations

import asyncio
import inspect
import math
import struct
import sys
import time
from dataclasses import dataclass
from typing import Awaitable, Callable

import numpy as np

from companion.config import ControllerConfig
from companion.control.cascade import AttitudeTarget, PositionCascade, Reference
from companion.control.elementwise import as_floats
from companion.daemon.config import DaemonConfig
from companion.daemon.estimate import EstimateState
from companion.daemon.q_command import f32_angles, q_d_of_angles, q_ned_frd_yawed  # noqa: F401 (re-exported)
from companion.daemon.wakeup import KINDS, make_waiter, set_timer_slack
from companion.validate import spec_of


@dataclass(frozen=True)
class Command:
    """What goes to PX4: attitude of FRD in NED and thrust normalized 0..1; ``finite`` False (and
    NaN values) when anything in it is not finite: then nothing may be sent."""

    q_d_ned_frd: np.ndarray
    thrust_norm: float
    finite: bool
    target: AttitudeTarget


def daemon_cascade(controller: ControllerConfig, thrust_max_norm: float, tilt_max_deg: float) -> PositionCascade:
    """The daemon's position cascade: the controller's limits with ``failsafe.thrust_max_norm`` and
    ``failsafe.tilt_max_deg`` folded in (the tighter applies; companion.control.cascade)."""
    return PositionCascade(controller, thrust_max=thrust_max_norm, tilt_max_deg=tilt_max_deg)


class VelocityContinuity:
    """Is this step's velocity continuous with the previous control step's? The acceleration
    feedback (``position.accel_feedback``, companion/control/accel_feedback.py) differentiates the
    velocity; a velocity that jumps without the vehicle accelerating must restart its filter, not
    reach the vehicle as an acceleration spike. Not continuous: the first control step, a step
    after one or more loops without control (``seq`` not the previous + 1: the loop paused), an
    estimator reset (``EstimateState.resets`` changed: the VO relocalised), entering or leaving the
    VO hold (the daemon feeds zero velocity while VO is stale)."""

    def __init__(self) -> None:
        self._last: tuple[int, int, bool] | None = None

    def check(self, seq: int, resets: int, vo_hold: bool) -> bool:
        last, self._last = self._last, (seq, resets, vo_hold)
        return last is not None and last == (seq - 1, resets, vo_hold)


def control_step(cascade: PositionCascade, est: EstimateState, ref: Reference, dt_s: float, adapt: bool,
                 v_continuous: bool = True, round_to_wire: bool = True) -> Command:
    """One position step for the vehicle. Pure apart from the cascade's adaptation state (and its
    acceleration filter, restarted when ``v_continuous`` is False: :class:`VelocityContinuity`).

    ``est`` and ``ref`` are in the mission frame (ENU); the cascade's output is already limited
    (tilt, thrust); this only changes frames and checks the result once. The inputs (position,
    velocity, reference, the VO heading) are rounded to float32 first, and q_d (float32 in
    SET_ATTITUDE_TARGET anyway) is built from the float32 angles ``rpy_d`` the record keeps
    (companion.daemon.q_command: readers derive it bit for bit); the thrust is not rounded here
    (0.3 may round to 0.30000001, above its limit; the record and the wire keep its float32): the
    /loop record keeps float32 (companion.daemon.record_wire), so what it holds is exactly what this
    computed with and a replay reproduces it bit for bit (float32 resolves 1 um at 10 m; VO noise is mm).
    ``round_to_wire=False``: no rounding (a replay of a log written in JSON, whose float64 inputs
    are what the flight computed with).
    """
    x = (*as_floats(est.p_enu_m), *as_floats(est.v_enu_m_s), *as_floats(ref.p_enu_m), *as_floats(ref.v_enu_m_s),
         *as_floats(ref.a_enu_m_s2), ref.yaw_enu_rad, est.yaw_vo_from_mission_rad)
    if round_to_wire:
        try:
            x = _F17.unpack(_F17.pack(*x))  # _f32_floats, inline
        except OverflowError:
            x = _f32_floats(*x)
    yaw_vo = x[16]
    target = cascade.step_flat(x[:16], dt_s, adapt, v_continuous)
    # the one finiteness check: everything the command is built from (AttitudeTarget.finite, on the
    # floats; rotations of finite unit quaternions stay finite)
    tq = target.__dict__.get("_q")  # q_enu_flu_d as floats (PositionCascade.step_flat)
    if tq is None:
        tq = target.q_enu_flu_d.tolist()
    thrust = target.thrust
    # (q's components are products of sines and cosines: their sum is finite iff each one is)
    if not (target.position.finite and _isfinite(thrust) and _isfinite(yaw_vo) and _isfinite(tq[0] + tq[1] + tq[2] + tq[3])):
        return _command(np.full(4, np.nan), math.nan, False, target)
    if round_to_wire:  # from the float32 angles the record keeps: readers derive q_d bit for bit (q_command)
        q = q_d_of_angles(f32_angles(target.roll_d_rad, target.pitch_d_rad, target.yaw_d_rad), yaw_vo)
    else:
        q = q_ned_frd_yawed(tq, yaw_vo)
    return _command(np.array(q), float(thrust), True, target)  # (finite, |q| 1)


def _command(q_d_ned_frd: np.ndarray, thrust_norm: float, finite: bool, target: AttitudeTarget) -> Command:
    """``Command(...)`` without the frozen dataclass' per-field ``__setattr__`` (the same object)."""
    c = _new(Command)
    c.__dict__.update(q_d_ned_frd=q_d_ned_frd, thrust_norm=thrust_norm, finite=finite, target=target)
    return c


_new = object.__new__
_isfinite = math.isfinite
def _f32_floats(*x: float) -> tuple:
    """The floats rounded to float32 (round to nearest even, as numpy's cast), as Python floats
    (control_step's docstring). A finite value beyond float32's range becomes +-inf, as in numpy."""
    try:
        return _F32[len(x)].unpack(_F32[len(x)].pack(*x))
    except OverflowError:  # struct refuses what numpy rounds to inf
        return tuple(np.array(x).astype(np.float32).astype(np.float64).tolist())


_F32 = {n: struct.Struct(f"<{n}f") for n in (4, 17)}
_F4, _F17 = _F32[4], _F32[17]


@dataclass
class SchedulerStats:
    loops: int = 0
    overruns: int = 0
    missed_deadlines: int = 0
    max_lateness_ns: int = 0


class FixedRateScheduler:
    """Calls ``step(seq, deadline_ns, period_s)`` at ``rate_hz`` on absolute deadlines.

    ``clock_ns`` is the process's one monotonic clock; ``sleep`` is injectable for offline runs.
    On the real clock (``time.monotonic_ns`` and no ``sleep`` given) the loop wakes on the
    deadline itself with sub-millisecond resolution and without spinning: ``wake`` ``"timerfd"``
    (default) or ``"thread"`` (companion.daemon.wakeup; ``wake_kind`` says which is in use and
    ``wake_fallback`` why, if not the one asked for). On the timerfd a sync ``step`` runs straight
    from the event loop's selector when the timer's expiry is seen (`_TimerRun`: no future, no task
    resume in between; ``direct_wake`` False when the loop's selector could not be hooked and the fd's
    reader callback runs it). ``"sleep"``, or an injected clock, uses
    ``asyncio.sleep``, whose timer wakes up to 1 ms late (epoll's timeout is whole milliseconds):
    there ``spin_s`` before the deadline the loop yields (``sleep(0)``: other callbacks such as
    VO datagrams still run) until it. ``step`` may be sync or async; ``period_s`` is the measured
    time since the previous call (the nominal period on the first).
    """

    def __init__(
        self,
        rate_hz: float,
        step: Callable[[int, int, float], Awaitable[None] | None],
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], Awaitable[None]] | None = None,
        spin_s: float = 0.0,
        wake: str = "timerfd",
    ) -> None:
        spec_of(DaemonConfig, "rate_hz").check("loop.rate_hz", rate_hz)  # the config's range, declared once
        self.period_ns = int(round(1e9 / rate_hz))
        self.step = step
        self.clock_ns = clock_ns
        if wake not in KINDS:
            raise ValueError(f"loop wake-up {wake!r}: allowed {', '.join(KINDS)}")
        self.wake = wake if sleep is None and clock_ns is time.monotonic_ns else "sleep"
        self.sleep = asyncio.sleep if sleep is None else sleep
        self.wake_kind, self.wake_fallback = self.wake, ""  # what `run` uses (set when it starts)
        self.direct_wake = False  # timerfd: the step runs straight from the selector (`_TimerRun`)
        self.spin_ns = int(spin_s * 1e9)
        self.stats = SchedulerStats()
        self._stop = False
        self._on_stop = None  # set by a running _TimerRun

    def stop(self) -> None:
        """End `run` (from the loop's thread). On the timerfd with a sync step it returns at once and
        no further step starts; otherwise it returns after the next wake-up and the step that runs."""
        self._stop = True
        if self._on_stop is not None:
            self._on_stop()

    async def run(self, max_loops: int | None = None) -> None:
        if self.wake != "sleep":
            set_timer_slack(1)  # SCHED_OTHER: expire within 1 ns, not 50 us (real-time threads have no slack)
        waiter = make_waiter(self.wake, self.clock_ns)
        self.wake_kind, self.wake_fallback = waiter.kind, waiter.fallback
        if waiter.fallback:  # said once, plainly: the loop runs, with the coarser wake-up
            print(f"companion: loop wake-up {self.wake!r} not available ({waiter.fallback}); using "
                  f"{waiter.kind!r}", file=sys.stderr, flush=True)
        try:
            if waiter.kind == "timerfd" and not inspect.iscoroutinefunction(self.step):
                await _TimerRun(self, waiter, max_loops).wait()
            else:
                await self._run(waiter, max_loops)
        finally:
            waiter.close()

    async def _run(self, waiter, max_loops: int | None) -> None:
        t0 = self.clock_ns()
        k = 0
        seq = 0
        last_ns = t0 - self.period_ns
        while not self._stop and (max_loops is None or seq < max_loops):
            deadline = t0 + k * self.period_ns
            delay_ns = deadline - self.clock_ns()
            if delay_ns > self.spin_ns:
                if self.wake_kind == "sleep":
                    await self.sleep((delay_ns - self.spin_ns) * 1e-9)
                else:
                    await waiter.wait_until(deadline - self.spin_ns)
            while self.clock_ns() < deadline:  # the last spin_ns: epoll rounds timeouts up to 1 ms
                await self.sleep(0)
            now = self.clock_ns()
            lateness = now - deadline
            if lateness > self.stats.max_lateness_ns:
                self.stats.max_lateness_ns = lateness
            period_s = (now - last_ns) * 1e-9
            last_ns = now
            r = self.step(seq, deadline, period_s)
            if asyncio.iscoroutine(r):
                await r
            seq += 1
            self.stats.loops += 1
            k += 1
            end = self.clock_ns()
            next_deadline = t0 + k * self.period_ns
            if end > next_deadline:
                self.stats.overruns += 1
                skip = (end - next_deadline) // self.period_ns + 1
                self.stats.missed_deadlines += int(skip)
                k += int(skip)


class _TimerRun:
    """`FixedRateScheduler.run` on the timerfd with a sync step: the same absolute deadlines,
    lateness, overrun and skip accounting as `FixedRateScheduler._run`, driven by the timer's
    expiry (`companion.daemon.wakeup.TimerfdWaiter.attach`) instead of a task awaiting it. ``spin_s``:
    the timer fires that much early and the rest is yielded through the loop (``call_soon``)
    until the deadline. A step returning a coroutine is run as a task; the next deadline is armed
    when it ends. An exception in the step ends `wait` with it."""

    def __init__(self, sched: FixedRateScheduler, waiter, max_loops: int | None) -> None:
        self.s, self.w, self.max_loops = sched, waiter, max_loops
        self.loop = asyncio.get_running_loop()
        self.done = self.loop.create_future()
        self.t0 = sched.clock_ns()
        self.k = 0
        self.seq = 0
        self.last_ns = self.t0 - sched.period_ns
        self.deadline = self.t0
        self.busy = False

    async def wait(self) -> None:
        s = self.s
        s.direct_wake = self.w.attach(self.loop, self.fire)
        s._on_stop = self.finish
        try:
            if s._stop or (self.max_loops is not None and self.max_loops <= 0):
                self.finish()
            else:
                self._arm()
            await self.done
        finally:
            s._on_stop = None
            self.w.detach()

    def finish(self, exc: BaseException | None = None) -> None:
        if not self.done.done():
            self.w.disarm()
            if exc is None:
                self.done.set_result(None)
            else:
                self.done.set_exception(exc)

    def _arm(self) -> None:
        self.deadline = self.t0 + self.k * self.s.period_ns
        self.w.arm(self.deadline - self.s.spin_ns)

    def fire(self) -> None:
        if self.busy or self.done.done():
            return
        s = self.s
        try:
            now = s.clock_ns()
            if now < self.deadline:
                if self.s.spin_ns:  # spin_s early: yield through the loop until the deadline
                    self.w.disarm()
                    self.loop.call_soon(self.fire)
                else:  # (never seen: the timer expires at the deadline) wait for it again, not spinning
                    self.w.arm(self.deadline)
                return
            lateness = now - self.deadline
            if lateness > s.stats.max_lateness_ns:
                s.stats.max_lateness_ns = lateness
            period_s = (now - self.last_ns) * 1e-9
            self.last_ns = now
            self.busy = True
            r = s.step(self.seq, self.deadline, period_s)
            if asyncio.iscoroutine(r):
                self.loop.create_task(r).add_done_callback(self._stepped)
                return
            self._next()
        except Exception as exc:  # noqa: BLE001 - ends run() with it, as the awaiting path does
            self.finish(exc)

    def _stepped(self, task: asyncio.Task) -> None:
        exc = None if task.cancelled() else task.exception()
        if task.cancelled() or exc is not None:
            self.finish(exc or asyncio.CancelledError())
            return
        try:
            self._next()
        except Exception as exc:  # noqa: BLE001
            self.finish(exc)

    def _next(self) -> None:
        s = self.s
        self.busy = False
        self.seq += 1
        s.stats.loops += 1
        self.k += 1
        end = s.clock_ns()
        next_deadline = self.t0 + self.k * s.period_ns
        if end > next_deadline:
            s.stats.overruns += 1
            skip = (end - next_deadline) // s.period_ns + 1
            s.stats.missed_deadlines += int(skip)
            self.k += int(skip)
        if s._stop or (self.max_loops is not None and self.seq >= self.max_loops):
            self.finish()
        else:
            self._arm()
