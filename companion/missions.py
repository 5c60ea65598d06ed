"""Mission files (``configs/missions/*.yaml``): take-off, legs of reference trajectory, landing.

A mission is what `companion fly` flies and what a mission script builds in code::

    name: circle
    description: Sec V-D, a circle of radius 0.9 m at 1 m.
    takeoff: {ramp_s: 4.0, settle_s: 3.0}
    legs:
      - name: circle
        duration_s: 30
        trajectory: {type: circle, center_enu_m: [0, 0, 1], radius_m: 0.9, period_s: 10}
    limits: {max_error_m: 0.5, max_altitude_m: 4.0, max_speed_m_s: 2.0, max_step_m: 1.0}

Positions are ENU metres (x east, y north, z up) relative to the local origin of the vehicle's
estimate, the controller's frame (``companion.frames``). Each leg's ``trajectory`` is a
reference spec of ``companion.trajectory.from_spec`` (types ``setpoint``, ``jumps``,
``circle``, ``helix``, ``clelia``); it is uploaded to the daemon as it stands, and the daemon
starts it (t = 0) when it receives it. A leg without ``yaw_enu_rad`` gets the mission's
``yaw_enu_rad`` (default pi/2, north: the heading the vehicle has when the VO starts, so the
vehicle keeps its heading). ``duration_s`` is how long the leg is flown; a
``jumps`` leg may leave it out (its length is ``len(points_enu_m) * hold_s``).

Take-off: the daemon flies it with Neural-FxSMC from rest, along a reference that ramps in
``ramp_s`` seconds (quintic, ``takeoff_s`` of ``companion.trajectory``) from where the vehicle
stands to the first point of the first leg, then holds there for ``settle_s``. Landing is
requested from the daemon at the end.

Between legs the reference steps from the end of one leg to the start of the next; a step (or
a jump inside a ``jumps`` leg) larger than ``limits.max_step_m`` is refused.

``limits`` are checked twice: before flight, on the reference (sampled), and during flight,
where a position error above ``max_error_m`` for longer than ``error_grace_s`` aborts the
mission (the daemon is told to abort, which lands).

Every error names the file, the key path (``legs[1].trajectory.radius_m``), the value and
what is allowed.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from companion import trajectory
from companion.validate import FILE, ConfigError, Num, Reader, read_file, setting

#: The heading every leg flies unless it says otherwise: north (pi/2 from east), which is where
#: the vehicle faces when the VO starts (the daemon reads the VIO world's x-forward as north,
#: docs/daemon.md), so a mission does not turn the vehicle unless asked.
DEFAULT_YAW_ENU_RAD = math.pi / 2


#: A mission that cannot be flown: the one ``ConfigError`` (file, key, value, rule), by its old name.
MissionError = ConfigError

_RAMP = Num(0.5, 60.0, unit="s")
_DURATION = Num(0.0, 3600.0, lo_open=True, unit="s")


@dataclass(frozen=True)
class Takeoff:
    ramp_s: float = setting(_RAMP, 4.0)
    settle_s: float = setting(Num(0.0, 60.0, unit="s"), 3.0)


@dataclass(frozen=True)
class Leg:
    """One reference trajectory flown for ``duration_s`` (``trajectory`` is its spec)."""

    name: str
    duration_s: float
    trajectory: Mapping[str, Any]


@dataclass(frozen=True)
class Limits:
    max_error_m: float = setting(Num(0.0, 10.0, lo_open=True, unit="m"), 0.5)
    error_grace_s: float = setting(Num(0.0, 30.0, unit="s"), 1.0)
    max_altitude_m: float = setting(Num(0.3, 100.0, unit="m"), 4.0)
    max_horizontal_m: float = setting(Num(0.1, 1000.0, unit="m"), 5.0)
    max_speed_m_s: float = setting(Num(0.0, 20.0, lo_open=True, unit="m/s"), 2.5)
    max_step_m: float = setting(Num(0.0, 100.0, unit="m"), 1.0)


@dataclass(frozen=True)
class Mission:
    name: str
    description: str
    takeoff: Takeoff
    legs: tuple[Leg, ...]
    limits: Limits = field(default_factory=Limits)
    source: str = "<mission>"

    @property
    def duration_s(self) -> float:
        """Take-off plus all legs (seconds), without the landing."""
        return self.takeoff.ramp_s + self.takeoff.settle_s + sum(leg.duration_s for leg in self.legs)

    def takeoff_spec(self) -> dict:
        """The take-off reference: the first leg's first point, reached along a ramp."""
        first = reference_fn(self.legs[0].trajectory).reference(0.0)
        return {
            "type": "setpoint",
            "p_enu_m": [float(v) for v in first.p_enu_m],
            "yaw_enu_rad": float(first.yaw_enu_rad),
            "takeoff_s": self.takeoff.ramp_s,
        }


def _leg(r: Reader, index: int, yaw_enu_rad: float) -> Leg:
    where = r.path("trajectory")
    spec = r.raw("trajectory", None)
    if isinstance(spec, Mapping) and "yaw_enu_rad" not in spec:
        spec = {**spec, "yaw_enu_rad": yaw_enu_rad}
    traj = trajectory.from_spec(spec, where=where, source=r.source)
    if "takeoff_s" in spec:
        raise ConfigError(f"{where}.takeoff_s", spec["takeoff_s"], source=r.source,
                          text=f"{where}.takeoff_s: not allowed in a mission leg (the mission's takeoff ramps)")
    duration = r.raw("duration_s", None)
    if duration is None and spec.get("type") == "jumps":
        duration = traj.duration_s
    if duration is None:
        raise ConfigError(r.path("duration_s"), None, source=r.source,
                          text=f"{r.path('duration_s')} is required for a {spec.get('type')!r} leg (seconds, > 0)")
    duration = r.check("duration_s", _DURATION, duration)
    name = r.raw("name", f"{spec.get('type')}-{index}")
    if not isinstance(name, str) or not name:
        raise r.fail("name", name, "must be a non-empty string")
    r.done()
    return Leg(name=name, duration_s=duration, trajectory=dict(spec))


def mission_from_dict(data: Any, source: str = "<mission>") -> Mission:
    """Validate a mission mapping (see the module docstring) and build the `Mission`."""
    r = Reader(data, source, "", FILE)
    name = r.raw("name", None)
    if not isinstance(name, str) or not name:
        raise r.fail("name", name, "required, a non-empty string")
    description = str(r.raw("description", ""))
    takeoff = r.sub("takeoff").read(Takeoff)
    legs_raw = r.raw("legs", None)
    if not isinstance(legs_raw, list) or not legs_raw:
        raise r.fail("legs", legs_raw, "required, a non-empty list of legs (each: name, duration_s, trajectory)")
    yaw = r.get("yaw_enu_rad", Num(-math.pi, math.pi, unit="rad"), DEFAULT_YAW_ENU_RAD)
    legs = tuple(_leg(leg, i, yaw) for i, leg in enumerate(r.items("legs")))
    limits = r.sub("limits").read(Limits)
    r.done()
    mission = Mission(name=name, description=description, takeoff=takeoff, legs=legs, limits=limits, source=source)
    check_references(mission)
    return mission


def load_mission(path: str | pathlib.Path) -> Mission:
    """Read and validate a mission file; errors name the file and the key."""
    return read_file(path, mission_from_dict)


def reference_fn(spec: Mapping[str, Any]) -> trajectory.Trajectory:
    """The trajectory of a (validated) spec: ``.reference(t_s) -> Reference``, ENU."""
    return trajectory.from_spec(dict(spec))


def sample_leg(leg: Leg, dt_s: float = 0.02) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (s), reference positions (N x 3, m ENU) and velocities (N x 3, m/s) of a leg."""
    traj = reference_fn(leg.trajectory)
    t = np.arange(0.0, leg.duration_s + 1e-9, dt_s)
    refs = [traj.reference(float(ti)) for ti in t]
    return t, np.array([r.p_enu_m for r in refs], dtype=float), np.array([r.v_enu_m_s for r in refs], dtype=float)


def check_references(mission: Mission) -> None:
    """Each leg's reference, sampled, stays inside ``limits``: altitude, distance, speed, steps."""
    lim = mission.limits
    previous_end = None
    for i, leg in enumerate(mission.legs):
        where = f"legs[{i}] ({leg.name})"

        def error(text: str) -> ConfigError:
            return ConfigError(f"legs[{i}]", leg.name, source=mission.source, text=f"{where}: {text}")

        _t, p, v = sample_leg(leg)
        z_max, z_min = float(p[:, 2].max()), float(p[:, 2].min())
        if z_max > lim.max_altitude_m:
            raise error(f"the reference climbs to z = {z_max:.2f} m, above limits.max_altitude_m = {lim.max_altitude_m}")
        if z_min < 0.2:
            raise error(f"the reference goes down to z = {z_min:.2f} m; legs stay >= 0.2 m (landing is separate)")
        r_max = float(np.hypot(p[:, 0], p[:, 1]).max())
        if r_max > lim.max_horizontal_m:
            raise error(f"the reference goes {r_max:.2f} m from the origin, beyond limits.max_horizontal_m = {lim.max_horizontal_m}")
        speed = float(np.linalg.norm(v, axis=1).max())
        if speed > lim.max_speed_m_s:
            raise error(f"the reference moves at {speed:.2f} m/s, above limits.max_speed_m_s = {lim.max_speed_m_s}")
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        if previous_end is not None:
            steps = np.append(steps, np.linalg.norm(p[0] - previous_end))
        if steps.size and float(steps.max()) > lim.max_step_m:
            raise error(f"the reference steps {steps.max():.2f} m at once (from the previous leg or inside a jump), "
                               f"above limits.max_step_m = {lim.max_step_m}")
        previous_end = p[-1]
