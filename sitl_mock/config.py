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
    signing: {key_file: ""}         # PX4's SD-card signing key file ("": no SD card; sitl_mock/sign_control.py)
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
from dataclasses import dataclass, field
from typing import Any, Mapping

# ConfigError: re-exported, the one error type (companion.validate)
from companion.validate import (MOCK, Choice, ConfigError, Flag, Num, Reader, Text, Vec, default_of,  # noqa: F401
                                 find_file, read_file, setting, spec_of, sym)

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


PORT = Num(1, 65535, integer=True)


@dataclass(frozen=True)
class MavlinkInstanceConfig:
    name: str
    listen_port: int
    remote_port: int
    mode: str  # onboard | normal


@dataclass(frozen=True)
class CameraConfig:
    enabled: bool = setting(Flag(loose=True), True)
    port: int = setting(PORT, 14660)
    rate_hz: float = setting(Num(1.0, 1000.0, unit="Hz"), 200.0)
    latency_s: float = setting(Num(0.0, 1.0, unit="s"), 0.005)
    pos_noise_m: float = setting(Num(0.0, 1.0, unit="m"), 0.002)
    att_noise_rad: float = setting(Num(0.0, 0.5, unit="rad"), 0.002)
    vel_noise_m_s: float = setting(Num(0.0, 5.0, unit="m/s"), 0.01)
    dropout_prob: float = setting(Num(0.0, 1.0), 0.0)
    reset_every_s: float = setting(Num(0.0, 1e6, unit="s"), 0.0)
    mount_rpy_deg: tuple[float, float, float] = setting(Vec(sym(180.0)), (0.0, 0.0, 0.0))
    t_body_cam_m: tuple[float, float, float] = setting(Vec(sym(2.0)), (0.0, 0.0, 0.0))
    odometry_port: int = setting(Num(0, 65535, integer=True), 0)  # >0: also send MAVLink ODOMETRY there
    # the VIO as separate hardware (issue 10): its own clock, its own world heading
    #: own (since the mock's boot + offset, drifting, jittered) | monotonic (this machine's)
    clock: str = setting(Choice(("own", "monotonic")), "own")
    clock_offset_s: float = setting(Num(0.0, 1e9, unit="s"), 0.0)
    clock_drift_ppm: float = setting(Num(-1000.0, 1000.0, unit="ppm"), 20.0)
    clock_jitter_us: float = setting(Num(0.0, 10000.0, unit="us"), 100.0)
    #: VIO world x axis relative to the camera's heading at start (CCW)
    frame_yaw_deg: float = setting(Num(-180.0, 180.0, unit="deg"), 30.0)
    odometry_rate_hz: float = setting(Num(0.0, 1000.0, unit="Hz"), 0.0)  # ODOMETRY decimation (0: every sample)
    #: also send ODOMETRY from compid 197 on the API (vehicle) link
    odometry_on_api: bool = setting(Flag(loose=True), False)
    timesync: bool = setting(Flag(loose=True), True)  # the VIO component answers TIMESYNC on its own odometry port


@dataclass(frozen=True)
class MockConfig:
    position_source: str = setting(Choice(("gps", "vision")), "gps")
    attitude_controller: str = setting(Choice(("px4", "neural_fxsmc")), "px4")
    controller_config: str = setting(Text(loose=True), "configs/sim.yaml")
    host: str = setting(Text(loose=True), "127.0.0.1")
    api: MavlinkInstanceConfig = MavlinkInstanceConfig("api", 14580, 14540, "onboard")
    gcs: MavlinkInstanceConfig = MavlinkInstanceConfig("gcs", 18570, 14550, "normal")
    home_lat_deg: float = setting(Num(-89.0, 89.0), 47.397742, key="home.lat_deg")
    home_lon_deg: float = setting(Num(-180.0, 180.0), 8.545594, key="home.lon_deg")
    home_alt_m: float = setting(Num(-500.0, 9000.0), 488.0, key="home.alt_m")
    mag_declination_deg: float = setting(Num(-180.0, 180.0), 0.0, key="mag.declination_deg")
    physics_hz: float = setting(Num(100.0, 4000.0, unit="Hz"), 1000.0, key="physics.rate_hz")
    inner_hz: float = setting(Num(50.0, None, unit="Hz", doc="<= physics.rate_hz"), 250.0, key="physics.inner_hz")
    position_hz: float = setting(Num(10.0, None, unit="Hz", doc="<= physics.inner_hz"), 50.0, key="physics.position_hz")
    commander_hz: float = setting(Num(5.0, 500.0, unit="Hz"), 50.0, key="physics.commander_hz")
    tick_s: float = setting(Num(0.001, 0.05, unit="s"), 0.005, key="physics.tick_s")
    max_behind_s: float = setting(Num(0.01, 10.0, unit="s"), 0.25, key="physics.max_behind_s")
    camera: CameraConfig = CameraConfig()
    control_port: int = setting(Num(0, 65535, integer=True), 14670)
    #: PX4's SD-card signing key file (/mavlink/mavlink-signing-key.bin); "": no SD card (sitl_mock.sign_control)
    signing_key_file: str = setting(Text(nonempty=False), "", key="signing.key_file")
    truth_path: str = setting(Text(loose=True), "", key="truth.path")
    truth_rate_hz: float = setting(Num(1.0, 1000.0, unit="Hz"), 100.0, key="truth.rate_hz")
    params: Mapping[str, float] = field(default_factory=dict)
    seed: int = setting(Num(0, 2**31, integer=True), 0)
    source: str = "<defaults>"
    #: PlantParams overrides of the ``airframe:`` section (empty: the scenario's plant as it is)
    airframe: Mapping[str, Any] = field(default_factory=dict)
    airframe_name: str = ""


def parse_config(data: Mapping[str, Any] | None, source: str = "<dict>") -> MockConfig:
    r = Reader(data, source, "", MOCK)
    links = r.sub("links")
    kw: dict[str, Any] = {"source": source}
    for name in ("api", "gcs"):
        cur: MavlinkInstanceConfig = default_of(MockConfig, name)
        lr = links.sub(name)
        kw[name] = MavlinkInstanceConfig(name, lr.get("listen_port", PORT, cur.listen_port),
                                          lr.get("remote_port", PORT, cur.remote_port),
                                          lr.get("mode", Choice(("onboard", "normal")), cur.mode))
    ph = r.sub("physics")
    spec = lambda name: spec_of(MockConfig, name)  # noqa: E731
    kw["physics_hz"] = ph.get("rate_hz", spec("physics_hz"), default_of(MockConfig, "physics_hz"))
    kw["inner_hz"] = ph.get("inner_hz", spec("inner_hz").between(hi=kw["physics_hz"]), default_of(MockConfig, "inner_hz"))
    kw["position_hz"] = ph.get("position_hz", spec("position_hz").between(hi=kw["inner_hz"]),
                               default_of(MockConfig, "position_hz"))
    kw["camera"] = r.sub("camera").read(CameraConfig)
    params = r.raw("params", None) or {}
    if not isinstance(params, Mapping):
        raise ConfigError("params", params, source=source, text="params must be a mapping of PX4 parameter names to values")
    kw["params"] = _params(Reader(params, source, "params", MOCK))
    if r.has("airframe"):
        kw["airframe_name"], kw["airframe"] = parse_airframe(source, r.raw("airframe"))
    r.raw("airframe", None)
    return r.read(MockConfig, **kw)


def _params(r: Reader) -> dict[str, float]:
    """``params:``, each a parameter the mock honours with a value in its PX4 range (checked here,
    so the error names the file and ``params.NAME``, not only the vehicle's start)."""
    from sitl_mock.params import ParamError, ParamStore  # noqa: PLC0415

    out = {}
    for name, value in r.data.items():
        r.used.add(name)
        try:
            spec = ParamStore.spec(ParamStore, str(name))
        except ParamError:
            raise ConfigError(r.path(str(name)), value, source=r.source,
                              text=f"unknown key {r.path(str(name))!r}: not a parameter the mock honours "
                                   f"(known: {', '.join(ParamStore.names)})") from None
        out[str(name)] = r.check(str(name), Num(spec.lo, spec.hi, integer=spec.kind is int), value)
    return out


def parse_airframe(src: str, data: Any) -> tuple[str, dict[str, Any]]:
    """The ``airframe:`` section -> (name, PlantParams overrides), every value range-checked.

    The airframe must be able to hover: the normalised thrust that carries its weight (PX4's
    THR_MDL_FAC curve, :meth:`PlantParams.thrust_norm_from_n`, keys it does not set at the
    PlantParams defaults) must lie in :data:`HOVER_THRUST_RANGE`.
    """
    from sitl_mock.world.plant import PlantParams

    r = Reader(data, src, "airframe", MOCK)
    name = r.get("name", Text(nonempty=False), "")
    out: dict[str, Any] = {}
    for key in list(r.data):
        if key in AIRFRAME_RANGES:
            item = Num(*AIRFRAME_RANGES[key])
            out[key] = r.get(key, Vec(item) if key in _AIRFRAME_VECTORS else item)
    r.done()
    try:
        pp = PlantParams(**out)
    except ValueError as exc:  # a combination PlantParams refuses (the ranges above are inside its own)
        raise ConfigError("airframe", dict(r.data), source=src, text=f"airframe: {exc}") from None
    weight_n = pp.hover_thrust_n
    hover = pp.thrust_norm_from_n(weight_n) if weight_n < pp.max_thrust_n else math.inf
    lo, hi = HOVER_THRUST_RANGE
    if not lo <= hover <= hi:
        key = "max_thrust_n" if "max_thrust_n" in out or "mass_kg" not in out else "mass_kg"
        raise r.fail(key, getattr(pp, key),
                     f"the airframe would hover at thrust {hover:.3f} "
                     f"(weight {weight_n:.2f} N of max_thrust_n {pp.max_thrust_n:g} N, thrust_model_factor "
                     f"{pp.thrust_model_factor:g}); allowed hover thrust range [{lo}, {hi}]")
    return name, out


def load_config(path: str | pathlib.Path | None) -> MockConfig:
    """Read a YAML config; a bare name (``vision``) is looked up in configs/mock/."""
    if path is None:
        return MockConfig()
    return read_file(find_file(path, CONFIG_DIR, "config"), parse_config)
