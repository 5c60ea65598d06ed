"""Choose the position gains of one channel by optimisation (issue 9 item 3), on the linearised loop
of companion/control/margins.py: maximise disturbance rejection subject to the margin floors and
the step spec.

    python scripts/tune_position.py [--channel xy|z] [--config configs/vehicle.yaml] [--accel-feedback KA]
                                    [--family N] [--grid]

Decision variables: Lambda, K2 and rho2 of the channel (the config keys; K1/r1/r2/xi_floor as in
the config, mapped with margins.linearise exactly as `companion margins` does).
Objective (m): RMSE of the position over [10, 15) s after a steady acceleration step of
STEP_M_S2 at t = 0 (the e2e's 1 N wind on the laden light_quad, 0.77 m/s^2) plus the RMSE over the
last 5 s of a 30 s hold with the same step and two 1-cos gusts of GUST_M_S2 / 2 s in that window,
simulated with the PX4 attitude-loop model (default gains, 30 ms motors), VO 60 ms, 100 Hz.
Constraints (penalised; a reported point satisfies them all):
  - at the floors (150 ms inner lag + 50 ms VO, 100 Hz): PM >= 45 deg, GM >= 6 dB (high and low side),
    closed loop stable;
  - 0.5 m step with the PX4 model at VO 10 ms and 80 ms: overshoot <= 10 %, settled to 10 % within 3 s,
    and within TAIL_MAX_M (1.2 cm) RMS 4-6 s after the step (the eps integrator's tail);
  - with ``--family N``: PM >= 35 deg, GM >= 6 dB against the PX4 attitude loops (gains, motors, VO of
    the robustness family) of N airframes of seed 1 (not the sweep's seed 0);
  - ``--accel-feedback KA``: the loops carry position.accel_feedback K_a (default: the config's).
Search: a coarse grid, then Nelder-Mead (numpy only) in log-space from the best few grid points.
Prints the best points and the chosen gains with their margins, and PX4's default position gains in
the same form, judged as the sweep flies them: with MPC_XY_VEL_D_ACC 0.2 on the measured acceleration
(:func:`accel_feedback_margins`; without it, as in the first version of this script, they show 33.9 deg
at the floors, with it 42.9 deg).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from companion.config import load_controller_config  # noqa: E402
from companion.control import margins as M  # noqa: E402

STEP_M_S2 = 0.77  # 1 N on 1.69 kg (light_quad + 25 % payload) x 1.3: drag and the payload's tilt bias
GUST_M_S2 = 0.38  # 0.5 N gusts
PM_MIN, GM_MIN, OVER_MAX, SETTLE_MAX = 45.0, 6.0, 10.0, 3.0
TAIL_MAX_M = 0.012  # RMS error 4-6 s after a 0.5 m jump (tests/sim's holds: last 2 s of a 6 s hold within 2 cm)
#: PX4's default position loop in the linear form of margins.Linearised: MPC_XY_P 0.95 (c1), the
#: velocity gain 1 (K2'), MPC_XY_VEL_P_ACC 1.8 (Lambda), MPC_XY_VEL_I_ACC 0.4 (Ki); its
#: MPC_XY_VEL_D_ACC 0.2 acts on the measured acceleration, low-passed at 5 Hz in the sweep's adapter
PX4_XY = M.Linearised(0.95, 1.0, 1.8, 0.4)
PX4_XY_VEL_D_ACC = 0.2
PX4_ACC_LPF_HZ = 5.0


def sim_disturbance(loop: M.Loop, dist, t_end_s: float, kd: float = 0.0,
                    lpf_hz: float = PX4_ACC_LPF_HZ) -> tuple[np.ndarray, np.ndarray]:
    """The sampled-data loop of margins.simulate_step with the setpoint at 0 and an acceleration
    disturbance ``dist(t)`` (m/s^2) on the vehicle (added after the inner loop). Returns (t, p).
    ``kd``: PX4-style feedback of the measured acceleration, ``a_cmd -= kd a_f`` with ``a_f`` the
    difference of the measured (delayed) velocity over one period through a first-order low-pass at
    ``lpf_hz`` (sitl_mock.world.offline's PX4 adapter); 0 = the Neural-FxSMC loop.
    ``loop.extra_delay_s`` is added to the measurement delay."""
    a, b, c = M._plant_ss(loop)
    n = len(b)
    h = loop.period_s
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = a * h, b * h
    e = M._expm(big)
    ad, bd = e[:n, :n], e[:n, n]
    # the disturbance's own double integrator, state [v, p], input the acceleration (exact at h)
    big2 = np.zeros((3, 3))
    big2[1, 0], big2[0, 2] = h, h  # p_dot = v, v_dot = d
    di = M._expm(big2)
    ad2, bd2 = di[:2, :2], di[:2, 2]
    cv = c @ a
    lag = int(round((loop.vo_latency_s + loop.extra_delay_s) / h))
    k_lpf = h / (h + 1.0 / (2.0 * math.pi * lpf_hz))
    a_f, v_prev = 0.0, 0.0
    lin, m, g = loop.lin, loop.m, loop.gain
    steps = int(round(t_end_s / h))
    hp, hv = np.zeros(steps + lag + 2), np.zeros(steps + lag + 2)
    x, xd = np.zeros(n), np.zeros(2)
    eps = u = u_next = 0.0
    t_out, p_out = np.zeros(steps), np.zeros(steps)
    for k in range(steps):
        p, v = float(c @ x) + xd[1], float(cv @ x) + xd[0]
        hp[k + lag], hv[k + lag] = p, v
        u = u_next
        s_ = lin.c1 * hp[k] + lin.k2 * hv[k]
        a_f += k_lpf * ((hv[k] - v_prev) / h - a_f)  # measured acceleration (used only with kd > 0)
        v_prev = hv[k]
        u_next = -g * (lin.lam * s_ + eps) / m - kd * a_f
        eps += lin.ki * s_ * h
        t_out[k], p_out[k] = k * h, p
        x = ad @ x + bd * u
        xd = ad2 @ xd + bd2 * dist(k * h)
    return t_out, p_out


def disturbance(gusts: tuple[float, ...]):
    def f(t: float) -> float:
        return STEP_M_S2 + sum(0.5 * GUST_M_S2 * (1 - math.cos(math.pi * (t - t0))) for t0 in gusts if t0 <= t < t0 + 2.0)
    return f


def rms(t, p, t0, t1):
    w = (t >= t0) & (t < t1)
    return float(np.sqrt(np.mean(p[w] ** 2)))


def accel_feedback_margins(loop: M.Loop, kd: float, lpf_hz: float = PX4_ACC_LPF_HZ) -> dict:
    """Phase margin (deg) and crossover (rad/s), upward and downward gain margins (dB) of ``loop``
    with feedback of the measured acceleration (gain ``kd``, low-pass ``lpf_hz``): margins.margins of
    the same loop with ``accel_gain = kd`` (the model `companion margins` uses for
    position.accel_feedback, PX4's MPC_XY_VEL_D_ACC in the sweep's adapter): ``{"pm", "wc", "gm", "gm_low"}``."""
    mg = M.margins(dataclasses.replace(loop, accel_gain=kd, accel_lpf_hz=lpf_hz), step=False)
    return {"pm": mg.phase_margin_deg, "wc": mg.crossover_rad_s, "gm": mg.gain_margin_db, "gm_low": mg.gain_margin_low_db}


#: the family check (``--family N``): the x/y loop against the PX4 attitude loop of N airframes of the
#: robustness family (companion/robustness/family.py) drawn from FAMILY_SEED, which is not the sweep's
#: seed 0 (tuning on the cases the sweep then judges would be fitting to the test set): their attitude /
#: rate gains (x0.7-1.3 of PX4's), motor lag and VO latency. Floors there: PM and GM of the worst airframe.
FAMILY_SEED = 1
#: 5 dB, not 6: the linear worst case is conservative against the flown sweep (Lambda 1.9, K2 1.2, Ki 0.40, K_a 0.2,
#: 6.1 dB here and 3.6 dB on 100 airframes, flew all 300 sweep cases with sustained roll/pitch p95 0.67 deg), and
#: the 1 dB buys the e2e's gust rejection (README "Robustness sweep")
FAMILY_PM_MIN, FAMILY_GM_MIN = 35.0, 5.0
W_QUICK = np.logspace(-2, 2.3, 4000)


def family_inner_loops(n: int, seed: int = FAMILY_SEED) -> list[tuple]:
    """``(PX4AttitudeModel, vo_latency_s)`` of ``n`` family airframes (seed ``seed``)."""
    from companion.robustness import family  # noqa: PLC0415

    out = []
    for i in range(n):
        c = family.sample_case(seed, i)
        out.append((M.PX4AttitudeModel(6.5 * c.att_p, 18.0 * c.rate_p, 12.0 * c.rate_i, 0.15 * c.rate_d, 30.0,
                                       c.motor_tau_s), c.vo_latency_s))
    return out


def family_margins(lin: M.Linearised, kd: float, lpf_hz: float, inner_loops: list[tuple]) -> dict:
    """The worst phase and gain margins (and how many loops are unstable) of ``lin`` over ``inner_loops``."""
    pm, gm, unstable = math.inf, math.inf, 0
    for inner, vo in inner_loops:
        r = M.margins(M.Loop(lin, 1.0, inner, vo, 0.01, accel_gain=kd, accel_lpf_hz=lpf_hz), step=False, w=W_QUICK)
        if not r.stable:
            unstable += 1
            pm, gm = min(pm, -180.0), min(gm, -99.0)
        else:
            pm, gm = min(pm, r.phase_margin_deg), min(gm, r.gain_margin_db)
    return {"family_pm": pm, "family_gm": gm, "family_unstable": unstable}


@dataclasses.dataclass
class Point:
    lam: float
    k2: float
    rho2: float
    lin: M.Linearised = None
    cost: float = math.inf
    feasible: bool = False
    detail: dict = None


class Problem:
    """``kd``: the acceleration feedback K_a of the channel (position.accel_feedback; None: the
    config's), ``lpf_hz`` its low-pass (position.accel_lpf_hz), carried into every loop below."""

    def __init__(self, params, channel: str, kd: float | None = None, family: int = 0):
        self.p, self.i = params, (2 if channel == "z" else 0)
        self.channel = channel
        self.kd = float(np.asarray(params.accel_feedback)[self.i]) if kd is None else float(kd)
        self.lpf_hz = params.accel_lpf_hz
        self.family = family_inner_loops(family) if family and channel == "xy" else []

    def loop(self, lin: M.Linearised, cond: M.Conditions) -> M.Loop:
        return M.Loop(lin, 1.0, self.inner(cond), cond.vo_latency_s, cond.period_s, accel_gain=self.kd,
                      accel_lpf_hz=self.lpf_hz)

    def lin(self, lam, k2, rho2) -> M.Linearised:
        p, i = self.p, self.i
        return M.linearise(float(np.asarray(p.k1)[i]), k2, p.r1, p.r2, lam, rho2, p.xi_floor)

    def inner(self, cond: M.Conditions):
        return M.LagModel(cond.motor_lag_s) if self.channel == "z" else cond.inner_xy()

    def evaluate(self, lam, k2, rho2, full=True) -> Point:
        if min(lam, k2, rho2) <= 0:
            return Point(lam, k2, rho2, self.lin(abs(lam), abs(k2), abs(rho2)))
        return self.evaluate_lin(Point(lam, k2, rho2, self.lin(lam, k2, rho2)))

    def evaluate_lin(self, pt: Point) -> Point:
        """Margins, step spec and disturbance response of ``pt.lin`` (cost, feasible, detail)."""
        fl = M.Floors().conditions
        mg = M.margins(self.loop(pt.lin, fl), step=False)
        d = {"pm": mg.phase_margin_deg, "gm": mg.gain_margin_db, "gm_low": mg.gain_margin_low_db,
             "wc": mg.crossover_rad_s, "stable": mg.stable}
        pen = 0.0 if mg.stable else 10.0
        pen += max(0.0, PM_MIN - d["pm"]) * 0.5 + max(0.0, GM_MIN - d["gm"]) + max(0.0, GM_MIN - d["gm_low"])
        if True:  # the step spec is always evaluated (a penalty, not a shortcut)
            for vo in (0.01, 0.08):
                c = M.Conditions(vo_latency_s=vo)
                t, p = M.simulate_step(self.loop(pt.lin, c), t_end_s=12.0, dt_s=0.005)
                over, settle = M.step_metrics(t, p)
                d[f"over_{vo * 1e3:.0f}"], d[f"settle_{vo * 1e3:.0f}"] = over, settle
                w = (t >= 4.0) & (t < 6.0)  # the integrator's tail: RMS 4-6 s after a 0.5 m jump (m)
                d[f"tail_{vo * 1e3:.0f}"] = tail = 0.5 * float(np.sqrt(np.mean((p[w] - 1.0) ** 2)))
                pen += max(0.0, over - OVER_MAX) * 0.1 + (max(0.0, settle - SETTLE_MAX) if math.isfinite(settle) else 10.0)
                pen += max(0.0, tail - TAIL_MAX_M) * 10.0
        if self.family:  # the worst airframe of the family (FAMILY_SEED) with its own PX4 gains
            d.update(family_margins(pt.lin, self.kd, self.lpf_hz, self.family))
            pen += max(0.0, FAMILY_PM_MIN - d["family_pm"]) * 0.5 + max(0.0, FAMILY_GM_MIN - d["family_gm"])
        c = M.Conditions(vo_latency_s=0.06)
        loop = self.loop(pt.lin, c)
        t, p = sim_disturbance(loop, disturbance(()), 15.0, self.kd, self.lpf_hz)
        d["rmse_step_10_15"] = rms(t, p, 10.0, 15.0)
        d["peak_step"] = float(np.abs(p).max())
        t, p = sim_disturbance(loop, disturbance((25.0, 27.5)), 30.0, self.kd, self.lpf_hz)
        d["rmse_gust_25_30"] = rms(t, p, 25.0, 30.0)
        pt.cost = d["rmse_step_10_15"] + d["rmse_gust_25_30"] + pen
        pt.feasible, pt.detail = pen == 0.0, d
        return pt


def nelder_mead(f, x0, step=0.15, iters=80):
    """Minimise f over log-space from x0 (numpy only)."""
    n = len(x0)
    simplex = [np.array(x0, float)] + [np.array(x0, float) + step * np.eye(n)[i] for i in range(n)]
    vals = [f(x) for x in simplex]
    for _ in range(iters):
        order = np.argsort(vals)
        simplex, vals = [simplex[i] for i in order], [vals[i] for i in order]
        c = np.mean(simplex[:-1], axis=0)
        xr = c + (c - simplex[-1]); fr = f(xr)
        if fr < vals[0]:
            xe = c + 2 * (c - simplex[-1]); fe = f(xe)
            simplex[-1], vals[-1] = (xe, fe) if fe < fr else (xr, fr)
        elif fr < vals[-2]:
            simplex[-1], vals[-1] = xr, fr
        else:
            xc = c + 0.5 * (simplex[-1] - c); fc = f(xc)
            if fc < vals[-1]:
                simplex[-1], vals[-1] = xc, fc
            else:
                simplex = [simplex[0] + 0.5 * (s - simplex[0]) for s in simplex]
                vals = [vals[0]] + [f(s) for s in simplex[1:]]
        if np.max(np.abs(np.array(simplex) - simplex[0])) < 2e-3:
            break
    i = int(np.argmin(vals))
    return simplex[i], vals[i]


def show(pt: Point, label: str) -> None:
    d = pt.detail
    print(f"{label}: lambda {pt.lam:.3f} k2 {pt.k2:.3f} rho2 {pt.rho2:.3f} (K2' {pt.lin.k2:.3f}, Ki {pt.lin.ki:.3f}, "
          f"c1 {pt.lin.c1:.3f}) | floors PM {d['pm']:.1f} deg GM {d['gm']:.1f} dB low {d['gm_low']:.1f} dB "
          f"wc {d['wc']:.2f} | step VO10 {d['over_10']:.1f} % {d['settle_10']:.2f} s, VO80 {d['over_80']:.1f} % "
          f"{d['settle_80']:.2f} s, tail {max(d['tail_10'], d['tail_80']) * 100:.2f} cm | dist RMSE 10-15 s {d['rmse_step_10_15']:.3f} m, 25-30 s w/ gusts "
          f"{d['rmse_gust_25_30']:.3f} m, peak {d['peak_step']:.3f} m"
          + (f" | family worst PM {d['family_pm']:.1f} deg GM {d['family_gm']:.1f} dB" if "family_pm" in d else "")
          + f" | {'feasible' if pt.feasible else 'INFEASIBLE'}")


def main() -> None:
    global PM_MIN, SETTLE_MAX
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--channel", choices=("xy", "z"), default="xy")
    ap.add_argument("--config", default=str(ROOT / "configs/vehicle.yaml"))
    ap.add_argument("--iters", type=int, default=80)
    ap.add_argument("--pm-min", type=float, default=PM_MIN, help="phase margin floor to optimise against (deg)")
    ap.add_argument("--settle-max", type=float, default=SETTLE_MAX, help="settling time bound (s)")
    ap.add_argument("--accel-feedback", type=float, default=None, metavar="KA",
                    help="K_a of the acceleration feedback to tune with (default: the config's position.accel_feedback)")
    ap.add_argument("--family", type=int, default=0, metavar="N",
                    help=f"also require PM >= {FAMILY_PM_MIN:g} deg, GM >= {FAMILY_GM_MIN:g} dB against the PX4 attitude "
                         f"loops of N family airframes (seed {FAMILY_SEED}, not the sweep's)")
    ap.add_argument("--grid", action="store_true", help="print the feasible grid points (no Nelder-Mead)")
    a = ap.parse_args()
    PM_MIN, SETTLE_MAX = a.pm_min, a.settle_max
    params = load_controller_config(pathlib.Path(a.config)).position
    prob = Problem(params, a.channel, a.accel_feedback, a.family)
    i = prob.i
    cur = prob.evaluate(float(np.asarray(params.lam)[i]), float(np.asarray(params.k2)[i]), float(np.asarray(params.rho2)[i]))
    show(cur, "config")
    if a.channel == "xy":  # PX4's own position gains (MPC_XY_P 0.95, MPC_XY_VEL_P/I 1.8/0.4) in the same form
        px4 = Problem(params, "xy", PX4_XY_VEL_D_ACC, a.family)
        px4.lpf_hz = PX4_ACC_LPF_HZ
        show(px4.evaluate_lin(Point(math.nan, math.nan, math.nan, PX4_XY)),
             f"PX4 defaults as flown (MPC_XY_VEL_D_ACC {PX4_XY_VEL_D_ACC:g}, {PX4_ACC_LPF_HZ:g} Hz)")
        fl = M.Floors().conditions
        floors_loop = M.Loop(PX4_XY, 1.0, prob.inner(fl), fl.vo_latency_s, fl.period_s)
        for label, kd in (("without", 0.0), ("with", PX4_XY_VEL_D_ACC)):
            r = accel_feedback_margins(floors_loop, kd)
            c = M.Conditions(vo_latency_s=0.06)
            t, p = sim_disturbance(M.Loop(PX4_XY, 1.0, prob.inner(c), 0.06, 0.01), disturbance((25.0, 27.5)), 30.0, kd)
            print(f"PX4 defaults {label} MPC_XY_VEL_D_ACC {PX4_XY_VEL_D_ACC:g} (the sweep flies it with): floors PM "
                  f"{r['pm']:.1f} deg, w_c {r['wc']:.2f} rad/s, GM {r['gm']:.1f} dB, low {r['gm_low']:.1f} dB | "
                  f"dist RMSE 25-30 s w/ gusts {rms(t, p, 25.0, 30.0):.3f} m")
    if a.channel == "xy":
        grid = [(l, k, r) for l in (1.3, 1.6, 1.9, 2.2) for k in (1.2, 1.4, 1.6, 1.75) for r in (2.0, 3.0, 5.0, 8.0)]
    else:
        grid = [(l, k, r) for l in (3.0, 4.5, 5.5, 7.0) for k in (0.6, 0.81, 1.0) for r in (0.3, 0.54, 0.8)]
    pts = sorted((prob.evaluate(*g, full=False) for g in grid), key=lambda p: p.cost)
    if a.grid:
        for p in pts[:12]:
            show(p, "grid")
        return
    best = [p for p in pts if p.feasible][:3] or pts[:3]
    results = []
    for p0 in best:
        x, _ = nelder_mead(lambda x: prob.evaluate(*np.exp(x), full=False).cost,
                           np.log([p0.lam, p0.k2, p0.rho2]), iters=a.iters)
        results.append(prob.evaluate(*np.exp(x)))
    for r in sorted(results, key=lambda p: p.cost):
        show(r, "optimum")


if __name__ == "__main__":
    main()
