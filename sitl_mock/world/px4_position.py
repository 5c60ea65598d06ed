"""PX4-like position loop: position P -> velocity PID -> thrust vector, and the hover-thrust estimator.

Pure numpy, no I/O, no clocks. Frames: world ENU, body FLU, z up (``companion.frames``); PX4
itself works in NED/FRD, the structure below is the same with the frames converted once. The
attitude and rate loops below it are ``sitl_mock.world.px4_like``.

Sources (PX4-Autopilot, read for this module):

- ``src/modules/mc_pos_control/PositionControl/PositionControl.cpp`` (``_positionControl``,
  ``_velocityControl``, ``_accelerationControl``) and ``ControlMath.cpp`` (``limitTilt``,
  ``bodyzToAttitude``): velocity setpoint ``= Kp (p_sp - p) + v_ff`` (horizontal speed limit
  prioritising the position term, vertical speed limits), acceleration ``= Kv (v_sp - v) + I -
  Kd a``, body z from ``(a_x, a_y, g)`` with a tilt limit, collective thrust scaled by the hover
  thrust (``(a_z + g) * T_hover / g`` projected on body z), vertical then horizontal thrust
  saturation, anti-windup (vertical: stop integrating into saturation; horizontal: tracking
  anti-reset windup with gain ``2 / Kv``).
- ``src/modules/mc_hover_thrust_estimator`` (``zero_order_hover_thrust_ekf.cpp``): a one-state
  Kalman filter on the hover thrust from the measured vertical acceleration. Reproduced as the
  same scalar filter (random-walk process noise, measurement ``a_z = g (T / T_hover - 1)``),
  without PX4's adaptive noise estimation.

Thrust units: whatever the hover thrust is given in (normalised 0..1 for PX4-like use, newtons
for the paper's simulation); the controller outputs the same unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.frames import euler_from_quat
from companion.frames_floats import rot_to_quat

G_ASSUMED_M_S2 = 9.80665  # PX4's CONSTANTS_ONE_G: the gravity the position loop assumes


# ------------------------------------------------------------------------ hover thrust EKF
@dataclass(frozen=True)
class HoverThrustParams:
    """``initial``: MPC_THR_HOVER (in the output unit); ``process_noise``: HTE_HT_NOISE (per
    sqrt(s)); ``accel_noise_m_s2``: HTE_ACC_GATE-free measurement noise std; limits as PX4's
    (0.1..0.9 normalised; scaled for newtons)."""

    initial: float = 0.5
    process_noise: float = 0.0036
    accel_noise_m_s2: float = 0.5
    min_value: float = 0.1
    max_value: float = 0.9


class HoverThrustEstimator:
    """Scalar Kalman filter on the hover thrust (zero_order_hover_thrust_ekf.cpp, simplified)."""

    def __init__(self, params: HoverThrustParams = HoverThrustParams()):
        self.params = params
        self.value = params.initial
        self._var = (0.1 * params.initial) ** 2

    def update(self, thrust: float, accel_z_enu_m_s2: float, dt_s: float) -> float:
        """``thrust``: the collective thrust applied (output unit); ``accel_z_enu_m_s2``: the
        measured vertical acceleration (world, up); ``thrust`` is the vertical component of
        the thrust vector. Returns the new estimate."""
        p = self.params
        self._var += (p.process_noise * p.initial) ** 2 * dt_s
        h = self.value
        if thrust <= 0 or h <= 0:
            return h
        # measurement model a = g (T / h - 1); H = da/dh = -g T / h^2
        pred = G_ASSUMED_M_S2 * (thrust / h - 1.0)
        H = -G_ASSUMED_M_S2 * thrust / (h * h)
        S = H * self._var * H + p.accel_noise_m_s2**2
        innov = accel_z_enu_m_s2 - pred
        if innov * innov / S > 9.0:  # 3-sigma gate
            return h
        K = self._var * H / S
        self.value = min(p.max_value, max(p.min_value, h + K * innov))
        self._var = max(1e-12, (1.0 - K * H) * self._var)
        return self.value


# ---------------------------------------------------------------------------- position loop
@dataclass(frozen=True)
class PositionGains:
    """PX4 parameter names and defaults: MPC_XY_P 0.95, MPC_Z_P 1.0; MPC_XY_VEL_P/I/D_ACC
    1.8/0.4/0.2, MPC_Z_VEL_P/I/D_ACC 4.0/2.0/0.0; MPC_XY_VEL_MAX 12, MPC_Z_VEL_MAX_UP 3,
    MPC_Z_VEL_MAX_DN 1.5 (m/s); MPC_TILTMAX_AIR 45 deg; MPC_THR_MIN 0.12, MPC_THR_MAX 1.0 as
    fractions of ``max_thrust``."""

    pos_p: tuple[float, float, float] = (0.95, 0.95, 1.0)
    vel_p: tuple[float, float, float] = (1.8, 1.8, 4.0)
    vel_i: tuple[float, float, float] = (0.4, 0.4, 2.0)
    vel_d: tuple[float, float, float] = (0.2, 0.2, 0.0)
    vel_max_xy_m_s: float = 12.0
    vel_max_up_m_s: float = 3.0
    vel_max_down_m_s: float = 1.5
    tilt_max_rad: float = math.radians(45.0)
    thrust_min_frac: float = 0.12
    thrust_max_frac: float = 1.0


@dataclass(frozen=True)
class AttitudeThrustTarget:
    """Output of the position loop. ``thrust`` in the hover-thrust unit (>= 0, along body +z);
    ``thrust_vec_enu``: the thrust vector (same unit, world); ``q_d_enu_flu``; ``euler_d_rad``
    [roll, pitch, yaw]; ``acc_sp_enu_m_s2`` the acceleration setpoint; ``hover_thrust`` the
    estimate used."""

    thrust: float
    thrust_vec_enu: np.ndarray
    q_d_enu_flu: np.ndarray
    euler_d_rad: np.ndarray
    acc_sp_enu_m_s2: np.ndarray
    vel_sp_enu_m_s: np.ndarray
    hover_thrust: float


def body_z_to_attitude(body_z_enu: np.ndarray, yaw_enu_rad: float) -> np.ndarray:
    """ControlMath::bodyzToAttitude in ENU/FLU: the attitude with body z along ``body_z_enu``
    and body x as close as possible to the heading ``yaw_enu_rad``. (Scalar arithmetic: the
    vector form with np.cross and rot_to_quat cost 60 us; tests compare them.)"""
    zx, zy, zz = float(body_z_enu[0]), float(body_z_enu[1]), float(body_z_enu[2])
    n = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx, zy, zz = zx / n, zy / n, zz / n
    ycx, ycy = -math.sin(yaw_enu_rad), math.cos(yaw_enu_rad)
    # x = y_c x z (y_c has no z component)
    xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx
    if zz < 0:
        xx, xy, xz = -xx, -xy, -xz  # upside-down: keep the heading meaningful (PX4 does the same)
    n = math.sqrt(xx * xx + xy * xy + xz * xz)
    if n < 1e-6:
        xx, xy, xz = 1.0, 0.0, 0.0
    else:
        xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # y = z x x
    return np.array(rot_to_quat((xx, yx, zx, xy, yy, zy, xz, yz, zz)))  # the matrix with columns x, y, z


def _nan_to_zero(v) -> np.ndarray:
    """``np.nan_to_num`` of a 3-vector, without its cost when every entry is finite."""
    a = np.asarray(v, float)
    return a if math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2]) else np.nan_to_num(a)


def _limit_tilt(body_z: np.ndarray, tilt_max_rad: float) -> np.ndarray:
    """ControlMath::limitTilt with the world up as the reference."""
    up = np.array([0.0, 0.0, 1.0])
    dot = min(1.0, max(-1.0, float(body_z @ up)))
    angle = math.acos(dot)
    if angle <= tilt_max_rad:
        return body_z
    rejection = body_z - dot * up
    n = np.linalg.norm(rejection)
    if n < 1e-9:
        return up
    rejection /= n
    return math.cos(tilt_max_rad) * up + math.sin(tilt_max_rad) * rejection


class PositionControl:
    """P on position, PID on velocity, thrust vector with a hover-thrust estimate, tilt limit.

    ``update(p, v, a_meas, yaw, p_sp, v_ff, a_ff, yaw_sp, dt)``: ENU metres, m/s, m/s^2, rad.
    A NaN component of ``p_sp`` means "no position control on that axis" (velocity control, as
    PX4's NaN setpoints); ``v_ff`` and ``a_ff`` are feed-forwards (NaN treated as 0).
    """

    def __init__(self, max_thrust: float = 1.0, hover: HoverThrustParams = HoverThrustParams(),
                 gains: PositionGains = PositionGains(), estimate_hover: bool = True):
        self.gains = gains
        self.max_thrust = float(max_thrust)
        self.hte = HoverThrustEstimator(hover)
        self.estimate_hover = estimate_hover
        self._kp, self._kv, self._ki, self._kd = (np.array(v, float) for v in
                                                  (gains.pos_p, gains.vel_p, gains.vel_i, gains.vel_d))
        self.reset()

    def reset(self) -> None:
        self._int = np.zeros(3)
        self._last_thrust: float | None = None

    @property
    def hover_thrust(self) -> float:
        return self.hte.value

    def update(self, p_enu_m, v_enu_m_s, a_enu_m_s2, yaw_enu_rad: float, p_sp_enu_m, v_ff_enu_m_s=None,
               a_ff_enu_m_s2=None, yaw_sp_enu_rad: float | None = None, dt_s: float = 0.01,
               landed: bool = False) -> AttitudeThrustTarget:
        g = self.gains
        p = np.asarray(p_enu_m, float)
        v = np.asarray(v_enu_m_s, float)
        a_meas = np.zeros(3) if a_enu_m_s2 is None else np.asarray(a_enu_m_s2, float)
        if self.estimate_hover and self._last_thrust is not None and not landed:
            self.hte.update(self._last_thrust, float(a_meas[2]), dt_s)
        hover = self.hte.value
        p_sp = np.asarray(p_sp_enu_m, float)
        v_ff = np.zeros(3) if v_ff_enu_m_s is None else _nan_to_zero(v_ff_enu_m_s)
        a_ff = np.zeros(3) if a_ff_enu_m_s2 is None else _nan_to_zero(a_ff_enu_m_s2)

        # _positionControl
        vel_pos = _nan_to_zero((p_sp - p) * self._kp)
        vel_sp = vel_pos + v_ff
        # horizontal limit prioritising the position term (ControlMath::constrainXY, simplified:
        # scale the feed-forward first, then the position part)
        vmax = g.vel_max_xy_m_s
        if np.hypot(*vel_sp[:2]) > vmax:
            if np.hypot(*vel_pos[:2]) >= vmax:
                vel_sp[:2] = vel_pos[:2] / np.hypot(*vel_pos[:2]) * vmax
            else:  # largest s in [0,1] with |vel_pos + s v_ff| = vmax
                a2 = float(v_ff[:2] @ v_ff[:2])
                b = 2 * float(vel_pos[:2] @ v_ff[:2])
                c = float(vel_pos[:2] @ vel_pos[:2]) - vmax * vmax
                s = (-b + math.sqrt(max(0.0, b * b - 4 * a2 * c))) / (2 * a2)
                vel_sp[:2] = vel_pos[:2] + s * v_ff[:2]
        vel_sp[2] = min(g.vel_max_up_m_s, max(-g.vel_max_down_m_s, vel_sp[2]))

        # _velocityControl
        # (PX4's "hover_scale" converts its legacy thrust-unit gains; ours are acceleration gains.
        # D acts on the measured acceleration, with the sign that damps it.)
        vel_err = vel_sp - v
        acc_sp = vel_err * self._kv + self._int - a_meas * self._kd + a_ff

        # _accelerationControl (z up: body z from (a_x, a_y, g))
        body_z = np.array([acc_sp[0], acc_sp[1], G_ASSUMED_M_S2])
        body_z = _limit_tilt(body_z / np.linalg.norm(body_z), g.tilt_max_rad)
        collective = (acc_sp[2] + G_ASSUMED_M_S2) * (hover / G_ASSUMED_M_S2) / float(body_z[2])
        thr = body_z * collective

        t_min, t_max = g.thrust_min_frac * self.max_thrust, g.thrust_max_frac * self.max_thrust
        if (thr[2] <= t_min and vel_err[2] <= 0.0) or (thr[2] >= t_max and vel_err[2] >= 0.0):
            vel_err[2] = 0.0  # vertical anti-windup
        thr[2] = min(t_max, max(t_min, thr[2]))
        xy_max = math.sqrt(max(0.0, t_max * t_max - thr[2] * thr[2]))
        thr_xy = thr[:2].copy()
        if np.hypot(*thr_xy) > xy_max:
            thr_xy = thr_xy / np.hypot(*thr_xy) * xy_max
        # tracking anti-reset windup (horizontal), in acceleration units: the setpoint against the
        # acceleration the limited thrust produces, so it acts on the tilt limit too (PX4 _velocityControl)
        arw = 2.0 / self._kv[0]
        acc_xy, acc_prod = acc_sp[:2], thr_xy * (G_ASSUMED_M_S2 / hover)
        acc_lim = acc_prod if float(acc_xy @ acc_xy) > float(acc_prod @ acc_prod) else acc_xy
        vel_err[:2] = vel_err[:2] - arw * (acc_xy - acc_lim)
        thr[:2] = thr_xy
        if not landed:
            self._int = self._int + vel_err * self._ki * dt_s
            self._int = _nan_to_zero(self._int)

        thrust = float(np.linalg.norm(thr))
        yaw_sp = yaw_enu_rad if yaw_sp_enu_rad is None or not math.isfinite(yaw_sp_enu_rad) else yaw_sp_enu_rad
        q_d = body_z_to_attitude(thr if thrust > 1e-9 else np.array([0.0, 0.0, 1.0]), yaw_sp)
        self._last_thrust = float(thr[2])  # the vertical component feeds the hover estimator
        return AttitudeThrustTarget(thrust, thr, q_d, euler_from_quat(q_d), acc_sp, vel_sp, hover)
