"""T265-class pose stream -> the project's camera datagram (``companion.vo``). Pure: no device, no clock.

`companion camera realsense` (``companion/commands/camera.py``) reads the device with pyrealsense2
and hands each pose frame to `T265Converter.convert` together with the arrival time it measured
on CLOCK_MONOTONIC; the tests hand it synthetic frames through the same function.

Frames (librealsense's T265 pose: a right-handed frame, x right, y up, z backward, out of the
lens towards the user; the world is the device frame where tracking started, y gravity-up,
heading arbitrary; translation and velocity in the world, rotation device -> world,
angular velocity in the world frame as librealsense reports it). The project's VIO world is x
forward, y left, z up, and the camera body FLU, so with ``M`` the axis change
``forward = -z, left = -x, up = y``:

    p_vio = M p_t265,  v_vio = M v_t265,  R_vio_cam = M R_t265 M^T,  omega_cam = R_vio_cam^T M omega_t265

Clock: the frame's timestamp (milliseconds, in whatever domain the device reports: its own
hardware clock or librealsense's "global time") is the sender's clock; `companion.daemon.vo_clock`
maps it one way onto CLOCK_MONOTONIC, so the datagram's ``capture_time_us`` is on this
machine's clock (the daemon's default ``vo.udp.clock: monotonic``).

Quality: ``tracker_confidence`` 0 (failed), 1 (low), 2 (medium), 3 (high) -> 0, 33, 66, 100. The
T265 has no reset counter; one is kept here and bumped when tracking comes back after a loss (the
pose re-initialises), so the daemon re-bases instead of rejecting the jump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import vo
from companion.frames import quat_normalize, quat_to_rot, rot_to_quat
from companion.daemon.vo_clock import VoClock

#: T265 axes (x right, y up, z back) -> the project's VIO/FLU axes (x forward, y left, z up).
M_VIO_T265 = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
QUALITY_FROM_CONFIDENCE = {0: 0, 1: 33, 2: 66, 3: 100}


def _vec(v) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


@dataclass
class T265Pose:
    """The fields of ``rs2_pose`` this reads (pyrealsense2's ``pose_frame.get_pose_data()`` has them)."""

    translation: object
    velocity: object
    rotation: object  # x, y, z, w
    angular_velocity: object
    tracker_confidence: int


def vio_from_t265(pose) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(p_vio_m, q_vio_cam [w,x,y,z], v_vio_m_s, omega_cam_rad_s) from a T265 pose (see the module doc)."""
    M = M_VIO_T265
    r = pose.rotation
    q_t = quat_normalize(np.array([float(r.w), float(r.x), float(r.y), float(r.z)]))
    R_vio_cam = M @ quat_to_rot(q_t) @ M.T
    p = M @ _vec(pose.translation)
    v = M @ _vec(pose.velocity)
    w_cam = R_vio_cam.T @ (M @ _vec(pose.angular_velocity))
    return p, rot_to_quat(R_vio_cam), v, w_cam


class T265Converter:
    """Pose frames -> `companion.vo.VoSample` on CLOCK_MONOTONIC; one per device stream."""

    def __init__(self) -> None:
        self.clock = VoClock("sender")
        self.seq = 0
        self.reset_counter = 0
        self._lost = False

    def convert(self, pose, device_timestamp_ms: float, arrival_ns: int) -> tuple[vo.VoSample, str]:
        """One frame: its device timestamp (ms) and the CLOCK_MONOTONIC (ns) it arrived at. Returns
        the sample and a clock event ("" if none)."""
        mapped_us, event = self.clock.map(int(round(float(device_timestamp_ms) * 1000.0)), arrival_ns // 1000)
        conf = int(pose.tracker_confidence)
        if conf == 0:
            self._lost = True
        elif self._lost:
            self._lost = False
            self.reset_counter = (self.reset_counter + 1) & 0xFF
        p, q, v, w = vio_from_t265(pose)
        sample = vo.VoSample(seq=self.seq, capture_time_us=mapped_us, p_vio_m=p, q_vio_cam=q, v_vio_m_s=v,
                             omega_cam_rad_s=w, reset_counter=self.reset_counter,
                             quality=QUALITY_FROM_CONFIDENCE.get(conf, -1), pose_var_m2=math.nan)
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        return sample, event
