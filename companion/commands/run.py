"""`companion run --config FILE`: the companion daemon (docs/daemon.md)."""

from __future__ import annotations

import asyncio
import sys

import yaml


def _overrides(pairs: list[str]) -> dict:
    out = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"--set {pair!r}: expected KEY=VALUE (dotted key, YAML value)")
        out[key] = yaml.safe_load(value)
    return out


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run the companion daemon", description=__doc__)
    p.add_argument("--config", required=True, help="daemon YAML file (configs/daemon/*.yaml)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key, e.g. link.url=udpin:127.0.0.1:14540")
    p.add_argument("--check", action="store_true", help="validate the configuration and exit")
    p.add_argument("--mlockall", action="store_true",
                   help="lock the daemon's memory (mlockall MCL_CURRENT|MCL_FUTURE; needs RLIMIT_MEMLOCK unlimited, "
                        "as systemd/companion.service sets); a failure is logged and the daemon runs unlocked")
    p.set_defaults(func=main)


def load_config(args, prog: str):
    """The daemon configuration of ``--config`` with ``--set`` overrides, or None (error on stderr)."""
    from companion.config import ConfigError
    from companion.daemon.config import load_daemon_config

    try:
        return load_daemon_config(args.config, _overrides(args.set))
    except ConfigError as exc:
        print(f"companion {prog}: configuration error: {exc}", file=sys.stderr)
        return None


def refuse_low_margins(cfg, prog: str) -> bool:
    """True (and the reason on stderr) when the controller's margins fall below the daemon file's
    floors (``margins.*``): which margin, on which channel, by how much."""
    from companion.daemon import preflight as pf

    bad = [c for c in pf.margin_checks(cfg) if not c.ok]
    for c in bad:
        print(f"companion {prog}: refusing {cfg.source}: controller {cfg.controller_path}: {c.name}: {c.value}; "
              f"required {c.expected} (margins.phase_min_deg / margins.gain_min_db; "
              f"see `companion margins --config {cfg.source}`)", file=sys.stderr)
    return bool(bad)


def main(args) -> int:
    cfg = load_config(args, "run")
    if cfg is None:
        return 2
    if refuse_low_margins(cfg, "run"):
        return 2
    if args.check:
        print(f"{args.config}: OK (controller {cfg.controller_path}, {cfg.rate_hz:g} Hz, link {cfg.link.url})")
        return 0
    from companion.daemon.app import Daemon

    if args.mlockall:
        from companion.daemon.systemd import lock_memory

        print(f"companion: {lock_memory()[1]}", file=sys.stderr, flush=True)
    asyncio.run(Daemon(cfg).run())
    return 0
