"""PX4-like inner loops: attitude P -> rate PID (position P -> velocity PID: ``px4_position``).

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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.elementwise import SCALAR

_I_FACTOR_RAD_S = math.radians(400.0)  # rate_control.cpp: I reduced for large rate errors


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
            raise ValueError(f"quaternion {[qdw, qdx, qdy, qdz]} has no usable norm")
        (p0, p1, p2), (l0, l1, l2) = self._p_t, self._lim_t
        return np.array(attitude_p(w, x, y, z, qdw, qdx, qdy, qdz, p0, p1, p2, self._yaw_w, l0, l1, l2,
                                   float(yawspeed_ff_rad_s)))


def attitude_p(w, x, y, z, qdw, qdx, qdy, qdz, p0, p1, p2, yaw_w, l0, l1, l2, yawspeed_ff_rad_s):
    """PX4's attitude P (class docstring) on floats: ``q = (w, x, y, z)``, ``q_d = (qdw, ...)``
    (ENU/FLU; ``q_d`` of a usable norm: the caller checks), ``p0..p2`` / ``l0..l2`` the gains
    (rad/s per rad) and rate limits (rad/s), ``yaw_w`` the yaw weight, the yaw-rate feed-forward
    (rad/s). Returns the rate setpoint (rad/s, FLU). Plain floats and ``math`` only: the compiled
    simulator compiles this function itself (``kernel_fns.attitude_p``), so the attitude P is
    written once; the operations are those of the vector form (tests/sim/test_px4_like.py)."""
    n = math.sqrt(qdw * qdw + qdx * qdx + qdy * qdy + qdz * qdz)
    qdw, qdx, qdy, qdz = qdw / n, qdx / n, qdy / n, qdz / n
    sgn = 1.0 - 2.0 * (qdw < 0)  # canonical q_d (w >= 0): a sign flip is a product by -1.0, exact
    qdw, qdx, qdy, qdz = qdw * sgn, qdx * sgn, qdy * sgn, qdz * sgn
    # body z axes (third columns of R(q), R(q_d))
    ax, ay, az = 2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)
    bx, by, bz = 2 * (qdx * qdz + qdw * qdy), 2 * (qdy * qdz - qdw * qdx), 1 - 2 * (qdx * qdx + qdy * qdy)
    # qd_red: the shortest rotation taking a to b (_quat_between, matrix::Quatf(v1, v2))
    dt = ax * bx + ay * by + az * bz
    if dt < -1.0 + 1e-7:  # opposite tilt: about a perpendicular axis, a x (1, 0, 0) or a x (0, 1, 0)
        cx, cy, cz = 0.0, az, -ay
        if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-6:
            cx, cy, cz = -az, 0.0, ax
        cn = math.sqrt(cx * cx + cy * cy + cz * cz)
        rw, rx, ry, rz, rn = 0.0, cx / cn, cy / cn, cz / cn, 1.0
    else:
        rw, rx, ry, rz = 1.0 + dt, ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        rn = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    rw, rx, ry, rz = rw / rn, rx / rn, ry / rn, rz / rn
    use_qd = abs(rx) > 1 - 1e-5 or abs(ry) > 1 - 1e-5
    # qd_red * q (or q_d itself when the reduced rotation is ill-defined)
    rw, rx, ry, rz = (rw * w - rx * x - ry * y - rz * z, rw * x + rx * w + ry * z - rz * y,
                      rw * y - rx * z + ry * w + rz * x, rw * z + rx * y - ry * x + rz * w)
    if use_qd:
        rw, rx, ry, rz = qdw, qdx, qdy, qdz
    # qd_dyaw = canonical(conj(qd_red) * qd)
    cw, cx, cy, cz = rw, -rx, -ry, -rz
    yw_ = cw * qdw - cx * qdx - cy * qdy - cz * qdz
    yz_ = cw * qdz + cx * qdy - cy * qdx + cz * qdw
    sgn = 1.0 - 2.0 * (yw_ < 0)
    yw_, yz_ = yw_ * sgn, yz_ * sgn
    wc = min(1.0, max(-1.0, yw_))
    zc = min(1.0, max(-1.0, yz_))
    ew, ez = math.cos(yaw_w * math.acos(wc)), math.sin(yaw_w * math.asin(zc))
    # q_d = qd_red * (ew, 0, 0, ez)
    fw, fx, fy, fz = rw * ew - rz * ez, rx * ew + ry * ez, ry * ew - rx * ez, rw * ez + rz * ew
    # qe = canonical(conj(q) * q_d)
    ex = w * fx - x * fw - y * fz + z * fy
    ey = w * fy + x * fz - y * fw - z * fx
    ez_ = w * fz - x * fy + y * fx - z * fw
    sgn = 1.0 - 2.0 * (w * fw + x * fx + y * fy + z * fz < 0)
    ex, ey, ez_ = ex * sgn, ey * sgn, ez_ * sgn
    r0, r1, r2 = 2.0 * ex * p0, 2.0 * ey * p1, 2.0 * ez_ * p2
    if yawspeed_ff_rad_s:
        # world yaw axis in the body frame: third row of R(q)
        r0 += 2 * (x * z - w * y) * yawspeed_ff_rad_s
        r1 += 2 * (y * z + w * x) * yawspeed_ff_rad_s
        r2 += (1 - 2 * (x * x + y * y)) * yawspeed_ff_rad_s
    return min(l0, max(-l0, r0)), min(l1, max(-l1, r1)), min(l2, max(-l2, r2))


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
        return np.array(self.update_components(rate, sp, dt_s, landed, SCALAR))

    def update_components(self, rate, sp, dt_s: float, landed, ops) -> list:
        """:meth:`update` on components (3 rates, 3 setpoints, rad/s FLU): floats with ``SCALAR``,
        arrays over the batch axis with ``ARRAY`` (companion.control.elementwise; then the gains,
        inertia and limit may be arrays too, and ``landed`` a bool array). Returns 3 torques (N m)."""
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
            if ops.array:  # not pushed further into a saturated direction (per vehicle)
                e = np.where(torque >= lim, np.minimum(err, 0.0), err)
                e = np.where(torque <= -lim, np.maximum(e, 0.0), e)
            elif not landed:
                e = min(err, 0.0) if torque >= lim else err
                e = max(e, 0.0) if torque <= -lim else e
            if ops.array or not landed:
                i_factor = ops.maximum(0.0, 1.0 - (e / _I_FACTOR_RAD_S) ** 2)
                new[i] = integ[i] + i_factor * I[i] * e * dt_s
            out[i] = ops.minimum(lim, ops.maximum(-lim, torque))
        if ops.array:  # per vehicle: integrate unless landed or not finite
            ok = ~np.asarray(landed) & np.isfinite(new[0]) & np.isfinite(new[1]) & np.isfinite(new[2])
            self._int_t = [np.where(ok, np.minimum(ilim[i], np.maximum(-ilim[i], new[i])), integ[i]) for i in range(3)]
        elif not landed and all(math.isfinite(v) for v in new):
            self._int_t = [min(ilim[i], max(-ilim[i], new[i])) for i in range(3)]
        return out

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
