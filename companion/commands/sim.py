"""`companion sim SCENARIO.yaml`: fly a scenario offline with the whole cascade on the plant."""

from __future__ import annotations

import pathlib
import sys

from sitl_mock.world import offline as sim
from sitl_mock.world.results import plot, report
from companion.commands._output import emit


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="offline closed-loop simulation of a scenario (faster than real time)",
                              description=__doc__)
    p.add_argument("scenario", metavar="SCENARIO.yaml",
                   help="scenario file (or a name in configs/scenarios/, e.g. hover_payload)")
    p.add_argument("--controller", default="neural-fxsmc", choices=sim.CONTROLLERS,
                   help="position controller (default neural-fxsmc)")
    p.add_argument("--inner", choices=sim.INNER_LOOPS, default=None,
                   help="inner loop: paper = attitude Neural-FxSMC eq (20-22), px4 = PX4-like attitude P + rate PID "
                        "(default: paper; px4 for --controller px4)")
    p.add_argument("--config", type=pathlib.Path, default=None,
                   help="controller YAML (default configs/sim.yaml + configs/tuned/neural-fxsmc.yaml)")
    p.add_argument("--no-network", action="store_true", help="ablation: W_hat held at 0 (eps_hat still adapts)")
    p.add_argument("--duration", type=float, default=None, help="override the scenario's duration_s")
    p.add_argument("--seed", type=int, default=None, help="override the scenario's seed")
    p.add_argument("--json", action="store_true", help="print the summary as JSON only")
    p.add_argument("--plot", metavar="DIR", type=pathlib.Path, help="write a PNG of the run to DIR")
    p.set_defaults(func=run)


def run(args) -> int:
    opts = sim.SimOptions(controller=args.controller, inner=args.inner, config=args.config,
                          network=not args.no_network, duration_s=args.duration, seed=args.seed)
    try:
        result = sim.run(args.scenario, opts, progress=True)
    except (ValueError, FileNotFoundError) as exc:
        print(f"companion sim: {exc}", file=sys.stderr)
        return 2
    emit(result.summary() if args.json else result, args.json, report)
    if args.plot is not None:
        for path in plot(result, args.plot):
            print(f"plot: {path}", file=sys.stderr)
    return 1 if result.metrics.diverged else 0
