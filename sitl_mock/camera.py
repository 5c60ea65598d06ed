"""Simulated VIO camera (T265-like), wired to the companion, not to the vehicle.

Each sample is taken from the ground truth at the camera's rate (200 Hz default), expressed as
most VIO pipelines publish it: a world frame with its origin and heading where tracking started
(x forward, y left, z up; gravity-aligned) and the camera body in FLU. The camera is mounted on
the vehicle by ``R_body_cam`` (``mount_rpy_deg``, Z-Y-X) at lever arm ``t_body_cam_m`` (FLU);
the daemon applies the inverse from its own configuration. Samples get Gaussian noise, are sent
``latency_s`` after capture, may drop (``dropout_prob``, scenario dropout windows, a cut from
the control endpoint) and relocalise (scenario relocalisations, ``reset_every_s``): the world
frame jumps and ``reset_counter`` increments, quality dips for 0.5 s.

The camera is separate hardware (issue 10): ``capture_time_us`` is on *its* clock
(`SenderClock`: time since the mock's boot, plus ``clock_offset_s``, running ``clock_drift_ppm``
fast, with ``clock_jitter_us`` of Gaussian stamping noise; ``clock: monotonic`` stamps this
machine's CLOCK_MONOTONIC instead), and its world's x axis is ``frame_yaw_deg`` off the camera's
heading at start. A ``reboot`` restarts that clock at 0 and the VIO world (reset_counter + 1).
The datagram is ``companion.vo``'s. Optionally the same sample goes out as MAVLink ODOMETRY
(frame MAV_FRAME_LOCAL_FRD, child MAV_FRAME_BODY_FRD, velocity in the body frame) from
component 197, the way a VIO board would talk to a companion.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion import vo
from companion.frames import quat_from_euler, quat_mul, quat_normalize, quat_to_rot, rot_to_quat
from sitl_mock.config import CameraConfig

MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY = 197


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class SenderClock:
    """The VIO's clock in microseconds, as a function of this machine's CLOCK_MONOTONIC (us):
    ``offset + (mono - boot) * (1 + ppm 1e-6) + N(0, jitter)``; ``boot`` is the first reading (or
    the last `reboot`). ``own=False``: the monotonic clock itself (no offset, drift or jitter)."""

    def __init__(self, own: bool, offset_s: float, drift_ppm: float, jitter_us: float, rng: np.random.Generator):
        self.own, self.offset_us, self.k, self.jitter_us, self.rng = own, offset_s * 1e6, drift_ppm * 1e-6, jitter_us, rng
        self.boot_mono_us: int | None = None
        self.reboots = 0

    def now_us(self, mono_us: int, jitter: bool = True) -> int:
        if not self.own:
            return int(mono_us)
        if self.boot_mono_us is None:
            self.boot_mono_us = int(mono_us)
        t = self.offset_us + (mono_us - self.boot_mono_us) * (1.0 + self.k)
        if jitter and self.jitter_us > 0:
            t += self.rng.normal(0.0, self.jitter_us)
        return max(0, int(t))

    def reboot(self, mono_us: int) -> None:
        """The board restarts: its clock counts again from 0 (the configured offset is gone)."""
        self.boot_mono_us, self.offset_us = int(mono_us), 0.0
        self.reboots += 1


@dataclass(frozen=True)
class CameraFaults:
    """Fault schedule from a scenario (``sitl_mock.world.scenario.CameraSpec``) in simulation time."""

    dropouts: tuple[tuple[float, float], ...] = ()  # (start_s, duration_s)
    relocalisations: tuple[tuple[float, tuple[float, float, float], float], ...] = ()  # (t_s, jump_enu_m, yaw)


class VioCamera:
    """Produces encoded datagrams; ``poll(t_s)`` returns the ones due for sending at ``t_s``."""

    def __init__(self, cfg: CameraConfig, faults: CameraFaults, rng: np.random.Generator):
        self.cfg = cfg
        self.faults = faults
        self.rng = rng
        r, p, y = (math.radians(a) for a in cfg.mount_rpy_deg)
        self.r_body_cam = quat_to_rot(quat_from_euler(r, p, y))
        self.t_body_cam = np.array(cfg.t_body_cam_m, float)
        self.period_s = 1.0 / cfg.rate_hz
        self._next_t = 0.0
        self._seq = 0
        self.reset_counter = 0
        self._origin: np.ndarray | None = None
        self._yaw0 = 0.0
        self._reset_t = -math.inf
        self._pending: deque[tuple[float, vo.VoSample]] = deque()
        self._relocs = sorted(faults.relocalisations)
        self._next_periodic = cfg.reset_every_s if cfg.reset_every_s > 0 else math.inf
        self.cut_until_s = -math.inf
        self.nan_until_s = -math.inf  # a faulty camera: NaN samples from its own port until then
        self.sent = 0
        self.dropped = 0
        self.clock = SenderClock(cfg.clock == "own", cfg.clock_offset_s, cfg.clock_drift_ppm, cfg.clock_jitter_us,
                                 np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0]))
        self._frame_yaw = math.radians(cfg.frame_yaw_deg)

    def _camera_pose(self, p_enu, v_enu, q_enu_flu, omega_flu):
        r_wb = quat_to_rot(q_enu_flu)
        r_wc = r_wb @ self.r_body_cam
        p_c = p_enu + r_wb @ self.t_body_cam
        v_c = v_enu + r_wb @ np.cross(omega_flu, self.t_body_cam)
        return p_c, r_wc, v_c, self.r_body_cam.T @ omega_flu

    def _rebase(self, p_c: np.ndarray, r_wc: np.ndarray) -> None:
        x = r_wc[:, 0]
        if math.hypot(x[0], x[1]) < 0.3:  # camera looking up/down: use its z axis for heading
            x = -r_wc[:, 2] if r_wc[2, 0] < 0 else r_wc[:, 2]
        self._yaw0 = math.atan2(x[1], x[0]) + self._frame_yaw  # the VIO world's x axis (ENU yaw)
        self._origin = p_c.copy()

    def capture(self, t_s: float, mono_us: int, p_enu, v_enu, q_enu_flu, omega_flu) -> None:
        """Take the samples due up to ``t_s`` (call once per physics batch with the newest truth)."""
        if t_s + 1e-9 < self._next_t:
            return
        self._next_t = max(self._next_t + self.period_s, t_s - self.period_s)
        p_c, r_wc, v_c, w_c = self._camera_pose(p_enu, v_enu, q_enu_flu, omega_flu)
        if self._origin is None:
            self._rebase(p_c, r_wc)
        while self._relocs and self._relocs[0][0] <= t_s:
            _, jump, yaw_jump = self._relocs.pop(0)
            self._origin = self._origin + np.asarray(jump)
            self._yaw0 += yaw_jump
            self._bump_reset(t_s)
        if t_s >= self._next_periodic:
            self._next_periodic += self.cfg.reset_every_s
            self._rebase(p_c, r_wc)
            self._bump_reset(t_s)
        if self._is_dropped(t_s):
            self.dropped += 1
            return
        r0 = _rz(-self._yaw0)
        cfg, rng = self.cfg, self.rng
        p_v = r0 @ (p_c - self._origin) + rng.normal(0.0, cfg.pos_noise_m, 3)
        dq = np.array([1.0, *(0.5 * rng.normal(0.0, cfg.att_noise_rad, 3))]) if cfg.att_noise_rad > 0 else None
        q_v = rot_to_quat(r0 @ r_wc)
        if dq is not None:
            q_v = quat_normalize(quat_mul(q_v, dq))
        v_v = r0 @ v_c + rng.normal(0.0, cfg.vel_noise_m_s, 3)
        quality = 50 if t_s - self._reset_t < 0.5 else 100
        if t_s < self.nan_until_s:
            p_v, q_v, v_v = np.full(3, np.nan), np.full(4, np.nan), np.full(3, np.nan)
        sample = vo.VoSample(seq=self._seq, capture_time_us=self.clock.now_us(mono_us), p_vio_m=p_v, q_vio_cam=q_v, v_vio_m_s=v_v,
                             omega_cam_rad_s=w_c, reset_counter=self.reset_counter & 0xFF, quality=quality,
                             pose_var_m2=max(cfg.pos_noise_m, 1e-4) ** 2)
        self._seq += 1
        self._pending.append((t_s + cfg.latency_s, sample))

    def due(self, t_s: float) -> bool:
        """A sample is due at ``t_s`` (``capture`` would take one)."""
        return t_s + 1e-9 >= self._next_t

    def relocalise(self, t_s: float, p_enu, v_enu, q_enu_flu, omega_flu) -> None:
        """Tracking restarts: a new world where the camera is now (reset_counter + 1)."""
        p_c, r_wc, _, _ = self._camera_pose(p_enu, v_enu, q_enu_flu, omega_flu)
        self._rebase(p_c, r_wc)
        self._bump_reset(t_s)

    def reboot(self, t_s: float, mono_us: int, p_enu, v_enu, q_enu_flu, omega_flu) -> None:
        """The VIO board restarts: clock from 0, a new world where the camera is now (reset_counter + 1)."""
        self.clock.reboot(mono_us)
        self.relocalise(t_s, p_enu, v_enu, q_enu_flu, omega_flu)

    def _bump_reset(self, t_s: float) -> None:
        self.reset_counter += 1
        self._reset_t = t_s

    def _is_dropped(self, t_s: float) -> bool:
        if t_s < self.cut_until_s:
            return True
        if any(a <= t_s < a + d for a, d in self.faults.dropouts):
            return True
        return self.cfg.dropout_prob > 0 and self.rng.random() < self.cfg.dropout_prob

    def poll(self, t_s: float) -> list[vo.VoSample]:
        """Samples whose latency has elapsed at ``t_s``."""
        out = []
        while self._pending and self._pending[0][0] <= t_s:
            out.append(self._pending.popleft()[1])
        self.sent += len(out)
        return out


def odometry_fields(sample: vo.VoSample) -> dict:
    """MAVLink ODOMETRY fields for a VIO sample: VIO frame (FLU, z up) -> LOCAL_FRD / BODY_FRD."""
    p = sample.p_vio_m
    r = quat_to_rot(sample.q_vio_cam)
    t = np.diag([1.0, -1.0, -1.0])
    q_frd = rot_to_quat(t @ r @ t)
    v_body_frd = t @ (r.T @ sample.v_vio_m_s)
    w = t @ sample.omega_cam_rad_s
    return dict(time_usec=sample.capture_time_us, frame_id=20, child_frame_id=12,
                x=float(p[0]), y=float(-p[1]), z=float(-p[2]), q=[float(a) for a in q_frd],
                vx=float(v_body_frd[0]), vy=float(v_body_frd[1]), vz=float(v_body_frd[2]),
                rollspeed=float(w[0]), pitchspeed=float(w[1]), yawspeed=float(w[2]),
                pose_covariance=[float("nan")] + [0.0] * 20, velocity_covariance=[float("nan")] + [0.0] * 20,
                reset_counter=sample.reset_counter, estimator_type=3, quality=max(0, sample.quality))
