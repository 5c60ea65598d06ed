"""Limits a reference must respect before the daemon flies it: geofence, speed, acceleration, step.

Pure (numpy, no I/O, no clocks). :class:`ReferenceCheck` samples a trajectory
(``reference(t_s)`` of `companion.trajectory`, ENU metres, mission frame) at the daemon's loop
period over its length plus one full period of its periodic part (a circle, a helix's turns, a
Clelia curve's closure), capped at ``max_samples`` (the period then grows), and finds, per
limit, the worst sample:

- **geofence**: every position inside ``fence_min_enu_m .. fence_max_enu_m`` (the daemon's
  ``failsafe.geofence``), and a circle's or helix's extremes (`extremes_enu_m`: a lap shorter
  than the sample period aliases); the excess is reported per axis;
- **speed** / **acceleration**: the reference's own velocity (m/s) and acceleration (m/s^2) norms;
- **step**: how far the reference jumps between two samples beyond what its velocity explains,
  ``|p(t+dt) - p(t) - dt (v(t) + v(t+dt)) / 2|`` (m) (a ``jumps`` point, or a circle whose period
  is shorter than the loop), and at t = 0 the jump from ``p_from_enu_m`` (where the vehicle's
  reference is when the upload starts).

The work is split into :meth:`ReferenceCheck.run` calls of a bounded number of samples so that a
caller on an event loop can yield between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.trajectory import Clelia, Helix, Sequence, Takeoff

_AXES = "xyz"


@dataclass(frozen=True)
class ReferenceLimits:
    """The limits (SI units; fence in mission-frame ENU metres) and the sampling."""

    max_speed_m_s: float
    max_accel_m_s2: float
    max_step_m: float
    fence_min_enu_m: tuple[float, float, float]
    fence_max_enu_m: tuple[float, float, float]
    period_s: float = 0.01  # the sample period: the daemon's loop period
    max_samples: int = 6000


def extremes_enu_m(traj: Any) -> list[np.ndarray]:
    """Points a circle or helix of ``traj`` reaches on its lap (+-radius along x and y about its
    centre, at its lowest and highest), which sampling at the loop period may step over (a lap
    shorter than the period aliases); the geofence is checked at these too."""
    if isinstance(traj, Takeoff):
        return extremes_enu_m(traj.inner)
    if isinstance(traj, Sequence):
        return [p for t, _ in traj.segments for p in extremes_enu_m(t)]
    if isinstance(traj, Helix):
        c, r = np.asarray(traj.center_enu_m, float), traj.radius_m
        return [c + np.array([dx, dy, dz]) for dx, dy in ((r, 0), (-r, 0), (0, r), (0, -r))
                for dz in sorted({0.0, traj.climb_m})]
    return []


def horizon_s(traj: Any) -> float:
    """How long to sample ``traj`` (s): its ``duration_s`` plus one period of what repeats after it."""
    return float(traj.duration_s) + _tail_s(traj) + 1.0


def _tail_s(traj: Any) -> float:
    if isinstance(traj, Takeoff):
        return _tail_s(traj.inner)
    if isinstance(traj, Sequence):
        return max((_tail_s(t) for t, _ in traj.segments), default=0.0)
    if isinstance(traj, Helix):
        return max(traj.period_s, traj.climb_s if traj.climb_m else 0.0)
    if isinstance(traj, Clelia):
        return traj.period_s / traj.c  # the curve closes after 1/c turns
    return 0.0


@dataclass
class _Worst:
    value: float = -math.inf
    t_s: float = 0.0
    p_enu_m: tuple = ()

    def offer(self, value: float, t_s: float, p) -> None:
        if value > self.value:
            self.value, self.t_s, self.p_enu_m = value, t_s, tuple(float(x) for x in p)


class ReferenceCheck:
    """One trajectory against ``limits`` (module docstring); `run` until `done`, then `problems`."""

    def __init__(self, traj: Any, p_from_enu_m, limits: ReferenceLimits) -> None:
        self.traj, self.lim = traj, limits
        horizon = horizon_s(traj)
        self.dt_s = max(limits.period_s, horizon / limits.max_samples)
        self.n = int(math.ceil(horizon / self.dt_s)) + 1
        self.i = 0
        self.prev: tuple[np.ndarray, np.ndarray] | None = (np.asarray(p_from_enu_m, float), None)
        self.lo, self.hi = np.asarray(limits.fence_min_enu_m, float), np.asarray(limits.fence_max_enu_m, float)
        self.fence = [_Worst() for _ in range(3)]
        self.speed, self.accel, self.step = _Worst(), _Worst(), _Worst()
        self.not_finite: float | None = None

        for p in extremes_enu_m(traj):
            out = np.maximum(self.lo - p, p - self.hi)
            for k in range(3):
                self.fence[k].offer(float(out[k]), math.nan, p)

    @property
    def done(self) -> bool:
        return self.i >= self.n or self.not_finite is not None

    def run(self, samples: int = 250) -> None:
        """Check the next ``samples`` samples."""
        for _ in range(samples):
            if self.done:
                return
            t = self.i * self.dt_s
            r = self.traj.reference(t)
            p, v, a = r.p_enu_m, r.v_enu_m_s, r.a_enu_m_s2
            if not (np.all(np.isfinite(p)) and np.all(np.isfinite(v)) and np.all(np.isfinite(a))):
                self.not_finite = t
                return
            out = np.maximum(self.lo - p, p - self.hi)
            for k in range(3):
                self.fence[k].offer(float(out[k]), t, p)
            self.speed.offer(float(np.linalg.norm(v)), t, p)
            self.accel.offer(float(np.linalg.norm(a)), t, p)
            p0, v0 = self.prev
            moved = p - p0 if v0 is None else p - p0 - 0.5 * self.dt_s * (v0 + v)
            self.step.offer(float(np.linalg.norm(moved)), t, p)
            self.prev = (p, v)
            self.i += 1

    def problems(self) -> list[str]:
        """What breaks a limit, each naming the limit's key and by how much (empty: none)."""
        if self.not_finite is not None:
            return [f"the reference is not finite at t = {self.not_finite:.3f} s"]
        lim, out = self.lim, []
        axes = [(k, w) for k, w in enumerate(self.fence) if w.value > 0]
        if axes:
            worst = max(axes, key=lambda kw: kw[1].value)[1]
            by = ", ".join(f"{_AXES[k]} by {w.value:.2f} m" for k, w in axes)
            when = "on its lap" if math.isnan(worst.t_s) else f"at t = {worst.t_s:.3f} s"
            out.append(f"geofence: the reference leaves failsafe.geofence (min_enu_m {list(lim.fence_min_enu_m)}, "
                       f"max_enu_m {list(lim.fence_max_enu_m)}): {by} (worst {when}, "
                       f"p_enu_m {[round(x, 2) for x in worst.p_enu_m]})")
        for w, what, unit, key, limit in (
                (self.speed, "speed", "m/s", "upload.max_speed_m_s", lim.max_speed_m_s),
                (self.accel, "acceleration", "m/s^2", "upload.max_accel_m_s2", lim.max_accel_m_s2),
                (self.step, "step", "m", "upload.max_step_m", lim.max_step_m)):
            if w.value > limit:
                where = "from where the reference is now" if what == "step" and w.t_s == 0.0 else ""
                out.append(f"{what} {w.value:.2f} {unit} at t = {w.t_s:.2f} s{' ' + where if where else ''}, "
                           f"above {key} = {limit:g} by {w.value - limit:.2f} {unit}")
        return out
