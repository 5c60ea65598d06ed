"""`companion analyze RUN.mcap`: tracking MSE, loop health, thrust, eps_hat and failsafes of a flight."""

from __future__ import annotations

import pathlib
import sys

from companion import analysis
from companion.commands._output import emit


def register(subparsers) -> None:
    p = subparsers.add_parser("analyze", help="metrics and plots of a daemon recording (MCAP)", description=__doc__)
    p.add_argument("run", type=pathlib.Path, metavar="RUN.mcap", help="an MCAP file, or a directory of a run's files")
    p.add_argument("--plot", metavar="DIR", type=pathlib.Path, help="write a PNG (position vs reference, thrust, eps_hat) to DIR")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    try:
        rec = analysis.load_run(analysis.run_files(args.run))
    except (FileNotFoundError, ValueError) as exc:
        print(f"companion analyze: {exc}", file=sys.stderr)
        return 2
    m = analysis.metrics(rec)
    emit(m, args.json, analysis.report)
    if args.plot is not None:
        for path in analysis.plot(rec, args.plot, name=args.run.stem):
            print(f"plot: {path}", file=sys.stderr)
    return 0
