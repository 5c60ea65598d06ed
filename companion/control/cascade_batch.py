"""The position cascade (companion.control.cascade) for a batch of N vehicles at once: the
batch simulator's controller (sitl_mock.world.batch). Pure numpy.

The same subsystem (``NeuralFxSMC.batch``), Sec III conversion and limits, anti-windup per vehicle
and deviations (feed-forward, acceleration feedback) as :meth:`PositionCascade.step`, computed
axis-major: (3, N) arrays, one contiguous vector loop over the vehicles per numpy call
(companion.control.neural_fxsmc_batch); outputs with the batch axis first (views). A batch of
one equals the single cascade to rounding (tests/control/test_batch.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.control.accel_feedback import VelocityDerivative
from companion.control.cascade import PositionCascade
from companion.control.neural_fxsmc import NeuralFxSMCOutput

_HOLD_XY_T = np.array([True, True, False])[:, None]  # (3, 1): x, y held while the tilt is limited
_new = object.__new__


def thrust_to_attitude_batch(ux, uy, uz, yaw_d_rad, thrust_min: float, thrust_max: float, tan_tilt_max: float):
    """``cascade.thrust_to_attitude`` with ``ARRAY`` for a batch given as three (n,) components: the
    same operations on every element (the branches' ``where`` skipped when they select every
    element, which leaves the same values). Returns ``(roll_d, pitch_d, thrust, thrust_cmd,
    thrust_sat, tilt_sat)`` (what the batch simulator uses: no ``u_limited``, ``tilt_cmd``)."""
    h = np.hypot(ux, uy)
    thrust_cmd = np.sqrt(h * h + uz * uz)
    uz_l = np.maximum(uz, 0.0)
    h_max = uz_l * tan_tilt_max
    tilt_sat = h > h_max
    if tilt_sat.any():  # shrink the horizontal part to the tilt limit
        f = h_max / np.where(tilt_sat, h, 1.0)
        ux, uy, h = np.where(tilt_sat, ux * f, ux), np.where(tilt_sat, uy * f, uy), np.where(tilt_sat, h_max, h)
    u1 = np.sqrt(h * h + uz_l * uz_l)  # u1 = |u_p|
    thrust = np.minimum(np.maximum(u1, thrust_min), thrust_max)
    thrust_sat = (thrust != u1) | (uz < 0.0)  # a downward command too
    up = u1 > 0.0
    sy, cy = np.sin(yaw_d_rad), np.cos(yaw_d_rad)
    if up.all():  # the usual case: no where() needed (it would select every element)
        roll = np.arcsin(np.maximum(-1.0, np.minimum(1.0, (ux * sy - uy * cy) / u1)))  # Sec III roll_d
        pitch = np.arctan2(ux * cy + uy * sy, uz_l)  # Sec III pitch_d
    elif up.any():
        u1s = np.where(up, u1, 1.0)
        roll = np.where(up, np.arcsin(np.maximum(-1.0, np.minimum(1.0, (ux * sy - uy * cy) / u1s))), 0.0)
        pitch = np.where(up, np.arctan2(ux * cy + uy * sy, uz_l), 0.0)
    else:
        roll = pitch = 0.0 * thrust
    return roll, pitch, thrust, thrust_cmd, thrust_sat, tilt_sat


def quat_zyx_batch(roll_rad, pitch_rad, yaw_rad):
    """``cascade.quat_zyx_components`` with ``ARRAY``: the same products and sums per element, the
    six half-angle cosines and sines in two calls over a (3, n) stack."""
    half = np.empty((3, roll_rad.shape[0]))
    half[0], half[1], half[2] = roll_rad, pitch_rad, yaw_rad  # (yaw may be one value for all)
    half *= 0.5
    (cr, cp, cy), (sr, sp, sy) = np.cos(half), np.sin(half)
    crcp, srsp, srcp, crsp = cr * cp, sr * sp, sr * cp, cr * sp  # the products of the formula, each once
    q = (crcp * cy + srsp * sy, srcp * cy - crsp * sy, crsp * cy + srcp * sy, crcp * sy - srsp * cy)
    neg = q[0] < 0.0
    return tuple(np.where(neg, -c, c) for c in q) if neg.any() else q


@dataclass(frozen=True)
class AttitudeTargetBatch:
    """:class:`AttitudeTarget` of a batch: every field with the leading batch axis (n,) / (n, 3);
    ``q_enu_flu_d`` as 4 components (each (n,)). ``finite``: (n,) bool."""

    q_enu_flu_d: tuple
    roll_d_rad: np.ndarray
    pitch_d_rad: np.ndarray
    yaw_d_rad: np.ndarray
    thrust: np.ndarray
    thrust_unit: str
    u_p: np.ndarray
    thrust_cmd: np.ndarray
    saturated: np.ndarray
    hover_thrust: np.ndarray
    position: NeuralFxSMCOutput
    finite: np.ndarray


class PositionCascadeBatch:
    """:meth:`PositionCascade.step` for ``n`` vehicles at once: the same subsystem
    (``NeuralFxSMC.batch``), the same Sec III conversion and limits
    (:func:`thrust_to_attitude_batch`), the same anti-windup per vehicle and the same deviations (feed-forward,
    acceleration feedback on (n, 3) velocities). A batch of one equals the single cascade to
    rounding (tests/control/test_batch.py). Build with :meth:`PositionCascade.batch`."""

    def __init__(self, single: PositionCascade, n: int):
        self.n, self.thrust_unit = n, single.thrust_unit
        self._tmin, self._tmax, self._tan_tilt = single._tmin, single._tmax, single._tan_tilt
        self._ff, self._ka = single._ff, single._ka
        # K_a as a (3, 1) column: the batch computes axis-major, (3, n) (neural_fxsmc_batch)
        self._ka_t = None if self._ka is None else np.broadcast_to(self._ka, (3,)).reshape(3, 1).copy()
        self.accel = VelocityDerivative(single.config.position.accel_lpf_hz) if self._ka is not None else None
        self.subsystem = single.subsystem.batch(n)

    def step(self, p_enu_m, v_enu_m_s, ref_p_enu_m, ref_v_enu_m_s, ref_a_enu_m_s2, yaw_enu_rad, dt_s: float,
             adapt: bool = True) -> AttitudeTargetBatch:
        """One position step of every vehicle: positions, velocities and the reference (n, 3) (ENU,
        m, m/s, m/s^2), headings (n,) (rad). As :meth:`PositionCascade.step` row by row. Computed
        axis-major ((3, n) arrays, one contiguous vector loop per numpy call); the outputs with
        the batch axis first (views)."""
        sub = self.subsystem
        T = np.ascontiguousarray
        p_t, v_t, rp_t = T(p_enu_m.T), T(v_enu_m_s.T), T(ref_p_enu_m.T)
        out = sub.evaluate_t(p_t - rp_t, v_t - T(ref_v_enu_m_s.T), rp_t)
        m_hat, u = out.m_hat, out.u.T
        if self._ff:  # deviation: feed-forward
            u = u + m_hat * T(ref_a_enu_m_s2.T)
        if self._ka is not None:  # deviation: acceleration feedback, before the limits (the filter on (3, n))
            u = u - (m_hat * self._ka_t) * self.accel.update(v_t, dt_s)
        roll, pitch, thrust, thrust_cmd, t_sat, tilt_sat = thrust_to_attitude_batch(
            u[0], u[1], u[2], yaw_enu_rad, self._tmin, self._tmax, self._tan_tilt)
        if adapt:  # anti-windup per vehicle: thrust clamped -> no axis adapts; tilt limited -> x, y do not
            sub.adapt_t(out, dt_s, t_sat | (tilt_sat & _HOLD_XY_T))
        q = quat_zyx_batch(roll, pitch, yaw_enu_rad)
        # finite: the thrust is clamped and |q_i| <= 1, so their sum is finite exactly when all are
        finite = out.finite & np.isfinite(thrust + q[0] + q[1] + q[2] + q[3])
        tgt = _new(AttitudeTargetBatch)  # AttitudeTargetBatch(...) without the frozen per-field __setattr__
        tgt.__dict__.update(q_enu_flu_d=q, roll_d_rad=roll, pitch_d_rad=pitch, yaw_d_rad=np.broadcast_to(yaw_enu_rad, roll.shape),
                            thrust=thrust, thrust_unit=self.thrust_unit, u_p=u.T, thrust_cmd=thrust_cmd,
                            saturated=t_sat | tilt_sat, hover_thrust=-out.eps_hat.T[2], position=out, finite=finite)
        return tgt
