"""Daemon configuration (``configs/daemon/*.yaml``): YAML -> validated, frozen dataclasses.

The controller's gains are not copied here: ``controller:`` names a controller file
(``configs/vehicle.yaml``), resolved relative to the daemon file, loaded with
``companion.config.load_controller_config``. Its output must be normalized thrust (what PX4 takes).

Every error is a ``companion.config.ConfigError`` naming the file, the dotted key, the value and
the allowed range; unknown keys are errors (a typo must not silently disable a failsafe).
See ``configs/daemon/sitl.yaml`` for every key with its default and docs/daemon.md for meanings.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field
from typing import Any, Mapping

from companion.config import (
    ConfigError,
    ControllerConfig,
    load_controller_config,
    load_yaml,
    require_choice,
    require_int,
    require_key,
    require_mapping,
    require_range,
    require_vector,
)
from companion.control.margins import Conditions, Floors
from companion.daemon.link import parse_endpoint

#: PX4 parameters `companion preflight` checks, with what a vision-only companion set-up needs.
#: ("bits", mask): all bits of mask set; ("eq", v); ("in", (...)); ("range", lo, hi).
DEFAULT_PARAM_RULES: dict[str, tuple] = {
    "EKF2_EV_CTRL": ("bits", 0b1011),  # horizontal position, vertical position, yaw (bits 0, 1, 3)
    "EKF2_HGT_REF": ("eq", 3),  # height reference: vision
    "COM_OF_LOSS_T": ("range", 0.1, 1.0),  # s: offboard loss detected within a second
    "COM_OBL_RC_ACT": ("in", (4, 5)),  # offboard loss action: Land (4) or Hold (5) (failsafe.h; 2 is Stabilized), never RTL without GPS
    "COM_RC_IN_MODE": ("in", (0, 1, 2, 3)),  # RC and/or MAVLink sticks a pilot can take over with (4 = none)
    "COM_DISARM_PRFLT": ("range", 2.0, 30.0),  # s: auto-disarm before take-off is on and not too short
}


@dataclass(frozen=True)
class LinkConfig:
    url: str
    sysid: int = 1
    compid: int = 191
    target_sysid: int = 1
    target_compid: int = 1
    odometry_rate_hz: float = 40.0
    origin_lat_lon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0)


@dataclass(frozen=True)
class VoConfig:
    source: str = "udp"  # udp | mavlink | replay
    udp_host: str = "127.0.0.1"
    udp_port: int = 14660
    mavlink_url: str | None = None  # own port for ODOMETRY from compid 197; None = the vehicle link
    replay_path: str | None = None
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_t_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    max_jump_m: float = 0.3
    max_speed_m_s: float = 10.0
    # VO from real sources (issue 10): which clock the camera stamps, who sends ODOMETRY, yaw alignment
    udp_clock: str = "monotonic"  # monotonic (this machine's CLOCK_MONOTONIC) | sender (its own: mapped)
    mavlink_sysid: int | None = None  # None = the vehicle's (link.target_sysid)
    mavlink_compid: int = 197  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    timesync_hz: float = 10.0  # TIMESYNC requests to the VIO component (0 = one-way mapping only)
    yaw_align: str = "auto"  # auto (LOCAL_FRD ODOMETRY) | always | never: align the VO heading to PX4's


@dataclass(frozen=True)
class FailsafeConfig:
    vo_stale_s: float = 0.2
    vo_grace_s: float = 0.5
    vo_action: str = "land"  # land | none
    nan_action: str = "land"
    geofence_action: str = "land"
    geofence_min_m: tuple[float, float, float] | None = None  # mission-frame ENU box
    geofence_max_m: tuple[float, float, float] | None = None
    thrust_max_norm: float = 0.9
    tilt_max_deg: float = 35.0
    heartbeat_timeout_s: float = 3.0


@dataclass(frozen=True)
class PreflightConfig:
    override: bool = False
    params: Mapping[str, tuple] = field(default_factory=lambda: dict(DEFAULT_PARAM_RULES))
    yaw_tolerance_deg: float = 5.0
    min_vo_rate_hz: float = 30.0
    min_link_rate_hz: float = 10.0
    max_link_loss_pct: float = 5.0


@dataclass(frozen=True)
class DaemonConfig:
    source: str
    controller_path: str
    controller: ControllerConfig
    link: LinkConfig
    vo: VoConfig
    failsafe: FailsafeConfig
    preflight: PreflightConfig
    rate_hz: float = 100.0
    spin_s: float = 0.0
    shadow: bool = False
    shadow_adapt: bool = False
    engage_stream_s: float = 1.0
    takeoff_alt_m: float = 1.0
    recorder_dir: str = "runs/daemon"
    recorder_rotate_bytes: int = 256 * 1024 * 1024
    recorder_flush_interval_s: float = 0.25
    recorder_queue: int = 4096
    socket_unix: str | None = None
    socket_tcp_port: int | None = None
    checkpoint_path: str | None = None
    checkpoint_interval_s: float = 1.0
    watchdog: bool = True
    margins: Floors = Floors()

    def as_metadata(self) -> dict[str, Any]:
        """The configuration for MCAP metadata: the daemon settings and the controller file's text
        (``controller_yaml``), so a log is self-contained and `companion replay` can rebuild it."""
        import dataclasses

        d = dataclasses.asdict(self)
        d["controller_yaml"] = pathlib.Path(self.controller_path).read_text()
        return d


def _bool(key: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError(key, value, "true or false")
    return value


def _str(key: str, value: Any, nullable: bool = False) -> str | None:
    if value is None and nullable:
        return None
    if not isinstance(value, str) or not value:
        raise ConfigError(key, value, "a non-empty string" + (" or null" if nullable else ""))
    return value


def _port(key: str, value: Any, nullable: bool = False) -> int | None:
    if value is None and nullable:
        return None
    return require_int(key, value, 0, 65535)


def _url(key: str, value: Any) -> str:
    value = _str(key, value)
    try:
        parse_endpoint(value)
    except ValueError as exc:
        raise ConfigError(key, value, str(exc).split(": ", 1)[-1]) from None
    return value


def _section(d: Mapping, name: str, keys: tuple[str, ...]) -> Mapping:
    raw = d.get(name, {}) or {}
    return require_mapping(name, raw, keys)


def _param_rule(key: str, v: Any) -> tuple:
    if isinstance(v, Mapping) and len(v) == 1:
        (kind, arg), = v.items()
        if kind == "eq":
            return ("eq", require_range(f"{key}.eq", arg))
        if kind == "bits":
            return ("bits", require_int(f"{key}.bits", arg, 0, 2**31))
        if kind == "in" and isinstance(arg, list) and arg:
            return ("in", tuple(require_range(f"{key}.in", a) for a in arg))
        if kind == "range" and isinstance(arg, list) and len(arg) == 2:
            lo, hi = (require_range(f"{key}.range", a) for a in arg)
            return ("range", lo, hi)
    raise ConfigError(key, v, "one of {eq: N}, {bits: MASK}, {in: [..]}, {range: [lo, hi]}")


def parse_daemon_config(raw: Any, path: pathlib.Path) -> DaemonConfig:
    d = require_mapping(
        "", raw if raw is not None else {},
        ("controller", "link", "vo", "loop", "failsafe", "preflight", "recorder", "socket", "checkpoint",
         "mode", "engage", "systemd", "margins"),
    )
    ctrl_rel = _str("controller", require_key("", d, "controller"))
    ctrl_path = (path.parent / ctrl_rel).resolve()
    controller = load_controller_config(ctrl_path)
    if controller.output.thrust_unit != "normalized":
        raise ConfigError("controller", ctrl_rel, f"a controller file with output.thrust_unit: normalized "
                          f"(PX4 takes normalized thrust); {ctrl_path.name} has {controller.output.thrust_unit}")

    s = _section(d, "link", ("url", "sysid", "compid", "target_sysid", "target_compid", "odometry_rate_hz", "origin"))
    origin = require_mapping("link.origin", s.get("origin", {}) or {}, ("lat_deg", "lon_deg", "alt_m"))
    link = LinkConfig(
        url=_url("link.url", require_key("link", s, "url")),
        sysid=require_int("link.sysid", s.get("sysid", 1), 1, 255),
        compid=require_int("link.compid", s.get("compid", 191), 1, 255),
        target_sysid=require_int("link.target_sysid", s.get("target_sysid", 1), 1, 255),
        target_compid=require_int("link.target_compid", s.get("target_compid", 1), 1, 255),
        odometry_rate_hz=require_range("link.odometry_rate_hz", s.get("odometry_rate_hz", 40.0), 10.0, 100.0),
        origin_lat_lon_alt=(
            require_range("link.origin.lat_deg", origin.get("lat_deg", 47.397742), -90, 90),
            require_range("link.origin.lon_deg", origin.get("lon_deg", 8.545594), -180, 180),
            require_range("link.origin.alt_m", origin.get("alt_m", 488.0), -500, 9000),
        ),
    )

    s = _section(d, "vo", ("source", "udp", "mavlink", "replay", "mount", "gate", "yaw_align"))
    udp = require_mapping("vo.udp", s.get("udp", {}) or {}, ("host", "port", "clock"))
    mavl = require_mapping("vo.mavlink", s.get("mavlink", {}) or {}, ("url", "sysid", "compid", "timesync_hz"))
    rep = require_mapping("vo.replay", s.get("replay", {}) or {}, ("path",))
    mount = require_mapping("vo.mount", s.get("mount", {}) or {}, ("rpy_deg", "t_m"))
    gate = require_mapping("vo.gate", s.get("gate", {}) or {}, ("max_jump_m", "max_speed_m_s"))
    source = require_choice("vo.source", s.get("source", "udp"), ("udp", "mavlink", "replay"))
    replay_path = _str("vo.replay.path", rep.get("path"), nullable=True)
    if source == "replay" and replay_path is None:
        raise ConfigError("vo.replay.path", None, "a path to an MCAP file (vo.source is replay)")
    mav_url = mavl.get("url")
    vo = VoConfig(
        source=source,
        udp_host=_str("vo.udp.host", udp.get("host", "127.0.0.1")),
        udp_port=_port("vo.udp.port", udp.get("port", 14660)),
        mavlink_url=None if mav_url is None else _url("vo.mavlink.url", mav_url),
        replay_path=replay_path,
        mount_rpy_deg=require_vector("vo.mount.rpy_deg", mount.get("rpy_deg", [0, 0, 0]),
                                     check=lambda k, x: require_range(k, x, -180, 180)),
        mount_t_m=require_vector("vo.mount.t_m", mount.get("t_m", [0, 0, 0]),
                                 check=lambda k, x: require_range(k, x, -1, 1)),
        max_jump_m=require_range("vo.gate.max_jump_m", gate.get("max_jump_m", 0.3), 0.01, 10, lo_open=False),
        max_speed_m_s=require_range("vo.gate.max_speed_m_s", gate.get("max_speed_m_s", 10.0), 0.1, 50),
        udp_clock=require_choice("vo.udp.clock", udp.get("clock", "monotonic"), ("monotonic", "sender")),
        mavlink_sysid=None if mavl.get("sysid") is None else require_int("vo.mavlink.sysid", mavl["sysid"], 1, 255),
        mavlink_compid=require_int("vo.mavlink.compid", mavl.get("compid", 197), 1, 255),
        timesync_hz=require_range("vo.mavlink.timesync_hz", mavl.get("timesync_hz", 10.0), 0.0, 50.0),
        yaw_align=require_choice("vo.yaw_align", s.get("yaw_align", "auto"), ("auto", "always", "never")),
    )

    s = _section(d, "loop", ("rate_hz", "spin_s"))
    rate_hz = require_range("loop.rate_hz", s.get("rate_hz", 100.0), 20.0, 250.0)
    spin_s = require_range("loop.spin_s", s.get("spin_s", 0.0), 0.0, 0.002)

    s = _section(d, "failsafe", ("vo_stale_s", "vo_grace_s", "vo_action", "nan_action", "geofence", "geofence_action",
                                 "thrust_max_norm", "tilt_max_deg", "heartbeat_timeout_s"))
    actions = ("land", "none")
    fence = s.get("geofence")
    fmin = fmax = None
    if fence is not None:
        fence = require_mapping("failsafe.geofence", fence, ("min_enu_m", "max_enu_m"))
        fmin = require_vector("failsafe.geofence.min_enu_m", require_key("failsafe.geofence", fence, "min_enu_m"))
        fmax = require_vector("failsafe.geofence.max_enu_m", require_key("failsafe.geofence", fence, "max_enu_m"))
        for i in range(3):
            if fmin[i] >= fmax[i]:
                raise ConfigError(f"failsafe.geofence.min_enu_m[{i}]", fmin[i], f"< max_enu_m[{i}] = {fmax[i]}")
    failsafe = FailsafeConfig(
        vo_stale_s=require_range("failsafe.vo_stale_s", s.get("vo_stale_s", 0.2), 0.01, 1.0),
        vo_grace_s=require_range("failsafe.vo_grace_s", s.get("vo_grace_s", 0.5), 0.0, 5.0),
        vo_action=require_choice("failsafe.vo_action", s.get("vo_action", "land"), actions),
        nan_action=require_choice("failsafe.nan_action", s.get("nan_action", "land"), actions),
        geofence_action=require_choice("failsafe.geofence_action", s.get("geofence_action", "land"), actions),
        geofence_min_m=fmin,
        geofence_max_m=fmax,
        thrust_max_norm=require_range("failsafe.thrust_max_norm", s.get("thrust_max_norm", 0.9), 0.1, 1.0),
        tilt_max_deg=require_range("failsafe.tilt_max_deg", s.get("tilt_max_deg", 35.0), 5.0, 60.0),
        heartbeat_timeout_s=require_range("failsafe.heartbeat_timeout_s", s.get("heartbeat_timeout_s", 3.0), 0.5, 30),
    )

    s = _section(d, "preflight", ("override", "params", "yaw_tolerance_deg", "min_vo_rate_hz", "min_link_rate_hz",
                                  "max_link_loss_pct"))
    rules = dict(DEFAULT_PARAM_RULES)
    for name, rule in (require_mapping("preflight.params", s.get("params", {}) or {},
                                       tuple(s.get("params", {}) or {})).items()):
        if rule is None:  # null removes a default rule (e.g. a parameter this autopilot lacks)
            rules.pop(str(name), None)
        else:
            rules[str(name)] = _param_rule(f"preflight.params.{name}", rule)
    preflight = PreflightConfig(
        override=_bool("preflight.override", s.get("override", False)),
        params=rules,
        yaw_tolerance_deg=require_range("preflight.yaw_tolerance_deg", s.get("yaw_tolerance_deg", 5.0), 0.5, 45),
        min_vo_rate_hz=require_range("preflight.min_vo_rate_hz", s.get("min_vo_rate_hz", 30.0), 1, 1000),
        min_link_rate_hz=require_range("preflight.min_link_rate_hz", s.get("min_link_rate_hz", 10.0), 0, 10000),
        max_link_loss_pct=require_range("preflight.max_link_loss_pct", s.get("max_link_loss_pct", 5.0), 0, 100),
    )

    s = _section(d, "margins", ("phase_min_deg", "gain_min_db", "inner_lag_s", "vo_latency_s", "motor_lag_s"))
    margins = Floors(
        phase_min_deg=require_range("margins.phase_min_deg", s.get("phase_min_deg", 45.0), 0.0, 90.0),
        gain_min_db=require_range("margins.gain_min_db", s.get("gain_min_db", 6.0), 0.0, 40.0),
        conditions=Conditions(
            inner_lag_s=require_range("margins.inner_lag_s", s.get("inner_lag_s", 0.15), 0.0, 2.0),
            vo_latency_s=require_range("margins.vo_latency_s", s.get("vo_latency_s", 0.05), 0.0, 1.0),
            motor_lag_s=require_range("margins.motor_lag_s", s.get("motor_lag_s", 0.03), 0.0, 1.0),
            period_s=1.0 / rate_hz,
        ),
    )

    rec = _section(d, "recorder", ("dir", "rotate_mb", "flush_interval_s", "queue"))
    sock = _section(d, "socket", ("unix", "tcp_port"))
    ckpt = _section(d, "checkpoint", ("path", "interval_s"))
    eng = _section(d, "engage", ("stream_s", "takeoff_alt_m"))
    sysd = _section(d, "systemd", ("watchdog",))
    mode = d.get("mode", "normal")
    mode = mode if isinstance(mode, Mapping) else {"kind": mode}
    mode = require_mapping("mode", mode, ("kind", "shadow_adapt"))
    rec_dir = pathlib.Path(_str("recorder.dir", rec.get("dir", "runs/daemon")))
    unix = _str("socket.unix", sock.get("unix"), nullable=True)
    tcp = _port("socket.tcp_port", sock.get("tcp_port"), nullable=True)
    if unix is None and tcp is None:
        raise ConfigError("socket", dict(sock), "socket.unix (a path) or socket.tcp_port (loopback), or both")
    ck = _str("checkpoint.path", ckpt.get("path"), nullable=True)
    return DaemonConfig(
        source=str(path),
        controller_path=str(ctrl_path),
        controller=controller,
        link=link,
        vo=vo,
        failsafe=failsafe,
        preflight=preflight,
        rate_hz=rate_hz,
        spin_s=spin_s,
        shadow=require_choice("mode.kind", mode.get("kind", "normal"), ("normal", "shadow")) == "shadow",
        shadow_adapt=_bool("mode.shadow_adapt", mode.get("shadow_adapt", False)),
        engage_stream_s=require_range("engage.stream_s", eng.get("stream_s", 1.0), 0.2, 5.0),
        takeoff_alt_m=require_range("engage.takeoff_alt_m", eng.get("takeoff_alt_m", 1.0), 0.3, 20.0),
        recorder_dir=str(rec_dir),
        recorder_rotate_bytes=int(require_range("recorder.rotate_mb", rec.get("rotate_mb", 256), 0.0625, 65536) * 2**20),
        recorder_flush_interval_s=require_range("recorder.flush_interval_s", rec.get("flush_interval_s", 0.25), 0.01, 1.0),
        recorder_queue=require_int("recorder.queue", rec.get("queue", 4096), 16, 10**6),
        socket_unix=unix,
        socket_tcp_port=tcp,
        checkpoint_path=ck,
        checkpoint_interval_s=require_range("checkpoint.interval_s", ckpt.get("interval_s", 1.0), 0.1, 60),
        watchdog=_bool("systemd.watchdog", sysd.get("watchdog", True)),
        margins=margins,
    )


def load_daemon_config(path: str | pathlib.Path, overrides: Mapping[str, Any] | None = None) -> DaemonConfig:
    """Load and validate a daemon file. ``overrides``: dotted keys -> values (``{"link.url": ...}``),
    applied before validation (the CLI's ``--set KEY=VALUE``)."""
    path = pathlib.Path(path)
    raw = load_yaml(path)
    if overrides:
        raw = dict(raw or {})
        for dotted, value in overrides.items():
            node = raw
            parts = dotted.split(".")
            for p in parts[:-1]:
                child = node.get(p)
                child = dict(child) if isinstance(child, Mapping) else {}
                node[p] = child
                node = child
            node[parts[-1]] = value
    try:
        return parse_daemon_config(raw, path)
    except ConfigError as exc:
        if exc.source is None:
            raise ConfigError(exc.key, exc.value, exc.allowed, str(path)) from None
        raise
