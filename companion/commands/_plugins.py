"""Discovery of plug-in modules for `companion paper NAME` and `companion bench NAME`.

A plug-in module (in ``companion.experiments`` or ``companion.benchmarks``) defines:

- ``NAME``: the command-line name (``"reaching"``, ``"large-setpoints"``, ``"step"``);
- ``HELP``: one line for ``--help``;
- ``add_arguments(parser)`` (optional): extra options;
- ``run(args) -> dict``: does the work and returns a JSON-serialisable result;
- ``report(result: dict) -> str``: the human-readable text (paper value beside ours);
- ``plot(result: dict, outdir: pathlib.Path) -> list[pathlib.Path]`` (optional): writes PNGs.
"""

from __future__ import annotations

import argparse
import importlib
import pathlib
import pkgutil
import sys
from types import ModuleType
from companion.commands._output import emit


def discover(package: ModuleType) -> dict[str, ModuleType]:
    found: dict[str, ModuleType] = {}
    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        found[module.NAME] = module
    return found


def register_group(subparsers, command: str, help_text: str, package: ModuleType, plots: bool) -> None:
    parser = subparsers.add_parser(command, help=help_text, description=help_text)
    sub = parser.add_subparsers(dest="name", metavar="NAME", required=True)
    for name, module in discover(package).items():
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
        if plots and hasattr(module, "plot"):
            p.add_argument("--plot", metavar="DIR", type=pathlib.Path, help="write PNG plots to DIR")
        if hasattr(module, "add_arguments"):
            module.add_arguments(p)
        p.set_defaults(func=lambda args, m=module: _run(m, args))


def _run(module: ModuleType, args: argparse.Namespace) -> int:
    result = module.run(args)
    emit(result, args.json, module.report, default=float)
    outdir = getattr(args, "plot", None)
    if outdir is not None:
        outdir.mkdir(parents=True, exist_ok=True)
        for path in module.plot(result, outdir):
            print(f"plot: {path}", file=sys.stderr)
    return int(result.get("exit_code", 0)) if isinstance(result, dict) else 0
