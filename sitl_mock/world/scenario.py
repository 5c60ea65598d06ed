"""Scenarios: YAML files (``configs/scenarios/``) declaring what happens to the plant.

One scenario file is read by both the offline simulator (``companion sim``) and ``sitl_mock``.
Every key is optional except ``name``; unknown keys are errors. Frames: world ENU, body FLU,
SI units (see ``sitl_mock.world.plant``). Example::

    name: hover_payload
    duration_s: 40
    seed: 1
    start_enu_m: [0, 0, 0]            # where the vehicle rests at t = 0 (z clamped to the ground)
    start_yaw_enu_rad: 0.0
    plant: {model: rigid, rotor_inertia_kg_m2: 1.2e-5}   # PlantParams overrides + model
    trajectory: {type: setpoint, p_enu_m: [0, 0, 1]}     # read by companion.trajectory
    disturbances:
      dj: {gain: 1.0}                 # Sec IV-B d_j on all six channels
      wind:                           # steady wind + gusts from one side (Sec V-C blower)
        mean_enu_m_s: [4, 0, 0]
        drag_n_s_m: 0.35              # force = drag * (v_wind - v)
        start_s: 10
        gusts: {amplitude_m_s: 3, duration_s: 1.5, mean_interval_s: 4}
    payloads:                         # off-centre point masses (Sec V-B, V-E)
      - {mass_fraction: 0.16, offset_flu_m: [0.05, 0, -0.12], attach_s: 15, release_s: 30}
    slosh:                            # spring-mass load (half-filled bottle, Sec V-B)
      - {mass_kg: 0.1, container_mass_kg: 0.1, offset_flu_m: [0, 0.05, -0.15],
         frequency_hz: 2.0, damping_ratio: 0.05, attach_s: 10, release_s: 40}
    sensor: {pos_noise_m: 0.002, vel_noise_m_s: 0.01, att_noise_rad: 0.002,
             rate_noise_rad_s: 0.005, latency_s: 0.005}
    camera:                           # faults sitl_mock's simulated VIO camera applies
      rate_hz: 200
      dropouts: [{start_s: 20, duration_s: 0.5}]
      relocalisations: [{t_s: 25, jump_m: [0.2, 0, 0], yaw_jump_rad: 0.05}]

``d_j`` (Sec IV-B): ``d = gain * (0.01 zdot + 0.25 xdot sin t + 0.1 ydot sin t)`` with the world
velocities, added as an acceleration to the three translational rows (m/s^2) and as an angular
acceleration to the three rotational rows (rad/s^2), as the paper applies it to ``j = 1..6``.

All randomness (gust times, sensor noise) comes from ``numpy.random.default_rng(seed)`` streams
derived from the scenario seed, so a run is deterministic.
"""

from __future__ import annotations

import bisect
import math
import pathlib
from collections import deque
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from companion.frames import quat_from_euler, quat_mul, quat_to_rot
from sitl_mock.world.plant import NO_WRENCH, Plant, PlantParams, PlantState, Wrench, make_plant

SCENARIO_DIR = pathlib.Path(__file__).resolve().parents[2] / "configs" / "scenarios"


class ScenarioError(ValueError):
    """A scenario is invalid; the message names the file, the key, the value and the range."""


# ------------------------------------------------------------------------------------ parsing
class _Reader:
    def __init__(self, data: Any, where: str, source: str):
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ScenarioError(f"{source}: {where} must be a mapping, got {type(data).__name__}")
        self.data, self.where, self.source, self.used = dict(data), where, source, set()

    def _key(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def err(self, key: str, value: Any, allowed: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {self._key(key)} = {value!r}: {allowed}")

    def raw(self, key: str, default: Any = None) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def num(self, key: str, default: float | None, lo: float = -math.inf, hi: float = math.inf,
            lo_open: bool = False) -> float:
        v = self.raw(key, default)
        if v is None:
            raise self.err(key, v, "required")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise self.err(key, v, f"must be a number in {'(' if lo_open else '['}{lo}, {hi}]")
        if v < lo or v > hi or (lo_open and v <= lo):
            raise self.err(key, v, f"allowed range {'(' if lo_open else '['}{lo}, {hi}]")
        return float(v)

    def opt_num(self, key: str, lo: float = -math.inf, hi: float = math.inf) -> float | None:
        return None if self.data.get(key) is None else self.num(key, None, lo, hi)

    def vec3(self, key: str, default=(0.0, 0.0, 0.0), bound: float = 1e6) -> tuple[float, float, float]:
        v = self.raw(key, default)
        if (not isinstance(v, (list, tuple)) or len(v) != 3
                or not all(isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a)
                           and abs(a) <= bound for a in v)):
            raise self.err(key, v, f"must be a list of three numbers in [-{bound}, {bound}]")
        return (float(v[0]), float(v[1]), float(v[2]))

    def sub(self, key: str) -> "_Reader":
        return _Reader(self.raw(key), self._key(key), self.source)

    def items(self, key: str) -> list["_Reader"]:
        v = self.raw(key, [])
        if v is None:
            v = []
        if not isinstance(v, list):
            raise self.err(key, v, "must be a list")
        return [_Reader(item, f"{self._key(key)}[{i}]", self.source) for i, item in enumerate(v)]

    def done(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise ScenarioError(f"{self.source}: unknown key {self._key(extra[0])!r} (known: {sorted(self.used)})")


def _window(r: _Reader, duration_s: float) -> tuple[float, float]:
    start = r.num("attach_s", 0.0, 0.0)
    release = r.opt_num("release_s", 0.0)
    stop = math.inf if release is None else release
    if stop <= start:
        raise r.err("release_s", release, f"must be after attach_s = {start}")
    return start, stop


# --------------------------------------------------------------------------------- data types
@dataclass(frozen=True)
class DjSpec:
    """Sec IV-B disturbance, scaled by ``gain``; ``channels`` are eq (13)'s j = 1..6."""

    gain: float = 1.0
    channels: tuple[int, ...] = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True)
class GustSpec:
    """1-cos gusts along the mean wind's direction (one side): peak ``amplitude_m_s`` (m/s),
    length ``duration_s``, starts drawn from an exponential law of mean ``mean_interval_s``."""

    amplitude_m_s: float
    duration_s: float
    mean_interval_s: float


@dataclass(frozen=True)
class WindSpec:
    """Steady wind ``mean_enu_m_s`` between ``start_s`` and ``stop_s``; force on the vehicle
    ``drag_n_s_m * (v_wind - v)`` (N, world)."""

    mean_enu_m_s: tuple[float, float, float]
    drag_n_s_m: float = 0.35
    start_s: float = 0.0
    stop_s: float = math.inf
    gusts: GustSpec | None = None


@dataclass(frozen=True)
class PayloadSpec:
    """Point mass hung off-centre at ``offset_flu_m`` between ``attach_s`` and ``release_s``."""

    name: str
    mass_kg: float
    offset_flu_m: tuple[float, float, float]
    attach_s: float
    release_s: float = math.inf


@dataclass(frozen=True)
class SloshSpec:
    """Container (``container_mass_kg``, rigid) plus a moving mass ``mass_kg`` on a 3-D spring
    (natural ``frequency_hz``, ``damping_ratio``) anchored at ``offset_flu_m``."""

    name: str
    mass_kg: float
    container_mass_kg: float
    offset_flu_m: tuple[float, float, float]
    frequency_hz: float
    damping_ratio: float
    attach_s: float
    release_s: float = math.inf


@dataclass(frozen=True)
class SensorSpec:
    """Gaussian noise (standard deviations) and a pure delay on the state the controller sees."""

    pos_noise_m: float = 0.0
    vel_noise_m_s: float = 0.0
    att_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    latency_s: float = 0.0


@dataclass(frozen=True)
class CameraDropout:
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class CameraRelocalisation:
    """At ``t_s`` the camera's world frame jumps (position ``jump_m`` in ENU, yaw) and its
    reset_counter increments."""

    t_s: float
    jump_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_jump_rad: float = 0.0


@dataclass(frozen=True)
class CameraSpec:
    """Faults of sitl_mock's VIO camera (this module only validates them)."""

    rate_hz: float = 200.0
    pos_noise_m: float = 0.0
    latency_s: float = 0.0
    dropouts: tuple[CameraDropout, ...] = ()
    relocalisations: tuple[CameraRelocalisation, ...] = ()

    def dropped(self, t_s: float) -> bool:
        """True while a dropout is active at time ``t_s``."""
        return any(d.start_s <= t_s < d.start_s + d.duration_s for d in self.dropouts)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. ``trajectory`` and ``controller`` are passed through to
    ``companion.trajectory.from_spec`` / ``sitl_mock.world.offline`` (which validate them)."""

    name: str
    description: str = ""
    duration_s: float = 20.0
    dt_s: float = 1e-3
    seed: int = 0
    start_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_yaw_enu_rad: float = 0.0
    model: str = "rigid"
    plant: PlantParams = field(default_factory=PlantParams)
    trajectory: Mapping[str, Any] = field(default_factory=dict)
    controller: Mapping[str, Any] = field(default_factory=dict)
    dj: DjSpec | None = None
    wind: WindSpec | None = None
    payloads: tuple[PayloadSpec, ...] = ()
    slosh: tuple[SloshSpec, ...] = ()
    sensor: SensorSpec = SensorSpec()
    camera: CameraSpec = CameraSpec()
    source: str = "<dict>"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "<dict>",
                  plant_overrides: Mapping[str, Any] | None = None) -> "Scenario":
        """``plant_overrides``: PlantParams values that replace the scenario's ``plant`` keys (an
        airframe from sitl_mock's config); payload ``mass_fraction``s are of the resulting mass."""
        if plant_overrides:
            if not isinstance(data, Mapping):
                raise ScenarioError(f"{source}: must be a mapping, got {type(data).__name__}")
            plant = data.get("plant") or {}
            if not isinstance(plant, Mapping):
                raise ScenarioError(f"{source}: plant must be a mapping, got {type(plant).__name__}")
            data = {**data, "plant": {**plant, **plant_overrides}}
        r = _Reader(data, "", source)
        name = r.raw("name")
        if not isinstance(name, str) or not name:
            raise r.err("name", name, "required, a non-empty string")
        description = str(r.raw("description", ""))
        duration = r.num("duration_s", 20.0, 0.0, 3600.0, lo_open=True)
        dt = r.num("dt_s", 1e-3, 0.0, 0.02, lo_open=True)
        seed = r.raw("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise r.err("seed", seed, "must be an integer >= 0")
        start_p = r.vec3("start_enu_m", bound=1e4)
        start_yaw = r.num("start_yaw_enu_rad", 0.0, -math.pi, math.pi)

        pr = r.sub("plant")
        model = pr.raw("model", "rigid")
        if model not in ("rigid", "eq13"):
            raise pr.err("model", model, "allowed values ['eq13', 'rigid']")
        known = {f.name for f in fields(PlantParams)}
        overrides = {}
        for key, value in pr.data.items():
            if key == "model":
                continue
            if key not in known:
                raise ScenarioError(f"{source}: unknown key 'plant.{key}' (known: {sorted(known)})")
            pr.used.add(key)
            overrides[key] = tuple(value) if isinstance(value, list) else value
        try:
            params = PlantParams(**overrides)
        except (TypeError, ValueError) as exc:
            raise ScenarioError(f"{source}: {exc}") from None
        pr.done()

        traj = r.raw("trajectory", {}) or {}
        ctrl = r.raw("controller", {}) or {}
        for key, value in (("trajectory", traj), ("controller", ctrl)):
            if not isinstance(value, Mapping):
                raise r.err(key, value, "must be a mapping")

        dr = r.sub("disturbances")
        dj = wind = None
        if dr.data.get("dj") is not None:
            jr = dr.sub("dj")
            ch = jr.raw("channels", [1, 2, 3, 4, 5, 6])
            if not isinstance(ch, list) or not ch or not all(isinstance(c, int) and 1 <= c <= 6 for c in ch):
                raise jr.err("channels", ch, "must be a non-empty list of integers in [1, 6]")
            dj = DjSpec(jr.num("gain", 1.0, 0.0, 100.0), tuple(sorted(set(ch))))
            jr.done()
        else:
            dr.used.add("dj")
        if dr.data.get("wind") is not None:
            wr = dr.sub("wind")
            gusts = None
            if wr.data.get("gusts") is not None:
                gr = wr.sub("gusts")
                gusts = GustSpec(gr.num("amplitude_m_s", None, 0.0, 60.0),
                                 gr.num("duration_s", 1.0, 0.0, 60.0, lo_open=True),
                                 gr.num("mean_interval_s", 5.0, 0.0, 3600.0, lo_open=True))
                gr.done()
            else:
                wr.used.add("gusts")
            mean = wr.vec3("mean_enu_m_s", bound=60.0)
            if gusts is not None and math.hypot(*mean) < 1e-9:
                raise wr.err("mean_enu_m_s", list(mean), "must be non-zero when gusts are given (it sets their side)")
            start = wr.num("start_s", 0.0, 0.0)
            stop = wr.opt_num("stop_s", start)
            wind = WindSpec(mean, wr.num("drag_n_s_m", 0.35, 0.0, 100.0), start,
                            math.inf if stop is None else stop, gusts)
            wr.done()
        else:
            dr.used.add("wind")
        dr.done()

        payloads = []
        for i, pr_ in enumerate(r.items("payloads")):
            start, stop = _window(pr_, duration)
            payloads.append(PayloadSpec(str(pr_.raw("name", f"payload{i}")), _mass(pr_, params),
                                        pr_.vec3("offset_flu_m", bound=2.0), start, stop))
            pr_.done()
        slosh = []
        for i, sr in enumerate(r.items("slosh")):
            start, stop = _window(sr, duration)
            slosh.append(SloshSpec(str(sr.raw("name", f"slosh{i}")), _mass(sr, params),
                                   sr.num("container_mass_kg", 0.0, 0.0, 50.0),
                                   sr.vec3("offset_flu_m", bound=2.0),
                                   sr.num("frequency_hz", 2.0, 0.0, 50.0, lo_open=True),
                                   sr.num("damping_ratio", 0.05, 0.0, 2.0), start, stop))
            sr.done()

        sn = r.sub("sensor")
        sensor = SensorSpec(sn.num("pos_noise_m", 0.0, 0.0, 10.0), sn.num("vel_noise_m_s", 0.0, 0.0, 10.0),
                            sn.num("att_noise_rad", 0.0, 0.0, 1.0), sn.num("rate_noise_rad_s", 0.0, 0.0, 10.0),
                            sn.num("latency_s", 0.0, 0.0, 1.0))
        sn.done()

        cr = r.sub("camera")
        drops = []
        for d in cr.items("dropouts"):
            drops.append(CameraDropout(d.num("start_s", None, 0.0), d.num("duration_s", None, 0.0, lo_open=True)))
            d.done()
        relocs = []
        for d in cr.items("relocalisations"):
            relocs.append(CameraRelocalisation(d.num("t_s", None, 0.0), d.vec3("jump_m", bound=1e3),
                                               d.num("yaw_jump_rad", 0.0, -math.pi, math.pi)))
            d.done()
        camera = CameraSpec(cr.num("rate_hz", 200.0, 0.0, 1000.0, lo_open=True), cr.num("pos_noise_m", 0.0, 0.0, 10.0),
                            cr.num("latency_s", 0.0, 0.0, 1.0), tuple(drops), tuple(relocs))
        cr.done()
        r.done()
        return cls(name, description, duration, dt, int(seed), start_p, start_yaw, model, params, dict(traj), dict(ctrl), dj, wind,
                   tuple(payloads), tuple(slosh), sensor, camera, source)

    # -------------------------------------------------------------------------- building
    def make_plant(self) -> Plant:
        """A plant of this scenario's model and parameters at rest at ``start_enu_m`` (on the
        ground if below it), its disturbances attached."""
        plant = make_plant(self.model, self.plant, p_enu_m=self.start_enu_m, yaw_enu_rad=self.start_yaw_enu_rad,
                           dt_s=self.dt_s)
        attach(self, plant)
        return plant

    def sensor_model(self) -> "SensorModel":
        return SensorModel(self.sensor, np.random.default_rng([self.seed, 2]))


def _mass(r: _Reader, params: PlantParams) -> float:
    has_frac, has_kg = r.data.get("mass_fraction") is not None, r.data.get("mass_kg") is not None
    if has_frac == has_kg:
        raise r.err("mass_kg", r.data.get("mass_kg"), "give exactly one of mass_kg or mass_fraction")
    if has_frac:
        r.used.add("mass_kg")
        return r.num("mass_fraction", None, 0.0, 2.0, lo_open=True) * params.mass_kg
    r.used.add("mass_fraction")
    return r.num("mass_kg", None, 0.0, 50.0, lo_open=True)


def load_scenario(path: str | pathlib.Path, plant_overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario YAML file. A bare name is looked up in configs/scenarios/.
    ``plant_overrides``: as :meth:`Scenario.from_dict`."""
    import yaml

    p = pathlib.Path(path)
    if not p.exists() and not p.suffix:
        p = SCENARIO_DIR / f"{p.name}.yaml"
    if not p.exists():
        raise ScenarioError(f"scenario file {str(path)!r} not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{p}: not valid YAML: {exc}") from None
    return Scenario.from_dict(data, str(p), plant_overrides)


# ------------------------------------------------------------------------- disturbance hooks
class DjDisturbance:
    """Sec IV-B: ``d_j = gain (0.01 zdot + 0.25 xdot sin t + 0.1 ydot sin t)``, j in channels."""

    def __init__(self, spec: DjSpec):
        self.spec = spec

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        v = state.v_enu_m_s
        d = self.spec.gain * (0.01 * v[2] + 0.25 * v[0] * math.sin(state.t_s) + 0.1 * v[1] * math.sin(state.t_s))
        c = self.spec.channels
        ch = [d if j in c else 0.0 for j in range(1, 7)]
        return Wrench(accel_enu_m_s2=(ch[0], ch[1], ch[2]), alpha_flu_rad_s2=(ch[3], ch[4], ch[5]))


class WindDisturbance:
    """Steady wind plus seeded 1-cos gusts along the mean direction (one side).

    Gust start times are drawn up to ``horizon_s`` at construction; ``horizon_s = inf`` (wind
    switched on at run time, no end known) draws them as time advances, the same sequence.
    """

    def __init__(self, spec: WindSpec, rng: np.random.Generator, horizon_s: float):
        self.spec = spec
        self.gust_starts: list[float] = []
        self._rng = rng
        self._t_drawn = spec.start_s
        self._lazy = not math.isfinite(horizon_s)
        if spec.gusts is not None and not self._lazy:
            self._draw_until(horizon_s)
        n = math.hypot(*spec.mean_enu_m_s)
        self.dir = tuple(a / n for a in spec.mean_enu_m_s) if n > 0 else (0.0, 0.0, 0.0)

    def _draw_until(self, t_s: float) -> None:
        while self._t_drawn < min(self.spec.stop_s, t_s):
            self._t_drawn += float(self._rng.exponential(self.spec.gusts.mean_interval_s))
            self.gust_starts.append(self._t_drawn)

    def wind_enu_m_s(self, t_s: float) -> tuple[float, float, float]:
        s = self.spec
        if not (s.start_s <= t_s < s.stop_s):
            return (0.0, 0.0, 0.0)
        g = 0.0
        if s.gusts is not None:
            if self._lazy:
                self._draw_until(t_s)
            dur = s.gusts.duration_s
            starts = self.gust_starts  # sorted: the gusts active at t_s start in (t_s - dur, t_s]
            for i in range(bisect.bisect_right(starts, t_s - dur), bisect.bisect_right(starts, t_s)):
                t0 = starts[i]
                if t0 <= t_s < t0 + dur:
                    g += 0.5 * s.gusts.amplitude_m_s * (1.0 - math.cos(2 * math.pi * (t_s - t0) / dur))
        return tuple(m + g * d for m, d in zip(s.mean_enu_m_s, self.dir))  # type: ignore[return-value]

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        w = self.wind_enu_m_s(state.t_s)
        v = state.v_enu_m_s
        k = self.spec.drag_n_s_m
        if w == (0.0, 0.0, 0.0) and k == 0.0:
            return NO_WRENCH
        return Wrench(force_enu_n=(k * (w[0] - v[0]), k * (w[1] - v[1]), k * (w[2] - v[2])))


class PayloadSchedule:
    """Attaches and releases one rigid payload on the plant at its scheduled times."""

    def __init__(self, spec: PayloadSpec, plant: Plant):
        self.spec, self.plant = spec, plant

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        s = self.spec
        active = s.attach_s <= state.t_s < s.release_s
        if active and s.name not in self.plant.payloads:
            self.plant.attach_payload(s.mass_kg, s.offset_flu_m, s.name)
        elif not active and s.name in self.plant.payloads:
            self.plant.release_payload(s.name)
        return NO_WRENCH


class SloshDisturbance:
    """A container (rigid payload) plus a mass on a damped 3-D spring anchored at the offset.

    The moving mass is integrated here (semi-implicit Euler at the plant step); its spring force
    acts on the vehicle at the anchor (world force + body torque ``r x R^T F``).
    """

    def __init__(self, spec: SloshSpec, plant: Plant):
        self.spec, self.plant = spec, plant
        w = 2 * math.pi * spec.frequency_hz
        self.k = spec.mass_kg * w * w
        self.c = 2 * spec.damping_ratio * spec.mass_kg * w
        self.x: np.ndarray | None = None
        self.v = np.zeros(3)

    def _anchor(self, state: PlantState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r = np.array(self.spec.offset_flu_m)
        R = quat_to_rot(state.q_enu_flu)
        return state.p_enu_m + R @ r, state.v_enu_m_s + R @ np.cross(state.omega_flu_rad_s, r), R

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        s = self.spec
        container = f"{s.name}.container"
        active = s.attach_s <= state.t_s < s.release_s
        if not active:
            if container in self.plant.payloads:
                self.plant.release_payload(container)
            self.x = None
            return Wrench()
        if s.container_mass_kg > 0 and container not in self.plant.payloads:
            self.plant.attach_payload(s.container_mass_kg, s.offset_flu_m, container)
        xa, va, R = self._anchor(state)
        g = self.plant.params.gravity_m_s2
        if self.x is None:  # hang at static equilibrium
            self.x = xa - np.array([0.0, 0.0, s.mass_kg * g / self.k])
            self.v = va.copy()
        f_on_mass = -self.k * (self.x - xa) - self.c * (self.v - va)
        self.v = self.v + dt_s * (f_on_mass / s.mass_kg - np.array([0.0, 0.0, g]))
        self.x = self.x + dt_s * self.v
        f = -f_on_mass  # on the vehicle, world
        tb = np.cross(np.array(s.offset_flu_m), R.T @ f)
        return Wrench(force_enu_n=tuple(f), torque_flu_nm=tuple(tb))


def attach(scenario: Scenario, plant: Plant) -> None:
    """Register the scenario's disturbance hooks on ``plant`` (payload schedules first)."""
    for p in scenario.payloads:
        plant.add_disturbance(PayloadSchedule(p, plant))
    for s in scenario.slosh:
        plant.add_disturbance(SloshDisturbance(s, plant))
    if scenario.dj is not None:
        plant.add_disturbance(DjDisturbance(scenario.dj))
    if scenario.wind is not None:
        plant.add_disturbance(WindDisturbance(scenario.wind, np.random.default_rng([scenario.seed, 1]),
                                              scenario.duration_s))


class SensorModel:
    """What the controller sees: the true state delayed by ``latency_s`` plus Gaussian noise.

    ``observe(state)`` must be called once per plant step (in time order); it returns the state
    of ``latency_s`` ago (the oldest one while the buffer fills) with noise added. Attitude noise
    is a small random rotation (body frame) of std ``att_noise_rad`` per axis.
    """

    def __init__(self, spec: SensorSpec, rng: np.random.Generator):
        self.spec, self.rng = spec, rng
        self._buf: deque[PlantState] = deque()
        self._quiet = spec == SensorSpec()

    def observe(self, state: PlantState) -> PlantState:
        s = self.spec
        if self._quiet:
            return state
        self._buf.append(state)
        while len(self._buf) > 1 and self._buf[1].t_s <= state.t_s - s.latency_s + 1e-12:
            self._buf.popleft()
        old = self._buf[0]
        n = self.rng.standard_normal(12)
        q = old.q_enu_flu
        if s.att_noise_rad > 0:
            dq = quat_from_euler(*(n[6:9] * s.att_noise_rad))
            q = quat_mul(q, dq)
        return PlantState(old.p_enu_m + s.pos_noise_m * n[0:3], old.v_enu_m_s + s.vel_noise_m_s * n[3:6], q,
                          old.omega_flu_rad_s + s.rate_noise_rad_s * n[9:12], state.t_s)
