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

from sitl_mock.world.disturbances import DjSpec, GustSpec, PayloadSpec, SloshSpec, WindSpec, attach
from sitl_mock.world.plant import Plant, PlantParams, make_plant
from sitl_mock.world.sensors import SensorModel, SensorSpec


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
