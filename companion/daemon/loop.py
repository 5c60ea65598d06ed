"""The control step (no I/O, no clock) and the fixed-rate asyncio scheduler.

`control_step` turns the estimate and the reference into the vehicle command: position
Neural-FxSMC + Sec III conversion (``companion.control.cascade.PositionCascade``), then the one
conversion to PX4's frame: q_d is rotated from the mission frame into the VO frame PX4 fuses
(``EstimateState.yaw_vo_from_mission_rad``) and from ENU/FLU to NED/FRD. A non-finite value
anywhere makes the command ``finite = False``: the caller never sends it.

`FixedRateScheduler` runs a callback on absolute deadlines ``t0 + k * period`` of one injected
clock (no drift); a callback that ends after the next deadline counts an overrun and the missed
deadlines are skipped, never bunched. `CommandSlot` is the latest-value slot between the loop
and the sender: a newer command replaces an unsent one, and one older than ``max_age_ns`` is
never sent.
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from typing import Awaitable, Callable

import numpy as np

from companion.control.cascade import AttitudeTarget, PositionCascade, Reference
from companion.daemon.config import DaemonConfig
from companion.daemon.estimate import EstimateState
from companion.frames import euler_from_quat, q_ned_frd_from_q_enu_flu, quat_from_euler, quat_mul
from companion.validate import spec_of


@dataclass(frozen=True)
class Command:
    """What goes to PX4: attitude of FRD in NED and thrust normalized 0..1, or nothing if not finite."""

    q_d_ned_frd: np.ndarray
    thrust_norm: float
    finite: bool
    tilt_clamped: bool
    target: AttitudeTarget | None


def _tilt_rad(q: np.ndarray) -> float:
    """Angle between the body z axis and the world z axis of a unit quaternion."""
    w, x, y, z = q
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))


def control_step(
    cascade: PositionCascade,
    est: EstimateState,
    ref: Reference,
    dt_s: float,
    adapt: bool,
    thrust_max_norm: float,
    tilt_max_rad: float,
) -> Command:
    """One position step for the vehicle. Pure apart from the cascade's adaptation state.

    ``est`` and ``ref`` are in the mission frame (ENU). The daemon's own clamps (``thrust_max_norm``,
    ``tilt_max_rad``) sit on top of the controller's limits, as a last guard before the link.
    """
    target = cascade.step(est.p_enu_m, est.v_enu_m_s, ref, dt_s, adapt=adapt)
    thrust = float(target.thrust)
    q_mission = target.q_enu_flu_d
    finite = bool(target.position.finite and math.isfinite(thrust) and np.all(np.isfinite(q_mission)))
    if not finite:
        return Command(np.full(4, np.nan), math.nan, False, False, target)
    roll, pitch, yaw = euler_from_quat(q_mission)
    tilt_clamped = _tilt_rad(q_mission) > tilt_max_rad + 1e-9
    if tilt_clamped:
        f = tilt_max_rad / max(1e-9, math.hypot(roll, pitch))
        roll, pitch = roll * f, pitch * f
    q_vo = quat_mul(quat_from_euler(0.0, 0.0, est.yaw_vo_from_mission_rad), quat_from_euler(roll, pitch, yaw))
    thrust = min(max(thrust, 0.0), thrust_max_norm)
    return Command(q_ned_frd_from_q_enu_flu(q_vo), thrust, True, tilt_clamped, target)


class CommandSlot:
    """Latest-value slot: `put` replaces, `take` empties; a value older than ``max_age_ns`` is dropped."""

    def __init__(self, clock_ns: Callable[[], int], max_age_ns: int) -> None:
        self.clock_ns = clock_ns
        self.max_age_ns = max_age_ns
        self._value = None
        self._t_ns = 0
        self.replaced = 0
        self.expired = 0
        self.event = asyncio.Event()

    def put(self, value) -> None:
        if self._value is not None:
            self.replaced += 1
        self._value, self._t_ns = value, self.clock_ns()
        self.event.set()

    def take(self):
        value, self._value = self._value, None
        self.event.clear()
        if value is not None and self.clock_ns() - self._t_ns > self.max_age_ns:
            self.expired += 1
            return None
        return value


@dataclass
class SchedulerStats:
    loops: int = 0
    overruns: int = 0
    missed_deadlines: int = 0
    max_lateness_ns: int = 0


class FixedRateScheduler:
    """Calls ``step(seq, deadline_ns, period_s)`` at ``rate_hz`` on absolute deadlines.

    ``clock_ns`` is the process's one monotonic clock; ``sleep`` is injectable for offline runs
    (default ``asyncio.sleep``). The event loop's timer wakes up to 1 ms late (epoll's timeout is
    in whole milliseconds, rounded up), so the loop sleeps until ``spin_s`` before the deadline
    and then yields (``sleep(0)``: other callbacks such as VO datagrams still run) until it. ``step`` may be sync or async; ``period_s`` is the measured time
    since the previous call (the nominal period on the first).
    """

    def __init__(
        self,
        rate_hz: float,
        step: Callable[[int, int, float], Awaitable[None] | None],
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
        spin_s: float = 0.0,
    ) -> None:
        spec_of(DaemonConfig, "rate_hz").check("loop.rate_hz", rate_hz)  # the config's range, declared once
        self.period_ns = int(round(1e9 / rate_hz))
        self.step = step
        self.clock_ns = clock_ns
        self.sleep = sleep
        self.spin_ns = int(spin_s * 1e9)
        self.stats = SchedulerStats()
        self._stop = False

    def stop(self) -> None:
        self._stop = True

    async def run(self, max_loops: int | None = None) -> None:
        t0 = self.clock_ns()
        k = 0
        seq = 0
        last_ns = t0 - self.period_ns
        while not self._stop and (max_loops is None or seq < max_loops):
            deadline = t0 + k * self.period_ns
            delay_ns = deadline - self.clock_ns()
            if delay_ns > self.spin_ns:
                await self.sleep((delay_ns - self.spin_ns) * 1e-9)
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
