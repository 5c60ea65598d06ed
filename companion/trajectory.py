"""Reference trajectories: ``reference(t_s) -> Reference`` (ENU world, z up, SI units).

Every trajectory is a small frozen object with ``reference(t_s)`` returning
:class:`companion.control.cascade.Reference` (position m, velocity m/s, acceleration m/s^2,
``yaw_enu_rad`` from east, counter-clockwise) and ``duration_s`` (its natural length; after it the
reference holds still where that applies). Build one from a mission/scenario mapping with
:func:`from_spec`; unknown keys and bad values raise ``ValueError`` naming key, value and range.

Types (``type:`` in the spec):

- ``setpoint``: ``p_enu_m``, ``yaw_enu_rad``.
- ``jumps``: ``points_enu_m`` (list of [x, y, z]), ``hold_s`` at each, ``yaw_enu_rad`` (one value
  or one per point). Steps, as the paper's Sec V-A reference jumps.
- ``circle``: ``center_enu_m``, ``radius_m``, ``period_s``, ``yaw_enu_rad`` (fixed heading);
  starts at ``center + (radius, 0, 0)``, counter-clockwise seen from above.
- ``helix``: a circle whose height rises by ``climb_m`` over ``climb_s`` (then holds).
- ``clelia``: Clelia's curve on a sphere of radius ``radius_m`` whose south pole is
  ``origin_enu_m`` (default the origin, where the vehicle rests):
  ``x = r sin(c w t) cos(w t)``, ``y = r sin(c w t) sin(w t)``, ``z = r (1 - cos(c w t))``,
  ``w = 2 pi / period_s``. The paper says only "a Clelia curve (defined in [9])"; [9] (Yu, Reis,
  Silvestre, RA-L 2023) could not be read here, so the standard spherical Clelia is used with
  r = 2 m, c = 1/4, period 20 s: in 40 s it climbs from the south pole to the north pole in two
  turns (peak horizontal speed r w = 0.63 m/s), a smooth 3-D curve like the paper's Fig 5-6.
- ``sequence``: ``segments``, a list of trajectories of the types above, each with its own
  ``duration_s``; each starts its own clock at 0 when the previous one ends, and the last one
  goes on after its duration (e.g. take-off, holds, jumps, then a circle and a hold).
- Any type accepts ``takeoff_s``: a ramped take-off (quintic, zero velocity and acceleration at
  both ends) from the vehicle's start position (given to :func:`from_spec`) to the trajectory's
  first point, after which the trajectory's own clock starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from companion.control.cascade import Reference

_Z3 = np.zeros(3)


class Trajectory(Protocol):
    duration_s: float

    def reference(self, t_s: float) -> Reference: ...


def _ref(p, v=_Z3, a=_Z3, yaw=0.0) -> Reference:
    return Reference(np.asarray(p, float), np.asarray(v, float), np.asarray(a, float), float(yaw))


@dataclass(frozen=True)
class Setpoint:
    p_enu_m: tuple[float, float, float]
    yaw_enu_rad: float = 0.0
    duration_s: float = 0.0

    def reference(self, t_s: float) -> Reference:
        return _ref(self.p_enu_m, yaw=self.yaw_enu_rad)


@dataclass(frozen=True)
class Jumps:
    """Step from one point to the next every ``hold_s`` seconds (the last one is held)."""

    points_enu_m: tuple[tuple[float, float, float], ...]
    hold_s: float
    yaws_enu_rad: tuple[float, ...]

    @property
    def duration_s(self) -> float:
        return self.hold_s * len(self.points_enu_m)

    def index(self, t_s: float) -> int:
        return min(len(self.points_enu_m) - 1, max(0, int(t_s // self.hold_s)))

    def reference(self, t_s: float) -> Reference:
        i = self.index(t_s)
        return _ref(self.points_enu_m[i], yaw=self.yaws_enu_rad[i])


@dataclass(frozen=True)
class Helix:
    """Circle of ``radius_m`` about ``center_enu_m`` (period ``period_s``), rising ``climb_m``
    linearly over ``climb_s`` (a circle when ``climb_m`` = 0). Fixed heading."""

    center_enu_m: tuple[float, float, float]
    radius_m: float
    period_s: float
    climb_m: float = 0.0
    climb_s: float = 1.0
    yaw_enu_rad: float = 0.0
    duration_s: float = 0.0

    def reference(self, t_s: float) -> Reference:
        w = 2 * math.pi / self.period_s
        c, s = math.cos(w * t_s), math.sin(w * t_s)
        r = self.radius_m
        cx, cy, cz = self.center_enu_m
        tc = min(max(t_s, 0.0), self.climb_s)
        vz = self.climb_m / self.climb_s if 0.0 <= t_s < self.climb_s else 0.0
        return _ref((cx + r * c, cy + r * s, cz + self.climb_m * tc / self.climb_s),
                    (-r * w * s, r * w * c, vz), (-r * w * w * c, -r * w * w * s, 0.0), self.yaw_enu_rad)


@dataclass(frozen=True)
class Clelia:
    """Clelia's curve (module docstring). ``c`` is the curve's parameter; ``t`` in seconds."""

    radius_m: float = 2.0
    c: float = 0.25
    period_s: float = 20.0
    origin_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_enu_rad: float = 0.0

    @property
    def duration_s(self) -> float:
        """Time to reach the north pole (c w t = pi)."""
        return math.pi / (self.c * 2 * math.pi / self.period_s)

    def reference(self, t_s: float) -> Reference:
        w = 2 * math.pi / self.period_s
        r, c = self.radius_m, self.c
        th, ph = w * t_s, c * w * t_s
        sth, cth, sph, cph = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        cw = c * w
        ox, oy, oz = self.origin_enu_m
        p = (ox + r * sph * cth, oy + r * sph * sth, oz + r * (1 - cph))
        v = (r * (cw * cph * cth - w * sph * sth), r * (cw * cph * sth + w * sph * cth), r * cw * sph)
        a = (r * (-(cw * cw + w * w) * sph * cth - 2 * cw * w * cph * sth),
             r * (-(cw * cw + w * w) * sph * sth + 2 * cw * w * cph * cth),
             r * cw * cw * cph)
        return _ref(p, v, a, self.yaw_enu_rad)


@dataclass(frozen=True)
class Sequence:
    """``segments`` (trajectory, duration_s) flown one after the other, each on its own clock."""

    segments: tuple[tuple[Any, float], ...]

    @property
    def duration_s(self) -> float:
        return sum(d for _, d in self.segments)

    def reference(self, t_s: float) -> Reference:
        t0 = 0.0
        for traj, d in self.segments[:-1]:
            if t_s < t0 + d:
                return traj.reference(t_s - t0)
            t0 += d
        return self.segments[-1][0].reference(t_s - t0)


@dataclass(frozen=True)
class Takeoff:
    """Quintic ramp from ``start_enu_m`` to ``inner.reference(0)`` over ``takeoff_s``, then
    ``inner`` with its clock shifted by ``takeoff_s``."""

    inner: Any
    start_enu_m: tuple[float, float, float]
    takeoff_s: float

    @property
    def duration_s(self) -> float:
        return self.takeoff_s + self.inner.duration_s

    def reference(self, t_s: float) -> Reference:
        T = self.takeoff_s
        if t_s >= T:
            return self.inner.reference(t_s - T)
        first = self.inner.reference(0.0)
        tau = max(0.0, t_s) / T
        s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
        ds = 30 * tau * tau * (1 - tau) ** 2 / T
        dds = 60 * tau * (1 - 3 * tau + 2 * tau * tau) / (T * T)
        d = first.p_enu_m - np.asarray(self.start_enu_m, float)
        return _ref(np.asarray(self.start_enu_m) + s * d, ds * d, dds * d, first.yaw_enu_rad)


# ------------------------------------------------------------------------------------ specs
def _err(where: str, key: str, value: Any, allowed: str) -> ValueError:
    return ValueError(f"{where}.{key} = {value!r}: {allowed}")


def _num(spec: Mapping, key: str, where: str, default=None, lo=-math.inf, hi=math.inf, open_lo=False) -> float:
    v = spec.get(key, default)
    if v is None:
        raise _err(where, key, v, "required")
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo or v > hi \
            or (open_lo and v <= lo):
        raise _err(where, key, v, f"a number in {'(' if open_lo else '['}{lo}, {hi}]")
    return float(v)


def _vec(spec: Mapping, key: str, where: str, default=None, bound: float = 1e4) -> tuple[float, float, float]:
    v = spec.get(key, default)
    if (not isinstance(v, (list, tuple)) or len(v) != 3
            or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and abs(a) <= bound
                       for a in v)):
        raise _err(where, key, v, f"a list of three numbers in [-{bound}, {bound}] m")
    return (float(v[0]), float(v[1]), float(v[2]))


_KEYS = {
    "setpoint": {"p_enu_m", "yaw_enu_rad"},
    "jumps": {"points_enu_m", "hold_s", "yaw_enu_rad"},
    "circle": {"center_enu_m", "radius_m", "period_s", "yaw_enu_rad"},
    "helix": {"center_enu_m", "radius_m", "period_s", "climb_m", "climb_s", "yaw_enu_rad"},
    "clelia": {"radius_m", "c", "period_s", "origin_enu_m", "yaw_enu_rad"},
    "sequence": {"segments"},
}


def from_spec(spec: Mapping[str, Any], start_enu_m: Sequence[float] = (0.0, 0.0, 0.0),
              where: str = "trajectory") -> Trajectory:
    """Build a trajectory from a mapping (scenario/mission YAML). ``start_enu_m``: where the
    vehicle starts (the take-off ramp begins there)."""
    if not isinstance(spec, Mapping):
        raise ValueError(f"{where} = {spec!r}: must be a mapping with a 'type'")
    kind = spec.get("type", "setpoint")
    if kind not in _KEYS:
        raise _err(where, "type", kind, f"allowed values {sorted(_KEYS)}")
    extra = set(spec) - _KEYS[kind] - {"type", "takeoff_s"}
    if extra:
        raise ValueError(f"{where}: unknown key {sorted(extra)[0]!r} for type {kind!r} "
                         f"(known: {sorted(_KEYS[kind] | {'type', 'takeoff_s'})})")
    yaw = spec.get("yaw_enu_rad", 0.0)
    traj: Any
    if kind == "setpoint":
        traj = Setpoint(_vec(spec, "p_enu_m", where, (0.0, 0.0, 1.0)), _num(spec, "yaw_enu_rad", where, 0.0, -10, 10))
    elif kind == "jumps":
        pts = spec.get("points_enu_m")
        if not isinstance(pts, list) or not pts:
            raise _err(where, "points_enu_m", pts, "a non-empty list of [x, y, z]")
        points = tuple(_vec({"p": p}, "p", f"{where}.points_enu_m[{i}]") for i, p in enumerate(pts))
        yaws = yaw if isinstance(yaw, list) else [yaw] * len(points)
        if len(yaws) != len(points):
            raise _err(where, "yaw_enu_rad", yaw, f"one value or {len(points)} values")
        yaws_t = tuple(_num({"y": y}, "y", f"{where}.yaw_enu_rad[{i}]", None, -10, 10) for i, y in enumerate(yaws))
        traj = Jumps(points, _num(spec, "hold_s", where, 7.0, 0.0, 3600, open_lo=True), yaws_t)
    elif kind in ("circle", "helix"):
        climb_m = _num(spec, "climb_m", where, 0.0, -100, 100) if kind == "helix" else 0.0
        traj = Helix(_vec(spec, "center_enu_m", where, (0.0, 0.0, 1.0)), _num(spec, "radius_m", where, 1.0, 0, 100, True),
                     _num(spec, "period_s", where, 10.0, 0.0, 3600, True), climb_m,
                     _num(spec, "climb_s", where, 30.0, 0.0, 3600, True) if kind == "helix" else 1.0,
                     _num(spec, "yaw_enu_rad", where, 0.0, -10, 10))
    elif kind == "sequence":
        segs = spec.get("segments")
        if not isinstance(segs, list) or not segs:
            raise _err(where, "segments", segs, "a non-empty list of trajectories, each with duration_s")
        parts = []
        for i, seg in enumerate(segs):
            w = f"{where}.segments[{i}]"
            if not isinstance(seg, Mapping):
                raise ValueError(f"{w} = {seg!r}: must be a mapping with a 'type' and 'duration_s'")
            if seg.get("type") in ("sequence", None) or "takeoff_s" in seg:
                raise ValueError(f"{w}: type = {seg.get('type')!r}: a segment is one of "
                                 f"{sorted(set(_KEYS) - {'sequence'})}, without takeoff_s")
            d = _num(seg, "duration_s", w, None, 0.0, 3600, open_lo=True)
            parts.append((from_spec({k: v for k, v in seg.items() if k != "duration_s"}, start_enu_m, w), d))
        traj = Sequence(tuple(parts))
    else:
        traj = Clelia(_num(spec, "radius_m", where, 2.0, 0.0, 100, True), _num(spec, "c", where, 0.25, 0.0, 10, True),
                      _num(spec, "period_s", where, 20.0, 0.0, 3600, True),
                      _vec(spec, "origin_enu_m", where, (0.0, 0.0, 0.0)), _num(spec, "yaw_enu_rad", where, 0.0, -10, 10))
    takeoff = _num(spec, "takeoff_s", where, 0.0, 0.0, 600)
    if takeoff > 0:
        s = start_enu_m
        traj = Takeoff(traj, (float(s[0]), float(s[1]), float(s[2])), takeoff)
    return traj


# --------------------------------------------------------------------- the daemon's references
class TakeoffRamp:
    """The daemon's take-off: from ``p0_enu_m`` straight up by ``altitude_m`` (m, ENU z) in
    ``ramp_s`` seconds at constant speed, then held; heading ``yaw_enu_rad`` throughout.
    ``altitude_m = 0`` is a hold where the vehicle is (what ``hold`` and ``engage`` start from)."""

    def __init__(self, p0_enu_m: np.ndarray, yaw_enu_rad: float, altitude_m: float, ramp_s: float) -> None:
        self.p0, self.yaw, self.alt, self.ramp_s = np.asarray(p0_enu_m, float), yaw_enu_rad, altitude_m, ramp_s

    def reference(self, t_s: float) -> Reference:
        f = min(max(t_s / self.ramp_s, 0.0), 1.0)
        vz = self.alt / self.ramp_s if 0.0 <= t_s < self.ramp_s else 0.0
        return Reference(self.p0 + np.array([0.0, 0.0, self.alt * f]), np.array([0.0, 0.0, vz]), np.zeros(3), self.yaw)


class UploadedTrajectory:
    """A trajectory uploaded over the daemon's control socket (``upload``): built by
    :func:`from_spec` from ``spec`` starting at ``start_enu_m`` (where the vehicle is), ``spec``
    kept for the ``mission_start`` event. Not a mission file (that is `companion.missions.Mission`)."""

    def __init__(self, spec: dict, start_enu_m: np.ndarray) -> None:
        self.spec = spec
        self.traj = from_spec(spec, tuple(float(x) for x in start_enu_m), where="upload.trajectory")

    def reference(self, t_s: float) -> Reference:
        return self.traj.reference(t_s)
