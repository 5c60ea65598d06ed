"""`companion tune`: the gains the paper leaves out, chosen by a seeded random search over
disturbance scenarios.

Gains the paper leaves out, chosen by a seeded random search over disturbance scenarios.

Procedure (the same for every controller, so the baselines are tuned as fairly as Neural-FxSMC):

1. a search space per controller (:data:`SPACES`): log-uniform ranges for each free gain;
2. ``samples`` candidates drawn from ``numpy.random.default_rng(seed)`` plus the current values,
   then ``refine`` candidates drawn around the best so far (each gain times exp(N(0, 0.3)),
   clipped to its range), same generator;
3. each candidate flies every tuning scenario (default ``hover_payload``, ``hover_wind``,
   ``hover_jumps``) with the paper's full cascade (attitude Neural-FxSMC inner loop);
4. cost = mean over scenarios of ``rmse_m / scale + 1e-3 * (chatter_thrust_per_s +
   chatter_torque_per_s)`` (+ 1 if the final error exceeds 0.1 m, + 100 if the run diverged),
   ``scale`` = max(1 m, distance from the start to the final reference), so a 27 m step of
   ``large_setpoints`` weighs like a 1 m hover; 100 N/s of thrust (or N m/s of torque) total variation costs as
   much as 10 cm of RMSE, so a candidate that tracks by switching (thrust spiking to zero) loses
   to one that tracks smoothly;
5. the cheapest candidate is written to ``configs/tuned/<controller>.yaml`` (overrides only),
   together with its cost table, the seed and the command that produced it.

Overrides for Neural-FxSMC are dotted keys of the controller config (``position.lambda``) applied
on top of ``configs/sim.yaml`` by :func:`load_tuned_config`; baseline overrides are the fields of
their gain dataclasses (``companion.control.baselines``).
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import sys
import time
from typing import Any

import numpy as np
import yaml

from sitl_mock.world import offline as sim
from sitl_mock.world.tuned import TUNED_DIR, load_tuned_config, read_overrides, tuned_path

DEFAULT_SCENARIOS = ("hover_payload", "hover_wind", "hover_jumps", "large_setpoints")
CHATTER_WEIGHT = 1e-3

#: name -> {key: (low, high, kind)}; kind "vec3" broadcasts a scalar to three axes, "xy_z" draws
#: one value for x and y and another for z (the vertical axis carries gravity).
SPACES: dict[str, dict[str, tuple[float, float, str]]] = {
    "neural-fxsmc": {
        "position.lambda": (1.0, 8.0, "vec3"),
        "position.k2": (0.8, 4.0, "vec3"),
        "position.rho2": (0.05, 4.0, "xy_z"),
        "position.rho1": (2.0, 30.0, "scalar"),
        "position.varsigma": (0.3, 5.0, "scalar"),
        "attitude.lambda": (0.6, 4.0, "vec3"),
        "attitude.rho1": (5.0, 100.0, "scalar"),
        "attitude.varsigma": (1.0, 20.0, "scalar"),
    },
    "fxsmc": {"a1": (0.2, 2.0, "scalar"), "a2": (0.3, 3.0, "scalar"), "k": (0.3, 5.0, "scalar")},
    "csmc": {"c": (0.3, 3.0, "scalar"), "K": (0.5, 10.0, "scalar"), "k_sw": (0.1, 3.0, "scalar")},
    "csmc-nn": {"c": (0.3, 3.0, "scalar")},
}


def _draw(space: dict, rng: np.random.Generator, around: dict[str, Any] | None = None) -> dict[str, Any]:
    """Log-uniform over the space, or (``around``) a log-normal step from a candidate."""
    def one(centre: float | None) -> float:
        if centre is None:
            x = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        else:
            x = min(hi, max(lo, centre * math.exp(0.3 * rng.standard_normal())))
        return float(round(x, 3))

    cand: dict[str, Any] = {}
    for key, (lo, hi, kind) in space.items():
        c = around.get(key) if around is not None else None
        if kind == "vec3":
            v = one(None if c is None else c[0])
            cand[key] = [v, v, v]
        elif kind == "xy_z":
            a, b = one(None if c is None else c[0]), one(None if c is None else c[2])
            cand[key] = [a, a, b]
        else:
            cand[key] = one(c)
    return cand


def evaluate(controller: str, candidate: dict[str, Any], scenarios, duration_s: float | None = None) -> dict:
    """Fly ``candidate`` on every scenario; returns {"cost": .., "per_scenario": {...}}."""
    per = {}
    for name in scenarios:
        if controller == "neural-fxsmc":
            cfg = load_tuned_config(overrides=candidate)
            res = sim.run(name, sim.SimOptions(controller=controller, duration_s=duration_s), config=cfg)
        else:
            res = sim.run(name, sim.SimOptions(controller=controller, duration_s=duration_s, tuned=candidate),
                          config=load_tuned_config())
        m, tr = res.metrics, res.trace
        scale = max(1.0, float(np.linalg.norm(tr.p_ref_enu_m[-1] - tr.p_enu_m[0])))
        cost = (m.rmse_m / scale + CHATTER_WEIGHT * (m.chatter_thrust_per_s + m.chatter_torque_per_s)
                + (1.0 if m.final_err_m > 0.1 else 0.0) + (100.0 if m.diverged else 0.0))
        per[name] = {"cost": round(cost, 5), "rmse_m": round(m.rmse_m, 5), "mse_m2": round(m.mse_m2, 6),
                     "chatter_thrust_per_s": round(m.chatter_thrust_per_s, 2),
                     "chatter_torque_per_s": round(m.chatter_torque_per_s, 2), "diverged": m.diverged}
    return {"cost": round(float(np.mean([v["cost"] for v in per.values()])), 5), "per_scenario": per}


def tune(controller: str, samples: int = 8, seed: int = 0, scenarios=DEFAULT_SCENARIOS,
         duration_s: float | None = None, write: bool = True, progress: bool = True, refine: int = 0) -> dict:
    """Seeded random search (module docstring). Returns the result and writes it if ``write``."""
    if controller not in SPACES:
        raise ValueError(f"controller = {controller!r}: tunable controllers {sorted(SPACES)}")
    rng = np.random.default_rng(seed)
    current = read_overrides(controller)
    candidates = ([current] if current else [{}]) + [_draw(SPACES[controller], rng) for _ in range(samples)]
    results = []
    t0 = time.perf_counter()

    def fly(cand: dict) -> None:
        r = evaluate(controller, cand, scenarios, duration_s)
        results.append({"overrides": cand, **r})
        if progress:
            print(f"  tune {controller} [{len(results)}/{len(candidates) + refine}] cost {r['cost']:.4f} {cand} "
                  f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    for cand in candidates:
        fly(cand)
    for _ in range(refine):
        fly(_draw(SPACES[controller], rng, around=min(results, key=lambda r: r["cost"])["overrides"]))
    best = min(results, key=lambda r: r["cost"])
    out = {"controller": controller, "seed": seed, "samples": samples, "refine": refine, "scenarios": list(scenarios),
           "duration_s": duration_s, "cost": best["cost"], "per_scenario": best["per_scenario"],
           "overrides": copy.deepcopy(best["overrides"]),
           "command": f"companion tune --controller {controller} --samples {samples} --refine {refine} --seed {seed}"
                      f" --scenarios {','.join(scenarios)}" + (f" --duration {duration_s:g}" if duration_s else ""),
           "candidates": [{"cost": r["cost"], "overrides": r["overrides"]} for r in results]}
    if write:
        TUNED_DIR.mkdir(parents=True, exist_ok=True)
        header = (f"# Chosen by `{out['command']}` (companion/commands/tune.py): the cheapest of "
                  f"{len(results)} candidates.\n# Cost = mean over scenarios of rmse_m / scale + 1e-3 * (chatter_thrust_per_s"
                  " + chatter_torque_per_s) (+1 if final error > 0.1 m, +100 if diverged). Rerun the command.\n")
        tuned_path(controller).write_text(header + yaml.safe_dump(out, sort_keys=False, default_flow_style=None))
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser("tune", help="seeded gain search over disturbance scenarios; writes configs/tuned/",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="neural-fxsmc", choices=sorted(SPACES) + ["all"])
    p.add_argument("--samples", type=int, default=8, help="random candidates besides the current values (default 8)")
    p.add_argument("--refine", type=int, default=4, help="candidates drawn around the best so far (default 4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS), help="comma-separated scenario names")
    p.add_argument("--duration", type=float, default=None, help="override each scenario's duration_s")
    p.add_argument("--dry-run", action="store_true", help="do not write configs/tuned/")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    names = sorted(SPACES) if args.controller == "all" else [args.controller]
    out = {}
    for name in names:
        out[name] = tune(name, args.samples, args.seed, tuple(s for s in args.scenarios.split(",") if s),
                         args.duration, write=not args.dry_run, refine=args.refine)
    if args.json:
        json.dump(out, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for name, r in out.items():
            print(f"{name}: cost {r['cost']:.4f} with {r['overrides']}")
            for sc, v in r["per_scenario"].items():
                print(f"  {sc}: rmse {v['rmse_m']:.4f} m, thrust chatter {v['chatter_thrust_per_s']:.1f}/s"
                      f"{', DIVERGED' if v['diverged'] else ''}")
            if not args.dry_run:
                print(f"  written to {tuned_path(name)}")
    return 0
