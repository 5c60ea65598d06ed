"""An EKF2 stand-in: what PX4's estimator would output, given the truth and the aiding sources.

It does not run a Kalman filter. It reproduces the *observable* behaviour a companion meets:

- Frames. The estimate lives in the estimator's local frame: ENU axes here (NED at the MAVLink
  edge), rotated about z by a yaw offset ``delta`` and shifted by ``o`` from the true world:
  ``p_est = Rz(delta) p_true + o + e``, ``yaw_est = yaw_true + delta_att``.
- Heading source (EKF2_EV_CTRL bit 3). With vision yaw fused the local frame *is* the vision
  frame (``delta`` = the VIO frame's yaw offset, measured on alignment). Otherwise heading comes
  from the simulated magnetometer, off by the declination error: with GNSS, PX4 looks the
  declination up (EKF2_DECL_TYPE) so the error is 0; without it, PX4 uses EKF2_MAG_DECL, so
  the error is ``mag.declination_deg - EKF2_MAG_DECL``. For vision in MAV_FRAME_LOCAL_FRD PX4
  rotates the data into its own frame (ev_control.cpp, ``_R_ev_to_ekf``); LOCAL_NED data is
  used as it is, so a VIO frame that is not north-aligned makes position and heading disagree.
- Vision fusion (vision-only source): only ODOMETRY that a client sends is fused; the sample is
  compared with the truth *at the time the vehicle believes it was taken* (time_usec through
  TIMESYNC, minus EKF2_EV_DELAY), and the innovation is low-passed into the position error
  ``e``, so wrong stamps or delays show up as position error, as in EKF2. A change of
  reset_counter re-aligns (position reset, and yaw reset when vision yaw is fused) and bumps the
  estimator's reset counter. Quality below EKF2_EV_QMIN (or -1) is rejected.
- Validity. After 200 ms without vision the EV fusion flags drop (EKF2's EV_MAX_INTERVAL);
  position stays valid while dead-reckoning (the error drifts) until EKF2_NOAID_TOUT, then
  local position becomes invalid. Height: barometer (EKF2_BARO_CTRL) keeps altitude valid;
  with EKF2_HGT_REF = 3 and no baro, height is lost with vision.
- GNSS source: truth plus small noise, always valid, global origin at home from boot.

ESTIMATOR_STATUS flags follow Ekf::get_ekf_soln_status (src/modules/ekf2/EKF/ekf_helper.cpp).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.frames import quat_from_euler, quat_mul, wrap_pi
from sitl_mock.params import ParamStore

EV_MAX_INTERVAL_S = 0.2
EV_FILTER_TAU_S = 0.05
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_FRD = 20

# ESTIMATOR_STATUS flags (MAVLink ESTIMATOR_STATUS_FLAGS)
ATTITUDE, VEL_HORIZ, VEL_VERT, POS_HORIZ_REL, POS_HORIZ_ABS, POS_VERT_ABS = 1, 2, 4, 8, 16, 32
CONST_POS_MODE, PRED_POS_HORIZ_REL, PRED_POS_HORIZ_ABS = 128, 256, 512


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Ekf2Estimate:
    """Estimator output, local frame with ENU axes / FLU body (convert to NED at the edge).

    ``p_enu_m`` and ``v_enu_m_s`` are in the estimator's local frame, ``q_enu_flu`` its attitude.
    """

    t_s: float
    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    q_enu_flu: np.ndarray
    omega_flu_rad_s: np.ndarray
    xy_valid: bool
    z_valid: bool
    global_valid: bool
    ev_fusing: bool
    heading_from_vision: bool
    reset_counter: int
    flags: int
    eph_m: float
    epv_m: float


@dataclass(frozen=True)
class VisionSample:
    """One ODOMETRY as received: pose in its own frame (NED or FRD axes), vehicle time stamp."""

    t_vehicle_s: float
    p_ned_m: np.ndarray
    yaw_ned_rad: float | None
    frame_id: int
    reset_counter: int
    quality: int


class TruthHistory:
    """Fixed-rate ring buffer of true position and yaw, for looking up the past."""

    def __init__(self, period_s: float, length: int = 4096):
        self.period_s = period_s
        self._t = np.full(length, -np.inf)
        self._p = np.zeros((length, 3))
        self._yaw = np.zeros(length)
        self._i = -1

    def push(self, t_s: float, p_enu_m: np.ndarray, yaw_enu_rad: float) -> None:
        self._i = (self._i + 1) % len(self._t)
        self._t[self._i] = t_s
        self._p[self._i] = p_enu_m
        self._yaw[self._i] = yaw_enu_rad

    def at(self, t_s: float) -> tuple[np.ndarray, float]:
        """Truth nearest to ``t_s`` (clamped to the buffer; newest if in the future)."""
        n = len(self._t)
        back = int(round((self._t[self._i] - t_s) / self.period_s))
        back = min(max(back, 0), n - 1)
        j = (self._i - back) % n
        if not math.isfinite(self._t[j]):
            j = (self._i + 1) % n if math.isfinite(self._t[(self._i + 1) % n]) else self._i
        return self._p[j].copy(), float(self._yaw[j])


class Estimator:
    """EKF2 stand-in (see the module docstring). ``source`` is ``"gps"`` or ``"vision"``."""

    def __init__(self, params: ParamStore, source: str, mag_declination_deg: float,
                 history_period_s: float, rng: np.random.Generator, deadreckon_drift_m_s2: float = 0.05):
        if source not in ("gps", "vision"):
            raise ValueError(f"position_source = {source!r}: allowed 'gps' or 'vision'")
        self.params = params
        self.source = source
        self.mag_declination_deg = mag_declination_deg
        self.history = TruthHistory(history_period_s)
        self.rng = rng
        self.drift_m_s2 = deadreckon_drift_m_s2
        self.origin_set = source == "gps"
        self.reset_counter = 0
        self._aligned = False
        self._delta_pos = 0.0
        self._e_yaw = 0.0
        self._o = np.zeros(3)
        self._e = np.zeros(3)
        self._drift_v = np.zeros(3)
        self._ev_frame_yaw = 0.0
        self._last_ev_reset: int | None = None
        self._last_fused_t = -math.inf
        self._last_t = 0.0
        self.rejected = 0
        self.last_sample_age_s = float("nan")

    # ------------------------------------------------------------------ heading
    @property
    def yaw_from_vision(self) -> bool:
        return self.source == "vision" and bool(int(self.params["EKF2_EV_CTRL"]) & 8)

    def mag_heading_error_rad(self) -> float:
        """Heading error (ENU, CCW) of the magnetometer heading as EKF2 would use it."""
        if self.source == "gps":
            return 0.0  # EKF2_DECL_TYPE: declination from the world magnetic model
        # NED heading error = EKF2_MAG_DECL - true declination; ENU (CCW) is its negative.
        return math.radians(self.mag_declination_deg - float(self.params["EKF2_MAG_DECL"]))

    def _delta_att(self) -> float:
        if self.yaw_from_vision and self._aligned:
            return self._delta_pos + self._e_yaw
        return self.mag_heading_error_rad()

    # ------------------------------------------------------------------ inputs
    def record_truth(self, t_s: float, p_enu_m: np.ndarray, yaw_enu_rad: float) -> None:
        self.history.push(t_s, p_enu_m, yaw_enu_rad)

    def set_origin(self) -> None:
        """SET_GPS_GLOBAL_ORIGIN received: global position becomes available (with local)."""
        self.origin_set = True

    def fuse_vision(self, s: VisionSample) -> bool:
        """Fuse one ODOMETRY sample; False if EKF2 would reject it (the reason is counted)."""
        ctrl = int(self.params["EKF2_EV_CTRL"])
        if self.source != "vision" or not ctrl & 1:
            return False
        if s.quality < int(self.params["EKF2_EV_QMIN"]) or not np.all(np.isfinite(s.p_ned_m)):
            self.rejected += 1
            return False
        t_sample = s.t_vehicle_s - float(self.params["EKF2_EV_DELAY"]) * 1e-3
        self.last_sample_age_s = self._last_t - t_sample  # how old the vehicle believes the sample is
        p_true, yaw_true = self.history.at(t_sample)
        # NED/FRD axes -> ENU/FLU-like axes of the same (possibly rotated) frame.
        p_meas = np.array([s.p_ned_m[1], s.p_ned_m[0], -s.p_ned_m[2]])
        yaw_meas = None if s.yaw_ned_rad is None else float(wrap_pi(math.pi / 2 - s.yaw_ned_rad))
        use_yaw = self.yaw_from_vision and yaw_meas is not None
        if not self._aligned or s.reset_counter != self._last_ev_reset:
            if yaw_meas is not None:
                self._ev_frame_yaw = float(wrap_pi(yaw_meas - yaw_true))
            self._delta_pos = self._ev_frame_yaw if use_yaw else self.mag_heading_error_rad()
            r_ev = self._r_ev_to_est(s.frame_id)
            self._o = r_ev @ p_meas - rot_z(self._delta_pos) @ p_true
            if not self._vision_height():
                self._o[2] = 0.0
            self._e[:] = 0.0
            self._e_yaw = 0.0
            self._drift_v[:] = 0.0
            if self._aligned:
                self.reset_counter += 1
            self._aligned = True
            self._last_ev_reset = s.reset_counter
        else:
            r_ev = self._r_ev_to_est(s.frame_id)
            innov = r_ev @ p_meas - (rot_z(self._delta_pos) @ p_true + self._o)
            if not self._vision_height():
                innov[2] = 0.0
            dt = min(max(s.t_vehicle_s - self._last_fused_t, 1e-3), 1.0)
            alpha = 1.0 - math.exp(-dt / EV_FILTER_TAU_S)
            self._e += alpha * (innov - self._e)
            if use_yaw:
                yaw_innov = float(wrap_pi(yaw_meas - (yaw_true + self._delta_pos)))
                self._e_yaw += alpha * (yaw_innov - self._e_yaw)
            self._drift_v[:] = 0.0
        self._last_fused_t = max(self._last_fused_t, s.t_vehicle_s)
        return True

    def _r_ev_to_est(self, frame_id: int) -> np.ndarray:
        if frame_id == MAV_FRAME_LOCAL_FRD and not self.yaw_from_vision:
            return rot_z(self._delta_pos - self._ev_frame_yaw)
        return np.eye(3)

    def _vision_height(self) -> bool:
        return int(self.params["EKF2_HGT_REF"]) == 3 and bool(int(self.params["EKF2_EV_CTRL"]) & 2)

    # ------------------------------------------------------------------ output
    def update(self, t_s: float, p_enu_m: np.ndarray, v_enu_m_s: np.ndarray, q_enu_flu: np.ndarray,
               omega_flu_rad_s: np.ndarray) -> Ekf2Estimate:
        """The estimate at ``t_s`` given the truth now."""
        dt = max(0.0, t_s - self._last_t)
        self._last_t = t_s
        d_att = self._delta_att()
        q_est = quat_mul(quat_from_euler(0.0, 0.0, d_att), q_enu_flu)
        if self.source == "gps":
            noise = self.rng.normal(0.0, 0.005, 3)
            return Ekf2Estimate(t_s, p_enu_m + noise, v_enu_m_s.copy(), q_est, omega_flu_rad_s, True, True,
                            self.origin_set, False, False, 0,
                            ATTITUDE | VEL_HORIZ | VEL_VERT | POS_HORIZ_REL | POS_HORIZ_ABS | POS_VERT_ABS
                            | PRED_POS_HORIZ_REL | PRED_POS_HORIZ_ABS, 0.3, 0.4)
        since = t_s - self._last_fused_t
        ev_fusing = self._aligned and since <= EV_MAX_INTERVAL_S
        if self._aligned and not ev_fusing:  # inertial dead-reckoning: the error drifts
            self._drift_v += self.rng.normal(0.0, self.drift_m_s2 * math.sqrt(max(dt, 1e-6)), 3)
            if not self._vision_height():
                self._drift_v[2] = 0.0
            self._e += self._drift_v * dt
        xy_valid = self._aligned and since <= int(self.params["EKF2_NOAID_TOUT"]) * 1e-6
        baro = bool(int(self.params["EKF2_BARO_CTRL"]))
        z_valid = baro or (self._vision_height() and xy_valid)
        rz = rot_z(self._delta_pos)
        if self._aligned:
            p = rz @ p_enu_m + self._o + self._e
        else:
            p = np.array([0.0, 0.0, p_enu_m[2]])
        if not self._vision_height():
            p[2] = p_enu_m[2] + self.rng.normal(0.0, 0.01)
        v = rz @ v_enu_m_s
        flags = ATTITUDE | (VEL_VERT | POS_VERT_ABS if z_valid else 0)
        if ev_fusing:
            flags |= VEL_HORIZ | POS_HORIZ_REL | POS_HORIZ_ABS | PRED_POS_HORIZ_REL | PRED_POS_HORIZ_ABS
        else:
            flags |= CONST_POS_MODE
        eph = 0.05 + (0.0 if ev_fusing else 0.5 * self.drift_m_s2 * since**2) if self._aligned else 1e3
        return Ekf2Estimate(t_s, p, v, q_est, omega_flu_rad_s, xy_valid, z_valid, xy_valid and self.origin_set,
                        ev_fusing, self.yaw_from_vision, self.reset_counter, flags, min(eph, 1e3), 0.1)

    def yaw_misalignment_rad(self) -> float:
        """Estimator heading minus the vision frame's heading (what a companion must detect)."""
        return float(wrap_pi(self._delta_att() - self._ev_frame_yaw))

