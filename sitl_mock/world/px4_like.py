"""PX4-like inner loops: attitude P -> rate PID, and position P -> velocity PID -> thrust vector.

Pure numpy, no I/O, no clocks. Frames: world ENU, body FLU, z up (``companion.frames``); PX4
itself works in NED/FRD, the structure below is the same with the frames converted once.

Sources (PX4-Autopilot, read for this module):

- ``src/modules/mc_att_control/AttitudeControl/AttitudeControl.cpp`` (``AttitudeControl::update``):
  reduced attitude (tilt first), yaw weighted by ``MC_YAW_WEIGHT``, error ``2 * imag(q^-1 q_d)``
  canonicalised, rate setpoint ``= P .* e`` plus the yaw-rate feed-forward, clamped to the rate
  limits (``MC_ROLLRATE_MAX`` ...). The newest PX4 adds a second-order reference model in front
  of it (``propagateReferenceModel``); it is not reproduced (its feed-forward gain defaults to
  0 there too in effect for offboard targets that arrive at 50+ Hz).
- ``src/lib/rate_control/rate_control.cpp`` (``RateControl::update``/``updateIntegral``):
  ``torque = P .* e + I_state - D .* angular_accel + FF .* rate_sp``, integral frozen when landed,
  not pushed further into a saturated direction, PX4's ``i_factor`` (I reduced for large errors)
  and clamped to ``MC_*R_INT_LIM``. PX4's output is a normalised torque for its control
  allocator; here the plant takes N m, so the gains are angular-acceleration gains multiplied by
  the inertia (``torque = J .* (...)``): the same structure in SI units.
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

from companion.frames import euler_from_quat, quat_conj, quat_mul, quat_normalize, quat_to_rot, rot_to_quat

_I_FACTOR_RAD_S = math.radians(400.0)  # rate_control.cpp: I reduced for large rate errors
G_ASSUMED_M_S2 = 9.80665  # PX4's CONSTANTS_ONE_G: the gravity the position loop assumes


def _canonical(q: np.ndarray) -> np.ndarray:
    return -q if q[0] < 0 else q


def _quat_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vector ``a`` to ``b`` (matrix::Quatf(v1, v2))."""
    cr = np.cross(a, b)
    dt = float(a @ b)
    if dt < -1.0 + 1e-7:  # opposite: any perpendicular axis
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis = axis / np.linalg.norm(axis)
        return np.array([0.0, *axis])
    q = np.array([1.0 + dt, *cr])
    return q / np.linalg.norm(q)


# ------------------------------------------------------------------------------ attitude P
@dataclass(frozen=True)
class AttitudeGains:
    """``p_rad_s_per_rad``: MC_ROLL_P, MC_PITCH_P, MC_YAW_P (PX4 defaults 6.5, 6.5, 2.8);
    ``yaw_weight``: MC_YAW_WEIGHT (0.4); ``rate_limit_rad_s``: MC_ROLLRATE_MAX ... (220, 220,
    200 deg/s)."""

    p_rad_s_per_rad: tuple[float, float, float] = (6.5, 6.5, 2.8)
    yaw_weight: float = 0.4
    rate_limit_rad_s: tuple[float, float, float] = (math.radians(220), math.radians(220), math.radians(200))


class AttitudeControl:
    """Quaternion P controller: attitude target -> body rate setpoint (rad/s, FLU)."""

    def __init__(self, gains: AttitudeGains = AttitudeGains()):
        self.gains = gains
        self._yaw_w = min(1.0, max(0.0, gains.yaw_weight))
        p = np.array(gains.p_rad_s_per_rad, float)
        if self._yaw_w > 1e-4:
            p[2] /= self._yaw_w  # compensate the yaw weight's rescaling (setProportionalGain)
        self._p = p
        self._lim = np.array(gains.rate_limit_rad_s, float)
        self._p_t = tuple(float(v) for v in p)
        self._lim_t = tuple(float(v) for v in self._lim)

    def update(self, q_enu_flu: np.ndarray, q_d_enu_flu: np.ndarray, yawspeed_ff_rad_s: float = 0.0) -> np.ndarray:
        # Scalar arithmetic on Python floats (the numpy version's per-call cost on 3- and 4-vectors
        # was most of a simulated second); the same operations in the same order as
        # _quat_between / quat_mul / quat_to_rot (tests/sim/test_px4_like.py compares them).
        w, x, y, z = (float(v) for v in q_enu_flu)
        qdw, qdx, qdy, qdz = (float(v) for v in q_d_enu_flu)
        n = math.sqrt(qdw * qdw + qdx * qdx + qdy * qdy + qdz * qdz)
        if not math.isfinite(n) or n < 1e-12:
            raise ValueError(f"quaternion {list(q_d_enu_flu)} has no usable norm")
        qdw, qdx, qdy, qdz = qdw / n, qdx / n, qdy / n, qdz / n
        if qdw < 0:
            qdw, qdx, qdy, qdz = -qdw, -qdx, -qdy, -qdz
        # body z axes (third columns of R(q), R(q_d))
        ax, ay, az = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
        bx, by, bz = 2 * (qdx * qdz + qdw * qdy), 2 * (qdy * qdz - qdw * qdx), 1 - 2 * (qdx * qdx + qdy * qdy)
        dt = ax * bx + ay * by + az * bz
        if dt < -1.0 + 1e-7:  # opposite tilt: the rare path, through the vector helper
            rw, rx, ry, rz = (float(v) for v in _quat_between(np.array([ax, ay, az]), np.array([bx, by, bz])))
        else:
            rw, rx, ry, rz = 1.0 + dt, ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            rn = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
            rw, rx, ry, rz = rw / rn, rx / rn, ry / rn, rz / rn
        if abs(rx) > 1 - 1e-5 or abs(ry) > 1 - 1e-5:
            rw, rx, ry, rz = qdw, qdx, qdy, qdz
        else:  # qd_red * q
            rw, rx, ry, rz = (rw * w - rx * x - ry * y - rz * z, rw * x + rx * w + ry * z - rz * y,
                              rw * y - rx * z + ry * w + rz * x, rw * z + rx * y - ry * x + rz * w)
        # qd_dyaw = canonical(conj(qd_red) * qd)
        cw, cx, cy, cz = rw, -rx, -ry, -rz
        yw_ = cw * qdw - cx * qdx - cy * qdy - cz * qdz
        yz_ = cw * qdz + cx * qdy - cy * qdx + cz * qdw
        if yw_ < 0:
            yw_, yz_ = -yw_, -yz_
        wc = min(1.0, max(-1.0, yw_))
        zc = min(1.0, max(-1.0, yz_))
        ew, ez = math.cos(self._yaw_w * math.acos(wc)), math.sin(self._yaw_w * math.asin(zc))
        # q_d = qd_red * (ew, 0, 0, ez)
        fw, fx, fy, fz = rw * ew - rz * ez, rx * ew + ry * ez, ry * ew - rx * ez, rw * ez + rz * ew
        # qe = canonical(conj(q) * q_d)
        ex = w * fx - x * fw - y * fz + z * fy
        ey = w * fy + x * fz - y * fw - z * fx
        ez_ = w * fz - x * fy + y * fx - z * fw
        if w * fw + x * fx + y * fy + z * fz < 0:
            ex, ey, ez_ = -ex, -ey, -ez_
        p0, p1, p2 = self._p_t
        r0, r1, r2 = 2.0 * ex * p0, 2.0 * ey * p1, 2.0 * ez_ * p2
        if yawspeed_ff_rad_s:
            # world yaw axis in the body frame: third row of R(q)
            r0 += 2 * (x * z - w * y) * yawspeed_ff_rad_s
            r1 += 2 * (y * z + w * x) * yawspeed_ff_rad_s
            r2 += (1 - 2 * (x * x + y * y)) * yawspeed_ff_rad_s
        l0, l1, l2 = self._lim_t
        return np.array([min(l0, max(-l0, r0)), min(l1, max(-l1, r1)), min(l2, max(-l2, r2))])


# ------------------------------------------------------------------------------ rate PID
@dataclass(frozen=True)
class RateGains:
    """Angular-acceleration gains (PX4's MC_*RATE_P/I/D/FF structure, SI units: torque =
    inertia .* gain .* error). ``p``: 1/s, ``i``: 1/s^2, ``d``: dimensionless (on the measured
    angular acceleration), ``int_limit_rad_s2``: MC_*R_INT_LIM in angular acceleration,
    ``dterm_cutoff_hz``: MC_DTERM_CUTOFF (low-pass on the differentiated rate)."""

    p: tuple[float, float, float] = (18.0, 18.0, 10.0)
    i: tuple[float, float, float] = (12.0, 12.0, 5.0)
    d: tuple[float, float, float] = (0.15, 0.15, 0.0)
    ff: tuple[float, float, float] = (0.0, 0.0, 0.0)
    int_limit_rad_s2: tuple[float, float, float] = (20.0, 20.0, 10.0)
    dterm_cutoff_hz: float = 30.0


class RateControl:
    """Body-rate PID -> torques (N m, FLU). One instance per vehicle; not thread-safe."""

    def __init__(self, inertia_kg_m2=(0.01676, 0.01676, 0.02314), gains: RateGains = RateGains(),
                 torque_limit_nm: float = 1.0):
        self.gains = gains
        self._J = np.array(inertia_kg_m2, float)
        self._p, self._i, self._d, self._ff = (np.array(v, float) for v in (gains.p, gains.i, gains.d, gains.ff))
        self._ilim = np.array(gains.int_limit_rad_s2, float)
        self.torque_limit_nm = float(torque_limit_nm)
        self._p_t, self._i_t, self._d_t, self._ff_t, self._J_t, self._ilim_t = (
            tuple(float(x) for x in v) for v in (self._p, self._i, self._d, self._ff, self._J, self._ilim))
        self.reset()

    def reset(self) -> None:
        self._int_t = [0.0, 0.0, 0.0]
        self._prev_rate: list[float] | None = None
        self._accel_t = [0.0, 0.0, 0.0]

    def update(self, omega_flu_rad_s: np.ndarray, rate_sp_flu_rad_s: np.ndarray, dt_s: float,
               landed: bool = False) -> np.ndarray:
        # Per axis on Python floats (numpy's per-call cost on 3-vectors dominated the simulated
        # loop); the arithmetic is the vector form's, axis by axis (tests compare them).
        rate = [float(omega_flu_rad_s[0]), float(omega_flu_rad_s[1]), float(omega_flu_rad_s[2])]
        sp = [float(rate_sp_flu_rad_s[0]), float(rate_sp_flu_rad_s[1]), float(rate_sp_flu_rad_s[2])]
        acc = self._accel_t
        if self._prev_rate is not None and dt_s > 0:
            a = dt_s / (dt_s + 1.0 / (2 * math.pi * self.gains.dterm_cutoff_hz))
            prev = self._prev_rate
            acc = [acc[i] + a * ((rate[i] - prev[i]) / dt_s - acc[i]) for i in range(3)]
            self._accel_t = acc
        self._prev_rate = rate
        lim = self.torque_limit_nm
        P, I, D, FF, J, ilim, integ = self._p_t, self._i_t, self._d_t, self._ff_t, self._J_t, self._ilim_t, self._int_t
        out = [0.0, 0.0, 0.0]
        new = [0.0, 0.0, 0.0]
        for i in range(3):
            err = sp[i] - rate[i]
            torque = J[i] * (P[i] * err + integ[i] - D[i] * acc[i] + FF[i] * sp[i])
            if not landed:
                e = min(err, 0.0) if torque >= lim else err
                e = max(e, 0.0) if torque <= -lim else e
                i_factor = max(0.0, 1.0 - (e / _I_FACTOR_RAD_S) ** 2)
                new[i] = integ[i] + i_factor * I[i] * e * dt_s
            out[i] = min(lim, max(-lim, torque))
        if not landed and all(math.isfinite(v) for v in new):
            self._int_t = [min(ilim[i], max(-ilim[i], new[i])) for i in range(3)]
        return np.array(out)

    @property
    def _int(self) -> np.ndarray:
        """The integrator state (angular acceleration, rad/s^2), per axis."""
        return np.array(self._int_t)

    @property
    def _accel(self) -> np.ndarray:
        return np.array(self._accel_t)


@dataclass(frozen=True)
class AttitudeLoopOutput:
    torque_flu_nm: np.ndarray
    rate_sp_flu_rad_s: np.ndarray


class AttitudeLoop:
    """Attitude P + rate PID: (q target, state) -> torques (N m). What PX4 runs below offboard."""

    def __init__(self, inertia_kg_m2=(0.01676, 0.01676, 0.02314), att: AttitudeGains = AttitudeGains(),
                 rate: RateGains = RateGains(), torque_limit_nm: float = 1.0):
        self.attitude = AttitudeControl(att)
        self.rate = RateControl(inertia_kg_m2, rate, torque_limit_nm)

    def reset(self) -> None:
        self.rate.reset()

    def step(self, q_enu_flu, omega_flu_rad_s, q_d_enu_flu, dt_s: float, landed: bool = False,
             yawspeed_ff_rad_s: float = 0.0) -> AttitudeLoopOutput:
        rate_sp = self.attitude.update(q_enu_flu, q_d_enu_flu, yawspeed_ff_rad_s)
        return AttitudeLoopOutput(self.rate.update(omega_flu_rad_s, rate_sp, dt_s, landed), rate_sp)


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
    # rot_to_quat of the matrix with columns x, y, z (Shepperd's method, same branches)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = xx, yx, zx, xy, yy, zy, xz, yz, zz
    tr = r00 + r11 + r22
    if tr > 0:
        k = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * k, (r21 - r12) / k, (r02 - r20) / k, (r10 - r01) / k)
    elif r00 > r11 and r00 > r22:
        k = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / k, 0.25 * k, (r01 + r10) / k, (r02 + r20) / k)
    elif r11 > r22:
        k = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / k, (r01 + r10) / k, 0.25 * k, (r12 + r21) / k)
    else:
        k = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / k, (r02 + r20) / k, (r12 + r21) / k, 0.25 * k)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    f = (-1.0 if q[0] < 0 else 1.0) / n
    return np.array([q[0] * f, q[1] * f, q[2] * f, q[3] * f])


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
