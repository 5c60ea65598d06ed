"""`companion paper reaching`: Figs 1 and 2, reaching laws M1 (eq 8), M2 (eq 9), M3 (eq 6).

CT = first time |s| <= 0.0025 (the Fig 1 caption says |y|; the figure and text are about s).
Peak = the largest |s_dot| (the "control input u", the right side of each law) along the run.
Initial s = 3 for both figures: the paper does not print it; it is recovered from Fig 2's peak
efforts (each law's effort is largest at t = 0), and all three laws give the same s0 = 3.0
(``report`` recomputes this). s0 = 3 also makes Fig 1's "same initial exponent" exact:
lambda s0^2 / (1 + mu s0^2) = 2.7917 * 9 / 16.75 = 1.5 = m1 = m3.
M1 uses the form of companion.control.surfaces.reach_m1 (exponent m3 above |s| = 1, 1/m3 below).
Integrator: RK4 with a relative step of 0.1 % of |s| per step (companion.control.settling);
the plots use explicit Euler at 1 ms.
"""

from __future__ import annotations

import pathlib

import numpy as np

from companion.control.settling import settle_time
from companion.control.surfaces import reach_m1, reach_m2, reach_m3

NAME = "reaching"
HELP = "Figs 1-2: convergence time and peak effort of reaching laws M1, M2, M3"
CT_THRESHOLD = 0.0025
S0 = 3.0
#: Parameters printed in Sec II-B for each figure.
FIGS = {
    "fig1": {"k": 0.5, "lam": 2.7917, "mu": 1.75, "m3": 1.5, "m1": 1.5, "alpha": 20.0, "beta": 20.0},
    "fig2": {"k": 0.5, "lam": 1.625, "mu": 0.55, "m3": 3.15, "m1": 1.5, "alpha": 20.0, "beta": 20.0},
}
#: What the paper states: Fig 2 peaks and common CT; Fig 1 only the ordering (M3 fastest).
PAPER = {"fig2": {"M1": {"ct_s": 3.71, "peak": 15.9}, "M2": {"ct_s": 3.71, "peak": 7.4}, "M3": {"ct_s": 3.71, "peak": 2.6}}}


def laws(p: dict) -> dict:
    """The three reaching laws with a figure's parameters, as ``f(s)`` callables."""
    return {
        "M1": lambda s: reach_m1(s, p["k"], p["m3"]),
        "M2": lambda s: reach_m2(s, p["k"], p["lam"], p["mu"]),
        "M3": lambda s: reach_m3(s, p["k"], p["m1"], p["alpha"], p["beta"]),
    }


def convergence(f, s0: float = S0) -> dict:
    """CT (s) and peak |f| of ``s_dot = f(s)`` from ``s0 > 0``."""
    t, peak = settle_time(np.array([s0]), f, (), CT_THRESHOLD, rel_step=0.001, return_peak=True)
    return {"ct_s": float(t[0]), "peak": float(peak[0])}


def recovered_s0(fig2: dict = FIGS["fig2"]) -> dict:
    """Initial s implied by each Fig 2 peak (bisection on |f(s0)| = peak, |f| increasing for s > 1)."""
    out = {}
    for name, f in laws(fig2).items():
        lo, hi = 1.0, 100.0
        for _ in range(100):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if abs(float(f(np.array([mid]))[0])) < PAPER["fig2"][name]["peak"] else (lo, mid)
        out[name] = 0.5 * (lo + hi)
    return out


def run(args) -> dict:
    return {fig: {name: convergence(f) for name, f in laws(p).items()} for fig, p in FIGS.items()}


def report(res: dict) -> str:
    s0 = recovered_s0()
    lines = [f"Reaching laws from s0 = {S0:g} (recovered from Fig 2 peaks: "
             + ", ".join(f"{k} {v:.3f}" for k, v in s0.items()) + f"); CT = first |s| <= {CT_THRESHOLD}",
             f"{'':<6}{'law':<5}{'CT paper':>10}{'CT ours':>10}{'peak paper':>12}{'peak ours':>11}"]
    for fig in ("fig1", "fig2"):
        for name, r in res[fig].items():
            paper = PAPER.get(fig, {}).get(name)
            ct_p = f"{paper['ct_s']:.2f}" if paper else "-"
            pk_p = f"{paper['peak']:.1f}" if paper else "-"
            lines.append(f"{fig:<6}{name:<5}{ct_p:>10}{r['ct_s']:>10.3f}{pk_p:>12}{r['peak']:>11.3f}")
    order = sorted(res["fig1"], key=lambda n: res["fig1"][n]["ct_s"])
    lines.append("fig1 ordering by CT (paper: M3 fastest): " + " < ".join(order))
    return "\n".join(lines)


def trajectories(p: dict, t_end: float = 10.0, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fixed-step explicit-Euler trajectories of the three laws, for the plots only (Euler shows
    the switching near s = 0 that Fig 2's zoom shows; the numbers above come from RK4):
    ``t, s (3, n), u (3, n)``."""
    fs = list(laws(p).values())
    n = int(t_end / dt)
    s = np.full(3, S0)
    out_s, out_u = np.empty((3, n)), np.empty((3, n))
    for j in range(n):
        u = np.array([f(s[i : i + 1])[0] for i, f in enumerate(fs)])  # three different laws
        out_s[:, j], out_u[:, j] = s, u
        s = s + dt * u
    return np.arange(n) * dt, out_s, out_u


def plot(res: dict, outdir: pathlib.Path) -> list[pathlib.Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for fig, p in FIGS.items():
        t, s, u = trajectories(p)
        f, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
        for i, name in enumerate(("M1", "M2", "M3")):
            a1.plot(t, s[i], label=f"{name} (CT {res[fig][name]['ct_s']:.2f} s)")
            a2.plot(t, u[i], label=f"{name} (peak {res[fig][name]['peak']:.1f})")
        a1.set_ylabel("s")
        a2.set_ylabel("u = s_dot")
        a2.set_xlabel("t (s)")
        a1.legend()
        a2.legend()
        a1.set_title(f"{fig}: reaching laws from s0 = {S0:g}")
        path = outdir / f"reaching_{fig}.png"
        f.savefig(path, dpi=100)
        plt.close(f)
        paths.append(path)
    return paths
