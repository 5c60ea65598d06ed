"""The vehicle state estimate the controller reads, built from accepted VO poses.

Two frames are kept apart here:

- the *VO frame*: the ENU-read VIO world of the current tracking session. PX4 fuses the forwarded
  ODOMETRY in this frame and re-bases with it on a reset (EKF2 resets its position and yaw to
  the vision measurement when reset_counter changes), so attitude targets must be expressed in
  it;
- the *mission frame*: the VO frame of the first session. References (missions, setpoints) live
  here, so a relocalisation does not move the vehicle: on a reset the estimate computes the
  yaw + translation that maps the new VO frame onto the mission frame so that the first new
  pose continues from the last old one (held, as the gap between them is short).

`Estimate.state` returns the mission-frame state and ``yaw_vo_from_mission_rad``, the yaw by which
the output edge rotates q_d from the mission frame into the VO (PX4) frame.

A pose that is not refreshed is *held* (not extrapolated); ``age_s`` tells the failsafe how old it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion import frames_floats as ff
from companion.control.elementwise import as_floats
from companion.daemon.vo_sources import VoPose


def _rot_z(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class EstimateState:
    """Mission-frame (ENU/FLU) state at ``t_us``; ``valid`` is False before the first pose."""

    valid: bool
    age_s: float
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    q_enu_flu: np.ndarray
    yaw_enu_rad: float
    omega_flu_rad_s: np.ndarray
    yaw_vo_from_mission_rad: float
    resets: int


class Estimate:
    """Latest accepted pose, re-based across VO resets. Feed with `update`, read with `state`.

    The mission-frame state is computed once per pose (`update`, on Python floats:
    companion.frames_floats), not on every read."""

    def __init__(self) -> None:
        self._pose: VoPose | None = None
        self._yaw_off = 0.0  # mission = R(yaw_off) @ vo + t_off
        self._t_off = np.zeros(3)
        self._last_mission: tuple[np.ndarray, float] | None = None
        self._mission: tuple | None = None  # (p, v, q, yaw, omega) of the last pose in the mission frame
        self.resets = 0

    def update(self, pose: VoPose, is_reset: bool) -> None:
        """Take an accepted pose. ``is_reset``: its reset_counter differs from the previous one."""
        q_vo = as_floats(pose.q_enu_flu)
        (px, py, pz), (vx, vy, vz) = as_floats(pose.p_enu_m), as_floats(pose.v_enu_m_s)
        if is_reset and self._pose is not None and self._last_mission is not None:
            (lx, ly, lz), yaw_last = self._last_mission[0].tolist(), self._last_mission[1]
            self._yaw_off = ff.wrap_pi(yaw_last - ff.yaw_of_quat(q_vo))
            c, s = math.cos(self._yaw_off), math.sin(self._yaw_off)
            self._t_off = np.array((lx - (c * px - s * py), ly - (s * px + c * py), lz - pz))
            self.resets += 1
        self._pose = pose
        yaw = ff.wrap_pi(ff.yaw_of_quat(q_vo) + self._yaw_off)
        if self._yaw_off == 0.0 and self.resets == 0:  # the first VO session is the mission frame
            p, v, q = pose.p_enu_m, pose.v_enu_m_s, pose.q_enu_flu
        else:  # mission = R(yaw_off) @ vo + t_off
            c, s = math.cos(self._yaw_off), math.sin(self._yaw_off)
            tx, ty, tz = self._t_off.tolist()
            p = np.array((c * px - s * py + tx, s * px + c * py + ty, pz + tz))
            v = np.array((c * vx - s * vy, s * vx + c * vy, vz))
            q = np.array(ff.quat_mul(ff.quat_normalize((math.cos(0.5 * self._yaw_off), 0.0, 0.0,
                                                         math.sin(0.5 * self._yaw_off))), q_vo))
        self._last_mission = (p, yaw)
        self._mission = (p, v, q, yaw, pose.omega_flu_rad_s)

    def mission_from_vo(self, p_vo_enu_m: np.ndarray) -> np.ndarray:
        """A point of the current VO frame (e.g. PX4's own setpoint) in the mission frame."""
        return _rot_z(self._yaw_off) @ np.asarray(p_vo_enu_m, dtype=float) + self._t_off

    @property
    def last_pose(self) -> VoPose | None:
        return self._pose

    def state(self, now_us: int) -> EstimateState:
        pose = self._pose
        if pose is None:
            z3 = np.zeros(3)
            return EstimateState(False, math.inf, z3, z3, np.array([1.0, 0, 0, 0]), 0.0, z3, 0.0, 0)
        p, v, q, yaw, omega = self._mission
        st = _new(EstimateState)  # EstimateState(...) without the frozen per-field __setattr__ (the same object)
        st.__dict__.update(valid=True, age_s=max(0.0, (now_us - pose.capture_time_us) * 1e-6), p_enu_m=p, v_enu_m_s=v,
                           q_enu_flu=q, yaw_enu_rad=yaw, omega_flu_rad_s=omega,
                           yaw_vo_from_mission_rad=-self._yaw_off, resets=self.resets)
        return st


_new = object.__new__
