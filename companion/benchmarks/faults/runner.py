"""Runs the selected cases of `companion.benchmarks.faults.table` on one rig, in as few flights as
their outcomes allow, then counts the records each fault cost from the daemon's MCAP files."""

from __future__ import annotations

import contextlib
import datetime
import json
import signal
import sys
import threading
import pathlib
import tempfile
import time

from companion.benchmarks.faults.judge import NOT_SURVIVED, SURVIVED, Result, harness_failure
from companion.benchmarks.faults.lost import lost_in, read_loops, runs_of
from companion.benchmarks.faults.rig import Rig
from companion.benchmarks.faults.table import BY_NAME, select
from companion.procs import ProcessExited

#: a flood that lets fewer loops run than this share of the periods is not survived (a deadline
#: missed per period; the daemon's status counts them, its records show them as time without a record)
FLOOD_MIN_LOOP_SHARE = 0.9


def _ensure_flying(rig: Rig, say) -> None:
    if rig._try(rig.flying):
        return
    for name, start in (("mock", rig.start_mock), ("daemon", rig.start_daemon)):
        proc = next((p for p in rig.stack.procs if p.name == name), None)
        if proc is None or not proc.alive():
            if proc is not None:
                rig.stack.procs.remove(proc)
            say(f"  (starting the {name} again)")
            start()
    try:
        rig.land()
    except TimeoutError:  # left in the air by a case that failed (e.g. PX4 holding): a reset of the vehicle
        say("  (vehicle not landing: vehicle and daemon restarted)")
        rig.reset_vehicle("a case left the vehicle in the air, not landing")
    if rig.far_from_home():  # an earlier case left it far away (or the VO frame far off): a fresh vehicle
        say("  (landed far from home: vehicle and daemon restarted)")
        rig.reset_vehicle("a case left the vehicle (or its VO frame) far from home")
    say("  take-off")
    rig.takeoff()  # (an engage refused raises: the link-loss lockout this once worked around is fixed, engage_after_loss)


def _post(rig: Rig, results: list[Result]) -> None:
    """Counts from the daemon's MCAP files (companion.benchmarks.faults.lost): records lost in each
    case's window, the loops run during the flood, recording resumed, loops saturated."""
    runs = runs_of(read_loops(rig.rec_dir))
    status = [(s.t_ns, s.data.get("loops")) for s in rig.dstat]
    for r in results:
        if r.window is not None and r.records_lost is None:
            info = lost_in(runs, *r.window, status=status)
            r.records_lost = info.pop("records_lost")
            r.extra.update(info)
            if r.records_lost or info["record_drops"]:
                r.detail += (f"; MCAP: {r.records_lost} loop records missing ({info['seq_gaps']} seq gaps, "
                             f"{info['after_last_record']} after the file's last record), recorder drops "
                             f"+{info['record_drops']}")
        if "loops_window" in r.extra:  # the flood: did the loops run?
            share = lost_in(runs, *r.extra["loops_window"], status=status)["loop_share"]
            r.extra["flood_loop_share"] = share
            r.detail += f"; loops run during the flood: {share:.0%} of the periods"
            if share < FLOOD_MIN_LOOP_SHARE and r.outcome == SURVIVED:
                r.outcome = NOT_SURVIVED
                r.detail = f"only {share:.0%} of the loops ran during the flood (< {FLOOD_MIN_LOOP_SHARE:.0%}); " + r.detail
        if "t_free_ns" in r.extra:  # disk full: did recording come back?
            t_on = r.window[0]
            same = [run for run in runs if run[0].t_mono_ns <= t_on <= run[-1].t_mono_ns + 1e9]
            later = [m for run in same for m in run if m.t_mono_ns > r.extra["t_free_ns"] + 2e9]
            r.extra["recording_resumed"] = bool(later)
            r.detail += f"; recording resumed after the disk came back: {bool(later)}"
            if not later and r.outcome == SURVIVED:
                r.outcome = NOT_SURVIVED
        if "saturated_window" in r.extra:
            t0, t1 = r.extra.pop("saturated_window")
            n = sum(1 for run in runs for m in run if t0 <= m.t_mono_ns <= t1 and m.saturated)
            r.extra["saturated_loops"] = n
            r.detail += f"; {n} loops saturated"


def run_cases(only: list[str] | None = None, soak: bool = False, run_dir: pathlib.Path | None = None,
              say=print) -> tuple[list[Result], dict]:
    """Run the cases; their results (table order) and the run's facts (date, disk method, dir)."""
    chosen = select(only, soak)
    run_dir = pathlib.Path(run_dir or tempfile.mkdtemp(prefix="faults-"))
    rig = Rig(run_dir, say=say)
    if threading.current_thread() is threading.main_thread():  # SIGTERM: clean up (processes, the tmpfs)
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    results: list[Result] = []
    facts_proxy, closed = None, False
    started = datetime.datetime.now(datetime.timezone.utc)
    t0 = time.monotonic()
    try:
        rig.start()
        for case in [c for c in chosen if c.run is not None]:
            say(f"fault {case.name}: {case.injects}")
            try:
                if case.flight:
                    _ensure_flying(rig, say)
                out = case.run(rig, case.name)
            except (TimeoutError, ProcessExited, RuntimeError, OSError) as exc:
                out = harness_failure(case.name, exc, None)
            for r in out if isinstance(out, list) else [out]:
                say(f"  -> {r.outcome}: {r.detail}")
                results.append(r)
        facts_proxy = rig._try(lambda: rig.proxy({"cmd": "stats"})["routes"])
        # the files are read once the daemon has stopped and finished them: read while it runs, they
        # lack its last ~0.5 s (the writer's queue and the unflushed chunk: 4 to 45 loops "lost")
        rig.close()
        closed = True
        _post(rig, results)
    finally:
        if not closed:
            rig.close()
        rig.keep_recordings()
        rig.unmount()
    for r in results:
        r.expected = BY_NAME[r.fault].expected
    order = {c.name: i for i, c in enumerate(chosen)}
    results = [r for r in results if r.fault in order]
    results.sort(key=lambda r: order[r.fault])
    facts = {"date_utc": started.strftime("%Y-%m-%d %H:%M UTC"), "wall_s": round(time.monotonic() - t0, 1),
             "disk": rig.disk, "run_dir": str(run_dir), "notes": rig.notes,
             "proxy": facts_proxy}
    with contextlib.suppress(OSError):  # the run's record, beside its logs
        (run_dir / "results.json").write_text(json.dumps({"facts": facts, "summary": summary(results),
                                                          "results": [r.public() for r in results]}, indent=1,
                                                         default=str))
    return results, facts


def summary(results: list[Result]) -> dict:
    worst = max((r.recover_s for r in results if r.recover_s is not None and r.outcome == SURVIVED), default=None)
    worst_land = max((r.recover_s for r in results if r.recover_s is not None and r.outcome == "failed_safe"),
                     default=None)
    return {"injected": len(results), "survived": sum(r.outcome == SURVIVED for r in results),
            "failed_safe": sum(r.outcome == "failed_safe" for r in results),
            "not_survived": sum(r.outcome == NOT_SURVIVED for r in results),
            "worst_recover_s": worst, "worst_time_to_land_s": worst_land,
            "records_lost": sum(r.records_lost or 0 for r in results)}

