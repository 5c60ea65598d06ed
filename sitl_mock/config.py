"""Configuration of the mock (YAML, configs/mock/*.yaml) -> frozen dataclasses.

Every error names the file, the key, the value and what is allowed. CLI flags override the file.
Layout (all keys optional; defaults are PX4 SITL's)::

    position_source: gps          # gps (PX4 SITL's default) | vision (GPS off, EKF2_EV_CTRL)
    attitude_controller: px4      # px4 (attitude P + rate PID) | neural_fxsmc (eq 20-22)
    controller_config: configs/sim.yaml   # for neural_fxsmc
    host: 127.0.0.1
    links:
      api: {listen_port: 14580, remote_port: 14540, mode: onboard}
      gcs: {listen_port: 18570, remote_port: 14550, mode: normal}
    home: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
    mag: {declination_deg: 0.0}     # true local declination (the EKF uses EKF2_MAG_DECL without GPS)
    physics: {rate_hz: 1000, inner_hz: 250, position_hz: 50, commander_hz: 50, tick_s: 0.005,
              max_behind_s: 0.25}
    camera: {enabled: true, port: 14660, rate_hz: 200, latency_s: 0.005, pos_noise_m: 0.002,
             att_noise_rad: 0.002, vel_noise_m_s: 0.01, dropout_prob: 0.0, reset_every_s: 0,
             mount_rpy_deg: [0, 0, 0], t_body_cam_m: [0, 0, 0],
             odometry_port: 0,          # >0: also send MAVLink ODOMETRY there
             clock: own, clock_offset_s: 0, clock_drift_ppm: 20, clock_jitter_us: 100,
             frame_yaw_deg: 30, odometry_rate_hz: 0, odometry_on_api: false, timesync: true}
    control_port: 14670             # JSON-over-UDP control endpoint (0: off)
    truth: {path: "", rate_hz: 100}   # ground-truth MCAP ("" : no file)
    params: {COM_OBL_RC_ACT: 4, ...}  # PX4 parameter overrides
    airframe:                       # the vehicle: PlantParams overrides on top of the scenario's plant
      name: light_quad              # (free text, for logs); every other key is a PlantParams field
      mass_kg: 1.35
      max_thrust_n: 27.0
      thrust_model_factor: 0.6
      motor_tau_s: 0.055
      inertia_kg_m2: [0.0075, 0.0085, 0.014]
    seed: 0

``airframe`` keys and ranges are in :data:`AIRFRAME_RANGES`; the airframe must hover at a
normalised thrust in [0.1, 0.8] (PX4's MPC_THR_HOVER range). Without an ``airframe`` section the
plant is the scenario's (the paper's Sec IV vehicle by default).
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import yaml

CONFIG_DIR = pathlib.Path(__file__).resolve().parent.parent / "configs" / "mock"


#: ``airframe:`` keys (PlantParams fields) and their allowed ranges: scalars (lo, hi) or, for
#: the per-axis tuples, (lo, hi) for each of three numbers.
AIRFRAME_RANGES: dict[str, tuple[float, float]] = {
    "mass_kg": (0.1, 50.0),
    "inertia_kg_m2": (1e-5, 10.0),
    "rotor_inertia_kg_m2": (0.0, 0.1),
    "max_thrust_n": (0.5, 2000.0),
    "max_torque_nm": (1e-3, 100.0),
    "thrust_model_factor": (0.0, 1.0),
    "motor_tau_s": (0.0, 0.5),
    "arm_length_m": (0.02, 2.0),
    "drag_to_thrust_m": (1e-3, 0.2),
    "rotor_speed_max_rad_s": (10.0, 1e5),
    "drag_xyz_n_s_m": (0.0, 100.0),
    "drag_pqr_nm_s_rad": (0.0, 10.0),
}
_AIRFRAME_VECTORS = {"inertia_kg_m2", "drag_xyz_n_s_m", "drag_pqr_nm_s_rad"}
#: The airframe's hover thrust (normalised) must lie in PX4's MPC_THR_HOVER range.
HOVER_THRUST_RANGE = (0.1, 0.8)


class ConfigError(ValueError):
    """Invalid mock configuration; the message names the key, the value and the allowed range."""


@dataclass(frozen=True)
class MavlinkInstanceConfig:
    name: str
    listen_port: int
    remote_port: int
    mode: str  # onboard | normal


@dataclass(frozen=True)
class CameraConfig:
    enabled: bool = True
    port: int = 14660
    rate_hz: float = 200.0
    latency_s: float = 0.005
    pos_noise_m: float = 0.002
    att_noise_rad: float = 0.002
    vel_noise_m_s: float = 0.01
    dropout_prob: float = 0.0
    reset_every_s: float = 0.0
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    t_body_cam_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    odometry_port: int = 0
    # the VIO as separate hardware (issue 10): its own clock, its own world heading
    clock: str = "own"  # own (since the mock's boot + offset, drifting, jittered) | monotonic (this machine's)
    clock_offset_s: float = 0.0
    clock_drift_ppm: float = 20.0
    clock_jitter_us: float = 100.0
    frame_yaw_deg: float = 30.0  # VIO world x axis relative to the camera's heading at start (CCW)
    odometry_rate_hz: float = 0.0  # ODOMETRY decimation (0: every sample)
    odometry_on_api: bool = False  # also send ODOMETRY from compid 197 on the API (vehicle) link
    timesync: bool = True  # the VIO component answers TIMESYNC on its own odometry port


@dataclass(frozen=True)
class MockConfig:
    position_source: str = "gps"
    attitude_controller: str = "px4"
    controller_config: str = "configs/sim.yaml"
    host: str = "127.0.0.1"
    api: MavlinkInstanceConfig = MavlinkInstanceConfig("api", 14580, 14540, "onboard")
    gcs: MavlinkInstanceConfig = MavlinkInstanceConfig("gcs", 18570, 14550, "normal")
    home_lat_deg: float = 47.397742
    home_lon_deg: float = 8.545594
    home_alt_m: float = 488.0
    mag_declination_deg: float = 0.0
    physics_hz: float = 1000.0
    inner_hz: float = 250.0
    position_hz: float = 50.0
    commander_hz: float = 50.0
    tick_s: float = 0.005
    max_behind_s: float = 0.25
    camera: CameraConfig = CameraConfig()
    control_port: int = 14670
    truth_path: str = ""
    truth_rate_hz: float = 100.0
    params: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0
    source: str = "<defaults>"
    #: PlantParams overrides of the ``airframe:`` section (empty: the scenario's plant as it is)
    airframe: Mapping[str, Any] = field(default_factory=dict)
    airframe_name: str = ""


def _num(src: str, key: str, v: Any, lo: float, hi: float, integer: bool = False) -> float:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
    if ok and integer and int(v) != v:
        ok = False
    if not ok:
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{src}: {key} = {v!r}: must be {kind} in [{lo}, {hi}]")
    return int(v) if integer else float(v)


def _choice(src: str, key: str, v: Any, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise ConfigError(f"{src}: {key} = {v!r}: allowed values {list(allowed)}")
    return v


def _vec3(src: str, key: str, v: Any, bound: float) -> tuple[float, float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ConfigError(f"{src}: {key} = {v!r}: must be a list of three numbers")
    return tuple(_num(src, f"{key}[{i}]", a, -bound, bound) for i, a in enumerate(v))  # type: ignore[return-value]


def _mapping(src: str, key: str, v: Any, known: set[str]) -> dict:
    if v is None:
        return {}
    if not isinstance(v, Mapping):
        raise ConfigError(f"{src}: {key} must be a mapping, got {type(v).__name__}")
    extra = sorted(set(v) - known)
    if extra:
        raise ConfigError(f"{src}: unknown key '{key + '.' if key else ''}{extra[0]}' (known: {sorted(known)})")
    return dict(v)


def parse_config(data: Mapping[str, Any] | None, source: str = "<dict>") -> MockConfig:
    top = {"position_source", "attitude_controller", "controller_config", "host", "links", "home", "mag", "physics",
           "camera", "control_port", "truth", "params", "seed", "airframe"}
    d = _mapping(source, "", data or {}, top)
    base = MockConfig(source=source)
    kw: dict[str, Any] = {"source": source}
    if "position_source" in d:
        kw["position_source"] = _choice(source, "position_source", d["position_source"], ("gps", "vision"))
    if "attitude_controller" in d:
        kw["attitude_controller"] = _choice(source, "attitude_controller", d["attitude_controller"],
                                            ("px4", "neural_fxsmc"))
    if "controller_config" in d:
        kw["controller_config"] = str(d["controller_config"])
    if "host" in d:
        kw["host"] = str(d["host"])
    links = _mapping(source, "links", d.get("links"), {"api", "gcs"})
    for name in ("api", "gcs"):
        cur: MavlinkInstanceConfig = getattr(base, name)
        ld = _mapping(source, f"links.{name}", links.get(name), {"listen_port", "remote_port", "mode"})
        kw[name] = MavlinkInstanceConfig(
            name,
            _num(source, f"links.{name}.listen_port", ld.get("listen_port", cur.listen_port), 1, 65535, True),
            _num(source, f"links.{name}.remote_port", ld.get("remote_port", cur.remote_port), 1, 65535, True),
            _choice(source, f"links.{name}.mode", ld.get("mode", cur.mode), ("onboard", "normal")),
        )
    home = _mapping(source, "home", d.get("home"), {"lat_deg", "lon_deg", "alt_m"})
    kw["home_lat_deg"] = _num(source, "home.lat_deg", home.get("lat_deg", base.home_lat_deg), -89.0, 89.0)
    kw["home_lon_deg"] = _num(source, "home.lon_deg", home.get("lon_deg", base.home_lon_deg), -180.0, 180.0)
    kw["home_alt_m"] = _num(source, "home.alt_m", home.get("alt_m", base.home_alt_m), -500.0, 9000.0)
    mag = _mapping(source, "mag", d.get("mag"), {"declination_deg"})
    kw["mag_declination_deg"] = _num(source, "mag.declination_deg", mag.get("declination_deg", 0.0), -180.0, 180.0)
    ph = _mapping(source, "physics", d.get("physics"),
                  {"rate_hz", "inner_hz", "position_hz", "commander_hz", "tick_s", "max_behind_s"})
    kw["physics_hz"] = _num(source, "physics.rate_hz", ph.get("rate_hz", base.physics_hz), 100.0, 4000.0)
    kw["inner_hz"] = _num(source, "physics.inner_hz", ph.get("inner_hz", base.inner_hz), 50.0, kw["physics_hz"])
    kw["position_hz"] = _num(source, "physics.position_hz", ph.get("position_hz", base.position_hz), 10.0,
                             kw["inner_hz"])
    kw["commander_hz"] = _num(source, "physics.commander_hz", ph.get("commander_hz", base.commander_hz), 5.0, 500.0)
    kw["tick_s"] = _num(source, "physics.tick_s", ph.get("tick_s", base.tick_s), 0.001, 0.05)
    kw["max_behind_s"] = _num(source, "physics.max_behind_s", ph.get("max_behind_s", base.max_behind_s), 0.01, 10.0)
    cam = _mapping(source, "camera", d.get("camera"), {f for f in CameraConfig.__dataclass_fields__})
    c0 = CameraConfig()
    kw["camera"] = CameraConfig(
        enabled=bool(cam.get("enabled", c0.enabled)),
        port=_num(source, "camera.port", cam.get("port", c0.port), 1, 65535, True),
        rate_hz=_num(source, "camera.rate_hz", cam.get("rate_hz", c0.rate_hz), 1.0, 1000.0),
        latency_s=_num(source, "camera.latency_s", cam.get("latency_s", c0.latency_s), 0.0, 1.0),
        pos_noise_m=_num(source, "camera.pos_noise_m", cam.get("pos_noise_m", c0.pos_noise_m), 0.0, 1.0),
        att_noise_rad=_num(source, "camera.att_noise_rad", cam.get("att_noise_rad", c0.att_noise_rad), 0.0, 0.5),
        vel_noise_m_s=_num(source, "camera.vel_noise_m_s", cam.get("vel_noise_m_s", c0.vel_noise_m_s), 0.0, 5.0),
        dropout_prob=_num(source, "camera.dropout_prob", cam.get("dropout_prob", c0.dropout_prob), 0.0, 1.0),
        reset_every_s=_num(source, "camera.reset_every_s", cam.get("reset_every_s", c0.reset_every_s), 0.0, 1e6),
        mount_rpy_deg=_vec3(source, "camera.mount_rpy_deg", cam.get("mount_rpy_deg", c0.mount_rpy_deg), 180.0),
        t_body_cam_m=_vec3(source, "camera.t_body_cam_m", cam.get("t_body_cam_m", c0.t_body_cam_m), 2.0),
        odometry_port=_num(source, "camera.odometry_port", cam.get("odometry_port", 0), 0, 65535, True),
        clock=_choice(source, "camera.clock", cam.get("clock", c0.clock), ("own", "monotonic")),
        clock_offset_s=_num(source, "camera.clock_offset_s", cam.get("clock_offset_s", c0.clock_offset_s), 0.0, 1e9),
        clock_drift_ppm=_num(source, "camera.clock_drift_ppm", cam.get("clock_drift_ppm", c0.clock_drift_ppm),
                             -1000.0, 1000.0),
        clock_jitter_us=_num(source, "camera.clock_jitter_us", cam.get("clock_jitter_us", c0.clock_jitter_us),
                             0.0, 10000.0),
        frame_yaw_deg=_num(source, "camera.frame_yaw_deg", cam.get("frame_yaw_deg", c0.frame_yaw_deg), -180.0, 180.0),
        odometry_rate_hz=_num(source, "camera.odometry_rate_hz", cam.get("odometry_rate_hz", 0.0), 0.0, 1000.0),
        odometry_on_api=bool(cam.get("odometry_on_api", c0.odometry_on_api)),
        timesync=bool(cam.get("timesync", c0.timesync)),
    )
    kw["control_port"] = _num(source, "control_port", d.get("control_port", base.control_port), 0, 65535, True)
    tr = _mapping(source, "truth", d.get("truth"), {"path", "rate_hz"})
    kw["truth_path"] = str(tr.get("path", "") or "")
    kw["truth_rate_hz"] = _num(source, "truth.rate_hz", tr.get("rate_hz", base.truth_rate_hz), 1.0, 1000.0)
    params = d.get("params") or {}
    if not isinstance(params, Mapping):
        raise ConfigError(f"{source}: params must be a mapping of PX4 parameter names to values")
    kw["params"] = dict(params)
    kw["seed"] = _num(source, "seed", d.get("seed", 0), 0, 2**31, True)
    if d.get("airframe") is not None:
        kw["airframe_name"], kw["airframe"] = parse_airframe(source, d["airframe"])
    return replace(base, **kw)


def parse_airframe(src: str, data: Any) -> tuple[str, dict[str, Any]]:
    """The ``airframe:`` section -> (name, PlantParams overrides), every value range-checked.

    The airframe must be able to hover: the normalised thrust that carries its weight (PX4's
    THR_MDL_FAC curve, :meth:`PlantParams.thrust_norm_from_n`, keys it does not set at the
    PlantParams defaults) must lie in :data:`HOVER_THRUST_RANGE`.
    """
    from sitl_mock.world.plant import PlantParams

    d = _mapping(src, "airframe", data, {"name", *AIRFRAME_RANGES})
    name = d.pop("name", "")
    if not isinstance(name, str):
        raise ConfigError(f"{src}: airframe.name = {name!r}: must be a string")
    out: dict[str, Any] = {}
    for key, v in d.items():
        lo, hi = AIRFRAME_RANGES[key]
        if key in _AIRFRAME_VECTORS:
            if not isinstance(v, (list, tuple)) or len(v) != 3:
                raise ConfigError(f"{src}: airframe.{key} = {v!r}: must be a list of three numbers in [{lo}, {hi}]")
            out[key] = tuple(_num(src, f"airframe.{key}[{i}]", a, lo, hi) for i, a in enumerate(v))
        else:
            out[key] = _num(src, f"airframe.{key}", v, lo, hi)
    try:
        pp = PlantParams(**out)
    except ValueError as exc:  # a combination PlantParams refuses (the ranges above are inside its own)
        raise ConfigError(f"{src}: airframe: {exc}") from None
    weight_n = pp.hover_thrust_n
    hover = pp.thrust_norm_from_n(weight_n) if weight_n < pp.max_thrust_n else math.inf
    lo, hi = HOVER_THRUST_RANGE
    if not lo <= hover <= hi:
        key = "max_thrust_n" if "max_thrust_n" in out or "mass_kg" not in out else "mass_kg"
        raise ConfigError(
            f"{src}: airframe.{key} = {getattr(pp, key)!r}: the airframe would hover at thrust {hover:.3f} "
            f"(weight {weight_n:.2f} N of max_thrust_n {pp.max_thrust_n:g} N, thrust_model_factor "
            f"{pp.thrust_model_factor:g}); allowed hover thrust range [{lo}, {hi}]")
    return name, out


def load_config(path: str | pathlib.Path | None) -> MockConfig:
    """Read a YAML config; a bare name (``vision``) is looked up in configs/mock/."""
    if path is None:
        return MockConfig()
    p = pathlib.Path(path)
    if not p.exists() and not p.suffix:
        p = CONFIG_DIR / f"{p.name}.yaml"
    if not p.exists():
        raise ConfigError(f"config file {str(path)!r} not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from None
    return parse_config(data, str(p))
