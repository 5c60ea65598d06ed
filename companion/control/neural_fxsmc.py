"""The 3-axis Neural-FxSMC subsystem (eq 15-19 for position, eq 20-22 for attitude).

One class, used twice. For tracking error ``e = y - y_d`` and its rate ``e_dot`` (3-vectors):

- surface   ``S = e + K1 sig^r1(e) + K2 sig^r2(e_dot)``                      eq (15) / (20)
- exponent  ``chi_i = m_i tanh(alpha**tanh(beta(|S_i| - 1)) |S_i|^2)``      eq (6) form
- control   ``u = -Lambda S - diag|W^T Phi| sig^chi(S) - eps_hat``            eq (18) / (21)
- updates   ``W_dot = (Phi S^T Xi - varsigma W) / rho1``,
            ``eps_dot = Xi S / rho2``, ``Xi = r2 K2 diag|e_dot|^(r2-1)``      eq (19) / (22)

Sign convention of ``eps_hat`` (kept exactly as the paper's eq 18/19): ``u = ... - eps_hat``, so
for the position subsystem in the z-up ENU frame ``eps_hat[2]`` converges to *minus* the hover
thrust, in the unit of the output (newtons or normalized thrust); its magnitude is the learned
hover thrust (the paper plots it positive, 22.54 N). ``PositionCascade`` reports
``hover_thrust = -eps_hat[2]``.

Deviations from the paper, each switchable by config and documented in docs/paper.md:

- ``xi_floor``: Xi vanishes at rest (e_dot = 0), so on the ground before take-off neither W nor
  eps_hat learns (the law stalls). Inside the update laws only, Xi is floored at ``xi_floor``
  (0 = the paper). The control law (18) does not contain Xi and is unchanged.
- ``hold`` (anti-windup): the caller passes a per-axis mask of saturated outputs; those axes do
  not adapt (conditional integration), so W and eps_hat do not wind up while an actuator limit
  is active.
- Adaptation is skipped on a step whose output is not finite (a NaN never enters the state).
- ``gain_unit: acceleration`` (position only; ``output`` = the paper's, bit for bit): Lambda, 1/rho1,
  1/rho2 are given in m/s^2 units and converted to the output unit every step by
  ``m_hat = clamp(-eps_hat[z], hover_thrust_range) / g`` (output unit per m/s^2; g = 9.80665 m/s^2,
  a physical constant: no mass, no thrust model). What scales (docs/paper.md "Gains in physical
  units"): ``Lambda S`` in eq (18) and the learning gains of eq (19), ``W_dot = m_hat Phi S^T Xi / rho1
  - (varsigma / rho1) W`` and ``eps_dot = m_hat Xi S / rho2``; the leak varsigma / rho1 is a rate and
  does not. W_hat and eps_hat stay in the output unit (eps_hat[z] is still minus the hover thrust).

Integration of the update laws: explicit Euler with the caller's ``dt_s``.

One vehicle (the control loop's path, `NeuralFxSMC.evaluate9` and `NeuralFxSMC.adapt`): the law per
axis on Python floats (`axis_law`'s operations, bit for bit); W_hat lives in a (4, neurons) buffer
``B = [W_hat^T; Phi]``, ``W_hat^T Phi`` and ``|W_hat|`` come from one product ``B B^T`` and the update
of eq (19) is one product ``G B``: the same formulas, summed in another order, equal to rounding
(tests/control/test_float_path.py). A batch: companion.control.neural_fxsmc_batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.elementwise import as_floats
from companion.control.params import SubsystemParams
from companion.control.rbfn import RBFN

G_M_S2 = 9.80665  # standard gravity (physical constant): m_hat = hover_hat / g, gain_unit acceleration


@dataclass(frozen=True)
class NeuralFxSMCOutput:
    """One step of the subsystem. All (3,) arrays are per axis (x, y, z of the subsystem's frame).

    ``u``: control (eq 18/21), in the output unit. ``S``: surface. ``chi``: reaching exponent.
    ``k4``: switching gain |W^T Phi|. ``eps_hat``, ``w_norm`` (|W_hat| per axis: column norms of
    W_hat) and ``max_phi`` (largest RBF activation; ~0 means the network is idle): the adaptive
    state *used to compute u* (before this step's update).
    ``phi``: the (neurons,) features (needed by :meth:`NeuralFxSMC.adapt`; not for logging).
    ``xi``: diag(Xi) as used by the update law (after ``xi_floor``). ``finite``: u is all finite.
    ``m_hat``: the gain scale used (output unit per m/s^2 for ``gain_unit: acceleration``; 1.0
    for ``output``).
    """

    u: np.ndarray
    S: np.ndarray
    chi: np.ndarray
    k4: np.ndarray
    eps_hat: np.ndarray
    w_norm: np.ndarray
    max_phi: float
    phi: np.ndarray
    xi: np.ndarray
    finite: bool
    m_hat: float = 1.0

    def __getattr__(self, name: str):
        # `NeuralFxSMC.evaluate9` leaves u, k4 and xi (views of its one output array, which
        # the daemon's loop does not read) to their first use: made then, once
        return lazy_view(self, name, _LAZY)


_LAZY = {"u": slice(0, 3), "xi": slice(9, 12), "k4": slice(12, 15)}  # NeuralFxSMCOutput's views made on first use


def lazy_view(obj, name: str, views: dict):
    """``obj.name`` made on first use: the slice ``views[name]`` of ``obj``'s one output array
    (``_buf``), stored so it is made once; AttributeError for any other missing name."""
    i = views.get(name)
    d = obj.__dict__
    if i is None or "_buf" not in d:
        raise AttributeError(f"{type(obj).__name__!r} object has no attribute {name!r}")
    v = d[name] = d["_buf"][i]
    return v


@dataclass(frozen=True)
class NeuralFxSMCState:
    """Adaptive state for :meth:`NeuralFxSMC.snapshot` / :meth:`NeuralFxSMC.restore`.

    ``w_hat`` (neurons, 3), ``eps_hat`` (3,), ``centres`` (neurons, 9): read-only copies."""

    w_hat: np.ndarray
    eps_hat: np.ndarray
    centres: np.ndarray

    def to_dict(self) -> dict:
        """JSON-serialisable form (lists of floats; float64 -> repr round-trips exactly)."""
        return {"w_hat": self.w_hat.tolist(), "eps_hat": self.eps_hat.tolist(), "centres": self.centres.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "NeuralFxSMCState":
        return cls(*(_frozen(np.asarray(d[k], dtype=float)) for k in ("w_hat", "eps_hat", "centres")))


def new_output(u, S, chi, k4, eps_hat, w_norm, max_phi, phi, xi, finite, m_hat) -> NeuralFxSMCOutput:
    """``NeuralFxSMCOutput(...)`` without the frozen dataclass' per-field ``object.__setattr__``
    (the same object, ~1 us less per step: the control loop builds one per step)."""
    o = _new(NeuralFxSMCOutput)
    o.__dict__.update(u=u, S=S, chi=chi, k4=k4, eps_hat=eps_hat, w_norm=w_norm, max_phi=max_phi, phi=phi, xi=xi,
                      finite=finite, m_hat=m_hat)
    return o


_new = object.__new__
_dot = np.dot
_max = np.maximum.reduce  # ndarray.max() without its Python wrapper (the same maximum)
_isfinite = math.isfinite


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


def axis_law(e, e_dot, k4, eps_hat, m_hat, c, ops):
    """One axis of the law: ``(u, S, chi, xi)`` from the error ``e``, its rate ``e_dot``, the
    switching gain ``k4 = |W^T Phi|`` and ``eps_hat`` of that axis, the gain scale ``m_hat``, the
    axis' constants ``c = (k1, k2, r1, r2, m, alpha, beta, -Lambda, r2 K2, r2 - 1, xi_floor)``.
    Each a float (``ops = SCALAR``) or an array over the batch axis (``ARRAY``,
    companion.control.elementwise): the same arithmetic, once. The formulas are those of
    companion.control.surfaces (``nftss``, ``chi``), fused (tests/control check they agree)."""
    k1, k2, r1, r2, m, alpha, beta, neg_lam, r2k2, r2m1, xi_floor = c
    a_edot = abs(e_dot)
    s = e + k1 * ops.copysign(abs(e) ** r1, e) + k2 * ops.copysign(a_edot**r2, e_dot)  # eq (15)/(20)
    a_s = abs(s)
    chi = m * ops.tanh(alpha ** ops.tanh(beta * a_s - beta) * (a_s * a_s))  # eq (6) form
    u = (m_hat * neg_lam) * s - k4 * a_s**chi * ops.sign(s) - eps_hat  # eq (18)/(21); sign(0) = 0 (0**0 = 1)
    xi = ops.maximum(r2k2 * a_edot**r2m1, xi_floor)  # diag(Xi) of the update law, eq (19)/(22), floored
    return u, s, chi, xi


class NeuralFxSMC:
    """3-axis Neural-FxSMC subsystem with its RBF network (9-70-3) and adaptive state.

    Parameters
    ----------
    params : SubsystemParams
        Gains (see companion.config). Units of Lambda, W, eps follow the output unit.
    seed : int, optional
        Seed of the RBF centres; defaults to ``params.rbf.seed``.

    Examples
    --------
    >>> from companion.config import load_controller_config
    >>> cfg = load_controller_config("configs/sim.yaml")
    >>> ctl = NeuralFxSMC(cfg.position)
    >>> out = ctl.step(np.array([1.0, 0, 0]), np.zeros(3), np.zeros(3), 0.01)
    """

    def __init__(self, params: SubsystemParams, seed: int | None = None):
        self.params = params
        self.rbf = RBFN(params.rbf, params.rbf.seed if seed is None else seed)
        v3 = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (3,)).copy()  # noqa: E731
        # Constants as (3,) arrays: array-array ufuncs are faster than array-scalar ones.
        self._k6 = np.concatenate((v3(params.k1), v3(params.k2)))
        self._r6 = np.concatenate((v3(params.r1), v3(params.r2)))
        self._neg_lam, self._m = -v3(params.lam), v3(params.m)
        self._r2m1 = v3(params.r2 - 1.0)
        self._r2k2 = params.r2 * v3(params.k2)
        self._alpha, self._beta = v3(params.alpha), v3(params.beta)
        self._xi_floor = v3(params.xi_floor)
        self._w_gain = 1.0 / v3(params.rho1)
        self._eps_gain = 1.0 / v3(params.rho2)
        self._w_leak = params.varsigma / v3(params.rho1)
        self._dt_cached, self._gains = None, None  # (the batch's gain cache; the single one: _upd)
        self._upd_dt, self._upd = None, {}
        self._axis = tuple(tuple(float(a[i]) for a in (v3(params.k1), v3(params.k2), v3(params.r1), v3(params.r2),
                           self._m, self._alpha, self._beta, self._neg_lam, self._r2k2, self._r2m1, self._xi_floor))
                           for i in range(3))  # per-axis constants of axis_law
        self.batch_size: int | None = None  # None: one subsystem; n: a batch (see batch())
        self._accel = params.gain_unit == "acceleration"
        if self._accel:
            lo, hi = params.hover_thrust_range
            self._hover_lo, self._hover_hi = float(lo), float(hi)
        self._set_state(self.rbf.initial_weights(), np.zeros(3))

    def gain_scale(self):
        """``m_hat`` (output unit per m/s^2) for ``gain_unit: acceleration``: the learned hover
        thrust ``-eps_hat[z]`` clamped to ``hover_thrust_range``, over g; 1.0 for ``output``
        (a batch, :meth:`batch`, gives an (N,) array)."""
        return self._gain_scale_of(float(self.eps_hat[2]))

    def batch(self, n: int) -> "NeuralFxSMC":
        """``n`` independent copies of this subsystem (same gains and RBF centres, each with this
        one's adaptive state), stepped at once: the same equations over a leading batch axis
        (``e``, ``e_dot``, ``ref_in`` (n, 3); ``w_hat`` (n, neurons, 3), ``eps_hat`` (n, 3)).
        What the batch simulator (sitl_mock.world.batch) flies; a batch of one equals the single
        subsystem to rounding (tests/control/test_batch.py). The batch's arithmetic and memory
        layout: companion.control.neural_fxsmc_batch."""
        from companion.control.neural_fxsmc_batch import NeuralFxSMCBatch  # noqa: PLC0415 (imports this module)

        return NeuralFxSMCBatch(self, n)

    # -- state: W_hat and eps_hat are replaced, never mutated in place (outputs may keep references) --
    @property
    def w_hat(self) -> np.ndarray:
        """W_hat, (neurons, 3): a view of rows 0-2 of the buffer ``[W_hat^T; Phi]`` (:meth:`evaluate9`)."""
        w = self._w_hat
        if w is None:  # (made on first use after each update: the loop does not read it)
            w = self._w_hat = self._b[:3].T
        return w

    @w_hat.setter
    def w_hat(self, w_hat: np.ndarray) -> None:  # from outside (and the batch's own layout): the buffer is rebuilt
        self._w_hat, self._b, self._phi = w_hat, None, None

    @property
    def eps_hat(self) -> np.ndarray:
        """eps_hat, (3,) (kept as 3 floats for :meth:`evaluate9`; after an update the array is made
        by the next evaluation, as a view of its output array, or here when read first)."""
        e = self._eps_hat
        if e is None:
            e = self._eps_hat = np.array(self._eps_f)
        return e

    @eps_hat.setter
    def eps_hat(self, eps_hat: np.ndarray) -> None:
        self._eps_hat, self._eps_f = eps_hat, None

    def _set_state(self, w_hat: np.ndarray, eps_hat: np.ndarray) -> None:
        """Install ``w_hat`` (neurons, 3) and ``eps_hat`` (3,) (the one way in: restore, tests)."""
        self.w_hat, self.eps_hat = w_hat, eps_hat

    def _buffer(self) -> np.ndarray:
        """A new (4, neurons) buffer ``[W_hat^T; (Phi)]`` holding the current W_hat, its Phi row free."""
        if self._b is not None:
            b = self._b.copy()
        else:
            b = np.empty((4, self._w_hat.shape[0]))
            b[:3] = self._w_hat.T
        self._b, self._w_hat, self._phi = b, None, None
        return b

    # -- control ---------------------------------------------------------------------------
    def evaluate(self, e: np.ndarray, e_dot: np.ndarray, ref_in: np.ndarray) -> NeuralFxSMCOutput:
        """Control (eq 18/21) from the current adaptive state; does not change the state.

        ``e``, ``e_dot``: tracking error and its rate (3,), SI units of the subsystem (m, m/s or
        rad, rad/s). ``ref_in``: the reference fed to the network (Sec IV: Gamma_d or zeta_d).
        A batch (:meth:`batch`) takes (n, 3) each. S and chi are the formulas of
        companion.control.surfaces (``nftss``, ``chi``), per axis in `axis_law` (tests/control
        check they agree).
        """
        return self.evaluate_floats(as_floats(e), as_floats(e_dot), as_floats(ref_in))

    def evaluate_floats(self, e, e_dot, ref_in) -> NeuralFxSMCOutput:
        """:meth:`evaluate` of one subsystem, its inputs as sequences of 3 Python floats (the
        control loop's path, :meth:`evaluate9`)."""
        return self.evaluate9(*e, *e_dot, *ref_in)

    def evaluate9(self, e0, e1, e2, d0, d1, d2, r0, r1, r2, _cs=math.copysign, _th=math.tanh, _sq=math.sqrt):
        """:meth:`evaluate` from 9 Python floats: ``e``, ``e_dot``, ``ref_in`` per axis. The law on
        floats, per axis `axis_law`'s operations in the same order (bit for bit, tests/control/
        test_float_path.py), written out for the three axes; numpy for the 70-neuron network in a
        (4, neurons) buffer ``B = [W_hat^T; Phi]``: Phi written into its last row, then one product
        ``B B^T`` gives ``W_hat^T Phi`` (row 3) and ``|W_hat|^2`` per axis (the diagonal); one
        allocation for the outputs. ``B B^T`` sums in another order than ``Phi . W_hat`` and
        ``ones . W_hat**2``: equal to them to rounding. The output also carries the floats
        :meth:`adapt` and the cascade read back (``_floats``: u, S, xi per axis)."""
        b = self._b
        if b is None or self._phi is not None:  # W_hat set from outside, or this state evaluated before:
            b = self._buffer()  # a new buffer (an earlier output's Phi stays as it was)
        phi = self._phi = self.rbf.features_of((e0, e1, e2, d0, d1, d2, r0, r1, r2), b[3])  # eq (11), [e, e_dot, ref]
        (n0, _, _, _), (_, n1, _, _), (_, _, n2, _), (k0, k1, k2, _) = _dot(b, b.T).tolist()
        k0, k1, k2 = abs(k0), abs(k1), abs(k2)  # k4 = |W_hat^T Phi| (eq 18)
        eps = self._eps_f
        if eps is None:
            eps = self._eps_f = tuple(self._eps_hat.tolist())
        eps0, eps1, eps2 = eps
        # Lambda in (m/s^2)/m -> output unit: m_hat Lambda (class docstring); 1.0: output unit
        m_hat = min(max(-eps2, self._hover_lo), self._hover_hi) / G_M_S2 if self._accel else 1.0
        p0, p1, p2 = self._axis  # each (k1, k2, r1, r2, m, alpha, beta, -Lambda, r2 K2, r2 - 1, xi_floor)
        ka, kb, ra, rb, m, alpha, beta, nl, r2k2, r2m1, xf = p0
        a = abs(d0)  # axis 0; for each axis: eq (15)/(20), eq (6) form, eq (18)/(21), diag(Xi) of eq (19)/(22) floored
        s0 = e0 + ka * _cs(abs(e0) ** ra, e0) + kb * _cs(a**rb, d0)
        x0 = max(r2k2 * a**r2m1, xf)
        a = abs(s0)
        c0 = m * _th(alpha ** _th(beta * a - beta) * (a * a))
        u0 = (m_hat * nl) * s0 - k0 * a**c0 * (1.0 if s0 > 0.0 else (-1.0 if s0 < 0.0 else 0.0 * s0)) - eps0  # sign(S)
        ka, kb, ra, rb, m, alpha, beta, nl, r2k2, r2m1, xf = p1
        a = abs(d1)  # axis 1
        s1 = e1 + ka * _cs(abs(e1) ** ra, e1) + kb * _cs(a**rb, d1)
        x1 = max(r2k2 * a**r2m1, xf)
        a = abs(s1)
        c1 = m * _th(alpha ** _th(beta * a - beta) * (a * a))
        u1 = (m_hat * nl) * s1 - k1 * a**c1 * (1.0 if s1 > 0.0 else (-1.0 if s1 < 0.0 else 0.0 * s1)) - eps1
        ka, kb, ra, rb, m, alpha, beta, nl, r2k2, r2m1, xf = p2
        a = abs(d2)  # axis 2
        s2 = e2 + ka * _cs(abs(e2) ** ra, e2) + kb * _cs(a**rb, d2)
        x2 = max(r2k2 * a**r2m1, xf)
        a = abs(s2)
        c2 = m * _th(alpha ** _th(beta * a - beta) * (a * a))
        u2 = (m_hat * nl) * s2 - k2 * a**c2 * (1.0 if s2 > 0.0 else (-1.0 if s2 < 0.0 else 0.0 * s2)) - eps2
        buf = np.array((u0, u1, u2, s0, s1, s2, c0, c1, c2, x0, x1, x2, k0, k1, k2, _sq(n0), _sq(n1), _sq(n2),
                        eps0, eps1, eps2))
        eh = self._eps_hat
        if eh is None:  # (after an update: the state's array is this view)
            eh = self._eps_hat = buf[18:21]
        o = _new(NeuralFxSMCOutput)  # new_output(...) without its per-field __setattr__; u, k4, xi: _LAZY
        o.__dict__.update({"S": buf[3:6], "chi": buf[6:9], "eps_hat": eh, "w_norm": buf[15:18],
                           "max_phi": float(_max(phi)), "phi": phi, "finite": _isfinite(u0 + u1 + u2), "m_hat": m_hat,
                           "_buf": buf, "_floats": (u0, u1, u2, s0, s1, s2, x0, x1, x2)})
        return o

    def _gain_scale_of(self, eps_z: float) -> float:
        if not self._accel:
            return 1.0
        return min(max(-eps_z, self._hover_lo), self._hover_hi) / G_M_S2

    def adapt(self, out: NeuralFxSMCOutput, dt_s: float, hold: np.ndarray | None = None) -> None:
        """Apply the update laws (eq 19/22) for the step that produced ``out`` (explicit Euler).

        ``hold``: optional (3,) bool mask of axes whose adaptation is frozen (saturated output);
        a batch: (n, 3). Nothing happens when ``out.finite`` is False (per vehicle in a batch).

        One vehicle: ``W_hat^T <- diag(decay) W_hat^T + ((dt / rho1) S^T Xi)^T Phi^T`` as one product
        ``G B`` of the (3, 4) matrix ``G = [diag(decay) | (dt / rho1) S^T Xi]`` with ``B = [W_hat^T; Phi]``
        (:meth:`evaluate9`), into a new buffer: the same products as ``W_hat decay + Phi (gains S^T Xi)``,
        added with at most one rounding fewer (BLAS's fused multiply-add): equal to rounding
        (tests/control/test_float_path.py: <= 1e-12 relative over 4000 steps; ~4e-16 seen). A held axis' row of G is a row of the identity: its
        W_hat is copied exactly.
        """
        if not out.finite:
            return
        f = out.__dict__.get("_floats")  # the floats of evaluate9 (else the output's arrays)
        (s0, s1, s2), (x0, x1, x2) = (out.S.tolist(), out.xi.tolist()) if f is None else (f[3:6], f[6:9])
        sx0, sx1, sx2 = s0 * x0, s1 * x1, s2 * x2  # S^T Xi (Xi diagonal)
        if self._accel:  # learning gains 1/rho in m/s^2 units -> output unit (the leak is a rate: unscaled)
            m = out.m_hat
            sx0, sx1, sx2 = sx0 * m, sx1 * m, sx2 * m
        upd = self._upd.get(hold) if (dt_s == self._upd_dt and (hold is None or type(hold) is tuple)) else None
        if upd is None:  # (cached: no hold, or a hold pattern given as a tuple of bools)
            upd = self._update_of(dt_s, hold)
        g_t, g, (gw0, gw1, gw2), (ge0, ge1, ge2) = upd
        b = self._b
        if b is None or out.phi is not self._phi:  # not the last output of this state: B from its parts
            w = self.w_hat
            b = np.empty((4, w.shape[0]))
            b[:3], b[3] = w.T, out.phi
        g_t[3] = (gw0 * sx0, gw1 * sx1, gw2 * sx2)  # (dt / rho1) S^T Xi: G's last column
        b_new = np.empty(b.shape)
        _dot(g, b, b_new[:3])  # eq (19)/(22): W_hat^T (1 - dt varsigma / rho1) + (dt / rho1) (S^T Xi)^T Phi^T
        e0, e1, e2 = self._eps_f if self._eps_f is not None else self.eps_hat.tolist()
        eps_f = (e0 + ge0 * sx0, e1 + ge1 * sx1, e2 + ge2 * sx2)  # eq (19)/(22): eps_hat
        self._b, self._w_hat, self._phi = b_new, None, None
        self._eps_hat, self._eps_f = None, eps_f  # (the array: eps_hat)

    def _update_of(self, dt_s: float, hold) -> tuple:
        """``(G^T (4, 3) with diag(decay) in rows 0-2, G = its transpose (a view), dt / rho1 per axis,
        dt / rho2 per axis)``, ``dt`` 0 and the decay 1 on held axes; cached per hold pattern for the
        last ``dt_s`` (the loop's rarely changes). Row 3 of G^T is written by :meth:`adapt`."""
        if dt_s != self._upd_dt:
            self._upd_dt, self._upd = dt_s, {}
        key = None if hold is None else tuple(bool(h) for h in hold)
        u = self._upd.get(key)
        if u is None:
            gd = dt_s * (~np.zeros(3, dtype=bool) if key is None else ~np.asarray(key, dtype=bool))
            g_t = np.zeros((4, 3))
            g_t[:3] = np.diag(1.0 - gd * self._w_leak)  # eq (19)/(22): the leak's decay 1 - dt varsigma / rho1
            u = self._upd[key] = (g_t, g_t.T, tuple((gd * self._w_gain).tolist()), tuple((gd * self._eps_gain).tolist()))
        return u

    def step(self, e, e_dot, ref_in, dt_s: float, adapt: bool = True, hold=None) -> NeuralFxSMCOutput:
        """:meth:`evaluate` then (if ``adapt``) :meth:`adapt`. Returns the evaluated output."""
        out = self.evaluate(e, e_dot, ref_in)
        if adapt:
            self.adapt(out, dt_s, hold)
        return out

    # -- state -----------------------------------------------------------------------------
    def snapshot(self) -> NeuralFxSMCState:
        """Exact copy of the adaptive state (W_hat, eps_hat) and the network centres."""
        return NeuralFxSMCState(_frozen(self.w_hat), _frozen(self.eps_hat), _frozen(self.rbf.centres))

    def restore(self, state: NeuralFxSMCState) -> None:
        """Restore a :meth:`snapshot` exactly. Raises ValueError on a shape mismatch, non-finite
        values, or a snapshot taken with different RBF centres (another seed or size)."""
        w, eps = np.asarray(state.w_hat, dtype=float), np.asarray(state.eps_hat, dtype=float)
        if w.shape != self.w_hat.shape or eps.shape != (3,):
            raise ValueError(f"snapshot shapes w_hat {w.shape}, eps_hat {eps.shape}: expected {self.w_hat.shape}, (3,)")
        if not (np.isfinite(w).all() and np.isfinite(eps).all()):
            raise ValueError("snapshot holds non-finite w_hat or eps_hat")
        if not np.array_equal(np.asarray(state.centres), self.rbf.centres):
            raise ValueError("snapshot was taken with different RBF centres (seed or network size differ)")
        self._set_state(w.copy(), eps.copy())
