"""`companion` command line: discovers the sub-command modules in `companion.commands`.

Each module is named after its sub-command. When the command line names one, only that module
is imported, so `companion run` loads the flight path and nothing of the simulated world,
MAVSDK or matplotlib (tests/test_layout.py); `companion --help` imports them all."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from companion import __version__, commands


def _command_names() -> list[str]:
    return sorted(i.name for i in pkgutil.iter_modules(commands.__path__) if not i.name.startswith("_"))


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser with every sub-command, or only the one ``argv``'s first word names."""
    names = _command_names()
    first = next((a for a in (argv or []) if not a.startswith("-")), None)
    if first in names:
        names = [first]
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Neural-FxSMC companion for PX4 quadrotors: control, simulation, flight, analysis.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in names:
        importlib.import_module(f"{commands.__name__}.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
