"""Stability margins and step response of the linearised position loop (numpy only, no I/O).

The loop, per channel (x, y or z), in physical units (docs/paper.md "Margins"):

- plant: ``e_ddot = a`` (double integrator; the position error e = p - p_d in m);
- controller, the linear part of eq (15), (18), (19) (the switching term |W^T Phi| sig^chi(S) is
  left out: it starts at 0 and the leak keeps it small, see configs/vehicle.yaml):
  ``S = c1 e + K2' e_dot`` (eq 15 linearised at the operating point, :func:`linearise`),
  ``a_cmd = -(Lambda S + eps) / m``, ``eps_dot = Ki S`` with ``Ki = max(Xi, xi_floor) / rho2``
  (eq 19), i.e. ``C(s) = (Lambda + Ki / s)(c1 + K2' s) / m``; ``m`` is the output unit per m/s^2
  (1 for ``gain_unit: acceleration``, whose controller divides by m_hat itself; hover / g in the
  ``output`` unit: 2.3 kg in newtons for the Sec IV vehicle);
- inner loop ``a = G_in(s) a_cmd``: on x/y the attitude loop (``theta / theta_d``; a horizontal
  acceleration is g theta and theta_d = u_x / u_z, so ``a_x = G_in u_x / m``), either PX4's
  attitude P + rate PID (:class:`PX4AttitudeModel`) or a measured first-order lag
  (:class:`LagModel`); on z the motor lag (thrust goes straight to the motors);
- delays: the VO latency ``tau_vo``, the loop period T as a zero-order hold and a one-step
  compute delay: ``exp(-s (tau_vo + T)) (1 - exp(-s T)) / (s T)``.

With the acceleration feedback (``position.accel_feedback`` K_a, a deviation from eq 18,
companion/control/accel_feedback.py) the command also gets ``- K_a a_f``, ``a_f`` the backward
difference of the measured velocity over one period through ``F(s) = 1 / (1 + s / (2 pi f_c))``;
the acceleration is measured through the same delays as the position, so

    ``L(s) = [C(s) / s^2 + K_a F(s) Dd(s)] G_in(s) D(s)``, ``Dd = (1 - e^{-sT}) / (sT)`` (the difference;
    in the frequency response F and Dd are the sampled filter's exactly, ``F = k / (1 - (1 - k) e^{-sT})``,
    ``k = T / (T + 1 / (2 pi f_c))``)

(K_a = 0: the paper's loop). Open loop ``L(s) = C(s) G_in(s) D(s) / s^2``; without delays and inner loop its characteristic
polynomial is ``m s^3 + Lambda K2' s^2 + (Lambda c1 + Ki K2') s + Ki c1`` (:func:`routh_hurwitz`).
Margins from the frequency response; closed-loop stability from the roots with the delays in
Pade form; the step response from a time simulation of the same sampled-data loop
(:func:`simulate_step`), which the tests also use to check the margins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.control.inner_loops import PX4_DEFAULTS, LagModel, PX4AttitudeModel  # noqa: F401 (part of this API)

G_M_S2 = 9.80665  # standard gravity: a physical constant (the unit conversion m_hat = hover / g)


@dataclass(frozen=True)
class OperatingPoint:
    """Where eq (15) is linearised: ``|e|`` (m) and ``|e_dot|`` (m/s). The default is the motion
    after a 0.5 m jump (centimetres of error, decimetres per second of speed)."""

    e_m: float = 0.05
    e_dot_m_s: float = 0.25


OPERATING_POINT = OperatingPoint()
OPERATING_POINT_TEXT = (f"linearised at |e| = {OPERATING_POINT.e_m:g} m, "
                        f"|e_dot| = {OPERATING_POINT.e_dot_m_s:g} m/s")


@dataclass(frozen=True)
class Linearised:
    """The linear loop's coefficients, in the config's unit: ``c1 = dS/de``, ``k2 = dS/de_dot``
    (= Xi at the operating point), ``lam`` = Lambda, ``ki`` = max(Xi, xi_floor) / rho2."""

    c1: float
    k2: float
    lam: float
    ki: float


def linearise(k1: float, k2: float, r1: float, r2: float, lam: float, rho2: float, xi_floor: float,
              op: OperatingPoint = OPERATING_POINT) -> Linearised:
    """Tangent linearisation of eq (15) and the eps update of eq (19) at ``op``:
    ``dS/de = 1 + r1 K1 |e|^(r1-1)``, ``dS/de_dot = r2 K2 |e_dot|^(r2-1) = Xi`` (eq 16's Xi),
    ``Ki = max(Xi, xi_floor) / rho2`` (the floor applies inside the update law only)."""
    c1 = 1.0 + r1 * k1 * op.e_m ** (r1 - 1.0)  # eq (15), d/de
    xi = r2 * k2 * op.e_dot_m_s ** (r2 - 1.0)  # eq (15)/(16): Xi = r2 K2 |e_dot|^(r2-1)
    return Linearised(c1=c1, k2=xi, lam=lam, ki=max(xi, xi_floor) / rho2)  # eq (19)


def characteristic(m: float, lin: Linearised) -> np.ndarray:
    """``[m, Lambda K2', Lambda c1 + Ki K2', Ki c1]``: the loop without delays or inner loop."""
    return np.array([m, lin.lam * lin.k2, lin.lam * lin.c1 + lin.ki * lin.k2, lin.ki * lin.c1])


def routh_hurwitz(m: float, lin: Linearised) -> tuple[bool, str]:
    """Routh-Hurwitz of ``a3 s^3 + a2 s^2 + a1 s + a0``: all a_i > 0 and ``a2 a1 > a3 a0``, i.e.
    ``Lambda K2' (Lambda c1 + Ki K2') > m Ki c1``. Returns (ok, the condition with numbers)."""
    a3, a2, a1, a0 = characteristic(m, lin)
    if min(a3, a2, a1, a0) <= 0:
        return False, f"coefficients {a3:.4g}, {a2:.4g}, {a1:.4g}, {a0:.4g} must all be > 0"
    ok = a2 * a1 > a3 * a0
    return ok, f"a2 a1 = {a2 * a1:.4g} {'>' if ok else '<='} a3 a0 = {a3 * a0:.4g}"


# --------------------------------------------------------------------------- loop and margins
@dataclass(frozen=True)
class Loop:
    """One channel of the linearised position loop."""

    lin: Linearised  # in the config's unit
    m: float  # the config's output unit per m/s^2
    inner: object  # a LagModel or PX4AttitudeModel
    vo_latency_s: float = 0.05
    period_s: float = 0.01  # the loop period T (0: continuous)
    extra_delay_s: float = 0.0  # added to the latency
    gain: float = 1.0  # a factor on the loop gain
    accel_gain: float = 0.0  # K_a of the acceleration feedback (deviation from eq 18; 0 = the paper)
    accel_lpf_hz: float = 5.0  # its low-pass corner f_c

    @property
    def delay_s(self) -> float:
        """Pure delay: VO latency + the one-step compute delay + extra (the ZOH comes on top)."""
        return self.vo_latency_s + self.period_s + self.extra_delay_s

    def rational(self) -> tuple[np.ndarray, np.ndarray]:
        """``(num, den)`` of L(s) without the delays and the hold (the velocity difference's own
        half-period delay, with K_a > 0, as a first-order Pade approximant)."""
        lin = self.lin
        n_in, d_in = self.inner.tf()
        c_num = (self.gain / self.m) * np.polymul([lin.lam, lin.ki], [lin.k2, lin.c1])  # C(s) s m / gain
        den = [1.0, 0.0, 0.0, 0.0]  # C(s) = (lam s + ki)(k2 s + c1) / (m s); 1/s^2
        if self.accel_gain > 0:  # + K_a F(s) e^{-sT/2}: F = wf / (s + wf), e^{-sT/2} ~ (1 - sT/4) / (1 + sT/4)
            wf, q = 2.0 * math.pi * self.accel_lpf_hz, self.period_s / 4.0
            lp, pd = np.array([1.0, wf]), np.array([q, 1.0])
            c_num = np.polyadd(np.polymul(np.polymul(c_num, lp), pd),
                               self.gain * self.accel_gain * wf * np.polymul([-q, 1.0], den))
            den = np.polymul(np.polymul(den, lp), pd)
        return np.polymul(c_num, n_in), np.polymul(d_in, den)

    def response(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(|L(jw)|, phase in degrees, continuous, at the right branch)``."""
        s = 1j * w
        if self.accel_gain > 0:  # the sampled difference and filter exactly (rational() uses Pade)
            lin, T = self.lin, self.period_s
            n_in, d_in = self.inner.tf()
            tau = 1.0 / (2 * math.pi * self.accel_lpf_hz)
            if T > 0:  # (1 - z^-1) / (sT) and k / (1 - (1 - k) z^-1), k = T / (T + tau), z = e^{sT}
                zi, k = np.exp(-s * T), T / (T + tau)
                f_dd = (1.0 - zi) / (s * T) * k / (1.0 - (1.0 - k) * zi)
            else:
                f_dd = 1.0 / (1.0 + s * tau)
            h = self.gain * ((lin.lam + lin.ki / s) * (lin.c1 + lin.k2 * s) / (self.m * s**2) + self.accel_gain * f_dd)
            h = h * np.polyval(n_in, s) / np.polyval(d_in, s)
        else:
            num, den = self.rational()
            h = np.polyval(num, s) / np.polyval(den, s)
        phase = np.unwrap(np.angle(h))
        asym = -math.pi * (1.5 if self.lin.ki > 0 else 1.0)  # 1/s^3 (1/s^2 without the integrator)
        phase -= 2 * math.pi * round((phase[0] - asym) / (2 * math.pi))
        mag = np.abs(h)
        T = self.period_s
        if T > 0:  # ZOH: (1 - e^{-sT}) / (sT) = sinc(wT/2) e^{-s T/2}
            mag = mag * np.abs(np.sinc(w * T / (2 * math.pi)))
            phase = phase - w * T / 2
        phase = phase - w * self.delay_s
        return mag, np.degrees(phase)


@dataclass(frozen=True)
class Margins:
    """Margins of one channel. ``phase_margin_deg`` at the gain crossover ``crossover_rad_s`` (the
    crossover with the smallest margin); ``gain_margin_db``: how much the loop gain may rise
    (at ``phase_crossover_rad_s``; inf if the phase never reaches -180 deg with |L| < 1);
    ``gain_margin_low_db``: how much it may fall (the conditionally stable low-frequency side,
    from the eps integrator; inf if none); ``stable``: closed-loop poles (delays as Pade
    approximants) all in the left half-plane; ``step_overshoot_pct`` and ``step_settling_s``
    (to 10 % of the step, 5 cm of a 0.5 m jump) from :func:`simulate_step`, None if not asked,
    inf for an unstable loop."""

    stable: bool
    phase_margin_deg: float
    crossover_rad_s: float
    gain_margin_db: float
    phase_crossover_rad_s: float
    gain_margin_low_db: float
    step_overshoot_pct: float | None = None
    step_settling_s: float | None = None

    def as_dict(self) -> dict:
        return {k: (None if v is None else (v if isinstance(v, bool) or math.isfinite(v) else str(v)))
                for k, v in self.__dict__.items()}


W_GRID = np.logspace(-3, 3, 60001)


def _crossings(x: np.ndarray) -> np.ndarray:
    """Indices i where x changes sign between i and i+1."""
    return np.nonzero(np.signbit(x[:-1]) != np.signbit(x[1:]))[0]


def _interp(w, y, i, target=0.0):
    """Log-frequency interpolation of the zero of y - target between grid points i and i+1."""
    f = (target - y[i]) / (y[i + 1] - y[i])
    return float(math.exp(math.log(w[i]) + f * (math.log(w[i + 1]) - math.log(w[i]))))


def pade(delay_s: float, order: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of the [order/order] Pade approximant of exp(-s delay)."""
    if delay_s <= 0:
        return np.array([1.0]), np.array([1.0])
    c = [math.factorial(2 * order - k) * math.factorial(order) /
         (math.factorial(2 * order) * math.factorial(k) * math.factorial(order - k)) for k in range(order + 1)]
    den = np.array([c[k] * delay_s**k for k in range(order, -1, -1)])
    num = np.array([c[k] * (-delay_s) ** k for k in range(order, -1, -1)])
    return num, den


def closed_loop_stable(loop: Loop) -> bool:
    """All closed-loop roots in the left half-plane, the delay and the hold (e^{-sT/2}) as one
    Pade approximant."""
    num, den = loop.rational()
    pn, pd = pade(loop.delay_s + loop.period_s / 2)
    char = np.polyadd(np.polymul(den, pd), np.polymul(num, pn))
    roots = np.roots(np.trim_zeros(char, "f"))
    return bool(np.all(roots.real < 0))


def margins(loop: Loop, step: bool = True, w: np.ndarray = W_GRID) -> Margins:
    """Phase and gain margins, crossover frequencies, stability and (``step``) the step response.
    ``w``: the frequency grid (rad/s, increasing; a coarser one for quick searches)."""
    mag, ph = loop.response(w)
    lm = np.log(mag)
    pm, wc = math.inf, math.nan
    for i in _crossings(lm):
        wx = _interp(w, lm, i)
        p = float(np.interp(math.log(wx), np.log(w[i:i + 2]), ph[i:i + 2]))
        m_ = (p + 180.0 + 180.0) % 360.0 - 180.0  # 180 + phase, wrapped to [-180, 180)
        if m_ < pm:
            pm, wc = m_, wx
    gm, w180, gm_low = math.inf, math.nan, math.inf
    shifted = (ph + 180.0) / 360.0  # integer where the phase is an odd multiple of 180 deg
    k = np.floor(shifted)
    for i in np.nonzero(k[:-1] != k[1:])[0]:
        target = max(k[i], k[i + 1])
        wx = _interp(w, shifted, i, target)
        g_db = -20.0 * float(np.interp(math.log(wx), np.log(w[i:i + 2]), lm[i:i + 2])) / math.log(10.0)
        if g_db > 0 and g_db < gm:
            gm, w180 = g_db, wx
        elif g_db <= 0 and -g_db < gm_low:
            gm_low = -g_db
    over = settle = None
    stable = closed_loop_stable(loop)
    if step:  # an unstable loop has no step response to speak of: inf
        t, p = simulate_step(loop) if stable else (np.zeros(0), np.zeros(0))
        over, settle = step_metrics(t, p)
    return Margins(stable, pm, wc, gm, w180, gm_low, over, settle)


# ----------------------------------------------------------------------------- time domain
def _expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential: scaling and squaring with a Taylor series (small matrices)."""
    n = max(0, int(math.ceil(math.log2(max(np.abs(a).sum(axis=1).max(), 1e-300) / 0.25))))
    a = a / 2.0**n
    out, term = np.eye(len(a)), np.eye(len(a))
    for k in range(1, 20):
        term = term @ a / k
        out = out + term
    for _ in range(n):
        out = out @ out
    return out


def _plant_ss(loop: Loop):
    """Controllable canonical state space of G_in(s) / s^2 (input a_cmd, outputs p and v = p_dot)."""
    n_in, d_in = loop.inner.tf()
    den = np.polymul(d_in, [1.0, 0.0, 0.0])
    num = n_in / den[0]
    den = den / den[0]
    n = len(den) - 1
    a = np.zeros((n, n))
    a[0, :] = -den[1:]
    a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    c = np.zeros(n)
    c[n - len(num):] = num
    return a, b, c


def simulate_step(loop: Loop, t_end_s: float = 20.0, step_m: float = 1.0, dt_s: float = 1e-3):
    """Time simulation of the sampled-data loop: the plant + inner loop (exact discretisation at
    ``dt_s``), the position and velocity read ``delay`` late, the controller every ``period_s``
    (``S = c1 e + K2' e_dot``, ``a_cmd = -gain ((Lambda S + eps) / m + K_a a_f)``, then
    ``eps += Ki S T``, eq 18/19 linearised; ``a_f``: the measured velocity's difference, low-passed
    as companion.control.accel_feedback does), its command applied one period later and held. A step of ``step_m``
    at t = 0 from rest. Returns ``(t_s, p_m)`` at the controller rate."""
    a, b, c = _plant_ss(loop)
    n = len(b)
    T = loop.period_s if loop.period_s > 0 else dt_s
    sub = max(1, int(round(T / dt_s)))
    h = T / sub
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = a * h, b * h
    e = _expm(big)
    ad, bd = e[:n, :n], e[:n, n]
    cv = c @ a  # v = C A x (relative degree >= 2)
    lag = int(round((loop.vo_latency_s + loop.extra_delay_s) / h))
    lin, m, g = loop.lin, loop.m, loop.gain
    steps = int(round(t_end_s / h))
    hist_p = np.zeros(steps + lag + 2)
    hist_v = np.zeros(steps + lag + 2)
    x = np.zeros(n)
    eps, u_next, u = 0.0, 0.0, 0.0
    k_lpf = T / (T + 1.0 / (2.0 * math.pi * loop.accel_lpf_hz))  # accel_feedback.VelocityDerivative's filter
    a_f, v_prev = 0.0, 0.0
    t_out, p_out = [], []
    for k in range(steps):
        hist_p[k + lag], hist_v[k + lag] = float(c @ x), float(cv @ x)  # measured k + lag from now
        if k % sub == 0:
            u = u_next  # one-step compute delay, then held (ZOH)
            s_ = lin.c1 * (hist_p[k] - step_m) + lin.k2 * hist_v[k]  # hist[k]: the sample of k - lag
            a_f += k_lpf * ((hist_v[k] - v_prev) / T - a_f)  # measured acceleration (deviation; K_a = 0: unused)
            v_prev = hist_v[k]
            u_next = -g * ((lin.lam * s_ + eps) / m + loop.accel_gain * a_f)  # eq (18), linear part, - K_a a_f
            eps += lin.ki * s_ * T  # eq (19), explicit Euler
            t_out.append(k * h)
            p_out.append(float(c @ x))
            if not math.isfinite(p_out[-1]) or abs(p_out[-1]) > 1e6 * max(1.0, abs(step_m)):
                break
        x = ad @ x + bd * u
    return np.array(t_out), np.array(p_out)


def step_metrics(t: np.ndarray, p: np.ndarray, step_m: float = 1.0, band: float = 0.1) -> tuple[float, float]:
    """``(overshoot %, settling time s)``: the peak beyond the step, and the last time |p - step|
    was outside ``band`` of the step (inf for a run that ends outside it or diverged)."""
    if len(p) == 0 or not np.all(np.isfinite(p)):
        return math.inf, math.inf
    over = max(0.0, (float(p.max()) - step_m) / step_m * 100.0)
    out = np.nonzero(np.abs(p - step_m) > band * abs(step_m))[0]
    if len(out) and out[-1] >= len(p) - 2:
        return over, math.inf
    return over, float(t[out[-1] + 1]) if len(out) else 0.0


# ------------------------------------------------------------------- a controller configuration
#: the nominal airframe of the output-unit configs: the Sec IV vehicle (hover 22.54 N of 56.35 N;
#: sitl_mock's default airframe hovers at 0.40 normalized). Tilt authority of the nominal airframe: 120 rad/s^2
#: per unit of normalized torque, where PX4's MC_ROLLRATE_P 0.15 is px4_like's 18 /s (an F450-class frame)
NOMINAL_HOVER = {"newton": 22.54, "normalized": 0.40}
NOMINAL_AUTHORITY_RAD_S2 = 120.0


@dataclass(frozen=True)
class Conditions:
    """What the loop is checked against. ``vo_latency_s``; ``period_s`` (the loop period);
    ``inner_lag_s``: x/y inner loop as a measured first-order lag (None: PX4's attitude P + rate
    PID with PX4's default gains on the nominal airframe, ``authority_rad_s2``, with the motors);
    ``motor_lag_s``: the motors (the z channel's inner loop, and inside the PX4 model);
    ``hover_thrust``: the airframe's hover thrust in the output unit (None: :data:`NOMINAL_HOVER`);
    ``op``: the operating point of the linearisation."""

    vo_latency_s: float = 0.05
    period_s: float = 0.01
    inner_lag_s: float | None = None
    motor_lag_s: float = 0.03
    hover_thrust: float | None = None
    authority_rad_s2: float = NOMINAL_AUTHORITY_RAD_S2
    op: OperatingPoint = OPERATING_POINT

    def inner_xy(self):
        if self.inner_lag_s is not None:
            return LagModel(self.inner_lag_s)
        return PX4AttitudeModel.px4_defaults(self.authority_rad_s2, self.motor_lag_s)

    def describe(self) -> str:
        return (f"VO latency {self.vo_latency_s * 1e3:.0f} ms, loop {1 / self.period_s:.0f} Hz (ZOH + one-step delay); "
                f"x/y inner loop: {self.inner_xy().describe()}; z: motors {self.motor_lag_s * 1e3:.0f} ms")


def channels(p) -> dict[str, int]:
    """``{"xy": 0, "z": 2}`` when x and y have the same gains, else ``{"x": 0, "y": 1, "z": 2}``."""
    same = all(float(np.asarray(getattr(p, k))[0]) == float(np.asarray(getattr(p, k))[1])
               for k in ("k1", "k2", "lam", "rho2", "accel_feedback"))
    return {"xy": 0, "z": 2} if same else {"x": 0, "y": 1, "z": 2}


def position_loops(p, thrust_unit: str, cond: Conditions = Conditions()) -> dict[str, Loop]:
    """The linearised loop of each channel of a position subsystem (``companion.config.SubsystemParams``)
    in ``thrust_unit``. ``gain_unit: acceleration``: m = 1 and the loop gain is m_hat / m =
    clamp(hover) / hover (1 inside hover_thrust_range); ``output``: m = hover / g."""
    hover = NOMINAL_HOVER[thrust_unit] if cond.hover_thrust is None else cond.hover_thrust
    if p.gain_unit == "acceleration":
        lo, hi = p.hover_thrust_range
        m, gain = 1.0, min(max(hover, lo), hi) / hover
    else:
        m, gain = hover / G_M_S2, 1.0
    out = {}
    for name, i in channels(p).items():
        lin = linearise(float(np.asarray(p.k1)[i]), float(np.asarray(p.k2)[i]), p.r1, p.r2, float(np.asarray(p.lam)[i]),
                        float(np.asarray(p.rho2)[i]), p.xi_floor, cond.op)
        inner = LagModel(cond.motor_lag_s) if name == "z" else cond.inner_xy()
        out[name] = Loop(lin, m, inner, cond.vo_latency_s, cond.period_s, gain=gain,
                         accel_gain=float(np.asarray(p.accel_feedback)[i]), accel_lpf_hz=p.accel_lpf_hz)
    return out


def position_margins(p, thrust_unit: str, cond: Conditions = Conditions(), step: bool = True) -> dict[str, Margins]:
    """:func:`margins` of every channel of :func:`position_loops`."""
    return {name: margins(loop, step) for name, loop in position_loops(p, thrust_unit, cond).items()}


@dataclass(frozen=True)
class Floors:
    """Minimum margins (``phase_min_deg``, ``gain_min_db``) and the conditions they are checked at."""

    phase_min_deg: float = 45.0
    gain_min_db: float = 6.0
    conditions: Conditions = Conditions(inner_lag_s=0.15, vo_latency_s=0.05)


def below_floors(result: dict[str, Margins], floors: Floors) -> list[str]:
    """One sentence per margin below its floor (empty: all pass): which margin, which channel, by how much."""
    bad = []
    for ch, r in result.items():
        if not r.stable:
            bad.append(f"{ch}: the linearised closed loop is unstable (phase margin {r.phase_margin_deg:.1f} deg)")
            continue
        if r.phase_margin_deg < floors.phase_min_deg:
            bad.append(f"{ch}: phase margin {r.phase_margin_deg:.1f} deg < {floors.phase_min_deg:g} deg floor "
                       f"(short by {floors.phase_min_deg - r.phase_margin_deg:.1f} deg)")
        if r.gain_margin_db < floors.gain_min_db:
            bad.append(f"{ch}: gain margin {r.gain_margin_db:.1f} dB < {floors.gain_min_db:g} dB floor "
                       f"(short by {floors.gain_min_db - r.gain_margin_db:.1f} dB)")
    return bad
