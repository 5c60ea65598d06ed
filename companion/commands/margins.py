"""`companion margins [--config FILE ...] [--inner-lag S] [--vo-latency S] [--json]`: stability
margins of the linearised position loop of a configuration (companion.control.margins).

Per channel (x/y and z): phase margin, gain margin (up, and down: the eps integrator makes the loop
conditionally stable), crossover frequencies, and the closed-loop step overshoot and settling time
(to 10 % of the step: 5 cm of a 0.5 m jump) of the linear model, against an inner-loop model:
PX4's attitude P + rate PID with PX4's default gains on the nominal airframe (or a measured
first-order lag, ``--inner-lag``), plus the VO latency and the loop period (ZOH + one-step delay).

FILE is a controller file (configs/vehicle.yaml, configs/sim.yaml) or a daemon file
(configs/daemon/*.yaml: its controller, its loop rate, and its ``margins`` floors checked as
`companion run` and `companion preflight` check them). Without --config: every shipped
configuration. Exit code 1 if a daemon file's margins fall below its floors.
"""

from __future__ import annotations

import dataclasses
import pathlib
import sys

from companion.config import ConfigError, load_controller_config, load_yaml
from companion.control import margins as M
from companion.commands._output import emit

REPO = pathlib.Path(__file__).resolve().parents[2]


def shipped_configs() -> list[pathlib.Path]:
    """configs/vehicle.yaml, configs/sim.yaml and every configs/daemon/*.yaml."""
    return [REPO / "configs" / "vehicle.yaml", REPO / "configs" / "sim.yaml",
            *sorted((REPO / "configs" / "daemon").glob("*.yaml"))]


def register(subparsers) -> None:
    p = subparsers.add_parser("margins", help="stability margins of the linearised position loop of a config",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("--config", action="append", metavar="FILE",
                   help="controller or daemon YAML (repeatable; default: every shipped configuration)")
    p.add_argument("--inner-lag", type=float, default=None, metavar="S",
                   help="x/y inner loop as a measured first-order lag of S seconds (default: PX4's attitude P + rate PID)")
    p.add_argument("--vo-latency", type=float, default=0.05, metavar="S", help="VO latency (default 0.05 s)")
    p.add_argument("--rate-hz", type=float, default=None,
                   help="position loop rate (default: the daemon file's loop.rate_hz, else 100 Hz)")
    p.add_argument("--motor-lag", type=float, default=0.03, metavar="S",
                   help="motor time constant: the z channel's inner loop and part of the PX4 model (default 0.03 s)")
    p.add_argument("--hover-thrust", type=float, default=None,
                   help="the airframe's hover thrust in the output unit (default 22.54 N / 0.40 normalized)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(func=main)


def _is_daemon_file(path: pathlib.Path) -> bool:
    raw = load_yaml(path)
    return isinstance(raw, dict) and isinstance(raw.get("controller"), str)


def analyse(path: pathlib.Path, args) -> dict:
    """The margins of one file at the command's conditions, and (daemon file) at its floors."""
    daemon = None
    if _is_daemon_file(path):
        from companion.daemon.config import load_daemon_config  # noqa: PLC0415

        daemon = load_daemon_config(path)
        cfg = daemon.controller
        rate = args.rate_hz or daemon.rate_hz
    else:
        cfg = load_controller_config(path)
        rate = args.rate_hz or 100.0
    for name, v in (("--vo-latency", args.vo_latency), ("--motor-lag", args.motor_lag), ("--rate-hz", rate)):
        if not (v >= 0 and v < 1e3) or (name == "--rate-hz" and v <= 0):
            raise ConfigError(name, v, "a finite number >= 0 (rate > 0)")
    cond = M.Conditions(vo_latency_s=args.vo_latency, period_s=1.0 / rate, inner_lag_s=args.inner_lag,
                        motor_lag_s=args.motor_lag, hover_thrust=args.hover_thrust)
    p, unit = cfg.position, cfg.output.thrust_unit
    res = {"config": str(path), "controller": cfg.source, "gain_unit": p.gain_unit, "thrust_unit": unit,
           "hover_thrust": M.NOMINAL_HOVER[unit] if cond.hover_thrust is None else cond.hover_thrust,
           "conditions": cond.describe(), "operating_point": M.OPERATING_POINT_TEXT,
           "channels": {k: v.as_dict() for k, v in M.position_margins(p, unit, cond).items()}}
    if daemon is not None:
        floors = daemon.margins
        fc = dataclasses.replace(floors.conditions, period_s=1.0 / daemon.rate_hz)
        at = M.position_margins(p, unit, fc, step=False)
        bad = M.below_floors(at, dataclasses.replace(floors, conditions=fc))
        res["floors"] = {"phase_min_deg": floors.phase_min_deg, "gain_min_db": floors.gain_min_db,
                         "conditions": fc.describe(), "channels": {k: v.as_dict() for k, v in at.items()},
                         "ok": not bad, "below": bad}
    return res


def _fmt(v, nd=1) -> str:
    if v is None:
        return "-"
    if isinstance(v, str):
        return v
    return f"{v:.{nd}f}"


def report(results: list[dict]) -> str:
    lines = []
    for r in results:
        lines += [f"{r['config']}  (gain_unit {r['gain_unit']}, output {r['thrust_unit']}, hover thrust "
                  f"{r['hover_thrust']:g}; {r['operating_point']})",
                  f"  {r['conditions']}",
                  f"  {'channel':<8}{'stable':>7}{'PM deg':>8}{'w_c rad/s':>11}{'GM dB':>8}{'w_180':>8}"
                  f"{'GM- dB':>8}{'overshoot %':>13}{'settle s':>10}"]
        for ch, m in r["channels"].items():
            lines.append(f"  {ch:<8}{'yes' if m['stable'] else 'NO':>7}{_fmt(m['phase_margin_deg']):>8}"
                         f"{_fmt(m['crossover_rad_s'], 2):>11}{_fmt(m['gain_margin_db']):>8}"
                         f"{_fmt(m['phase_crossover_rad_s'], 1):>8}{_fmt(m['gain_margin_low_db']):>8}"
                         f"{_fmt(m['step_overshoot_pct']):>13}{_fmt(m['step_settling_s'], 2):>10}")
        f = r.get("floors")
        if f is not None:
            head = (f"  floors (margins.*): phase >= {f['phase_min_deg']:g} deg, gain >= {f['gain_min_db']:g} dB "
                    f"at {f['conditions']}")
            lines.append(head)
            for ch, m in f["channels"].items():
                lines.append(f"    {ch:<6} PM {_fmt(m['phase_margin_deg'])} deg, GM {_fmt(m['gain_margin_db'])} dB")
            lines.append("    PASS" if f["ok"] else "    FAIL: " + "; ".join(f["below"]))
        lines.append("")
    return "\n".join(lines).rstrip()


def main(args) -> int:
    paths = [pathlib.Path(c) for c in args.config] if args.config else shipped_configs()
    try:
        results = [analyse(p, args) for p in paths]
    except ConfigError as exc:
        print(f"companion margins: configuration error: {exc}", file=sys.stderr)
        return 2
    emit(results, args.json, report)
    return 1 if any(r.get("floors", {}).get("ok") is False for r in results) else 0
