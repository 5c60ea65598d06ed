"""VO in: camera UDP datagrams, MAVLink ODOMETRY from a VIO component, replay from MCAP.

Every source produces `VoPose`: the *vehicle body* (FLU) pose in the VIO world expressed as ENU,
converted once here, at the edge.

Frames
------
The VIO world (``companion.vo``) is gravity-aligned, x forward where tracking started, y left,
z up: read as north-west-up. PX4 with vision yaw fusion takes the VIO world as its local frame
with x = north, so the ENU world of the controller is the VIO world rotated by +90 deg about z:
``p_enu = R_ENU_VIO @ p_vio`` (east = -y_vio, north = x_vio, up = z_vio). Then
``enu_to_ned(p_enu)`` is ``[x_vio, -y_vio, -z_vio]``, the frame PX4 fuses. The camera's mounting
on the vehicle is ``R_body_cam`` (camera axes in body FLU axes) and the lever arm
``t_body_cam_m`` (camera origin in body FLU, metres): the body attitude is
``R_vio_body = R_vio_cam @ R_body_cam.T`` and the body origin ``p_cam - R_vio_body @ t``.

MAVLink ODOMETRY from a VIO component (by default the vehicle's sysid, compid 197; configurable)
is read as PX4 reads it (``mavlink_receiver.cpp::handle_message_odometry``): pose of the camera
FRD body in MAV_FRAME_LOCAL_NED (north-referenced) or MAV_FRAME_LOCAL_FRD (a VIO world with an
arbitrary heading, which the daemon aligns to PX4's heading, see ``rotate_pose_yaw``), velocity
in the body frame when ``child_frame_id`` is MAV_FRAME_BODY_FRD, else in the local frame;
position variance from the pose covariance diagonal; converted to ENU/FLU, then the same
mounting is applied. Capture times come mapped onto the companion's clock
(``companion.daemon.vo_clock``): every sender stamps on its own clock.

`VoGate` rejects NaN/inf, a velocity above ``max_speed_m_s`` and a jump without a reset (never
taken as motion, however long the rejections last: `GateLimits`); a
reset_counter change is accepted and flagged (the estimate re-bases, see
``companion.daemon.estimate``) only with a bounded jump and at a bounded rate. `UdpVoSource` takes
datagrams from one sender only (``accept``: the daemon's pin, `companion.daemon.vo_intake.SenderPin`).
"""

from __future__ import annotations

import asyncio
import math
import socket
from dataclasses import dataclass, replace
from typing import Callable, Iterator

import numpy as np

from companion import vo
from companion.daemon.config import VoConfig
from companion.frames import (
    frd_to_flu,
    ned_to_enu,
    q_enu_flu_from_q_ned_frd,
    quat_normalize,
    quat_to_rot,
    rot_to_quat,
)
from companion.validate import default_of

#: VIO world (x forward, y left, z up; read as north-west-up) -> ENU.
R_ENU_VIO = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: MAVLink component id of a visual-inertial odometry source (MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
VIO_COMPID = 197


@dataclass(frozen=True)
class CameraMount:
    """How the camera sits on the vehicle: ``R_body_cam`` (camera axes in body FLU), lever arm (m, FLU)."""

    R_body_cam: np.ndarray
    t_body_cam_m: np.ndarray

    @staticmethod
    def identity() -> "CameraMount":
        return CameraMount(np.eye(3), np.zeros(3))

    @staticmethod
    def from_rpy_deg(rpy_deg, t_body_cam_m=(0.0, 0.0, 0.0)) -> "CameraMount":
        """Mounting from roll, pitch, yaw of the camera in the body frame (degrees, intrinsic Z-Y-X)."""
        from companion.frames import quat_from_euler

        r, p, y = (math.radians(float(a)) for a in rpy_deg)
        return CameraMount(quat_to_rot(quat_from_euler(r, p, y)), np.asarray(t_body_cam_m, dtype=float))


@dataclass(frozen=True)
class VoPose:
    """The vehicle body (FLU) in the VO's ENU-read world, at the camera's capture time.

    ``capture_time_us`` is the companion's CLOCK_MONOTONIC in microseconds.
    """

    seq: int
    capture_time_us: int
    p_enu_m: np.ndarray
    q_enu_flu: np.ndarray
    v_enu_m_s: np.ndarray
    omega_flu_rad_s: np.ndarray
    reset_counter: int
    quality: int
    source: str
    stamp_us: int = -1  # the sender's own stamp (its clock), before mapping; -1 = not kept
    frame: str = "vio"  # "vio" (datagram world), "ned" (LOCAL_NED) or "frd" (LOCAL_FRD: arbitrary heading)
    pose_var_m2: float = math.nan  # position variance (m^2) from the sender, NaN if unknown

    def is_finite(self) -> bool:
        return vo.all_finite(self.p_enu_m, self.q_enu_flu, self.v_enu_m_s, self.omega_flu_rad_s)

    def record(self, accepted: bool, reason: str) -> dict:
        """The /vo MCAP record."""
        return {
            "seq": self.seq,
            "capture_time_us": self.capture_time_us,
            "stamp_us": self.stamp_us,
            "frame": self.frame,
            "pose_var_m2": self.pose_var_m2 if math.isfinite(self.pose_var_m2) else None,
            "source": self.source,
            "reset_counter": self.reset_counter,
            "quality": self.quality,
            "p_enu_m": self.p_enu_m,
            "q_enu_flu": self.q_enu_flu,
            "v_enu_m_s": self.v_enu_m_s,
            "omega_flu_rad_s": self.omega_flu_rad_s,
            "accepted": accepted,
            "reason": reason,
        }


def _apply_mount(
    p_w_cam: np.ndarray, R_w_cam: np.ndarray, v_w_cam: np.ndarray, omega_cam: np.ndarray, mount: CameraMount
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Camera pose in a world -> body pose in the same world (attitude, lever arm, velocity)."""
    R_w_body = R_w_cam @ mount.R_body_cam.T
    omega_body = mount.R_body_cam @ omega_cam
    lever_w = R_w_body @ mount.t_body_cam_m
    p = p_w_cam - lever_w
    v = v_w_cam - R_w_body @ np.cross(omega_body, mount.t_body_cam_m)
    return p, R_w_body, v, omega_body


def pose_from_datagram(sample: vo.VoSample, mount: CameraMount) -> VoPose:
    """Convert a decoded camera datagram to the vehicle body pose in ENU (NaN passes through)."""
    if sample.is_finite():
        R_vio_cam = quat_to_rot(quat_normalize(sample.q_vio_cam))
        p, R_vio_body, v, w = _apply_mount(sample.p_vio_m, R_vio_cam, sample.v_vio_m_s, sample.omega_cam_rad_s, mount)
        p_enu, v_enu = R_ENU_VIO @ p, R_ENU_VIO @ v
        q = rot_to_quat(R_ENU_VIO @ R_vio_body)
    else:
        nan3 = np.full(3, np.nan)
        p_enu, v_enu, w, q = nan3, nan3, nan3, np.full(4, np.nan)
    return VoPose(
        seq=sample.seq,
        capture_time_us=sample.capture_time_us,
        p_enu_m=p_enu,
        q_enu_flu=q,
        v_enu_m_s=v_enu,
        omega_flu_rad_s=w,
        reset_counter=sample.reset_counter,
        quality=sample.quality,
        source="udp",
        stamp_us=sample.capture_time_us,
        frame="vio",
        pose_var_m2=float(sample.pose_var_m2),
    )


# MAV_FRAME values PX4's handle_message_odometry distinguishes.
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20


def _quality_from_mavlink(q: int) -> int:
    """ODOMETRY.quality (common.xml: -1 = odometry has failed, 0 = unknown, 1..100) in the
    datagram's convention that `VoGate` reads (0 = lost, -1 = unknown, 1..100)."""
    return 0 if q < 0 else -1 if q == 0 else q


#: ODOMETRY.frame_id values read (PX4 handle_message_odometry also maps LOCAL_ENU/FLU; no VIO sends them).
POSE_FRAMES = {MAV_FRAME_LOCAL_NED: "ned", MAV_FRAME_LOCAL_FRD: "frd"}
#: child_frame_id values with a velocity this reads: body FRD, or the pose's local frame.
VELOCITY_FRAMES = (MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD)


def odometry_pose_var_m2(msg) -> float:
    """Position variance (m^2) from ODOMETRY.pose_covariance (x, y, z diagonal: entries 0, 6, 11, as PX4
    reads them); NaN when the first entry is NaN (MAVLink: unknown)."""
    cov = list(getattr(msg, "pose_covariance", []) or [])
    if len(cov) < 12 or not all(math.isfinite(float(cov[i])) for i in (0, 6, 11)):
        return math.nan
    v = max(float(cov[0]), float(cov[6]), float(cov[11]))
    return v if v >= 0 else math.nan


def odometry_problem(msg) -> str:
    """Why an ODOMETRY cannot be used ("" if it can): frames outside what this reads."""
    if msg.frame_id not in POSE_FRAMES:
        return f"ODOMETRY frame_id {msg.frame_id} not supported (MAV_FRAME_LOCAL_NED 1 or MAV_FRAME_LOCAL_FRD 20)"
    if msg.child_frame_id not in VELOCITY_FRAMES:
        return (f"ODOMETRY child_frame_id {msg.child_frame_id} not supported (MAV_FRAME_BODY_FRD 12, "
                "or the local frame 1/20)")
    return ""


def pose_from_odometry(msg, mount: CameraMount, capture_time_us: int | None = None) -> VoPose:
    """Convert a pymavlink ODOMETRY message (camera FRD in local NED/FRD) to the vehicle body in ENU.

    ``capture_time_us``: the sender's ``time_usec`` already mapped onto the companion's monotonic
    clock (``companion.daemon.vo_clock``); None keeps ``time_usec`` as it is (a sender on our clock).
    Pose in MAV_FRAME_LOCAL_NED or LOCAL_FRD (FRD: same axes convention, heading arbitrary; the
    caller aligns its yaw, ``frame`` says which); velocity in MAV_FRAME_BODY_FRD (``child_frame_id``
    12) or in the local frame (1 or 20), as PX4's ``handle_message_odometry`` reads them. An
    unsupported frame gives a NaN pose (rejected by the gate, counted).
    """
    p_ned = np.array([msg.x, msg.y, msg.z], dtype=float)
    q_ned_frd = np.array(msg.q, dtype=float)
    v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    omega_frd = np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float)
    finite = np.all(np.isfinite(p_ned)) and np.all(np.isfinite(q_ned_frd)) and np.all(np.isfinite(v))
    if not np.all(np.isfinite(omega_frd)):
        omega_frd = np.zeros(3)  # PX4: angular speed optional
    if finite and np.linalg.norm(q_ned_frd) > 0.5 and not odometry_problem(msg):
        q_enu_cam = q_enu_flu_from_q_ned_frd(quat_normalize(q_ned_frd))
        R_enu_cam = quat_to_rot(q_enu_cam)
        if msg.child_frame_id == MAV_FRAME_BODY_FRD:
            v_enu = R_enu_cam @ frd_to_flu(v)
        else:
            v_enu = ned_to_enu(v)
        p, R_enu_body, v_enu, w = _apply_mount(ned_to_enu(p_ned), R_enu_cam, v_enu, frd_to_flu(omega_frd), mount)
        q = rot_to_quat(R_enu_body)
        p_enu = p
    else:
        nan3 = np.full(3, np.nan)
        p_enu, v_enu, w, q = nan3, nan3, nan3, np.full(4, np.nan)
    stamp = int(msg.time_usec)
    return VoPose(
        seq=0,
        capture_time_us=stamp if capture_time_us is None else int(capture_time_us),
        p_enu_m=p_enu,
        q_enu_flu=q,
        v_enu_m_s=v_enu,
        omega_flu_rad_s=w,
        reset_counter=int(getattr(msg, "reset_counter", 0)),
        quality=_quality_from_mavlink(int(getattr(msg, "quality", 100))),
        source="mavlink",
        stamp_us=stamp,
        frame=POSE_FRAMES.get(msg.frame_id, str(msg.frame_id)),
        pose_var_m2=odometry_pose_var_m2(msg),
    )


def rotate_pose_yaw(pose: VoPose, yaw_rad: float) -> VoPose:
    """The same pose in a world rotated by ``yaw_rad`` about z (ENU, CCW): position, attitude, velocity."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    q = rot_to_quat(R @ quat_to_rot(pose.q_enu_flu)) if pose.is_finite() else pose.q_enu_flu
    return replace(pose, p_enu_m=R @ pose.p_enu_m, q_enu_flu=q, v_enu_m_s=R @ pose.v_enu_m_s)


@dataclass(frozen=True)
class GateLimits:
    """What `VoGate` accepts: a pose more than ``max_jump_m + max_speed_m_s * min(dt, jump_dt_max_s)``
    from where the last accepted pose's velocity puts it needs a reset (``dt``: since that pose; the
    cap keeps a run of rejected samples from widening the allowance until a jump fits); a velocity
    above ``max_speed_m_s`` is never accepted; a reset is accepted only with a jump of at most
    ``reset_max_jump_m`` from the last accepted pose and at least ``reset_min_interval_s`` (capture
    time) after the previous accepted reset. After a dropout (no pose rejected for a jump since the
    last accepted one) the vehicle may really have moved: the allowance is then uncapped. Poses that
    jumped are taken again (``reacquired``) only when the caller allows it (on the ground,
    disarmed) and they have agreed with each other for ``reacquire_after_s``."""

    max_jump_m: float = default_of(VoConfig, "max_jump_m")  # declared once: vo.gate.* in the daemon config
    max_speed_m_s: float = default_of(VoConfig, "max_speed_m_s")
    min_quality: int = 1
    reset_max_jump_m: float = default_of(VoConfig, "reset_max_jump_m")
    reset_min_interval_s: float = default_of(VoConfig, "reset_min_interval_s")
    jump_dt_max_s: float = default_of(VoConfig, "jump_dt_max_s")
    reacquire_after_s: float = default_of(VoConfig, "reacquire_after_s")

    @staticmethod
    def of(cfg: VoConfig) -> "GateLimits":
        """The limits of a daemon config's ``vo.gate``."""
        return GateLimits(cfg.max_jump_m, cfg.max_speed_m_s, reset_max_jump_m=cfg.reset_max_jump_m,
                          reset_min_interval_s=cfg.reset_min_interval_s, jump_dt_max_s=cfg.jump_dt_max_s,
                          reacquire_after_s=cfg.reacquire_after_s)


class VoGate:
    """Accepts or rejects poses in order. Returns (accepted, reason); reason "reset" marks a re-base.

    A reset_counter change is the sender saying "new VO world": the estimate re-bases and PX4 is
    told. Since a reset moves the estimate's frame, it is the strongest thing a VO sender can do,
    so it is bounded: the jump from the last accepted pose (``reset_max_jump_m``), the velocity
    (``max_speed_m_s``, as for every pose) and the rate (``reset_min_interval_s``). A rejected
    reset leaves the gate on the old world: later poses of the new world are judged as resets again
    (accepted once they satisfy the bounds; if they never do, VO goes stale and its failsafe acts).
    A jump without a reset is never taken as motion (`GateLimits`): in flight VO goes stale and its
    failsafe lands; on the ground the consistent new poses are ``reacquired`` (reason starts so).
    """

    def __init__(self, limits: GateLimits = GateLimits()) -> None:
        self.limits = limits
        self._last: VoPose | None = None
        self._last_reset_us: int | None = None
        self._chain: tuple[int, VoPose] | None = None  # (first capture us, last pose) of agreeing jumped poses
        self.rejected = 0
        self.resets_rejected = 0
        self.jumps_rejected = 0
        self.reacquired = 0

    def _reject(self, reason: str, reset: bool = False) -> tuple[bool, str]:
        self.rejected += 1
        self.resets_rejected += int(reset)
        return False, reason

    def _allowed_m(self, dt_s: float, capped: bool) -> float:
        lim = self.limits
        return lim.max_jump_m + lim.max_speed_m_s * (min(dt_s, lim.jump_dt_max_s) if capped else dt_s)

    def _jumped(self, pose: VoPose, text: str, may_reacquire: bool) -> tuple[bool, str]:
        """A pose that jumped from the last accepted one: rejected, or (on the ground) reacquired once the
        jumped poses have agreed with each other for ``reacquire_after_s``."""
        chain = self._chain
        if chain is not None:
            dt_s = (pose.capture_time_us - chain[1].capture_time_us) * 1e-6
            agrees = dt_s > 0 and float(np.linalg.norm(pose.p_enu_m - chain[1].p_enu_m)) <= self._allowed_m(dt_s, True)
            chain = (chain[0], pose) if agrees else None
        self._chain = chain or (pose.capture_time_us, pose)
        agreed_s = (pose.capture_time_us - self._chain[0]) * 1e-6
        if may_reacquire and agreed_s >= self.limits.reacquire_after_s:
            self._last, self._chain = pose, None
            self.reacquired += 1
            return True, f"reacquired on the ground after {agreed_s:.2f} s of agreeing poses ({text})"
        self.jumps_rejected += 1
        return self._reject(text)

    def check(self, pose: VoPose, may_reacquire: bool = False) -> tuple[bool, str]:
        """``may_reacquire``: poses that jumped may be taken again (the vehicle is on the ground, disarmed)."""
        lim = self.limits
        if not pose.is_finite():
            return self._reject("non-finite")
        if 0 <= pose.quality < lim.min_quality:
            return self._reject(f"quality {pose.quality} < {lim.min_quality}")
        speed = float(np.linalg.norm(pose.v_enu_m_s))
        last = self._last
        reset = last is not None and pose.reset_counter != last.reset_counter
        if speed > lim.max_speed_m_s:
            return self._reject(f"velocity {speed:.2f} m/s > max_speed_m_s {lim.max_speed_m_s:g}", reset)
        if last is not None:
            dt_s = (pose.capture_time_us - last.capture_time_us) * 1e-6
            if dt_s <= 0:
                return self._reject(f"capture time not increasing ({dt_s * 1e3:.1f} ms)", reset)
            if not reset:
                p_pred = last.p_enu_m + 0.5 * (last.v_enu_m_s + pose.v_enu_m_s) * dt_s  # where its velocity puts it
                jump_m = float(np.linalg.norm(pose.p_enu_m - p_pred))
                allowed_m = self._allowed_m(dt_s, capped=self._chain is not None)
                if jump_m > allowed_m:
                    return self._jumped(pose, f"jump {jump_m:.2f} m in {dt_s * 1e3:.0f} ms without reset "
                                              f"(allowed {allowed_m:.2f} m)", may_reacquire)
            else:
                jump_m = float(np.linalg.norm(pose.p_enu_m - last.p_enu_m))
                if jump_m > lim.reset_max_jump_m:
                    return self._reject(f"reset with a jump of {jump_m:.2f} m > reset_max_jump_m "
                                        f"{lim.reset_max_jump_m:g}", True)
                if self._last_reset_us is not None:
                    since_s = (pose.capture_time_us - self._last_reset_us) * 1e-6
                    if since_s < lim.reset_min_interval_s:
                        return self._reject(f"reset {since_s:.3f} s after the previous one < reset_min_interval_s "
                                            f"{lim.reset_min_interval_s:g}", True)
                self._last_reset_us = pose.capture_time_us
        self._last, self._chain = pose, None
        return True, "reset" if reset else "ok"


class UdpVoSource(asyncio.DatagramProtocol):
    """Camera datagrams on a UDP port; calls ``on_pose(pose)`` or ``on_error(text)`` for each datagram.

    ``accept(addr)`` (optional) is asked first, for every datagram: False drops it before it is
    decoded (a datagram from anyone but the pinned camera, `companion.daemon.vo_intake.SenderPin`)."""

    def __init__(self, mount: CameraMount, on_pose: Callable[[VoPose], None], on_error: Callable[[str], None],
                 accept: Callable[[tuple], bool] | None = None) -> None:
        self.mount = mount
        self.on_pose = on_pose
        self.on_error = on_error
        self.accept = accept
        self.transport = None

    @classmethod
    async def open(cls, host: str, port: int, mount: CameraMount, on_pose, on_error, accept=None) -> "UdpVoSource":
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # no SO_REUSEADDR: a second daemon on the same camera port must fail, not share the samples
        sock.bind((host, port))
        _, proto = await loop.create_datagram_endpoint(lambda: cls(mount, on_pose, on_error, accept), sock=sock)
        return proto

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        if self.accept is not None and not self.accept(addr):
            return
        try:
            sample = vo.decode(data)
        except vo.VoDecodeError as exc:
            self.on_error(str(exc))
            return
        self.on_pose(pose_from_datagram(sample, self.mount))

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


def replay_poses(path: str) -> Iterator[VoPose]:
    """The /vo records of a recorded MCAP (accepted or not) as `VoPose`, in recorded order."""
    from companion.daemon.recorder import read_mcap

    def arr(v, n):
        return np.array([np.nan if x is None else x for x in v], dtype=float) if v else np.full(n, np.nan)

    for _, m in read_mcap(path).messages["/vo"]:
        yield VoPose(
            seq=int(m["seq"]),
            capture_time_us=int(m["capture_time_us"]),
            p_enu_m=arr(m.get("p_enu_m"), 3),
            q_enu_flu=arr(m.get("q_enu_flu"), 4),
            v_enu_m_s=arr(m.get("v_enu_m_s"), 3),
            omega_flu_rad_s=arr(m.get("omega_flu_rad_s"), 3),
            reset_counter=int(m["reset_counter"]),
            quality=int(m["quality"]),
            source="replay",
            frame=str(m.get("frame", "vio")),
        )


async def replay_source(path: str, on_pose: Callable[[VoPose], None], clock_us: Callable[[], int], speed: float = 1.0) -> None:
    """Feed recorded poses to ``on_pose`` at their recorded pace, re-stamped onto ``clock_us``."""
    poses = list(replay_poses(path))
    if not poses:
        raise ValueError(f"replay: {path} has no /vo messages")
    t0_rec, t0 = poses[0].capture_time_us, clock_us()
    for pose in poses:
        due = t0 + (pose.capture_time_us - t0_rec) / speed
        delay = (due - clock_us()) * 1e-6
        if delay > 0:
            await asyncio.sleep(delay)
        on_pose(VoPose(**{**pose.__dict__, "capture_time_us": int(due)}))
