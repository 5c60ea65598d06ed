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

``d_j`` (Sec IV-B), wind, payloads and slosh are applied by the plant hooks of
``sitl_mock.world.disturbances``; ``sensor`` by ``sitl_mock.world.sensors.SensorModel``; ``camera``
by sitl_mock's VIO camera (this module only validates it).

All randomness (gust times, sensor noise) comes from ``numpy.random.default_rng(seed)`` streams
derived from the scenario seed, so a run is deterministic.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from companion.validate import FILE, REQUIRED, Choice, ConfigError, Num, Reader, Vec, default_of, find_file, read_file, sym
from sitl_mock.world.disturbances import DjSpec, GustSpec, PayloadSpec, SloshSpec, WindSpec, attach
from sitl_mock.world.plant import Plant, PlantParams, make_plant
from sitl_mock.world.sensors import SensorModel, SensorSpec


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
        if traj:  # checked now (the file and key named), built again by whoever flies it
            from companion.trajectory import from_spec  # noqa: PLC0415

            from_spec(traj, start_p, "trajectory", source)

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
