"""`companion router`: share the vehicle's one MAVLink link with local UDP endpoints."""

from __future__ import annotations

import argparse
import json
import signal
import sys

from companion.router import LEARN_TTL_S, Router, RouterError, SerialEndpoint, TokenBucket

_EXAMPLE = """example (on the vehicle):
  companion router --vehicle serial:/dev/ttyTHS1:921600 \\
      --endpoint daemon=udp://127.0.0.1:14540 --endpoint mavsdk=udp://127.0.0.1:14541 \\
      --endpoint gcs=udp://192.168.1.10:14550
then the daemon listens on udpin:0.0.0.0:14540, MAVSDK on udpin://0.0.0.0:14541.
signing on (docs/missions.md, "Signing"): add --signing-key /etc/companion/mavlink.key."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "router",
        help="route MAVLink between the vehicle's link and local UDP endpoints (mavlink-router's rules)",
        description=__doc__,
        epilog=_EXAMPLE,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--vehicle", required=True, metavar="URL",
                   help="the flight controller: serial:/dev/PATH:BAUD, udpin://HOST:PORT or udp://HOST:PORT")
    p.add_argument("--endpoint", action="append", default=[], metavar="NAME=URL",
                   help="a local endpoint (repeatable): udp://HOST:PORT sends there, udpin://HOST:PORT listens")
    p.add_argument("--stats-file", metavar="PATH", help="write the counters as JSON to PATH every --stats-interval")
    p.add_argument("--stats-interval", type=float, default=1.0, metavar="S", help="seconds between stats (default 1)")
    p.add_argument("--quiet", action="store_true", help="no periodic counters on stderr")
    p.add_argument("--json", action="store_true", help="print the final counters as JSON on stdout")
    p.add_argument("--rate-limit", action="append", default=[], metavar="NAME=BYTES_PER_S",
                   help="most bytes per second endpoint NAME may send to the vehicle (repeatable; with a serial "
                        "vehicle every endpoint defaults to half the UART's byte rate); over it frames are dropped, counted")
    p.add_argument("--learn-ttl", type=float, default=LEARN_TTL_S, metavar="S",
                   help=f"forget a source silent this long (default {LEARN_TTL_S:g} s)")
    p.add_argument("--signing-key", metavar="FILE",
                   help="MAVLink 2 signing: drop frames not signed with this key (mode 0600; companion signing keygen)")
    p.add_argument("--signing-timestamps", metavar="FILE",
                   help="where the signing timestamps persist (default: FILE of --signing-key + .router-ts)")
    p.add_argument("--allow-unsigned", action="append", default=None, metavar="MESSAGE",
                   help="a message accepted unsigned with signing on (repeatable; default HEARTBEAT and RADIO_STATUS, as PX4)")
    p.set_defaults(func=run)


def parse_endpoints(vehicle: str, specs: list[str]) -> dict[str, str]:
    urls = {"vehicle": vehicle}
    for spec in specs:
        name, sep, url = spec.partition("=")
        if not sep or not name or not url:
            raise RouterError(f"--endpoint {spec!r}: expected NAME=URL, e.g. gcs=udp://127.0.0.1:14550")
        if name in urls:
            raise RouterError(f"--endpoint {spec!r}: the name {name!r} is already used")
        urls[name] = url
    return urls


def _line(router: Router) -> str:
    parts = []
    for e in router.endpoints:
        s = e.stats
        refused = s.foreign_drops + s.spoof_drops + s.unknown_msgid_drops + s.rate_drops + s.unsigned_drops + s.badsig_drops
        parts.append(f"{e.name} rx {s.rx_msgs} tx {s.tx_msgs} drop {s.tx_drops} lost {s.seq_lost} rep {s.seq_repeats} "
                     f"crc {s.crc_errors} refused {refused}")
    return "router: " + " | ".join(parts)


def parse_rate_limits(specs: list[str], names) -> dict[str, float]:
    out = {}
    for spec in specs:
        name, sep, val = spec.partition("=")
        try:
            rate = float(val)
        except ValueError:
            rate = float("nan")
        if not sep or name not in names or not rate > 0 or rate == float("inf"):
            raise RouterError(f"--rate-limit {spec!r}: expected NAME=BYTES_PER_S with NAME one of "
                              f"{sorted(n for n in names if n != 'vehicle')} and a rate > 0")
        if name == "vehicle":
            raise RouterError(f"--rate-limit {spec!r}: limits what an endpoint sends to the vehicle; not the vehicle itself")
        out[name] = rate
    return out


def _verifier(args):
    if not args.signing_key:
        if args.signing_timestamps or args.allow_unsigned:
            raise RouterError("--signing-timestamps / --allow-unsigned need --signing-key")
        return None
    from companion.signing import PX4_UNSIGNED, FrameVerifier, SigningError, TimestampStore, message_ids, read_key

    try:
        allow = message_ids(args.allow_unsigned if args.allow_unsigned is not None else PX4_UNSIGNED)
    except ValueError as exc:
        raise RouterError(f"--allow-unsigned: {exc}") from None
    try:
        return FrameVerifier(read_key(args.signing_key),
                             TimestampStore(args.signing_timestamps or f"{args.signing_key}.router-ts"), allow)
    except SigningError as exc:
        raise RouterError(str(exc)) from None


def run(args) -> int:
    if args.stats_interval <= 0:
        print(f"companion router: --stats-interval {args.stats_interval} must be > 0 seconds", file=sys.stderr)
        return 2
    if not args.learn_ttl > 0:
        print(f"companion router: --learn-ttl {args.learn_ttl} must be > 0 seconds", file=sys.stderr)
        return 2
    try:
        urls = parse_endpoints(args.vehicle, args.endpoint)
        limits = parse_rate_limits(args.rate_limit, urls)
        router = Router.from_urls(urls, verifier=_verifier(args))
    except RouterError as exc:
        print(f"companion router: {exc}", file=sys.stderr)
        return 2
    vehicle = router.vehicle
    for e in router.endpoints:
        e.ttl_s = args.learn_ttl
        if e is vehicle:
            continue
        if e.name in limits:
            e.rate_limit = TokenBucket(limits[e.name])
        elif isinstance(vehicle, SerialEndpoint):
            e.rate_limit = TokenBucket(0.5 * vehicle.baud / 10)  # 8N1: 10 bits a byte
    stop = {"flag": False}

    def _stop(signum, _frame):
        stop["flag"] = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    def tick(r: Router) -> None:
        if args.stats_file:
            r.write_stats(args.stats_file)
        if not args.quiet:
            print(_line(r), file=sys.stderr, flush=True)

    print("router: " + ", ".join(f"{e.name}={e.url}" for e in router.endpoints), file=sys.stderr, flush=True)
    with router:
        if args.stats_file:
            router.write_stats(args.stats_file)
        router.run(lambda: stop["flag"], on_tick=tick, tick_s=args.stats_interval)
        if args.stats_file:
            router.write_stats(args.stats_file)
        snap = router.snapshot()
    if args.json:
        json.dump(snap, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for name, s in snap["endpoints"].items():
            print(f"{name:10s} rx {s['rx_msgs']:8d} tx {s['tx_msgs']:8d} tx_drops {s['tx_drops']:5d} "
                  f"seq_lost {s['seq_lost']:5d} seq_repeats {s['seq_repeats']:5d} crc_errors {s['crc_errors']:4d}  known {' '.join(s['known'])}")
            refused = {k: s[k] for k in ("foreign_drops", "spoof_drops", "unknown_msgid_drops", "rate_drops",
                                         "unsigned_drops", "badsig_drops", "learn_refused") if s[k]}
            if refused:
                print(f"{'':10s} refused {refused}")
        print(f"msg_to_unknown {snap['msg_to_unknown']}")
        if snap["signing"] is not None:
            print(f"signing {snap['signing']}")
    return 0
