"""Acceleration feedback: the measured acceleration, from the estimated velocity (numpy only).

A documented deviation from eq (18) (docs/paper.md "Acceleration feedback"), switchable per axis
by ``position.accel_feedback`` (0 = the paper exactly): the position command gets

    u_p = u(eq 18) - m_hat K_a a_f                                   (deviation, not in the paper)

with ``K_a`` = diag(``accel_feedback``), dimensionless ((m/s^2) of command per (m/s^2) measured),
``m_hat`` = hover_hat / g (output unit per m/s^2, neural_fxsmc.py) and ``a_f`` the derivative of
the estimated velocity ``v_enu_m_s`` (ENU, m/s), low-passed at ``accel_lpf_hz`` (first order):

    a_raw[k] = (v[k] - v[k-1]) / dt,   a_f[k] = a_f[k-1] + dt / (dt + 1 / (2 pi f_c)) (a_raw[k] - a_f[k-1])

It is PX4's ``MPC_XY_VEL_D_ACC`` (the velocity loop's D term on the measured acceleration, PX4
low-passes it at 5 Hz): damping that acts ahead of the position error, which buys the phase the
eps_hat integrator of eq (19) costs (docs/paper.md "Margins").

:class:`VelocityDerivative` holds the filter state. It restarts (``a_f = 0``, the next velocity is
the new reference) when told the velocity is not continuous with the previous step (an estimator
reset, a VO dropout's held velocity, the loop paused), after a non-finite velocity or ``dt``, and on
:meth:`reset`: a velocity step that is not a motion never becomes an acceleration spike.
"""

from __future__ import annotations

import math

import numpy as np


class VelocityDerivative:
    """First-order low-passed backward difference of a velocity (ENU, m/s) -> acceleration (m/s^2).

    ``lpf_hz``: the low-pass corner (Hz, > 0). :meth:`update` returns ``a_f`` (3,) in m/s^2 (a new
    array each call); ``a_enu_m_s2`` is the last one (zeros after a restart).
    """

    def __init__(self, lpf_hz: float):
        if not (lpf_hz > 0 and math.isfinite(lpf_hz)):
            raise ValueError(f"lpf_hz = {lpf_hz!r}: allowed a finite number > 0")
        self.tau_s = 1.0 / (2.0 * math.pi * lpf_hz)
        self.reset()

    def reset(self) -> None:
        """Forget the previous velocity: the next :meth:`update` returns zeros and starts anew."""
        self._v_prev: np.ndarray | None = None
        self._a_f: tuple | None = (0.0, 0.0, 0.0)  # a_enu_m_s2 as floats (update_floats); None: read the array
        self._a = None

    @property
    def a_enu_m_s2(self) -> np.ndarray:
        """The last filtered acceleration (3,) (or (n, 3)), m/s^2 ENU; zeros after a restart."""
        a = self._a
        if a is None:  # update_floats keeps floats: the array is made when read
            a = self._a = np.array(self._a_f)
        return a

    @a_enu_m_s2.setter
    def a_enu_m_s2(self, a: np.ndarray) -> None:
        self._a, self._a_f = a, None

    def update(self, v_enu_m_s: np.ndarray, dt_s: float, continuous: bool = True) -> np.ndarray:
        """The filtered acceleration after velocity ``v_enu_m_s`` (3,), ``dt_s`` after the previous
        one. ``continuous`` False: the velocity is not continuous with the previous (restart).
        A non-finite velocity or ``dt_s`` restarts the filter and returns zeros (the state stays finite)."""
        v = np.asarray(v_enu_m_s, dtype=float)
        if v.ndim == 1:
            return np.array(self.update_floats(v.tolist(), dt_s, continuous))
        if not (continuous and math.isfinite(dt_s) and dt_s > 0):
            self.reset()
        # a batch (n, 3): the same filter row by row (a non-finite row stays in its row; the batch
        # simulator stops that vehicle, as the single one stops at divergence)
        prev, self._v_prev = self._v_prev, v.copy()
        if prev is None:
            self.a_enu_m_s2 = np.zeros_like(v)
            return self.a_enu_m_s2.copy()
        k = dt_s / (dt_s + self.tau_s)
        a = self.a_enu_m_s2 + k * ((v - prev) / dt_s - self.a_enu_m_s2)
        self.a_enu_m_s2 = a
        return a.copy()

    def update_floats(self, v_enu_m_s, dt_s: float, continuous: bool = True) -> tuple[float, float, float]:
        """:meth:`update` of one velocity given as 3 Python floats; returns ``a_f`` as 3 floats (the
        same arithmetic per axis: the control loop's path)."""
        if not (continuous and math.isfinite(dt_s) and dt_s > 0):
            self.reset()
        vx, vy, vz = v_enu_m_s
        if not math.isfinite(vx + vy + vz):
            self.reset()
            return 0.0, 0.0, 0.0
        prev, self._v_prev = self._v_prev, (vx, vy, vz)
        if prev is None:
            self._a, self._a_f = None, (0.0, 0.0, 0.0)
            return 0.0, 0.0, 0.0
        px, py, pz = prev.tolist() if type(prev) is np.ndarray else prev
        ax, ay, az = self._a_f if self._a_f is not None else self._a.tolist()
        k = dt_s / (dt_s + self.tau_s)
        a = (ax + k * ((vx - px) / dt_s - ax), ay + k * ((vy - py) / dt_s - ay), az + k * ((vz - pz) / dt_s - az))
        self._a, self._a_f = None, a  # (a_enu_m_s2: a new array when read; callers may keep the previous one)
        return a
