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

`VoGate` (companion.daemon.vo_gate) rejects NaN/inf, a velocity above ``max_speed_m_s`` and a jump without a reset (never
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

from companion import frames_floats as ff
from companion import vo
from companion.control.elementwise import as_floats
from companion.frames import (
    frd_to_flu,
    ned_to_enu,
    q_enu_flu_from_q_ned_frd,
    quat_normalize,
    quat_to_rot,
    rot_to_quat,
)
from companion.daemon.vo_gate import GateLimits, VoGate  # noqa: F401 (re-exported: the gate lived here)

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
        return ff.all_finite((*as_floats(self.p_enu_m), *as_floats(self.q_enu_flu), *as_floats(self.v_enu_m_s),
                              *as_floats(self.omega_flu_rad_s)))

    def with_capture_time(self, capture_time_us: int) -> "VoPose":
        """``replace(self, capture_time_us=...)`` without the frozen dataclass' per-field ``__setattr__``."""
        pose = _new(VoPose)
        pose.__dict__.update(self.__dict__)
        pose.__dict__["capture_time_us"] = int(capture_time_us)
        return pose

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
    """Convert a decoded camera datagram to the vehicle body pose in ENU (NaN passes through).

    On Python floats (companion.frames_floats: the same formulas as `_apply_mount` and
    companion.frames, without numpy's per-call cost on 3-vectors): the camera attitude, the
    mounting, then ``R_ENU_VIO`` (east = -y_vio, north = x_vio, up = z_vio)."""
    p, q, v, w = (as_floats(a) for a in (sample.p_vio_m, sample.q_vio_cam, sample.v_vio_m_s, sample.omega_cam_rad_s))
    if ff.all_finite((*p, *q, *v, *w)):
        qw, qx, qy, qz = ff.quat_normalize(q)  # camera FLU in the VIO world
        R_bc, t, identity = _mount_floats(mount)
        if identity:  # body = camera: q_enu = q(R_ENU_VIO) * q_vio, R_ENU_VIO = +90 deg about z
            c = ff.S_HALF
            q_enu = ff.quat_normalize((c * (qw - qz), c * (qx - qy), c * (qx + qy), c * (qw + qz)))
        else:  # _apply_mount on floats: body attitude, rate, lever arm
            R = ff.mat_mul(ff.quat_to_rot((qw, qx, qy, qz)), ff.transpose(R_bc))  # R_vio_body
            w = ff.mat_vec(R_bc, w)
            lx, ly, lz = ff.mat_vec(R, t)
            cx, cy, cz = ff.mat_vec(R, ff.cross(w, t))
            p, v = (p[0] - lx, p[1] - ly, p[2] - lz), (v[0] - cx, v[1] - cy, v[2] - cz)
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
            q_enu = ff.rot_to_quat((-r10, -r11, -r12, r00, r01, r02, r20, r21, r22))  # R_ENU_VIO @ R_vio_body
        a = np.array((-p[1], p[0], p[2], -v[1], v[0], v[2], *w, *q_enu))  # R_ENU_VIO @ p, @ v
    else:
        a = np.full(13, np.nan)
    pose = _new(VoPose)  # VoPose(...) without the frozen dataclass' per-field __setattr__ (the same object)
    pose.__dict__.update(seq=sample.seq, capture_time_us=sample.capture_time_us, p_enu_m=a[0:3], q_enu_flu=a[9:13],
                         v_enu_m_s=a[3:6], omega_flu_rad_s=a[6:9], reset_counter=sample.reset_counter,
                         quality=sample.quality, source="udp", stamp_us=sample.capture_time_us, frame="vio",
                         pose_var_m2=float(sample.pose_var_m2))
    return pose


def _mount_floats(mount: CameraMount) -> tuple:
    """``(R_body_cam 9-tuple, t_body_cam_m 3-tuple, is the identity)`` of a mount, kept on it."""
    m = mount.__dict__.get("_floats")
    if m is None:
        R, t = tuple(np.asarray(mount.R_body_cam, float).ravel().tolist()), tuple(as_floats(mount.t_body_cam_m))
        m = (R, t, R == (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0) and t == (0.0, 0.0, 0.0))
        mount.__dict__["_floats"] = m  # not a field: equality and repr unchanged
    return m


_new = object.__new__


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
