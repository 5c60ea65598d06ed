"""`companion preflight --config FILE [--json]`: PX4 parameters and live streams, pass/fail table.

Run it while the daemon is stopped (it opens the daemon's link and VO ports); a running daemon
answers the same checks on its control socket (``{"cmd": "preflight"}``). Exit code 1 if a check fails.
"""

from __future__ import annotations

import asyncio
import json
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("preflight", help="check PX4 parameters and live streams before flight", description=__doc__)
    p.add_argument("--config", required=True, help="daemon YAML file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config key")
    p.add_argument("--listen-s", type=float, default=3.0, help="how long to watch the streams (default 3 s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(func=main)


async def _run(cfg, listen_s: float):
    from companion.daemon.app import Daemon

    d = Daemon(cfg)
    await d.start(serve=False)
    try:
        print(f"preflight: listening {listen_s:g} s on {cfg.link.url} and VO {cfg.vo.source}", file=sys.stderr)
        t_end = asyncio.get_running_loop().time() + listen_s
        while asyncio.get_running_loop().time() < t_end:
            await asyncio.sleep(0.1)
        if d.link.vehicle.heartbeat_t_s == float("-inf"):
            print("preflight: no HEARTBEAT from the vehicle", file=sys.stderr)
        return await d.run_preflight()
    finally:
        await d.close_io()


def main(args) -> int:
    from companion.daemon import preflight as pf
    from companion.commands.run import load_config, refuse_low_margins

    cfg = load_config(args, "preflight")
    if cfg is None:
        return 2
    refuse_low_margins(cfg, "preflight")  # on stderr; the table below shows the margin rows too (exit 1)
    checks = asyncio.run(_run(cfg, args.listen_s))
    if args.json:
        print(json.dumps(pf.as_json(checks), indent=2))
    else:
        print(pf.table(checks))
    return 0 if all(c.ok for c in checks) else 1
