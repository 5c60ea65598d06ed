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
from companion.validate import FILE, REQUIRED, Choice, ConfigError, Num, Reader, Vec, default_of, find_file, read_file, sym
from sitl_mock.world.plant import NO_WRENCH, Plant, PlantParams, PlantState, Wrench, make_plant

SCENARIO_DIR = pathlib.Path(__file__).resolve().parents[2] / "configs" / "scenarios"


#: An invalid scenario: the one ``ConfigError`` (file, key, value, range), by its old name.
ScenarioError = ConfigError


# ------------------------------------------------------------------------------------ parsing
#: The ranges of the scenario's keys, declared once (the defaults are the dataclasses' own).
_TIME = Num(0.0, None, unit="s")
_AFTER_START = Num(0.0, None, lo_open=True, unit="s")
_OFFSET = Vec(sym(2.0, unit="m"))
_MASS_KG = Num(0.0, 50.0, lo_open=True, unit="kg")
_SENSOR = {"pos_noise_m": Num(0.0, 10.0), "vel_noise_m_s": Num(0.0, 10.0), "att_noise_rad": Num(0.0, 1.0),
           "rate_noise_rad_s": Num(0.0, 10.0), "latency_s": Num(0.0, 1.0)}
_CAMERA = {"rate_hz": Num(0.0, 1000.0, lo_open=True), "pos_noise_m": Num(0.0, 10.0), "latency_s": Num(0.0, 1.0)}
_GUST = {"amplitude_m_s": (Num(0.0, 60.0), REQUIRED), "duration_s": (Num(0.0, 60.0, lo_open=True), 1.0),
         "mean_interval_s": (Num(0.0, 3600.0, lo_open=True), 5.0)}
_SLOSH = {"container_mass_kg": (Num(0.0, 50.0), 0.0), "frequency_hz": (Num(0.0, 50.0, lo_open=True), 2.0),
          "damping_ratio": (Num(0.0, 2.0), 0.05)}


def _window(r: Reader, duration_s: float) -> tuple[float, float]:
    start = r.get("attach_s", _TIME, 0.0)
    release = r.opt("release_s", _TIME)
    stop = math.inf if release is None else release
    if stop <= start:
        raise r.fail("release_s", release, f"must be after attach_s = {start}")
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
            plant = Reader(data, source, "", FILE).raw("plant", None) or {}
            data = {**data, "plant": {**Reader(plant, source, "plant", FILE).data, **plant_overrides}}
        r = Reader(data, source, "", FILE)
        d = lambda name, c=cls: default_of(c, name)  # noqa: E731
        name = r.raw("name", None)
        if not isinstance(name, str) or not name:
            raise r.fail("name", name, "required, a non-empty string")
        description = str(r.raw("description", ""))
        duration = r.get("duration_s", Num(0.0, 3600.0, lo_open=True), d("duration_s"))
        dt = r.get("dt_s", Num(0.0, 0.02, lo_open=True), d("dt_s"))
        seed = r.get("seed", Num(0, None, integer=True), d("seed"))
        start_p = r.get("start_enu_m", Vec(sym(1e4)), d("start_enu_m"))
        start_yaw = r.get("start_yaw_enu_rad", Num(-math.pi, math.pi), d("start_yaw_enu_rad"))

        pr = r.sub("plant")
        model = pr.get("model", Choice(("eq13", "rigid")), d("model"))
        known = {f.name for f in fields(PlantParams)}
        overrides = {}
        for key, value in pr.data.items():
            if key in known:
                pr.used.add(key)
                overrides[key] = tuple(value) if isinstance(value, list) else value
        pr.done()
        try:
            params = PlantParams(**overrides)
        except (TypeError, ValueError) as exc:
            raise ConfigError("plant", dict(pr.data), source=source, text=str(exc)) from None

        traj = r.raw("trajectory", None) or {}
        ctrl = r.raw("controller", None) or {}
        for key, value in (("trajectory", traj), ("controller", ctrl)):
            if not isinstance(value, Mapping):
                raise r.fail(key, value, "must be a mapping")

        dr = r.sub("disturbances")
        dj = wind = None
        if dr.has("dj"):
            jr = dr.sub("dj")
            ch = jr.raw("channels", list(default_of(DjSpec, "channels")))
            if not isinstance(ch, list) or not ch or not all(isinstance(c, int) and 1 <= c <= 6 for c in ch):
                raise jr.fail("channels", ch, "must be a non-empty list of integers in [1, 6]")
            dj = DjSpec(jr.get("gain", Num(0.0, 100.0), default_of(DjSpec, "gain")), tuple(sorted(set(ch))))
        dr.raw("dj", None)
        if dr.has("wind"):
            wr = dr.sub("wind")
            gusts = None
            if wr.has("gusts"):
                gr = wr.sub("gusts")
                gusts = GustSpec(**{k: gr.get(k, spec, default) for k, (spec, default) in _GUST.items()})
            wr.raw("gusts", None)
            mean = wr.get("mean_enu_m_s", Vec(sym(60.0)), (0.0, 0.0, 0.0))
            if gusts is not None and math.hypot(*mean) < 1e-9:
                raise wr.fail("mean_enu_m_s", list(mean), "must be non-zero when gusts are given (it sets their side)")
            start = wr.get("start_s", _TIME, default_of(WindSpec, "start_s"))
            stop = wr.opt("stop_s", Num(start, None))
            wind = WindSpec(mean, wr.get("drag_n_s_m", Num(0.0, 100.0), default_of(WindSpec, "drag_n_s_m")), start,
                            math.inf if stop is None else stop, gusts)
        dr.raw("wind", None)

        payloads = []
        for i, pr_ in enumerate(r.items("payloads")):
            start, stop = _window(pr_, duration)
            payloads.append(PayloadSpec(str(pr_.raw("name", f"payload{i}")), _mass(pr_, params),
                                        pr_.get("offset_flu_m", _OFFSET, (0.0, 0.0, 0.0)), start, stop))
            pr_.done()
        slosh = []
        for i, sr in enumerate(r.items("slosh")):
            start, stop = _window(sr, duration)
            name_i, mass = str(sr.raw("name", f"slosh{i}")), _mass(sr, params)
            v = {k: sr.get(k, spec, default) for k, (spec, default) in _SLOSH.items()}
            slosh.append(SloshSpec(name_i, mass, v["container_mass_kg"], sr.get("offset_flu_m", _OFFSET, (0.0, 0.0, 0.0)),
                                   v["frequency_hz"], v["damping_ratio"], start, stop))
            sr.done()

        sn = r.sub("sensor")
        sensor = SensorSpec(**{k: sn.get(k, spec, default_of(SensorSpec, k)) for k, spec in _SENSOR.items()})

        cr = r.sub("camera")
        drops = []
        for dd in cr.items("dropouts"):
            drops.append(CameraDropout(dd.get("start_s", _TIME), dd.get("duration_s", _AFTER_START)))
            dd.done()
        relocs = []
        for dd in cr.items("relocalisations"):
            relocs.append(CameraRelocalisation(dd.get("t_s", _TIME),
                                               dd.get("jump_m", Vec(sym(1e3)), default_of(CameraRelocalisation, "jump_m")),
                                               dd.get("yaw_jump_rad", Num(-math.pi, math.pi),
                                                      default_of(CameraRelocalisation, "yaw_jump_rad"))))
            dd.done()
        camera = CameraSpec(**{k: cr.get(k, spec, default_of(CameraSpec, k)) for k, spec in _CAMERA.items()},
                            dropouts=tuple(drops), relocalisations=tuple(relocs))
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


def _mass(r: Reader, params: PlantParams) -> float:
    has_frac, has_kg = r.has("mass_fraction"), r.has("mass_kg")
    if has_frac == has_kg:
        raise r.fail("mass_kg", r.data.get("mass_kg"), "give exactly one of mass_kg or mass_fraction")
    r.used.update(("mass_kg", "mass_fraction"))
    if has_frac:
        return r.get("mass_fraction", Num(0.0, 2.0, lo_open=True)) * params.mass_kg
    return r.get("mass_kg", _MASS_KG)


def load_scenario(path: str | pathlib.Path, plant_overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read and validate a scenario YAML file. A bare name is looked up in configs/scenarios/.
    ``plant_overrides``: as :meth:`Scenario.from_dict`."""
    return read_file(find_file(path, SCENARIO_DIR, "scenario"),
                     lambda data, source: Scenario.from_dict(data, source, plant_overrides))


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
