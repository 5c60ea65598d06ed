"""The cascade of Sec III: position Neural-FxSMC -> (thrust, attitude target) -> attitude Neural-FxSMC.

Frames (one internal frame, the paper's): ENU world (x east, y north, z up), FLU body, Euler
angles intrinsic Z-Y-X (companion/frames.py). The paper's position equations are z-up (gravity
is -g on z-double-dot, ``u_z = cos(phi) cos(theta) u1``), so Sec III's formulas for roll_d and
pitch_d hold as printed in ENU; PX4's NED/FRD is converted at the edge (companion.frames), never
here.

Sec III conversion of the virtual control ``u_p = [u_x, u_y, u_z]`` (output unit, ENU):

- ``u1 = |u_p|``,
- ``roll_d  = asin((u_x sin(yaw_d) - u_y cos(yaw_d)) / u1)``,
- ``pitch_d = atan((u_x cos(yaw_d) + u_y sin(yaw_d)) / u_z)``  (atan2 with u_z > 0 after limits),
- ``yaw_d`` from the reference.

Limits applied, in order: (1) the thrust direction is limited to ``tilt_max_deg`` from ENU z by
shrinking the horizontal part (vertical priority; u_z < 0 is treated as 0: a quadrotor cannot
push down); (2) ``u1`` is clamped to ``[thrust_min, thrust_max]`` keeping the direction.
Anti-windup: while the thrust is clamped no axis adapts; while only the tilt is limited, x and
y do not adapt. The controller never uses mass or gravity: the hover thrust is learned by
eps_hat[2] in the output unit (``hover_thrust = -eps_hat[2]``, see neural_fxsmc.py).

The reference's acceleration is carried for trajectory consumers and baselines; Neural-FxSMC's
eq (18) has no feed-forward term (Gamma_d double-dot is part of the lumped uncertainty, eq 17).
Deviation, switchable (``position.accel_feedforward``, with ``gain_unit: acceleration`` only; off =
eq 18): ``u_p = u(eq 18) + m_hat a_ref`` with m_hat = hover_hat / g (neural_fxsmc.py), so a
curved reference is not left to the adaptive terms to learn (docs/paper.md, "Feed-forward").
Deviation, switchable per axis (``position.accel_feedback`` K_a, ``gain_unit: acceleration`` only;
0 = eq 18): ``u_p -= m_hat K_a a_f``, a_f the derivative of the estimated velocity low-passed at
``accel_lpf_hz`` (companion/control/accel_feedback.py; PX4's MPC_XY_VEL_D_ACC), the damping that
pays for the eps_hat integrator's phase (docs/paper.md "Acceleration feedback"). Applied before
the limits, so the anti-windup above is unchanged. Its filter restarts when the caller says the
velocity is not continuous (``v_continuous=False``: estimator reset, VO dropout, loop paused).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.accel_feedback import VelocityDerivative
from companion.control.elementwise import SCALAR, as_floats
from companion.control.params import ControllerConfig
from companion.control.neural_fxsmc import NeuralFxSMC, NeuralFxSMCOutput, NeuralFxSMCState, lazy_view

THRUST_UNIT_LABEL = {"newton": "N", "normalized": "normalized"}
_HOLD_ALL = (True, True, True)  # hold patterns as tuples: NeuralFxSMC.adapt caches its gains by them
_HOLD_XY = (True, True, False)
_new = object.__new__


@dataclass(frozen=True)
class Reference:
    """Position reference at one instant, ENU world: position (m), velocity (m/s), acceleration
    (m/s^2), heading ``yaw_enu_rad`` (from east, counter-clockwise). Produced by
    companion.trajectory."""

    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    a_enu_m_s2: np.ndarray
    yaw_enu_rad: float

    @classmethod
    def hold(cls, p_enu_m, yaw_enu_rad: float = 0.0) -> "Reference":
        """A stationary setpoint."""
        return cls(np.asarray(p_enu_m, dtype=float), np.zeros(3), np.zeros(3), float(yaw_enu_rad))


@dataclass(frozen=True)
class AttitudeTarget:
    """Output of :class:`PositionCascade`: attitude + thrust target in ENU/FLU.

    ``q_enu_flu_d``: desired attitude ``[w, x, y, z]`` of FLU in ENU. ``roll_d_rad``,
    ``pitch_d_rad``, ``yaw_d_rad``: its Z-Y-X Euler angles. ``thrust``: collective thrust after
    limits, in ``thrust_unit`` (``"N"`` or ``"normalized"``). ``u_p``: the virtual control before
    any limit (ENU, output unit); ``u_p_limited``: after the tilt and thrust limits;
    ``thrust_cmd`` = |u_p| and ``tilt_cmd_rad`` before limits. ``thrust_saturated``,
    ``tilt_saturated``, ``saturated`` (either). ``hover_thrust`` = -eps_hat[2] (learned hover
    thrust, output unit). ``position``: the position subsystem's diagnostics.
    """

    q_enu_flu_d: np.ndarray
    roll_d_rad: float
    pitch_d_rad: float
    yaw_d_rad: float
    thrust: float
    thrust_unit: str
    u_p: np.ndarray
    u_p_limited: np.ndarray
    thrust_cmd: float
    tilt_cmd_rad: float
    thrust_saturated: bool
    tilt_saturated: bool
    saturated: bool
    hover_thrust: float
    position: NeuralFxSMCOutput
    accel_fb_enu_m_s2: np.ndarray | None = None

    def __getattr__(self, name: str):
        # `PositionCascade.step_flat` leaves q_enu_flu_d and u_p_limited (views of its one output
        # array, which the daemon's loop does not read) to their first use: made then, once
        return lazy_view(self, name, _LAZY)

    @property
    def euler_d_rad(self) -> np.ndarray:
        """``[roll_d, pitch_d, yaw_d]`` (rad)."""
        return np.array([self.roll_d_rad, self.pitch_d_rad, self.yaw_d_rad])

    @property
    def finite(self) -> bool:
        """True when u_p, the thrust and the attitude are all finite. A non-finite target (NaN or
        inf in the state) must not be sent: the caller fails safe (the controller did not adapt)."""
        return bool(self.position.finite and math.isfinite(self.thrust) and all(map(math.isfinite, self.q_enu_flu_d.tolist())))


_LAZY = {"u_p_limited": slice(3, 6), "q_enu_flu_d": slice(6, 10)}  # AttitudeTarget's views made on first use


def thrust_to_attitude(u_p: np.ndarray, yaw_d_rad: float, thrust_min: float, thrust_max: float, tan_tilt_max: float,
                       ops=SCALAR):
    """Sec III conversion with limits (module docstring).

    Returns ``(roll_d, pitch_d, thrust, u_limited, thrust_cmd, tilt_cmd, thrust_sat, tilt_sat)``.
    ``ops = ARRAY`` (companion.control.elementwise): a batch, ``u_p`` (n, 3), ``yaw_d_rad`` (n,):
    the same arithmetic over the batch axis, every output with it.
    """
    if not ops.array:  # one vehicle: the same arithmetic on floats, without the namespace's indirections
        roll, pitch, thrust, lim, thrust_cmd, tilt_cmd, thrust_sat, tilt_sat = thrust_to_attitude_floats(
            float(u_p[0]), float(u_p[1]), float(u_p[2]), yaw_d_rad, thrust_min, thrust_max, tan_tilt_max)
        return roll, pitch, thrust, np.array(lim), thrust_cmd, tilt_cmd, thrust_sat, tilt_sat
    ux, uy, uz = np.ascontiguousarray(u_p.T)  # contiguous (n,) columns: numpy's vector loops
    h = ops.hypot(ux, uy)
    thrust_cmd = ops.sqrt(h * h + uz * uz)
    tilt_cmd = ops.atan2(h, uz)
    uz_l = ops.maximum(uz, 0.0)
    h_max = uz_l * tan_tilt_max
    tilt_sat = h > h_max
    if ops.any(tilt_sat):  # shrink the horizontal part to the tilt limit
        f = h_max / ops.where(tilt_sat, h, 1.0)
        ux, uy, h = ops.where(tilt_sat, ux * f, ux), ops.where(tilt_sat, uy * f, uy), ops.where(tilt_sat, h_max, h)
    u1 = ops.sqrt(h * h + uz_l * uz_l)  # u1 = |u_p|
    thrust = ops.minimum(ops.maximum(u1, thrust_min), thrust_max)
    thrust_sat = (thrust != u1) | (uz < 0.0) if ops.array else (thrust != u1 or uz < 0.0)  # a downward command too
    up = u1 > 0.0
    if ops.any(up):
        u1s = ops.where(up, u1, 1.0)
        sy, cy = ops.sin(yaw_d_rad), ops.cos(yaw_d_rad)
        roll = ops.where(up, ops.asin(ops.maximum(-1.0, ops.minimum(1.0, (ux * sy - uy * cy) / u1s))), 0.0)  # Sec III roll_d
        pitch = ops.where(up, ops.atan2(ux * cy + uy * sy, uz_l), 0.0)  # Sec III pitch_d
        f = thrust / u1s
        lim = (ops.where(up, ux * f, 0.0), ops.where(up, uy * f, 0.0), ops.where(up, uz_l * f, thrust))
    else:
        roll = pitch = 0.0 * thrust  # 0.0 (an array of zeros for a batch; thrust >= 0)
        lim = (roll, roll, thrust)
    u_lim = np.stack(np.broadcast_arrays(*lim), axis=-1) if ops.array else np.array(lim)
    return roll, pitch, thrust, u_lim, thrust_cmd, tilt_cmd, thrust_sat, tilt_sat


def thrust_to_attitude_floats(ux: float, uy: float, uz: float, yaw_d_rad: float, thrust_min: float, thrust_max: float,
                              tan_tilt_max: float):
    """:func:`thrust_to_attitude` of one vehicle on floats, term by term the ``SCALAR`` arithmetic
    (tests/control/test_batch.py: equal to the ``ARRAY`` path); ``u_limited`` as a 3-tuple."""
    h = math.hypot(ux, uy)
    thrust_cmd = math.sqrt(h * h + uz * uz)
    tilt_cmd = math.atan2(h, uz)
    uz_l = max(uz, 0.0)
    h_max = uz_l * tan_tilt_max
    tilt_sat = h > h_max
    if tilt_sat:  # shrink the horizontal part to the tilt limit
        f = h_max / h
        ux, uy, h = ux * f, uy * f, h_max
    u1 = math.sqrt(h * h + uz_l * uz_l)  # u1 = |u_p|
    thrust = min(max(u1, thrust_min), thrust_max)
    thrust_sat = thrust != u1 or uz < 0.0  # a downward command too
    if u1 > 0.0:
        sy, cy = math.sin(yaw_d_rad), math.cos(yaw_d_rad)
        roll = math.asin(max(-1.0, min(1.0, (ux * sy - uy * cy) / u1)))  # Sec III roll_d
        pitch = math.atan2(ux * cy + uy * sy, uz_l)  # Sec III pitch_d
        f = thrust / u1
        lim = (ux * f, uy * f, uz_l * f)
    else:
        roll = pitch = 0.0 * thrust
        lim = (roll, roll, thrust)
    return roll, pitch, thrust, lim, thrust_cmd, tilt_cmd, thrust_sat, tilt_sat


def quat_zyx_components(roll_rad, pitch_rad, yaw_rad, ops=SCALAR):
    """``(w, x, y, z)`` of intrinsic Z-Y-X Euler angles (floats, or arrays with ``ARRAY``), w >= 0."""
    cr, sr = ops.cos(0.5 * roll_rad), ops.sin(0.5 * roll_rad)
    cp, sp = ops.cos(0.5 * pitch_rad), ops.sin(0.5 * pitch_rad)
    cy, sy = ops.cos(0.5 * yaw_rad), ops.sin(0.5 * yaw_rad)
    crcp, srsp, srcp, crsp = cr * cp, sr * sp, sr * cp, cr * sp  # (each product once; the same values)
    q = (crcp * cy + srsp * sy, srcp * cy - crsp * sy, crsp * cy + srcp * sy, crcp * sy - srsp * cy)
    neg = q[0] < 0.0
    return tuple(ops.where(neg, -c, c) for c in q) if ops.any(neg) else q


def quat_zyx_floats(roll_rad: float, pitch_rad: float, yaw_rad: float, _c=math.cos, _s=math.sin) -> tuple:
    """:func:`quat_zyx_components` on floats (``SCALAR``) without the namespace: the same products
    and sums in the same order (bit for bit, tests/control/test_float_path.py), ``(w, x, y, z)``."""
    cr, sr = _c(0.5 * roll_rad), _s(0.5 * roll_rad)
    cp, sp = _c(0.5 * pitch_rad), _s(0.5 * pitch_rad)
    cy, sy = _c(0.5 * yaw_rad), _s(0.5 * yaw_rad)
    crcp, srsp, srcp, crsp = cr * cp, sr * sp, sr * cp, cr * sp
    w = crcp * cy + srsp * sy
    if w < 0.0:
        return -w, -(srcp * cy - crsp * sy), -(crsp * cy + srcp * sy), -(crcp * sy - srsp * cy)
    return w, srcp * cy - crsp * sy, crsp * cy + srcp * sy, crcp * sy - srsp * cy


def quat_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """``[w, x, y, z]`` of intrinsic Z-Y-X Euler angles, w >= 0 for |roll|, |pitch| < pi/2.
    Same result as companion.frames.quat_from_euler (tested), without its re-normalisation."""
    return np.array(quat_zyx_components(roll_rad, pitch_rad, yaw_rad))


class PositionCascade:
    """Position Neural-FxSMC (eq 15-19) + Sec III conversion + limits -> :class:`AttitudeTarget`.

    Parameters
    ----------
    config : ControllerConfig
        ``config.position`` gains, ``config.output`` limits and thrust unit.
    seed : int, optional
        RBF centre seed (default ``config.position.rbf.seed``).
    thrust_max, tilt_max_deg : float, optional
        Tighter bounds on top of ``config.output`` (the daemon's ``failsafe.thrust_max_norm`` and
        ``failsafe.tilt_max_deg``; output unit, degrees from ENU z): the tighter of each pair is
        the limit, applied here once (with its anti-windup) and nowhere downstream.
    """

    def __init__(self, config: ControllerConfig, seed: int | None = None, *, thrust_max: float | None = None,
                 tilt_max_deg: float | None = None):
        self.config = config
        out = config.output
        self.thrust_unit = THRUST_UNIT_LABEL[out.thrust_unit]
        self._tmin = out.thrust_min
        self._tmax = out.thrust_max if thrust_max is None else min(out.thrust_max, float(thrust_max))
        #: the tilt limit in force (deg), and whether the extra bound is the one that binds
        self.tilt_max_deg = out.tilt_max_deg if tilt_max_deg is None else min(out.tilt_max_deg, float(tilt_max_deg))
        self.tilt_bound_by_extra = self.tilt_max_deg < out.tilt_max_deg
        self._tan_tilt = math.tan(math.radians(self.tilt_max_deg))
        self._ff = config.position.accel_feedforward
        ka = np.asarray(config.position.accel_feedback, dtype=float)
        self._ka = ka if bool(np.any(ka != 0.0)) else None  # None: eq (18) exactly, no filter
        self._ka_floats = None if self._ka is None else tuple(np.broadcast_to(ka, (3,)).tolist())
        if self._ka is not None and config.position.gain_unit != "acceleration":  # (companion.config refuses it too)
            raise ValueError("position.accel_feedback != 0 needs gain_unit: acceleration (m_hat K_a a_f)")
        self.accel = VelocityDerivative(config.position.accel_lpf_hz) if self._ka is not None else None
        self.subsystem = NeuralFxSMC(config.position, seed)

    def reset_accel(self) -> None:
        """Restart the acceleration-feedback filter (its next step feeds back no acceleration)."""
        if self.accel is not None:
            self.accel.reset()

    def step(self, p_enu_m: np.ndarray, v_enu_m_s: np.ndarray, ref: Reference, dt_s: float, adapt: bool = True,
             v_continuous: bool = True) -> AttitudeTarget:
        """One position step: ``e = p - p_d``, ``e_dot = v - v_d`` (ENU), network input
        ``[e, e_dot, p_d]`` (Sec IV). Adapts (unless ``adapt`` is False) with anti-windup.
        ``v_continuous`` False: ``v_enu_m_s`` does not continue the previous step's velocity (an
        estimator reset, a held VO velocity, a pause): the acceleration filter restarts."""
        return self.step_flat((*as_floats(p_enu_m), *as_floats(v_enu_m_s), *as_floats(ref.p_enu_m),
                               *as_floats(ref.v_enu_m_s), *as_floats(ref.a_enu_m_s2), ref.yaw_enu_rad), dt_s, adapt,
                              v_continuous)

    def step_floats(self, p_enu_m, v_enu_m_s, ref_p_enu_m, ref_v_enu_m_s, ref_a_enu_m_s2, yaw_enu_rad: float,
                    dt_s: float, adapt: bool = True, v_continuous: bool = True) -> AttitudeTarget:
        """:meth:`step` with the state and the reference as sequences of 3 Python floats (ENU: m,
        m/s, m/s^2) and the heading (rad) (:meth:`step_flat`)."""
        return self.step_flat((*p_enu_m, *v_enu_m_s, *ref_p_enu_m, *ref_v_enu_m_s, *ref_a_enu_m_s2, yaw_enu_rad), dt_s,
                              adapt, v_continuous)

    def step_flat(self, x, dt_s: float, adapt: bool = True, v_continuous: bool = True) -> AttitudeTarget:
        """:meth:`step` from 16 Python floats ``x`` = position (m), velocity (m/s), reference
        position, velocity, acceleration (m/s^2), each x, y, z ENU, and the heading (rad): the
        control loop's path (companion.daemon.loop), the same arithmetic per axis."""
        px, py, pz, vx, vy, vz, rx, ry, rz, rvx, rvy, rvz, ax, ay, az, yaw = x
        sub = self.subsystem
        out = sub.evaluate9(px - rx, py - ry, pz - rz, vx - rvx, vy - rvy, vz - rvz, rx, ry, rz)
        m_hat = out.m_hat
        ux, uy, uz = out._floats[0:3]  # out.u as floats
        if self._ff:  # deviation: feed-forward (docstring)
            ux, uy, uz = ux + m_hat * ax, uy + m_hat * ay, uz + m_hat * az
        if self._ka is not None:  # deviation: acceleration feedback (docstring), before the limits
            fx, fy, fz = self.accel.update_floats((vx, vy, vz), dt_s, v_continuous)
            kx, ky, kz = self._ka_floats
            ux, uy, uz = ux - (m_hat * kx) * fx, uy - (m_hat * ky) * fy, uz - (m_hat * kz) * fz
        roll, pitch, thrust, (lx, ly, lz), thrust_cmd, tilt_cmd, t_sat, tilt_sat = thrust_to_attitude_floats(
            ux, uy, uz, yaw, self._tmin, self._tmax, self._tan_tilt)
        hover = -sub._eps_f[2]  # -eps_hat[2] of the state used (before the update)
        if adapt:
            sub.adapt(out, dt_s, _HOLD_ALL if t_sat else (_HOLD_XY if tilt_sat else None))
        q = quat_zyx_floats(roll, pitch, yaw)
        tgt = _new(AttitudeTarget)  # AttitudeTarget(...) without the frozen per-field __setattr__ (~1.5 us)
        if self._ka is None:
            buf = np.array((ux, uy, uz, lx, ly, lz, *q))  # u_p, u_p_limited, q_d: one allocation (the last two: _LAZY)
            a_f = None
        else:
            buf = np.array((ux, uy, uz, lx, ly, lz, *q, fx, fy, fz))  # ... and the acceleration fed back
            a_f = buf[10:13]
        tgt.__dict__.update({
            "roll_d_rad": roll, "pitch_d_rad": pitch, "yaw_d_rad": yaw, "thrust": thrust, "thrust_unit": self.thrust_unit,
            "u_p": buf[0:3], "thrust_cmd": thrust_cmd, "tilt_cmd_rad": tilt_cmd, "thrust_saturated": t_sat,
            "tilt_saturated": tilt_sat, "saturated": t_sat or tilt_sat, "hover_thrust": hover, "position": out,
            "accel_fb_enu_m_s2": a_f, "_buf": buf, "_q": q})  # _q: q_enu_flu_d as 4 floats (companion.daemon.loop)
        return tgt

    def snapshot(self) -> NeuralFxSMCState:
        return self.subsystem.snapshot()

    def restore(self, state: NeuralFxSMCState) -> None:
        self.subsystem.restore(state)

    def batch(self, n: int):
        """``n`` copies of this cascade (its gains, limits and current adaptive state) stepped at
        once over a leading batch axis (:class:`PositionCascadeBatch`)."""
        from companion.control.cascade_batch import PositionCascadeBatch  # noqa: PLC0415 (imports this module)

        return PositionCascadeBatch(self, n)


def _euler_rates(roll: float, pitch: float, wx: float, wy: float, wz: float) -> tuple[float, float, float]:
    sr, cr = math.sin(roll), math.cos(roll)
    t = (sr * wy + cr * wz) / math.cos(pitch)
    return wx + t * math.sin(pitch), cr * wy - sr * wz, t


def euler_rates_from_body_rates(euler_rad: np.ndarray, omega_flu_rad_s: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler-angle rates ``[roll_dot, pitch_dot, yaw_dot]`` from FLU body rates ``[p, q, r]``."""
    return np.array(_euler_rates(float(euler_rad[0]), float(euler_rad[1]), *np.asarray(omega_flu_rad_s, float).tolist()))


@dataclass(frozen=True)
class AttitudeCommand:
    """Output of :class:`AttitudeNeuralFxSMC`: ``torque_flu_nm`` after limits (FLU body, N m),
    ``torque_cmd_nm`` before limits, ``saturated`` (3,) bool per axis, ``attitude`` diagnostics."""

    torque_flu_nm: np.ndarray
    torque_cmd_nm: np.ndarray
    saturated: np.ndarray
    attitude: NeuralFxSMCOutput


class AttitudeNeuralFxSMC:
    """Attitude Neural-FxSMC (eq 20-22): Euler error -> torques ``[u2, u3, u4]`` (N m, FLU).

    ``e_a = zeta - zeta_d`` (yaw error wrapped to [-pi, pi)), ``e_a_dot`` from the FLU body rates
    converted to Euler rates, minus the target's Euler rates (zero unless given). Network input
    ``[e_a, e_a_dot, zeta_d]`` (Sec IV). The paper's u_a drives the Euler-angle accelerations of
    eq (13); it is applied as the FLU body torque (equal at small angles, as eq 13 assumes).
    Torques are clamped to ``output.torque_max_nm``; saturated axes do not adapt.
    """

    def __init__(self, config: ControllerConfig, seed: int | None = None):
        self.config = config
        self._tmax = np.asarray(config.output.torque_max_nm, dtype=float)
        self._neg_tmax = -self._tmax
        self._tmax_f = tuple(np.broadcast_to(self._tmax, (3,)).tolist())  # the same limits as floats
        self.subsystem = NeuralFxSMC(config.attitude, seed)

    def step(
        self,
        q_enu_flu: np.ndarray,
        omega_flu_rad_s: np.ndarray,
        euler_d_rad: np.ndarray,
        dt_s: float,
        euler_rate_d_rad_s: np.ndarray | None = None,
        adapt: bool = True,
    ) -> AttitudeCommand:
        """One attitude step towards ``euler_d_rad`` = ``[roll_d, pitch_d, yaw_d]`` (ENU/FLU Z-Y-X)."""
        w, x, y, z = q_enu_flu.tolist()
        roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
        yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        rd, pd, yd = euler_d = as_floats(euler_d_rad)
        e = (roll - rd, pitch - pd, (yaw - yd + math.pi) % (2.0 * math.pi) - math.pi)  # yaw wrapped
        e_dot = _euler_rates(roll, pitch, *as_floats(omega_flu_rad_s))
        if euler_rate_d_rad_s is not None:
            (r0, r1, r2), (d0, d1, d2) = e_dot, as_floats(euler_rate_d_rad_s)
            e_dot = (r0 - d0, r1 - d1, r2 - d2)
        sub = self.subsystem
        out = sub.evaluate9(*e, *e_dot, *euler_d)
        (u0, u1, u2), (m0, m1, m2) = out._floats[0:3], self._tmax_f  # out.u as floats
        t0, t1, t2 = min(max(u0, -m0), m0), min(max(u1, -m1), m1), min(max(u2, -m2), m2)  # clamp (NaN stays NaN)
        sat = (t0 != u0, t1 != u1, t2 != u2)
        if adapt:
            sub.adapt(out, dt_s, sat if True in sat else None)
        c = _new(AttitudeCommand)  # AttitudeCommand(...) without the frozen per-field __setattr__
        c.__dict__.update(torque_flu_nm=np.array((t0, t1, t2)), torque_cmd_nm=out.u, saturated=np.array(sat), attitude=out)
        return c

    def snapshot(self) -> NeuralFxSMCState:
        return self.subsystem.snapshot()

    def restore(self, state: NeuralFxSMCState) -> None:
        self.subsystem.restore(state)
