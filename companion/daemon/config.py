"""Daemon configuration (``configs/daemon/*.yaml``): YAML -> validated, frozen dataclasses.

The controller's gains are not copied here: ``controller:`` names a controller file
(``configs/vehicle.yaml``), resolved relative to the daemon file, loaded with
``companion.config.load_controller_config``. Its output must be normalized thrust (what PX4 takes).

Every error is a ``companion.validate.ConfigError`` naming the file, the dotted key, the value and
the allowed range; unknown keys are errors (a typo must not silently disable a failsafe).
Each setting is declared once, on its dataclass field (``setting(spec, default, key=...)``: the
range, the default and its key in the file); the link and the scheduler check their arguments
against the same declarations (``spec_of``). See ``configs/daemon/sitl.yaml`` for every key with
its default and docs/daemon.md for meanings.
"""

from __future__ import annotations

import grp
import pathlib
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

from companion.config import ControllerConfig, load_controller_config
from companion.control.margins import Conditions, Floors
from companion.validate import (ALLOWED, Choice, ConfigError, Flag, Num, Reader, Text, Vec, Wording, default_of,
                                 load_yaml, set_dotted, setting, sym)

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




def _endpoint(url: str) -> None:
    from companion.daemon.link import parse_endpoint  # noqa: PLC0415 (link reads its limits from here)

    parse_endpoint(url)


@dataclass(frozen=True)
class GroupSpec:
    """A Unix group: its name (resolved on this machine) or a numeric gid; ``null``: none. Read as the gid."""

    doc: str = "a group name or a numeric gid"

    def check(self, key: str, value: Any, wording: Wording = ALLOWED) -> int | None:
        if value is None:
            return None
        if isinstance(value, int) and not isinstance(value, bool) or isinstance(value, str) and value.isdigit():
            gid = int(value)
            if not 0 <= gid < 2**31:
                raise ConfigError(key, value, rule=f"{wording.verb} a gid 0..2147483647")
            return gid
        if not isinstance(value, str) or not value:
            raise ConfigError(key, value, rule=f"{wording.verb} a group name or a numeric gid, or null")
        try:
            return grp.getgrnam(value).gr_gid
        except KeyError:
            raise ConfigError(key, value, rule=f"{wording.verb} a group that exists on this machine "
                                               "(getent group) or a numeric gid") from None


def parse_host_port(text: str) -> tuple[str, int]:
    """``"HOST:PORT"`` (an IPv4 address, port 1..65535) -> ``(host, port)``; ValueError saying what is allowed."""
    import ipaddress  # noqa: PLC0415

    host, sep, port = text.rpartition(":")
    try:
        ipaddress.IPv4Address(host)
        ok = bool(sep) and port.isdigit() and 0 < int(port) < 65536
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{text!r}: an IPv4 address and port, HOST:PORT with port 1..65535 (e.g. 127.0.0.1:14570)")
    return host, int(port)


#: a pinned peer address: null = the first sender seen
PEER = Text(nullable=True, check_fn=parse_host_port, doc="HOST:PORT of the only accepted sender; null = the first seen")
URL = Text(check_fn=_endpoint, doc="a pymavlink endpoint: udpin:HOST:PORT, udpout:HOST:PORT, tcp:..., /dev/tty...:BAUD")
ID = Num(1, 255, integer=True, doc="MAVLink system/component id")
PORT = Num(0, 65535, integer=True)
ACTION = Choice(("land", "none"))


@dataclass(frozen=True)
class LinkConfig:
    url: str = setting(URL)
    sysid: int = setting(ID, 1)
    compid: int = setting(ID, 191)
    target_sysid: int = setting(ID, 1)
    target_compid: int = setting(ID, 1)
    odometry_rate_hz: float = setting(Num(10, 100, unit="Hz", doc="ODOMETRY forwarded to EKF2 (it wants 30-50)"), 40.0)
    #: PX4's streams the daemon reads, asked for at these rates on its link (SET_MESSAGE_INTERVAL at the first
    #: heartbeat; null: PX4's own, 50 and 30 Hz on an onboard link). The daemon needs PX4's heading and the
    #: position's freshness (1 s checks); the recorder writes every one received, at the rates PX4's own
    #: logger keeps vehicle_attitude and vehicle_local_position by default (logged_topics.cpp: 50, 100 ms).
    attitude_rate_hz: float | None = setting(Num(2, 250, unit="Hz", nullable=True,
                                                 doc="ATTITUDE_QUATERNION; null = PX4's rate"), 20.0)
    local_position_rate_hz: float | None = setting(Num(2, 250, unit="Hz", nullable=True,
                                                       doc="LOCAL_POSITION_NED; null = PX4's rate"), 10.0)
    #: the vehicle's UDP address (HOST:PORT); null = pinned to the first address its sysid/compid speaks from
    vehicle_address: str | None = setting(PEER, None)
    #: read drain: at most this many datagrams / messages per event-loop turn, then the loop runs
    rx_budget: int = setting(Num(1, 10000, integer=True, doc="frames read per event-loop turn"), 64)
    #: ... and at most this long (ms) per turn
    rx_budget_ms: float = setting(Num(0.1, 100.0, unit="ms"), 2.0)
    origin_lat_lon_alt: tuple[float, float, float] = (47.397742, 8.545594, 488.0)
    # MAVLink 2 signing (issue 12; companion.signing, docs/daemon.md "Signing"): off while key_file is null.
    #: the shared secret (64 hex digits, mode 0600); relative to the daemon file
    signing_key_file: str | None = setting(Text(nullable=True), None, key="signing.key_file")
    #: where our and the peers' signing timestamps persist; null: key_file + ".daemon-ts"
    signing_timestamp_file: str | None = setting(Text(nullable=True), None, key="signing.timestamp_file")
    signing_link_id: int = setting(Num(0, 255, integer=True), 1, key="signing.link_id")
    #: messages accepted unsigned (signing.allow_unsigned: a list of MAVLink message names)
    signing_allow_unsigned: tuple[str, ...] = ("RADIO_STATUS",)


#: ``link.origin`` keys and their ranges, in the order of ``LinkConfig.origin_lat_lon_alt``.
ORIGIN = {"lat_deg": Num(-90, 90), "lon_deg": Num(-180, 180), "alt_m": Num(-500, 9000)}


@dataclass(frozen=True)
class VoConfig:
    source: str = setting(Choice(("udp", "mavlink", "replay")), "udp")
    udp_host: str = setting(Text(), "127.0.0.1", key="udp.host")
    udp_port: int = setting(PORT, 14660, key="udp.port")
    #: own port for ODOMETRY from compid 197; None = the vehicle link
    mavlink_url: str | None = setting(Text(nullable=True, check_fn=_endpoint), None, key="mavlink.url")
    replay_path: str | None = setting(Text(nullable=True), None, key="replay.path")
    mount_rpy_deg: tuple[float, float, float] = setting(Vec(sym(180), broadcast=True), (0.0, 0.0, 0.0), key="mount.rpy_deg")
    mount_t_m: tuple[float, float, float] = setting(Vec(sym(1), broadcast=True), (0.0, 0.0, 0.0), key="mount.t_m")
    max_jump_m: float = setting(Num(0.01, 10), 0.3, key="gate.max_jump_m")
    max_speed_m_s: float = setting(Num(0.1, 50), 10.0, key="gate.max_speed_m_s")
    #: a reset (new reset_counter) is accepted only with a jump of at most this from the last accepted pose
    reset_max_jump_m: float = setting(Num(0.1, 1000, unit="m"), 10.0, key="gate.reset_max_jump_m")
    #: ... and at least this long (capture time) after the previous accepted reset
    reset_min_interval_s: float = setting(Num(0.0, 60.0, unit="s"), 1.0, key="gate.reset_min_interval_s")
    #: a (mapped) capture time more than this ahead of the arrival is rejected
    max_future_s: float = setting(Num(0.0, 0.1, unit="s"), 0.005, key="gate.max_future_s")
    #: once a pose was rejected for a jump, the gate's allowance grows with at most this much time
    jump_dt_max_s: float = setting(Num(0.005, 1.0, unit="s"), 0.05, key="gate.jump_dt_max_s")
    #: on the ground, disarmed: poses that jumped are taken once they agree with each other this long
    reacquire_after_s: float = setting(Num(0.1, 60.0, unit="s"), 1.0, key="gate.reacquire_after_s")
    #: the camera's address (HOST:PORT): datagrams from anyone else are counted and dropped; null = the first sender
    udp_sender: str | None = setting(PEER, None, key="udp.sender")
    #: a first-seen (not configured) camera pin moves to a new sender after this much silence, never in flight
    udp_repin_after_s: float = setting(Num(0.5, 3600, unit="s"), 2.0, key="udp.repin_after_s")
    # VO from real sources (issue 10): which clock the camera stamps, who sends ODOMETRY, yaw alignment
    #: monotonic (this machine's CLOCK_MONOTONIC) | sender (its own: mapped)
    udp_clock: str = setting(Choice(("monotonic", "sender")), "monotonic", key="udp.clock")
    mavlink_sysid: int | None = setting(ID, None, key="mavlink.sysid")  # None = the vehicle's (link.target_sysid)
    mavlink_compid: int = setting(ID, 197, key="mavlink.compid")  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
    #: TIMESYNC requests to the VIO component (0 = one-way mapping only)
    timesync_hz: float = setting(Num(0.0, 50.0, unit="Hz"), 10.0, key="mavlink.timesync_hz")
    #: auto (LOCAL_FRD ODOMETRY) | always | never: align the VO heading to PX4's
    yaw_align: str = setting(Choice(("auto", "always", "never")), "auto")


@dataclass(frozen=True)
class FailsafeConfig:
    vo_stale_s: float = setting(Num(0.01, 1.0), 0.2)
    vo_grace_s: float = setting(Num(0.0, 5.0), 0.5)
    vo_action: str = setting(ACTION, "land")
    nan_action: str = setting(ACTION, "land")
    geofence_action: str = setting(ACTION, "land")
    geofence_min_m: tuple[float, float, float] | None = None  # mission-frame ENU box (failsafe.geofence)
    geofence_max_m: tuple[float, float, float] | None = None
    thrust_max_norm: float = setting(Num(0.1, 1.0), 0.9)
    tilt_max_deg: float = setting(Num(5.0, 60.0, unit="deg"), 35.0)
    heartbeat_timeout_s: float = setting(Num(0.5, 30), 3.0)
    #: more than this share of the control deadlines of the last ``deadline_window_s`` missed -> deadline_action
    deadline_miss_max_pct: float = setting(Num(1.0, 100.0, unit="%"), 50.0)
    deadline_window_s: float = setting(Num(0.1, 10.0, unit="s"), 1.0)
    deadline_action: str = setting(ACTION, "land")


@dataclass(frozen=True)
class PreflightConfig:
    override: bool = setting(Flag(), False)
    #: may a control-socket client send ``engage`` with ``override_preflight: true``? (default: no)
    client_override: bool = setting(Flag(), False)
    params: Mapping[str, tuple] = field(default_factory=lambda: dict(DEFAULT_PARAM_RULES))
    yaw_tolerance_deg: float = setting(Num(0.5, 45), 5.0)
    min_vo_rate_hz: float = setting(Num(1, 1000), 30.0)
    min_link_rate_hz: float = setting(Num(0, 10000), 10.0)
    max_link_loss_pct: float = setting(Num(0, 100), 5.0)


def _live_host(text: str) -> None:
    from companion.daemon.live_view import check_host  # noqa: PLC0415 (imports no SDK)

    check_host(text)


@dataclass(frozen=True)
class LiveViewConfig:
    """``live_view``: the recorder's messages on a Foxglove WebSocket (companion.daemon.live_view)."""

    enabled: bool = setting(Flag(), False)
    #: 127.0.0.1: this machine only; another address only when set here (logged as a warning)
    host: str = setting(Text(check_fn=_live_host, doc="an IP address or localhost"), "127.0.0.1")
    port: int = setting(PORT, 8765)  # 0: any free port (the daemon prints the one it got)
    #: messages queued per client; beyond it the SDK drops that client's oldest
    backlog: int = setting(Num(16, 65536, integer=True, doc="messages per client"), 1024)


#: ``margins`` keys: the floors and the conditions they are checked at (defaults: ``Floors()``).
MARGIN_FLOORS = {"phase_min_deg": Num(0.0, 90.0), "gain_min_db": Num(0.0, 40.0)}
MARGIN_CONDITIONS = {"inner_lag_s": Num(0.0, 2.0), "vo_latency_s": Num(0.0, 1.0), "motor_lag_s": Num(0.0, 1.0)}
MODE_KIND = Choice(("normal", "shadow"))
ROTATE_MB = Num(0.0625, 65536, unit="MiB")
ROTATE_MB_DEFAULT = 256
MAX_TOTAL_MB = Num(1, 2**24, integer=True, unit="MiB", doc="the recorder's files in recorder.dir, oldest deleted beyond it")
MAX_TOTAL_MB_DEFAULT = 2048


@dataclass(frozen=True)
class DaemonConfig:
    source: str
    controller_path: str
    controller: ControllerConfig
    link: LinkConfig
    vo: VoConfig
    failsafe: FailsafeConfig
    preflight: PreflightConfig
    rate_hz: float = setting(Num(20, 250, unit="Hz", doc="the control loop"), 100.0, key="loop.rate_hz")
    spin_s: float = setting(Num(0.0, 0.002, unit="s"), 0.0, key="loop.spin_s")
    shadow: bool = False  # mode.kind: shadow
    shadow_adapt: bool = setting(Flag(), False, key="mode.shadow_adapt")
    engage_stream_s: float = setting(Num(0.2, 5.0), 1.0, key="engage.stream_s")
    takeoff_alt_m: float = setting(Num(0.3, 20.0), 1.0, key="engage.takeoff_alt_m")
    recorder_dir: str = setting(Text(), "runs/daemon", key="recorder.dir")
    recorder_rotate_bytes: int = ROTATE_MB_DEFAULT * 2**20  # recorder.rotate_mb
    recorder_flush_interval_s: float = setting(Num(0.01, 1.0), 0.5, key="recorder.flush_interval_s")
    recorder_queue: int = setting(Num(16, 10**6, integer=True), 4096, key="recorder.queue")
    recorder_max_total_bytes: int = MAX_TOTAL_MB_DEFAULT * 2**20  # recorder.max_total_mb
    #: /vo records of rejected samples written at most this often (the rest counted: records_suppressed)
    recorder_rejections_per_s: float = setting(Num(1, 10000, unit="1/s"), 50.0, key="recorder.rejections_per_s")
    socket_unix: str | None = setting(Text(nullable=True), None, key="socket.unix")
    socket_tcp_port: int | None = setting(PORT, None, key="socket.tcp_port")
    #: a TCP listener has no peer credentials (any local user can connect): only with this set
    socket_tcp_allow: bool = setting(Flag(), False, key="socket.tcp_allow")
    #: besides the daemon's own user, members of this group may use the Unix socket (file 0660 in it)
    socket_group: int | None = setting(GroupSpec(), None, key="socket.group")
    checkpoint_path: str | None = setting(Text(nullable=True), None, key="checkpoint.path")
    checkpoint_interval_s: float = setting(Num(0.1, 60), 1.0, key="checkpoint.interval_s")
    watchdog: bool = setting(Flag(), True, key="systemd.watchdog")
    # every uploaded reference is checked against these (and failsafe.geofence) before it is flown
    upload_max_speed_m_s: float = setting(Num(0.1, 20.0, unit="m/s"), 3.0, key="upload.max_speed_m_s")
    upload_max_accel_m_s2: float = setting(Num(0.1, 30.0, unit="m/s^2"), 5.0, key="upload.max_accel_m_s2")
    upload_max_step_m: float = setting(Num(0.01, 10.0, unit="m"), 1.0, key="upload.max_step_m")
    margins: Floors = Floors()
    live_view: LiveViewConfig = LiveViewConfig()

    def as_metadata(self) -> dict[str, Any]:
        """The configuration for MCAP metadata: the daemon settings and the controller file's text
        (``controller_yaml``), so a log is self-contained and `companion replay` can rebuild it."""
        import dataclasses

        d = dataclasses.asdict(self)
        d["controller_yaml"] = pathlib.Path(self.controller_path).read_text()
        return d


def _param_rule(r: Reader, name: str, v: Any) -> tuple:
    if isinstance(v, Mapping) and len(v) == 1:
        (kind, arg), = v.items()
        key = f"{name}.{kind}"
        if kind == "eq":
            return ("eq", r.check(key, Num(), arg))
        if kind == "bits":
            return ("bits", r.check(key, Num(0, 2**31, integer=True), arg))
        if kind == "in" and isinstance(arg, list) and arg:
            return ("in", tuple(r.check(key, Num(), a) for a in arg))
        if kind == "range" and isinstance(arg, list) and len(arg) == 2:
            lo, hi = (r.check(key, Num(), a) for a in arg)
            return ("range", lo, hi)
    raise r.fail(name, v, "allowed one of {eq: N}, {bits: MASK}, {in: [..]}, {range: [lo, hi]}")


def _link(r: Reader) -> LinkConfig:
    origin = r.sub("origin")
    lat_lon_alt = tuple(origin.get(k, spec, d) for (k, spec), d in zip(ORIGIN.items(), default_of(LinkConfig, "origin_lat_lon_alt")))
    origin.done()
    sig = r.sub("signing")
    allow = sig.raw("allow_unsigned", list(LinkConfig.signing_allow_unsigned))
    from companion.signing import SigningError, TimestampStore, message_ids, read_key  # noqa: PLC0415

    try:
        if not isinstance(allow, list) or not all(isinstance(a, str) for a in allow):
            raise ValueError("not a list of names")
        message_ids(allow)
    except ValueError as exc:
        raise sig.fail("allow_unsigned", allow, f"allowed a list of MAVLink common message names, e.g. "
                       f"[RADIO_STATUS] ({exc})") from None
    link = r.read(LinkConfig, origin_lat_lon_alt=lat_lon_alt, signing_allow_unsigned=tuple(allow))
    if link.signing_key_file is None:
        if link.signing_timestamp_file is not None:
            raise sig.fail("timestamp_file", link.signing_timestamp_file, "allowed only with signing.key_file set")
        return link
    base = pathlib.Path(r.source).parent if r.source and not r.source.startswith("<") else pathlib.Path(".")
    key = str(base / link.signing_key_file)
    ts = str(base / link.signing_timestamp_file) if link.signing_timestamp_file else key + ".daemon-ts"
    try:
        read_key(key)
    except SigningError as exc:
        raise sig.fail("key_file", link.signing_key_file, str(exc).replace("signing key file ", "the key file ", 1)) from None
    try:
        TimestampStore(ts).load()  # mode 0600 and readable, or absent (a first start)
    except SigningError as exc:
        raise sig.fail("timestamp_file", ts, str(exc)) from None
    return replace(link, signing_key_file=key, signing_timestamp_file=ts)


def _vo(r: Reader) -> VoConfig:
    vo = r.read(VoConfig)
    if vo.source == "replay" and vo.replay_path is None:
        raise ConfigError("vo.replay.path", None, "a path to an MCAP file (vo.source is replay)", r.source)
    return vo


def _failsafe(r: Reader) -> FailsafeConfig:
    fmin = fmax = None
    if r.has("geofence"):
        fence = r.sub("geofence")
        fmin, fmax = (fence.get(k, Vec(broadcast=True)) for k in ("min_enu_m", "max_enu_m"))
        fence.done()
        for i in range(3):
            if fmin[i] >= fmax[i]:
                raise fence.fail(f"min_enu_m[{i}]", fmin[i], f"allowed < max_enu_m[{i}] = {fmax[i]}")
    else:
        r.raw("geofence", None)
    return r.read(FailsafeConfig, geofence_min_m=fmin, geofence_max_m=fmax)


def _preflight(r: Reader) -> PreflightConfig:
    rules = dict(DEFAULT_PARAM_RULES)
    params = r.sub("params")
    for name, rule in params.data.items():
        params.used.add(name)
        if rule is None:  # null removes a default rule (e.g. a parameter this autopilot lacks)
            rules.pop(str(name), None)
        else:
            rules[str(name)] = _param_rule(params, str(name), rule)
    return r.read(PreflightConfig, params=rules)


def _live_view(r: Reader) -> LiveViewConfig:
    lv = r.read(LiveViewConfig)
    if lv.enabled:
        from companion.daemon.live_view import PIP, require_sdk  # noqa: PLC0415

        try:
            require_sdk()
        except ImportError as exc:
            raise r.fail("enabled", True, f"allowed true only with foxglove-sdk >= 0.30 installed: {exc}; "
                         f"install it with {PIP}, or set live_view.enabled: false") from None
    return lv


def _margins(r: Reader, rate_hz: float) -> Floors:
    base = Floors()
    floors = {k: r.get(k, spec, getattr(base, k)) for k, spec in MARGIN_FLOORS.items()}
    cond = {k: r.get(k, spec, getattr(base.conditions, k)) for k, spec in MARGIN_CONDITIONS.items()}
    r.done()
    return Floors(**floors, conditions=Conditions(**cond, period_s=1.0 / rate_hz))


def parse_daemon_config(raw: Any, path: pathlib.Path) -> DaemonConfig:
    """Validate a parsed daemon file (``path``: where it is; the controller file is relative to it)."""
    source = str(path)
    if isinstance(raw, Mapping) and "mode" in raw and not isinstance(raw["mode"], Mapping):
        raw = {**raw, "mode": {"kind": raw["mode"]}}  # ``mode: shadow`` is short for ``mode: {kind: shadow}``
    r = Reader(raw, source)
    ctrl_rel = r.get("controller", Text())
    ctrl_path = (path.parent / ctrl_rel).resolve()
    controller = load_controller_config(ctrl_path)
    if controller.output.thrust_unit != "normalized":
        raise r.fail("controller", ctrl_rel, f"allowed a controller file with output.thrust_unit: normalized "
                     f"(PX4 takes normalized thrust); {ctrl_path.name} has {controller.output.thrust_unit}")
    link, vo, failsafe, preflight = _link(r.sub("link")), _vo(r.sub("vo")), _failsafe(r.sub("failsafe")), \
        _preflight(r.sub("preflight"))
    rec = r.sub("recorder")
    rotate = rec.get("rotate_mb", ROTATE_MB, ROTATE_MB_DEFAULT)
    max_total = rec.get("max_total_mb", MAX_TOTAL_MB, MAX_TOTAL_MB_DEFAULT)
    if max_total < 2 * rotate:
        raise rec.fail("max_total_mb", max_total, f"allowed >= 2 x recorder.rotate_mb = {2 * rotate:g} "
                       f"(a file can grow to twice rotate_mb before it rotates)")
    shadow = r.sub("mode").get("kind", MODE_KIND, "normal") == "shadow"
    values = r.fields(DaemonConfig, source=source, controller_path=str(ctrl_path), controller=controller, link=link,
                      vo=vo, failsafe=failsafe, preflight=preflight, shadow=shadow,
                      recorder_rotate_bytes=int(rotate * 2**20), recorder_max_total_bytes=int(max_total * 2**20),
                      margins=None, live_view=_live_view(r.sub("live_view")))
    values["margins"] = _margins(r.sub("margins"), values["rate_hz"])
    if values["socket_unix"] is None and values["socket_tcp_port"] is None:
        sock = r.sub("socket")
        raise ConfigError("socket", dict(sock.data), "socket.unix (a path) or socket.tcp_port (loopback), or both", source)
    if values["socket_tcp_port"] is not None and not values["socket_tcp_allow"]:
        raise ConfigError("socket.tcp_allow", values["socket_tcp_allow"], source=source, rule=(
            f"allowed true when socket.tcp_port is set ({values['socket_tcp_port']}): a TCP listener (127.0.0.1 only) "
            "has no peer credentials, so any local user can command the vehicle; set socket.tcp_allow: true to "
            "accept that, or use socket.unix alone"))
    r.done()
    return DaemonConfig(**values)


def load_daemon_config(path: str | pathlib.Path, overrides: Mapping[str, Any] | None = None) -> DaemonConfig:
    """Load and validate a daemon file. ``overrides``: dotted keys -> values (``{"link.url": ...}``),
    applied before validation (the CLI's ``--set KEY=VALUE``)."""
    path = pathlib.Path(path)
    try:
        return parse_daemon_config(set_dotted(load_yaml(path), overrides), path)
    except ConfigError as exc:
        raise exc.at(str(path)) from None
