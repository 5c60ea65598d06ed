"""The MAVLink link to PX4 (or sitl_mock), on pymavlink, driven by the asyncio loop.

What goes out (PX4's receiving side is ``src/modules/mavlink/mavlink_receiver.cpp``):

- HEARTBEAT at 1 Hz as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID;
- SET_ATTITUDE_TARGET: ``q`` = attitude of the FRD body in NED, ``thrust`` normalized 0..1,
  ``type_mask`` = roll, pitch and yaw rate ignored (1|2|4). In ``handle_message_set_attitude_target``
  PX4 then takes the attitude branch (ATTITUDE_IGNORE clear), sets ``yaw_sp_move_rate`` NaN,
  writes ``thrust_body[2] = -thrust`` for a multicopter (``fill_thrust``; THROTTLE_IGNORE and
  THRUST_BODY_SET clear), publishes offboard_control_mode.attitude (this keeps the offboard
  signal fresh in any mode) and the setpoint only while nav_state is OFFBOARD;
- ODOMETRY for EKF2 (``handle_message_odometry``): frame_id MAV_FRAME_LOCAL_NED, child_frame_id
  MAV_FRAME_BODY_FRD (velocity in body FRD), capture ``time_usec`` on the companion's monotonic
  clock (PX4 maps it with its TIMESYNC estimate), reset_counter, quality,
  estimator_type VIO, decimated to ``odometry_rate_hz``;
- TIMESYNC: answers PX4's requests (tc1 = 0) with our clock, and sends its own to measure the offset;
- SET_GPS_GLOBAL_ORIGIN once vision is fused (resent until PX4 reports GPS_GLOBAL_ORIGIN), and
  again after PX4 reboots (its ``time_boot_ms`` steps back, `companion.daemon.link_health`);
- COMMAND_LONG: DO_SET_MODE (OFFBOARD), NAV_LAND, ARM_DISARM; PARAM_REQUEST_READ.

What comes in is tracked in `VehicleState` (armed, PX4 main/sub mode, estimator flags, ...).

Trust on the receive side (issue 12), in `companion.daemon.link_rx`: the vehicle pinned to one
UDP address (nothing read from or sent to any other), the read drain bounded per event-loop turn.
PARAM_VALUE is kept only for the names the daemon asked for (at most `MAX_PARAMS`).
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import struct
import sys
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # ODOMETRY (id 331) exists only in MAVLink 2
from pymavlink import mavutil  # noqa: E402

from companion.daemon.config import LinkConfig  # noqa: E402 (defaults and limits declared once, there)
from companion.daemon.link_health import RebootDetector  # noqa: E402
from companion.daemon.link_tx import AttitudeTargetSender, OdometrySender  # noqa: E402
from companion.daemon.link_rx import RxGuard  # noqa: E402
from companion import frames_floats as ff  # noqa: E402
from companion.control.elementwise import as_floats  # noqa: E402
from companion.validate import default_of, spec_of  # noqa: E402

mav = mavutil.mavlink

#: PX4 main modes (px4_custom_mode.h): custom_mode = main << 16 | sub << 24.
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED", 8: "RATTITUDE"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 8: "FOLLOW", 9: "PRECLAND"}
PX4_MAIN_OFFBOARD = 6
TYPE_MASK_IGNORE_RATES = (
    mav.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | mav.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)
ESTIMATOR_POS_HORIZ_REL = 8
#: Messages whose ``time_boot_ms`` is PX4's time since boot (a step back: it rebooted, link_health).
BOOT_TIME_TYPES = frozenset({"ATTITUDE_QUATERNION", "ATTITUDE", "LOCAL_POSITION_NED", "SYSTEM_TIME",
                             "GLOBAL_POSITION_INT"})
#: At most this many parameter names are asked for (and so kept) on one link.
MAX_PARAMS = 256


def px4_mode_name(custom_mode: int) -> str:
    """"OFFBOARD", "POSCTL", "AUTO.LAND", ... from a PX4 HEARTBEAT custom_mode."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = PX4_MAIN.get(main, f"MAIN{main}")
    if main == 4:
        name += "." + PX4_AUTO_SUB.get(sub, f"SUB{sub}")
    return name


def parse_endpoint(url: str) -> tuple[str, int | None]:
    """Endpoint URL -> (pymavlink device string, baud). Raises ValueError naming the URL.

    Accepted: ``udpin:HOST:PORT``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
    ``serial:/dev/ttyTHS1:921600`` or ``/dev/ttyTHS1:921600``.
    """
    m = re.fullmatch(r"(udpin|udpout|udp|tcp):([^:]+):(\d{1,5})", url)
    if m:
        if not 0 < int(m.group(3)) < 65536:
            raise ValueError(f"link.url {url!r}: port {m.group(3)} out of range 1..65535")
        kind = "udpin" if m.group(1) == "udp" else m.group(1)
        return f"{kind}:{m.group(2)}:{m.group(3)}", None
    m = re.fullmatch(r"(?:serial:)?(/dev/[^:]+)(?::(\d+))?", url)
    if m:
        baud = int(m.group(2) or 921600)
        if baud not in (57600, 115200, 230400, 460800, 500000, 921600, 1000000, 1500000, 2000000, 3000000):
            raise ValueError(f"link.url {url!r}: baud {baud} is not a standard serial rate")
        return m.group(1), baud
    raise ValueError(
        f"link.url {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or /dev/DEVICE:BAUD"
    )


def decode_param_value(msg) -> float:
    """PARAM_VALUE -> number; PX4 sends integer parameters bytewise in the float (``MAV_PARAM_TYPE_INT32``)."""
    if msg.param_type in (mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_UINT32, mav.MAV_PARAM_TYPE_INT8,
                          mav.MAV_PARAM_TYPE_UINT8, mav.MAV_PARAM_TYPE_INT16, mav.MAV_PARAM_TYPE_UINT16):
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


def signing_of(cfg: LinkConfig):
    """The `companion.signing.Signing` of a link config (``link.signing``), None while it is off."""
    if cfg.signing_key_file is None:
        return None
    from companion.signing import Signing, message_ids  # noqa: PLC0415

    return Signing.from_files(cfg.signing_key_file, cfg.signing_timestamp_file, link_id=cfg.signing_link_id,
                              allow_unsigned=message_ids(cfg.signing_allow_unsigned))


@dataclass(frozen=True)
class VehicleState:
    """What the vehicle last told us. Times are the companion's monotonic seconds."""

    heartbeat_t_s: float = -math.inf
    armed: bool = False
    custom_mode: int = 0
    mode: str = "UNKNOWN"
    system_status: int = 0
    estimator_flags: int = 0
    local_position_t_s: float = -math.inf
    p_ned_m: tuple = (math.nan, math.nan, math.nan)
    q_ned_frd: tuple = (math.nan, math.nan, math.nan, math.nan)
    attitude_t_s: float = -math.inf
    origin_set: bool = False
    timesync_offset_ns: float = math.nan
    timesync_rtt_ms: float = math.nan

    @property
    def in_offboard(self) -> bool:
        return ((self.custom_mode >> 16) & 0xFF) == PX4_MAIN_OFFBOARD

    def heartbeat_fresh(self, now_s: float, timeout_s: float = 3.0) -> bool:
        return now_s - self.heartbeat_t_s < timeout_s

    def position_valid(self, now_s: float) -> bool:
        return bool(self.estimator_flags & ESTIMATOR_POS_HORIZ_REL) or now_s - self.local_position_t_s < 1.0


@dataclass
class LinkStats:
    rx_msgs: int = 0
    tx_msgs: int = 0
    setpoints_sent: int = 0
    setpoints_refused: int = 0
    odometry_sent: int = 0
    handler_errors: int = 0
    last_error: str = ""
    rx_t0_s: float = field(default_factory=time.monotonic)
    rx_datagrams: int = 0
    bad_frames: int = 0  # BAD_DATA: not MAVLink, bad CRC, unknown id; signing on: unsigned / forged / replayed
    foreign_datagrams: int = 0  # from an address other than the pinned vehicle's: dropped unparsed
    unpinned_dropped: int = 0  # before the vehicle's address was known: datagrams without a vehicle frame
    params_ignored: int = 0  # PARAM_VALUE for a name the daemon did not ask for
    rx_yields: int = 0  # read drains cut by the budget (the rest read on the next loop turn)
    vehicle_msgs: int = 0  # frames of the vehicle's sysid/compid (for the loss figure)
    vehicle_duplicates: int = 0  # of those, sequence numbers received twice (link_health.SeqLoss)
    vehicle_reboots: int = 0  # PX4 booted again while the daemon ran (link_health.RebootDetector)


class Link(RxGuard):
    """One pymavlink connection read with ``loop.add_reader`` (no thread, never blocks the loop).

    ``clock_ns`` is the process's one monotonic clock; ODOMETRY and TIMESYNC use it.
    ``on_message(msg)`` sees every message (telemetry recording, VO from compid 197, params).
    """

    def __init__(
        self,
        url: str,
        *,
        sysid: int = default_of(LinkConfig, "sysid"),
        compid: int = default_of(LinkConfig, "compid"),
        target_sysid: int = default_of(LinkConfig, "target_sysid"),
        target_compid: int = default_of(LinkConfig, "target_compid"),
        odometry_rate_hz: float = default_of(LinkConfig, "odometry_rate_hz"),
        origin_lat_lon_alt: tuple[float, float, float] = default_of(LinkConfig, "origin_lat_lon_alt"),
        clock_ns: Callable[[], int] = time.monotonic_ns,
        vehicle_address: str | None = default_of(LinkConfig, "vehicle_address"),
        rx_budget: int = default_of(LinkConfig, "rx_budget"),
        rx_budget_ms: float = default_of(LinkConfig, "rx_budget_ms"),
        signing=None,
    ) -> None:
        """``signing``: a `companion.signing.Signing` (MAVLink 2 signing on this link) or None."""
        device, baud = parse_endpoint(url)
        spec_of(LinkConfig, "odometry_rate_hz").check("link.odometry_rate_hz", odometry_rate_hz)  # the config's range
        spec_of(LinkConfig, "vehicle_address").check("link.vehicle_address", vehicle_address)
        spec_of(LinkConfig, "rx_budget").check("link.rx_budget", rx_budget)
        spec_of(LinkConfig, "rx_budget_ms").check("link.rx_budget_ms", rx_budget_ms)
        kw = {"baud": baud} if baud else {}
        self.conn = mavutil.mavlink_connection(device, source_system=sysid, source_component=compid,
                                               dialect="common", autoreconnect=True, **kw)
        if self.conn.WIRE_PROTOCOL_VERSION != "2.0":
            raise RuntimeError("pymavlink was imported for MAVLink 1 before companion.daemon.link; set MAVLINK20=1")
        self.signing = signing
        if signing is not None:
            signing.attach(self.conn.mav)  # sign what we send; refuse unsigned / forged / replayed frames
        dialect = sys.modules[type(self.conn.mav).__module__]
        self._attitude_tx = AttitudeTargetSender(self.conn.mav, dialect)  # framed without pymavlink's objects
        self._odometry_tx = OdometrySender(self.conn.mav, dialect)
        self.url = url
        self.target_sysid, self.target_compid = target_sysid, target_compid
        self.clock_ns = clock_ns
        self.t0_ns = clock_ns()
        self.odometry_period_us = int(1e6 / odometry_rate_hz)
        self.origin = origin_lat_lon_alt
        self.vehicle = VehicleState()
        self.stats = LinkStats()
        self.on_message: list[Callable] = []
        self.params: dict[str, float] = {}  # only names asked for (`read_param`), at most MAX_PARAMS
        self._param_names: set[str] = set()
        self._param_waiters: dict[str, asyncio.Future] = {}
        self._init_rx(vehicle_address, rx_budget, rx_budget_ms)  # the vehicle's address, the read budget
        self._last_odom_us = -(10**18)
        self._origin_sent_t_s = -math.inf
        self.origin_required = False  # once sent (or after a reboot): preflight waits for GPS_GLOBAL_ORIGIN
        self.reboot = RebootDetector()
        self._tasks: list[asyncio.Task] = []

    # ------------------------------------------------------------------ lifecycle
    def now_s(self) -> float:
        return self.clock_ns() * 1e-9

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        loop.add_reader(self.conn.fd, self._on_readable)
        self._tasks = [asyncio.create_task(self._periodic())]

    async def close(self) -> None:
        try:
            asyncio.get_running_loop().remove_reader(self.conn.fd)
        except Exception:
            pass
        for t in self._tasks:
            t.cancel()
        if self.signing is not None:
            try:
                self.signing.save()  # the timestamps outlive us: a frame of this run is a replay in the next
            except OSError as exc:
                self.stats.last_error = f"signing timestamps not saved: {exc}"
        self.conn.close()

    def signing_status(self) -> dict | None:
        """Signing counters (`companion.signing.SigningCounters`), None with signing off."""
        return None if self.signing is None else self.signing.snapshot()

    # ------------------------------------------------------------------ receive (drain and trust: companion.daemon.link_rx)
    def _handle(self, msg) -> None:
        t = msg.get_type()
        now = self.now_s()
        from_vehicle = msg.get_srcSystem() == self.target_sysid and msg.get_srcComponent() == self.target_compid
        if from_vehicle and t in BOOT_TIME_TYPES and self.reboot.boot_time(msg.time_boot_ms):
            self._vehicle_rebooted(msg)
        v = self.vehicle
        if t == "HEARTBEAT" and from_vehicle and msg.autopilot != mav.MAV_AUTOPILOT_INVALID:
            self.vehicle = replace(v, heartbeat_t_s=now, armed=bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED),
                                   custom_mode=msg.custom_mode, mode=px4_mode_name(msg.custom_mode),
                                   system_status=msg.system_status)
        elif t == "ESTIMATOR_STATUS" and from_vehicle:
            self.vehicle = replace(v, estimator_flags=msg.flags)
        elif t == "LOCAL_POSITION_NED" and from_vehicle:
            self.vehicle = replace(v, local_position_t_s=now, p_ned_m=(msg.x, msg.y, msg.z))
        elif t == "ATTITUDE_QUATERNION" and from_vehicle:
            self.vehicle = replace(v, attitude_t_s=now, q_ned_frd=(msg.q1, msg.q2, msg.q3, msg.q4))
        elif t == "GPS_GLOBAL_ORIGIN" and from_vehicle:
            self.vehicle = replace(v, origin_set=True)
        elif t == "TIMESYNC":
            now_ns = self.clock_ns()
            if msg.tc1 == 0:  # a request: answer with our clock (PX4 uses it to map our timestamps)
                self.conn.mav.timesync_send(now_ns, msg.ts1)
                self.stats.tx_msgs += 1
            elif from_vehicle:  # the answer to ours: ts1 is our send time
                rtt_ns = now_ns - msg.ts1
                if 0 <= rtt_ns < 1e9:
                    offset = msg.tc1 - (msg.ts1 + now_ns) / 2
                    self.vehicle = replace(v, timesync_offset_ns=offset, timesync_rtt_ms=rtt_ns / 1e6)
        elif t == "PARAM_VALUE" and from_vehicle:
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else msg.param_id.decode().rstrip("\x00")
            if name not in self._param_names:  # only what was asked for: bounded, and nobody forges the rest
                self.stats.params_ignored += 1
                return
            self.params[name] = decode_param_value(msg)
            fut = self._param_waiters.pop(name, None)
            if fut is not None and not fut.done():
                fut.set_result(self.params[name])

    def _vehicle_rebooted(self, msg) -> None:
        """PX4 booted again (its ``time_boot_ms`` stepped back): what it knew is gone. Its EKF origin
        (resent by `_periodic` once it has a local position again; preflight fails until PX4 reports
        GPS_GLOBAL_ORIGIN), the parameters read (read again by the next preflight), its estimator and
        TIMESYNC state, its sequence counter."""
        self.stats.vehicle_reboots += 1
        self.vehicle = replace(self.vehicle, origin_set=False, estimator_flags=0, local_position_t_s=-math.inf,
                               timesync_offset_ns=math.nan, timesync_rtt_ms=math.nan)
        self._origin_sent_t_s = -math.inf
        self.origin_required = True
        self.params.clear()
        self.seq_loss.reset()
        self._event("vehicle_reboot", f"{msg.get_type()}.time_boot_ms went back to {msg.time_boot_ms} ms: the vehicle "
                                      "rebooted; GPS origin and parameters reset (origin resent, preflight waits "
                                      f"for GPS_GLOBAL_ORIGIN; reboot {self.stats.vehicle_reboots})")

    # ------------------------------------------------------------------ periodic
    async def _periodic(self) -> None:
        while True:
            if self.signing is not None and self.signing.due():  # every companion.signing.SAVE_INTERVAL_S
                ts, streams = self.signing.checkpoint()
                try:  # the write and its fsync on a worker thread: a slow disk never stalls the loop
                    await asyncio.get_running_loop().run_in_executor(None, self.signing.store.save, ts, streams)
                except OSError as exc:
                    self.stats.last_error = f"signing timestamps not saved: {exc}"
            self.send_heartbeat()
            self.conn.mav.timesync_send(0, self.clock_ns())
            self.stats.tx_msgs += 1
            now = self.now_s()
            if (not self.vehicle.origin_set and self.vehicle.position_valid(now)
                    and self.stats.odometry_sent > 0 and now - self._origin_sent_t_s > 5.0):
                self.send_global_origin()
            await asyncio.sleep(1.0)

    # ------------------------------------------------------------------ send
    def send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, mav.MAV_STATE_ACTIVE)
        self.stats.tx_msgs += 1

    def send_global_origin(self) -> None:
        lat, lon, alt = self.origin
        self.conn.mav.set_gps_global_origin_send(self.target_sysid, int(lat * 1e7), int(lon * 1e7), int(alt * 1000),
                                                 self.clock_ns() // 1000)
        self._origin_sent_t_s = self.now_s()
        self.origin_required = True
        self.stats.tx_msgs += 1

    def send_attitude_target(self, q_ned_frd: np.ndarray, thrust_norm: float) -> bool:
        """SET_ATTITUDE_TARGET with attitude (FRD in NED, unit quaternion) + normalized thrust 0..1,
        body rates ignored. True if sent.

        The daemon never offers a non-finite command (``loop.control_step`` marks it and the
        NaN failsafe lands); this is the last line of that rule: a command with a non-finite
        value, a thrust outside [0, 1] or a quaternion that is not unit is refused here, counted in
        ``stats.setpoints_refused``, and nothing goes on the wire."""
        q = q_ned_frd.tolist() if type(q_ned_frd) is np.ndarray else [float(x) for x in q_ned_frd]
        thrust = float(thrust_norm)
        if not (len(q) == 4 and all(map(math.isfinite, q)) and math.isfinite(thrust) and 0.0 <= thrust <= 1.0
                and abs(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] - 1.0) < 1e-3):
            self.stats.setpoints_refused += 1
            self.stats.last_error = f"setpoint refused: q={q} thrust={thrust}"
            return False
        self._attitude_tx.send(  # pymavlink's frame, built without its message objects (companion.daemon.link_tx)
            int((self.clock_ns() - self.t0_ns) // 1_000_000) & 0xFFFFFFFF,
            self.target_sysid, self.target_compid, TYPE_MASK_IGNORE_RATES,
            q, 0.0, 0.0, 0.0, thrust)
        self.stats.setpoints_sent += 1
        self.stats.tx_msgs += 1
        return True

    def forward_odometry(self, pose, pose_var_m2: float = math.nan, force: bool = False) -> bool:
        """Send a VO pose (ENU/FLU, VO frame) to PX4 as ODOMETRY in NED/FRD, decimated. True if sent."""
        if not force and pose.capture_time_us - self._last_odom_us < self.odometry_period_us:
            return False
        self._last_odom_us = pose.capture_time_us
        (e, n, u), q_enu_flu = as_floats(pose.p_enu_m), as_floats(pose.q_enu_flu)  # on floats (companion.frames_floats)
        vx, vy, vz = ff.mat_vec(ff.transpose(ff.quat_to_rot(q_enu_flu)), as_floats(pose.v_enu_m_s))  # body FLU
        wx, wy, wz = as_floats(pose.omega_flu_rad_s)
        pose_cov = [math.nan] * 21
        if math.isfinite(pose_var_m2):
            pose_cov[0] = pose_cov[6] = pose_cov[11] = float(pose_var_m2)
        self._odometry_tx.send(  # pymavlink's frame, built without its message objects (companion.daemon.link_tx)
            int(pose.capture_time_us), mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD,
            n, e, -u, list(ff.q_ned_frd_from_q_enu_flu(q_enu_flu)),  # NED position, FRD-in-NED attitude
            vx, -vy, -vz, wx, -wy, -wz,  # FLU -> FRD
            pose_cov, [math.nan] * 21, pose.reset_counter & 0xFF, mav.MAV_ESTIMATOR_TYPE_VIO,
            max(0, min(100, pose.quality)) if pose.quality >= 0 else 0)
        self.stats.odometry_sent += 1
        self.stats.tx_msgs += 1
        return True

    def command(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.target_sysid, self.target_compid, command, 0, *p)
        self.stats.tx_msgs += 1

    def set_message_interval(self, msg_id: int, interval_us: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this link (-1 disables the stream)."""
        self.command(mav.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us)

    def request_offboard(self) -> None:
        self.command(mav.MAV_CMD_DO_SET_MODE, mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0)

    def request_land(self) -> None:
        self.command(mav.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def arm(self, arm: bool = True) -> None:
        self.command(mav.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    async def read_param(self, name: str, timeout_s: float = 2.0, retries: int = 3) -> float:
        """PARAM_REQUEST_READ by name; raises TimeoutError naming the parameter (ValueError beyond
        `MAX_PARAMS` names: the names asked for are the only ones kept)."""
        if name not in self._param_names:
            if len(self._param_names) >= MAX_PARAMS:
                raise ValueError(f"parameter {name}: more than {MAX_PARAMS} parameter names asked for on one link")
            self._param_names.add(name)
        for _ in range(retries):
            fut = asyncio.get_running_loop().create_future()
            self._param_waiters[name] = fut
            self.conn.mav.param_request_read_send(self.target_sysid, self.target_compid, name.encode(), -1)
            try:
                return await asyncio.wait_for(fut, timeout_s / retries)
            except asyncio.TimeoutError:
                continue
        raise TimeoutError(f"parameter {name}: no PARAM_VALUE from {self.target_sysid}/{self.target_compid} in {timeout_s} s")

    def link_quality(self) -> dict:
        """Over the last ``seq_loss.window_s``: the vehicle's messages per second and their loss from its
        sequence numbers (duplicates and reordered frames are not loss: `companion.daemon.link_health`)."""
        f = self.seq_loss.figures(self.now_s())
        elapsed = max(1e-3, min(f["window_s"], time.monotonic() - self.stats.rx_t0_s))
        return {"rx_hz": f["received"] / elapsed, "loss_pct": f["loss_pct"], "lost": f["lost"],
                "duplicates": f["duplicates"], "window_s": f["window_s"]}
