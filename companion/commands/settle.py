"""`companion settle --config FILE [--json] [--upsilon U]`: a-priori settling-time bounds of a
controller configuration, before any flight (companion.control.settling).

Computable from gains alone: the surface (tracking) phase, eq (5) corrected, per axis, and T_e of
Theorem 1 (worst axis). The reaching phase of Theorem 1 depends on Upsilon (the adaptive
switching gain times Xi, unknown before flight): printed only for a user-given ``--upsilon``,
and labelled as such.
"""

from __future__ import annotations

import sys

from companion.config import ConfigError, SubsystemParams, load_controller_config
from companion.control import settling
from companion.commands._output import emit


def register(subparsers) -> None:
    p = subparsers.add_parser("settle", help="a-priori settling-time bounds of a controller config",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="controller YAML (configs/sim.yaml, configs/vehicle.yaml)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.add_argument("--upsilon", type=float, default=None,
                   help="user-given Upsilon (> 0) to evaluate Theorem 1's reaching-phase terms")
    p.set_defaults(func=main)


def subsystem_bounds(p: SubsystemParams, upsilon: float | None) -> dict:
    corrected = settling.surface_bound(p.k1, p.k2, p.r1, p.r2)
    printed = settling.surface_bound_printed(p.k1, p.k2, p.r1, p.r2)
    terms = None
    if upsilon is not None:
        t = settling.theorem1_reaching_terms(p.m, p.alpha, p.beta, upsilon)
        terms = {"upsilon_user_given": t.upsilon, "delta": t.delta, "T_s1_s": t.t_s1_s, "T_s2_s": t.t_s2_s,
                 "T_p_s": t.t_s1_s + t.t_s2_s + settling.tracking_bound(p.k1, p.k2, p.r1, p.r2)}
    return {
        "surface_bound_s": [float(x) for x in corrected],
        "surface_bound_printed_s": [float(x) for x in printed],
        "T_e_s": settling.tracking_bound(p.k1, p.k2, p.r1, p.r2),
        "T_e_printed_s": settling.tracking_bound_printed(p.k1, p.k2, p.r1, p.r2),
        "upsilon_terms": terms,
    }


def compute(path: str, upsilon: float | None = None) -> dict:
    cfg = load_controller_config(path)
    return {"config": path, "position": subsystem_bounds(cfg.position, upsilon),
            "attitude": subsystem_bounds(cfg.attitude, upsilon)}


def report(res: dict) -> str:
    lines = [f"Settling-time bounds for {res['config']} (seconds; computed from gains, no initial state)"]
    for name in ("position", "attitude"):
        r = res[name]
        axes = "  ".join(f"{x:8.3f}" for x in r["surface_bound_s"])
        printed = "  ".join(f"{x:8.3f}" for x in r["surface_bound_printed_s"])
        lines += [
            f"{name}:",
            f"  surface phase, eq (5) derived, per axis x y z:      {axes}",
            f"  surface phase, eq (5) as printed (not a bound):    {printed}",
            f"  T_e (Theorem 1, tracking phase, worst axis):        {r['T_e_s']:8.3f}"
            f"   (Appendix B as printed: {r['T_e_printed_s']:.3f})",
        ]
        t = r["upsilon_terms"]
        if t is None:
            lines.append("  reaching phase T_s1 + T_s2: depends on Upsilon (unknown before flight); give --upsilon")
        else:
            lines.append(f"  for USER-GIVEN Upsilon = {t['upsilon_user_given']:g} (delta = {t['delta']:.4f}): "
                         f"T_s1 = {t['T_s1_s']:.3f}, T_s2 = {t['T_s2_s']:.3f}, T_p = {t['T_p_s']:.3f}")
    return "\n".join(lines)


def main(args) -> int:
    try:
        res = compute(args.config, args.upsilon)
    except (ConfigError, ValueError) as exc:
        print(f"companion settle: {exc}", file=sys.stderr)
        return 2
    emit(res, args.json, report)
    return 0
