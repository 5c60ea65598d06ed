"""Reference trajectories: ``reference(t_s) -> Reference`` (ENU world, z up, SI units).

Every trajectory is a small frozen object with ``reference(t_s)`` returning
:class:`companion.control.cascade.Reference` (position m, velocity m/s, acceleration m/s^2,
``yaw_enu_rad`` from east, counter-clockwise) and ``duration_s`` (its natural length; after it the
reference holds still where that applies). Build one from a mission/scenario mapping with
:func:`from_spec`; unknown keys and bad values raise ``companion.validate.ConfigError`` (a
ValueError) naming the file (``source``), key, value and range.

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
from typing import Any, Mapping, Protocol
from typing import Sequence as Seq  # `Sequence` is the trajectory type below

import numpy as np

from companion.control.cascade import Reference
from companion.validate import FILE, REQUIRED, Choice, ConfigError, Num, Reader, Vec, sym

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
_YAW = Num(-10, 10, unit="rad")
_POS = Vec(sym(1e4, unit="m"))
_LENGTH = Num(0, 100, lo_open=True, unit="m")
_TIME = Num(0.0, 3600, lo_open=True, unit="s")

#: Each type's keys: (spec, default), declared once (``points_enu_m`` and ``segments`` are lists,
#: read below; ``type`` and ``takeoff_s`` are common to all types).
_KEYS: dict[str, dict[str, tuple[Any, Any]]] = {
    "setpoint": {"p_enu_m": (_POS, (0.0, 0.0, 1.0)), "yaw_enu_rad": (_YAW, 0.0)},
    "jumps": {"points_enu_m": (_POS, REQUIRED), "hold_s": (_TIME, 7.0), "yaw_enu_rad": (_YAW, 0.0)},
    "circle": {"center_enu_m": (_POS, (0.0, 0.0, 1.0)), "radius_m": (_LENGTH, 1.0), "period_s": (_TIME, 10.0),
               "yaw_enu_rad": (_YAW, 0.0)},
    "helix": {"center_enu_m": (_POS, (0.0, 0.0, 1.0)), "radius_m": (_LENGTH, 1.0), "period_s": (_TIME, 10.0),
              "climb_m": (sym(100), 0.0), "climb_s": (_TIME, 30.0), "yaw_enu_rad": (_YAW, 0.0)},
    "clelia": {"radius_m": (_LENGTH, 2.0), "c": (Num(0.0, 10, lo_open=True), 0.25), "period_s": (_TIME, 20.0),
               "origin_enu_m": (_POS, (0.0, 0.0, 0.0)), "yaw_enu_rad": (_YAW, 0.0)},
    "sequence": {"segments": (None, REQUIRED)},
}
_COMMON = {"type", "takeoff_s"}
_TAKEOFF_S = Num(0.0, 600, unit="s")


def from_spec(spec: Mapping[str, Any], start_enu_m: Seq[float] = (0.0, 0.0, 0.0),
              where: str = "trajectory", source: str | None = None) -> Trajectory:
    """Build a trajectory from a mapping (scenario/mission YAML). ``start_enu_m``: where the
    vehicle starts (the take-off ramp begins there). Errors are ``companion.validate.ConfigError``
    (a ValueError) naming ``source`` (the file), the key under ``where``, the value and the range."""
    if not isinstance(spec, Mapping):
        raise ConfigError(where, spec, source=source, rule="must be a mapping with a 'type'")
    r = Reader(spec, source, where, FILE)
    kind = r.get("type", Choice(tuple(sorted(_KEYS))), "setpoint")
    extra = sorted(set(spec) - set(_KEYS[kind]) - _COMMON)
    if extra:
        known = sorted(set(_KEYS[kind]) | _COMMON)
        raise ConfigError(r.path(extra[0]), spec[extra[0]], source=source,
                          text=f"{where}: unknown key {extra[0]!r} for type {kind!r} (known: {known})")
    v = {k: r.get(k, sp, d) for k, (sp, d) in _KEYS[kind].items() if k not in ("points_enu_m", "segments", "yaw_enu_rad")}
    yaw = r.get("yaw_enu_rad", _YAW, 0.0) if kind not in ("jumps", "sequence") else None
    traj: Any
    if kind == "setpoint":
        traj = Setpoint(v["p_enu_m"], yaw)
    elif kind == "jumps":
        pts = r.raw("points_enu_m", None)
        if not isinstance(pts, list) or not pts:
            raise r.fail("points_enu_m", pts, "must be a non-empty list of [x, y, z]")
        points = tuple(r.check(f"points_enu_m[{i}]", _POS, p) for i, p in enumerate(pts))
        yaws = r.raw("yaw_enu_rad", 0.0)
        yaws = yaws if isinstance(yaws, list) else [yaws] * len(points)
        if len(yaws) != len(points):
            raise r.fail("yaw_enu_rad", r.data["yaw_enu_rad"], f"one value or {len(points)} values")
        traj = Jumps(points, v["hold_s"], tuple(r.check(f"yaw_enu_rad[{i}]", _YAW, y) for i, y in enumerate(yaws)))
    elif kind in ("circle", "helix"):
        traj = Helix(v["center_enu_m"], v["radius_m"], v["period_s"], v.get("climb_m", 0.0), v.get("climb_s", 1.0), yaw)
    elif kind == "sequence":
        traj = Sequence(tuple(_segment(item, start_enu_m, source) for item in _segments(r)))
    else:
        traj = Clelia(v["radius_m"], v["c"], v["period_s"], v["origin_enu_m"], yaw)
    takeoff = r.get("takeoff_s", _TAKEOFF_S, 0.0)
    if takeoff > 0:
        s = start_enu_m
        traj = Takeoff(traj, (float(s[0]), float(s[1]), float(s[2])), takeoff)
    return traj


def _segments(r: Reader) -> list[Reader]:
    segs = r.raw("segments", None)
    if not isinstance(segs, list) or not segs:
        raise r.fail("segments", segs, "must be a non-empty list of trajectories, each with duration_s")
    for i, seg in enumerate(segs):
        if not isinstance(seg, Mapping):
            raise ConfigError(f"{r.path('segments')}[{i}]", seg, source=r.source,
                              rule="must be a mapping with a 'type' and 'duration_s'")
    return r.items("segments")


def _segment(sr: Reader, start_enu_m: Seq[float], source: str | None) -> tuple[Any, float]:
    seg = sr.data
    if seg.get("type") in ("sequence", None) or "takeoff_s" in seg:
        raise ConfigError(sr.where, seg, source=source,
                          text=f"{sr.where}: type = {seg.get('type')!r}: a segment is one of "
                               f"{sorted(set(_KEYS) - {'sequence'})}, without takeoff_s")
    d = sr.get("duration_s", _TIME)
    return from_spec({k: v for k, v in seg.items() if k != "duration_s"}, start_enu_m, sr.where, source), d


# --------------------------------------------------------------------- the daemon's references
class TakeoffRamp:
    """The daemon's take-off: from ``p0_enu_m`` straight up by ``altitude_m`` (m, ENU z) in
    ``ramp_s`` seconds at constant speed, then held; heading ``yaw_enu_rad`` throughout.
    ``altitude_m = 0`` is a hold where the vehicle is (what ``hold`` and ``engage`` start from)."""

    def __init__(self, p0_enu_m: np.ndarray, yaw_enu_rad: float, altitude_m: float, ramp_s: float) -> None:
        self.p0, self.yaw, self.alt, self.ramp_s = np.asarray(p0_enu_m, float), yaw_enu_rad, altitude_m, ramp_s
        # the reference is constant once the ramp is over, and throughout a hold (altitude 0): built
        # once by the formula below (the same values, bit for bit), its arrays read-only since the
        # loop shares them with every record (issue 14: ~8 us a step saved)
        self._hold = altitude_m == 0.0 and math.copysign(1.0, altitude_m) > 0  # (-0.0 would give vz -0.0 on the ramp)
        self._top = self._ramp(ramp_s) if math.isfinite(ramp_s) and ramp_s > 0 else None
        for a in (self._top.p_enu_m, self._top.v_enu_m_s, self._top.a_enu_m_s2) if self._top is not None else ():
            a.flags.writeable = False

    def reference(self, t_s: float) -> Reference:
        if self._top is not None and (t_s >= self.ramp_s or (self._hold and t_s >= 0.0)):
            return self._top
        return self._ramp(t_s)

    def _ramp(self, t_s: float) -> Reference:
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
