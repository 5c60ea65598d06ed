"""`companion bench faults [--json] [--only NAME...] [--soak]`: faults injected into a real run of
sitl_mock + the daemon (UDP proxy, signals, a full disk, a payload, bad gains), each judged by
the mock's ground truth and the daemon's status and records: survived, failed_safe or
not_survived, the time to recover or to land, the loop records lost.

Modules: ``proxy`` (the UDP fault proxy, a process), ``flood`` (a stranger's MAVLink flood, a
process), ``rig`` (the processes and the ground-truth sampler), ``judge`` (the outcome rules),
``cases`` (one function per fault), ``table`` (THE table: each case, its expected outcome and
why it is not met yet), ``runner`` (runs the table), ``lost`` (the records lost, from the MCAP files' seq numbers). Real time: run it
as ``flock /tmp/e2e.lock chrt -f 10 companion bench faults``.
"""

from __future__ import annotations

NAME = "faults"
HELP = "inject faults into a real mock + daemon run: survived / failed_safe / not_survived, recovery, records lost"


def add_arguments(p) -> None:
    from companion.benchmarks.faults.table import BY_NAME

    p.add_argument("--only", nargs="+", metavar="NAME", choices=list(BY_NAME), help="these faults only (table order)")
    p.add_argument("--soak", action="store_true", help="also the long variants (soak cases)")
    p.add_argument("--run-dir", metavar="DIR", help="keep logs, configs and recordings here (default: a temp dir)")


def run(args) -> list[dict]:
    import sys

    from companion.benchmarks.faults.runner import run_cases, summary

    results, facts = run_cases(args.only, args.soak, args.run_dir, say=lambda s: print(s, file=sys.stderr, flush=True))
    out = [r.public() for r in results]
    run.facts = {**facts, **summary(results)}  # for report(); --json prints the list only
    print(f"faults: {run.facts}", file=sys.stderr, flush=True)
    return out


def report(result: list[dict]) -> str:
    from companion.benchmarks.faults.judge import at_least
    from companion.benchmarks.faults.table import BY_NAME

    rows = [f"{'fault':<26} {'outcome':<13} {'expected':<12} {'recover_s':>9} {'lost':>6}  detail"]
    for r in result:
        rec = "-" if r["recover_s"] is None else f"{r['recover_s']:.2f}"
        lost = "-" if r["records_lost"] is None else str(r["records_lost"])
        flag = "" if at_least(r["outcome"], r["expected"]) else "  <- " + (BY_NAME[r["fault"]].xfail or "NOT AS EXPECTED")[:80]
        rows.append(f"{r['fault']:<26} {r['outcome']:<13} {r['expected']:<12} {rec:>9} {lost:>6}  {r['detail'][:110]}{flag}")
    facts = getattr(run, "facts", {})
    rows.append("")
    rows.append(", ".join(f"{k} {facts[k]}" for k in ("injected", "survived", "failed_safe", "not_survived",
                                                        "worst_recover_s", "worst_time_to_land_s", "records_lost",
                                                        "date_utc", "disk", "wall_s") if k in facts))
    return "\n".join(rows)
