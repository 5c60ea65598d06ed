"""Neural-FxSMC over a batch of N independent subsystems (``NeuralFxSMC.batch``): the equations
of companion.control.neural_fxsmc (eq 15-19 / 20-22) with a batch axis, for the batch simulator
(sitl_mock.world.batch). Pure numpy.

Memory layout (speed only, the numbers are the same): the batch axis is the *last*, contiguous
one, so that every numpy call runs one long vector loop over the N vehicles instead of N loops
over 3 axes or 70 neurons:

- per-axis quantities (e, e_dot, S, chi, u, xi, k4, eps_hat, |W_hat|) as (3, N),
- the features Phi (eq 11) as (neurons, N) (``RBFN.features_t``),
- W_hat as (3, neurons, N).

The public attributes and outputs keep the documented shapes as transposed views of those
arrays: ``w_hat`` (N, neurons, 3), ``eps_hat`` (N, 3), ``NeuralFxSMCOutput`` fields (N, 3) and
``phi`` (N, neurons). Callers that hold (3, N) arrays already (``PositionCascadeBatch``) use
:meth:`NeuralFxSMCBatch.evaluate_t` / :meth:`NeuralFxSMCBatch.adapt_t`, which skip the
transposes.

Element for element the arithmetic is the single path's (``axis_law`` on arrays, the update's
products in the same order); only the sums over the 70 neurons (W_hat^T Phi, |W_hat|, |kn|^2)
may differ in the last bits (another summation order): a batch of one equals the single
subsystem to rounding (tests/control/test_batch.py asserts < 1e-9).
"""

from __future__ import annotations

import numpy as np

from companion.control.neural_fxsmc import G_M_S2, NeuralFxSMC, NeuralFxSMCOutput, new_output


def _axis_major(x) -> np.ndarray:
    """(N, 3) -> its (3, N) C-contiguous transpose (a copy unless it is one already)."""
    return np.ascontiguousarray(np.asarray(x, dtype=float).T)


class NeuralFxSMCBatch(NeuralFxSMC):
    """``n`` copies of ``single`` (its gains, RBF centres and current adaptive state); built by
    :meth:`NeuralFxSMC.batch`. ``evaluate``/``adapt``/``step`` take and return the batch axis
    first, as documented there (module docstring for the internal layout)."""

    def __init__(self, single: NeuralFxSMC, n: int):
        if not (isinstance(n, int) and n >= 1):
            raise ValueError(f"batch size n = {n!r}: an integer >= 1")
        self.__dict__.update(single.__dict__)
        self.batch_size = n
        self._dt_cached, self._gains = None, None
        col = lambda a: np.asarray(a, dtype=float).reshape(3, 1)  # noqa: E731 (3,) -> (3, 1): broadcasts over N
        self._c3 = tuple(col(c) for c in zip(*single._axis))  # axis_law's constants, one row per axis
        k1, k2, r1, r2 = self._c3[:4]
        self._k12, self._r12 = np.vstack((k1, k2)), np.vstack((r1, r2))  # (6, 1): the e and e_dot rows at once
        self._w_gain3, self._w_leak3, self._eps_gain3 = col(single._w_gain), col(single._w_leak), col(single._eps_gain)
        self._tmp = np.empty((3, single.rbf.centres.shape[0], n))  # scratch: the outer product Phi S^T Xi
        self._set_state(np.repeat(single.w_hat[None], n, axis=0), np.repeat(single.eps_hat[None], n, axis=0))

    # -- state -----------------------------------------------------------------------------
    def _set_state(self, w_hat: np.ndarray, eps_hat: np.ndarray) -> None:
        """``w_hat`` (N, neurons, 3), ``eps_hat`` (N, 3) (copied into the internal layout)."""
        self._set_state_t(np.ascontiguousarray(np.asarray(w_hat, dtype=float).transpose(2, 1, 0)), _axis_major(eps_hat))

    def _set_state_t(self, w_t: np.ndarray, eps_t: np.ndarray) -> None:
        # W_hat (3, neurons, N) and eps_hat (3, N), C-contiguous; replaced, never mutated in place
        self._w_t, self._eps_t = w_t, eps_t
        self.w_hat, self.eps_hat = w_t.transpose(2, 1, 0), eps_t.T
        n2 = np.einsum("jin,jin->jn", w_t, w_t)  # |W_hat| per axis and vehicle: column norms
        self._w_norm_t = np.sqrt(n2, out=n2)
        self._w_norm = self._w_norm_t.T

    def gain_scale(self):
        """``m_hat`` per vehicle, (N,) (``NeuralFxSMC.gain_scale``); 1.0 for ``gain_unit: output``."""
        if not self._accel:
            return 1.0
        return np.minimum(np.maximum(-self._eps_t[2], self._hover_lo), self._hover_hi) / G_M_S2

    # -- control ---------------------------------------------------------------------------
    def evaluate(self, e, e_dot, ref_in) -> NeuralFxSMCOutput:
        """``NeuralFxSMC.evaluate`` of every vehicle: ``e``, ``e_dot``, ``ref_in`` (N, 3)."""
        return self.evaluate_t(_axis_major(e), _axis_major(e_dot), _axis_major(ref_in))

    def evaluate_t(self, e_t: np.ndarray, e_dot_t: np.ndarray, ref_in_t: np.ndarray) -> NeuralFxSMCOutput:
        """:meth:`evaluate` from (3, N) inputs (C-contiguous); the output as documented (views)."""
        kappa = np.concatenate((e_t, e_dot_t, ref_in_t))  # network input [e, e_dot, ref] (Sec IV), (9, N)
        phi_t = self.rbf.features_t(kappa)  # eq (11), (neurons, N)
        k4 = np.einsum("jin,in->jn", self._w_t, phi_t)  # W_hat^T Phi per vehicle, (3, N)
        np.abs(k4, out=k4)  # k4 = |W_hat^T Phi| (eq 18)
        m_hat = self.gain_scale()  # Lambda in (m/s^2)/m -> output unit (neural_fxsmc docstring); 1.0: output unit
        u, S, chi, xi = self._law(kappa, k4, m_hat)
        finite, max_phi = np.isfinite(u).all(axis=0), phi_t.max(axis=0)
        if not self._accel:
            m_hat = np.ones(self.batch_size)
        return new_output(u.T, S.T, chi.T, k4.T, self.eps_hat, self._w_norm, max_phi, phi_t.T, xi.T, finite, m_hat)

    def _law(self, kappa: np.ndarray, k4: np.ndarray, m_hat):
        """``axis_law`` (neural_fxsmc) of every axis and vehicle, (3, N) each: the same operations
        on every element, in the same order, the e and e_dot rows of ``kappa`` taken together
        where the law treats them alike (fewer numpy calls)."""
        s, chi, sw, xi = self.surface_terms(kappa)
        np.multiply(k4, sw, out=sw)
        sw *= np.sign(s)  # |W^T Phi| |S|^chi sign(S); sign(0) = 0 (0**0 = 1)
        u = (m_hat * self._c3[7]) * s  # -Lambda S (m_hat: the gain scale)
        u -= sw
        u -= self._eps_t  # eq (18)/(21)
        return u, s, chi, xi

    def surface_terms(self, kappa: np.ndarray):
        """The parts of ``axis_law`` that need neither W_hat nor eps_hat, for every axis and
        vehicle from ``kappa`` (9, N) (its e and e_dot rows): ``(S, chi, |S|**chi, xi)``, (3, N)
        each (eq (15)/(20), the exponent of eq (6), the power of eq (18), diag(Xi) of eq (19)
        floored). :meth:`_law` completes eq (18); so does the batch simulator's compiled copy
        (sitl_mock.world.law_kernel), which takes these from here."""
        _, _, _, _, m, alpha, beta, _, r2k2, r2m1, xi_floor = self._c3
        ed6 = kappa[:6]  # e, e_dot
        a6 = np.abs(ed6)
        sg = np.copysign(a6**self._r12, ed6)  # sig^r1(e), sig^r2(e_dot)
        sg *= self._k12  # k1 sig^r1(e), k2 sig^r2(e_dot)
        s = kappa[:3] + sg[:3]
        s += sg[3:]  # eq (15)/(20): e + k1 sig^r1(e) + k2 sig^r2(e_dot)
        a_s = np.abs(s)
        x = beta * a_s
        x -= beta
        np.tanh(x, out=x)
        x = alpha**x
        x *= a_s * a_s
        np.tanh(x, out=x)
        chi = m * x  # eq (6) form: m tanh(alpha^tanh(beta (|S| - 1)) |S|^2)
        xi = a6[3:] ** r2m1
        np.multiply(r2k2, xi, out=xi)
        np.maximum(xi, xi_floor, out=xi)  # diag(Xi) of the update law, eq (19)/(22), floored
        return s, chi, a_s**chi, xi

    def adapt(self, out: NeuralFxSMCOutput, dt_s: float, hold=None) -> None:
        """``NeuralFxSMC.adapt`` of every vehicle; ``hold`` (N, 3) bool or None."""
        self.adapt_t(out, dt_s, None if hold is None else np.ascontiguousarray(np.asarray(hold, dtype=bool).T))

    def adapt_t(self, out: NeuralFxSMCOutput, dt_s: float, hold_t) -> None:
        """:meth:`adapt` with ``hold_t`` (3, N) bool or None: eq (19)/(22), explicit Euler, per
        vehicle gains ``dt (1 - hold)``; a vehicle whose output is not finite keeps its state."""
        if hold_t is not None and not hold_t.any():
            hold_t = None
        S_t, xi_t, phi_t = out.S.T, out.xi.T, out.phi.T
        with np.errstate(invalid="ignore", over="ignore"):
            s_xi = S_t * xi_t  # S^T Xi (Xi diagonal)
            if self._accel:  # learning gains in m/s^2 units -> output unit (the leak is a rate: unscaled)
                s_xi *= out.m_hat
            if hold_t is None:  # no axis held: the (3, 1) gains for this dt (cached)
                if dt_s != self._dt_cached:
                    g = np.full((3, 1), dt_s)
                    self._dt_cached, self._gains = dt_s, (g * self._w_gain3, 1.0 - g * self._w_leak3, g * self._eps_gain3)
                g_w, decay, g_eps = self._gains
            else:
                g = dt_s * ~hold_t
                g_w, decay, g_eps = g * self._w_gain3, 1.0 - g * self._w_leak3, g * self._eps_gain3
            c = g_w * s_xi  # (dt / rho1) S^T Xi
            w_new = self._w_t * decay[:, None, :]  # eq (19)/(22): W_hat (1 - dt varsigma / rho1) ...
            w_new += np.einsum("jn,in->jin", c, phi_t, out=self._tmp)  # ... + (dt / rho1) Phi S^T Xi (products only)
            eps_new = self._eps_t + g_eps * s_xi  # eq (19)/(22)
        ok = out.finite
        if not ok.all():  # a non-finite output never enters that vehicle's state
            w_new = np.where(ok, w_new, self._w_t)
            eps_new = np.where(ok, eps_new, self._eps_t)
        self._set_state_t(w_new, eps_new)
