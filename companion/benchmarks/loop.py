"""`companion bench loop`: the daemon's full loop in microseconds, period jitter, and send cost vs MAVSDK.

- ``step_us``: `companion.daemon.loop.control_step` alone (position Neural-FxSMC + Sec III + frame out);
- ``loop_us``: one whole loop, run by the daemon's own code (`companion.daemon.app.Daemon`, engaged,
  configs/daemon/sitl.yaml): decode a camera datagram, convert, ``Daemon.on_pose`` (gate, estimate,
  ODOMETRY forwarded, /vo record), then ``Daemon._step`` (modes, failsafes, control step,
  SET_ATTITUDE_TARGET over UDP loopback, the /loop `LoopRecord` queued to a running MCAP recorder
  whose writer thread runs concurrently); then, outside that figure, what `Daemon._guarded_step` runs
  after the step, in the period's idle time: the idle garbage collection (companion.daemon.gc_idle;
  ``loop_parts_us.idle_gc``), with the start-up heap frozen as `Daemon.run` does; ``gc``: the
  collections during the timed loops, in the loop itself (CPython's automatic collector, counted by
  ``gc.callbacks``) and in the idle time;
  ``loop_us.after_drain`` / ``loop_us.others``: the tight loop sleeps 2 ms every 100 loops so that the
  recorder's writer drains (SCHED_FIFO on one core: it runs only then); the loop right after each
  drain runs cold (~3-4 x the others: caches, and ODOMETRY forwarded after the gap), and these are
  1 % of the loops, i.e. exactly where ``loop_us``'s p99 falls: hence the two populations apart;
- ``rates``: `FixedRateScheduler` at 100 and 250 Hz running that loop on the real clock, with each
  wake-up (``timerfd``, the default; ``thread``; ``sleep``, and ``sleep`` with a 1 ms yield-spin
  for comparison): lateness of each start after its absolute deadline (ms), the full loop as run
  there (us), overruns, the process's CPU percentage and the Nano projection (3 x the CPU time per
  loop against the period); the process pinned to one core (``os.sched_setaffinity``) and a
  load generator (a busy-loop process this starts and stops) on the other; RSS at the end;
- ``mcap_bytes_per_loop``: the bench's MCAP file size over its loops, all channels (one VO
  datagram per loop here; the demo's camera sends two: README "Speed" quotes the demo's file);
- ``send_us``: one SET_ATTITUDE_TARGET via pymavlink vs MAVSDK's native
  ``Offboard.set_attitude`` (mavsdk >= 4), both to a UDP peer on loopback that plays a PX4
  heartbeat so MAVSDK discovers an autopilot.
"""

from __future__ import annotations

import asyncio
import gc
import math
import os
import sys
import tempfile
import time
from dataclasses import replace

import numpy as np

NAME = "loop"
HELP = "full daemon loop (VO decode, control step, send, record): us p50/p99, jitter at 100/250 Hz, pymavlink vs MAVSDK send"


from companion.daemon.app import SWITCH_INTERVAL_S  # noqa: E402


def add_arguments(p) -> None:
    p.add_argument("--iterations", type=int, default=3000, help="timed iterations per measurement (default 3000)")
    p.add_argument("--jitter-s", type=float, default=3.0, help="seconds of scheduler run per rate (default 3)")
    p.add_argument("--no-mavsdk", action="store_true", help="skip the MAVSDK send timing")
    p.add_argument("--live-view", action="store_true", help="also the jitter with the live view off and on "
                   "(interleaved) and a viewer subscribed to /loop (needs foxglove-sdk: companion/benchmarks/_live_bench.py)")
    p.add_argument("--no-load", action="store_true", help="no load generator on the other core")
    p.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    p.add_argument("--rt", type=int, default=0, metavar="PRIO",
                   help="run at SCHED_FIFO priority PRIO, as systemd/companion.service runs the daemon (default 0: as started)")



from companion.benchmarks._send_peer import _Peer, _mavsdk_send_us, _stats_us  # noqa: E402 (the send timing)


def run(args) -> dict:
    from companion import vo
    from companion.control.cascade import Reference
    from companion.control.neural_fxsmc import NeuralFxSMCState
    from companion.daemon.app import Daemon
    from companion.daemon.config import load_daemon_config
    from companion.daemon.gc_idle import freeze_start_up
    from companion.daemon.link import Link, VehicleState
    from companion.daemon.loop import control_step
    from companion.daemon.modes import Mode
    from companion.daemon.vo_sources import CameraMount, pose_from_datagram
    from companion.trajectory import TakeoffRamp

    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    tmp = tempfile.TemporaryDirectory(prefix="bench-loop-")
    d = Daemon(load_daemon_config(os.path.join(root, "configs", "daemon", "sitl.yaml"), {
        "recorder.dir": tmp.name, "recorder.queue": 8192, "checkpoint.path": None}))
    cascade = d.cascade
    s = cascade.snapshot()
    cascade.restore(NeuralFxSMCState(s.w_hat, np.array([0.0, 0.0, -0.5]), s.centres))
    d.eps_initialised = True
    n = args.iterations
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the daemon does (companion.daemon.app)
    pinned, loadgen = _pin_and_load(not args.no_pin, not args.no_load)
    if args.rt:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt))
    load = os.getloadavg()
    print(f"bench loop: {n} iterations, load average {load[0]:.2f}", file=sys.stderr)

    # ---- step alone
    mount = CameraMount.identity()
    rng = np.random.default_rng(0)

    def datagram(i: int) -> bytes:
        p = np.array([0.3 * math.sin(i * 0.01), 0.2 * math.cos(i * 0.01), 1.0]) + rng.normal(0, 0.002, 3)
        return vo.encode(vo.VoSample(seq=i, capture_time_us=time.monotonic_ns() // 1000, p_vio_m=p,
                                     q_vio_cam=np.array([1.0, 0, 0, 0]), v_vio_m_s=np.zeros(3), omega_cam_rad_s=np.zeros(3)))

    # the camera's side (encoding) is not part of the loop: datagrams are made beforehand
    datagrams = [datagram(i) for i in range(n + 400)]
    first = pose_from_datagram(vo.decode(datagrams[0]), mount)
    d.estimate.update(replace(first, capture_time_us=time.monotonic_ns() // 1000), False)
    ref = Reference.hold([0.0, 0.0, 1.0], 0.0)
    for _ in range(200):
        control_step(cascade, d.estimate.state(time.monotonic_ns() // 1000), ref, 0.01, True)
    ts = []
    for _ in range(n):
        st = d.estimate.state(time.monotonic_ns() // 1000)
        t0 = time.perf_counter_ns()
        control_step(cascade, st, ref, 0.01, True)
        ts.append(time.perf_counter_ns() - t0)
    step_us = _stats_us(ts)
    print(f"bench loop: step p50 {step_us['p50']:.0f} us", file=sys.stderr)

    # ---- the daemon, engaged in OFFBOARD, holding (0, 0, 1) m
    peer = _Peer()
    d.recorder.start()
    link = d.link = Link(f"udpout:127.0.0.1:{peer.port}")
    d.mode, d.ref_source, d.ref_t0_ns = Mode.ENGAGED, TakeoffRamp(ref.p_enu_m, 0.0, 0.0, 1.0), time.monotonic_ns()
    counter = [0]

    parts: dict[str, list[int]] | None = None  # the tight loop's split: VO decode, on_pose, _step

    in_loop = [False]
    gc_in_loop = [0, 0, 0]  # CPython's automatic collections that ran inside the timed loop proper

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start" and in_loop[0]:
            gc_in_loop[info["generation"]] += 1

    def full_loop(seq: int = 0, deadline_ns: int = 0, period_s: float = 0.01) -> int:
        """One loop, then what `Daemon._guarded_step` runs after the step; returns the loop's own ns."""
        i = counter[0] = counter[0] + 1
        if i % 50 == 1:  # the vehicle's HEARTBEAT (2 Hz on PX4): armed, in OFFBOARD
            link.vehicle = VehicleState(heartbeat_t_s=link.now_s(), armed=True, custom_mode=6 << 16, mode="OFFBOARD")
        in_loop[0] = True
        t0 = time.perf_counter_ns()
        pose = pose_from_datagram(vo.decode(datagrams[i % len(datagrams)]), mount)
        t1 = time.perf_counter_ns()
        d.on_pose(pose.with_capture_time(time.monotonic_ns() // 1000))  # as the daemon re-stamps (vo_intake)
        t2 = time.perf_counter_ns()
        d._step(seq, deadline_ns or time.monotonic_ns(), period_s)
        t3 = time.perf_counter_ns()
        in_loop[0] = False
        d.gc_idle.after_step()  # as Daemon._guarded_step: after the send and the records
        if parts is not None:
            parts["vo_decode"].append(t1 - t0)
            parts["on_pose"].append(t2 - t1)
            parts["step"].append(t3 - t2)
            parts["idle_gc"].append(time.perf_counter_ns() - t3)
        return t3 - t0

    freeze_start_up()  # as Daemon.run does once started
    gc.callbacks.append(on_gc)
    try:
        for _ in range(200):
            full_loop()
        ts = []
        parts = {"vo_decode": [], "on_pose": [], "step": [], "idle_gc": []}
        idle0 = list(d.gc_idle.collections)
        for i in range(n):
            ts.append(full_loop(i))
            if i % 100 == 99:
                time.sleep(0.002)  # let the recorder thread drain, as it does between real periods
        loop_us = _stats_us(ts)
        # the loop right after each drain (every 100th: cold, and the one that forwards ODOMETRY
        # after the gap) against the others: the p99 of ``loop_us`` sits on that 1 % by construction
        loop_us["after_drain"] = {k: v for k, v in _stats_us(ts[100::100]).items() if k in ("p50", "max", "n")}
        loop_us["others"] = _stats_us([x for k, x in enumerate(ts) if k % 100 or k == 0])
        loop_parts_us = {k: _stats_us(v) for k, v in parts.items()}
        gc_tight = {"in_loop": list(gc_in_loop), "idle": [a - b for a, b in zip(d.gc_idle.collections, idle0)]}
        parts = None
        print(f"bench loop: full loop p50 {loop_us['p50']:.0f} us", file=sys.stderr)

        # ---- pymavlink send alone
        q = np.array([0.96, 0.01, -0.02, 0.28])
        time.sleep(0.3)
        before = peer.received
        ts = []
        for _ in range(n):
            t0 = time.perf_counter_ns()
            link.send_attitude_target(q, 0.5)
            ts.append(time.perf_counter_ns() - t0)
            time.sleep(0.0005)
        time.sleep(0.3)
        send_pymavlink = _stats_us(ts)
        send_pymavlink["datagrams_at_peer"] = peer.received - before

        # ---- on the real clock at 100 and 250 Hz, each wake-up, the full loop timed where it runs
        rates = {}
        for rate in (100, 250):
            rates[str(rate)] = {}
            for label, wake, spin_s in WAKES:
                r = rates[str(rate)][label] = _jitter(rate, wake, spin_s, args.jitter_s, full_loop)
                print(f"bench loop: {rate} Hz {label}: lateness p50 {r['lateness_ms']['p50']:.3f} p99 "
                      f"{r['lateness_ms']['p99']:.3f} ms, loop p99 {r['loop_us']['p99']:.0f} us, cpu {r['cpu_pct']:.1f} %",
                      file=sys.stderr)
        live = None
        if getattr(args, "live_view", False):  # the same scheduler with the live view on (its own module)
            from companion.benchmarks._live_bench import measure

            live = measure(d.recorder, full_loop, args.jitter_s)
    finally:
        if on_gc in gc.callbacks:
            gc.callbacks.remove(on_gc)
        d.recorder.close()
        drops = d.recorder.drops
        files = list(d.recorder.stats.files)
        mcap_bytes = sum(os.path.getsize(f) for f in files if os.path.exists(f))
        loops_recorded = d.recorder.stats.written
        peer.close()
        asyncio.run(_close(link))
        tmp.cleanup()
        _stop(loadgen)
    rss_mb = _rss_mb()

    send = {"pymavlink": send_pymavlink}
    if not args.no_mavsdk:
        try:
            send["mavsdk"] = _mavsdk_send_us(n)
        except Exception as exc:  # reported, not hidden
            send["mavsdk"] = {"error": f"{type(exc).__name__}: {exc}"}
    loops_total = counter[0]
    return {"step_us": step_us, "loop_us": loop_us, "loop_parts_us": loop_parts_us,
            "gc": {"tight_loop": gc_tight, "idle_collector": d.gc_idle.stats()}, "rates": rates, "default_wake": "timerfd", "send_us": send,
            "record_drops": drops, "load_avg_1min": load[0], "iterations": n, "pinned_cpu": pinned,
            "load_generator": loadgen is not None, "rss_mb": rss_mb, "sched_fifo_priority": args.rt,
            "mcap_bytes_per_loop": mcap_bytes / loops_total if loops_total else math.nan,
            "mcap_records_per_loop": loops_recorded / loops_total if loops_total else math.nan, **({"live_view": live} if live else {})}


#: (label, wake-up, spin_s) measured at each rate
WAKES = (("timerfd", "timerfd", 0.0), ("thread", "thread", 0.0), ("sleep", "sleep", 0.0),
         ("sleep_spin_1ms", "sleep", 0.001))
NANO_FACTOR = 3.0  # a Jetson Nano core against this machine's (issue 14)


def _pin_and_load(pin: bool, load: bool):
    """Pin this process to one core and start a busy loop pinned to another; (core, Popen or None)."""
    import subprocess

    cores = sorted(os.sched_getaffinity(0))
    core = cores[0]
    if pin:
        os.sched_setaffinity(0, {core})
    gen = None
    if load and len(cores) > 1:
        other = cores[1]
        # a normal-priority busy loop (never real-time, even when this runs under chrt: it must not
        # starve the other core's other processes)
        code = (f"import os; os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0)); "
                f"os.sched_setaffinity(0, {{{other}}})\nwhile True: pass")
        gen = subprocess.Popen([sys.executable, "-c", code])
        print(f"bench loop: load generator pid {gen.pid} on core {other}; this process on core {core if pin else cores}",
              file=sys.stderr)
    return (core if pin else None), gen


def _stop(gen) -> None:
    if gen is not None:
        gen.terminate()
        gen.wait(5)


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return math.nan


def _jitter(rate: int, wake: str, spin_s: float, seconds: float, full_loop) -> dict:
    """At ``rate`` on the real clock: lateness of each loop start after its absolute deadline (ms),
    the full loop's own time (us), the process's CPU percentage and the Nano projection."""
    from companion.daemon.loop import FixedRateScheduler

    lateness, loop_ns = [], []

    def step(seq, deadline_ns, period_s):
        t0 = time.monotonic_ns()
        lateness.append(t0 - deadline_ns)
        full_loop(seq, deadline_ns, period_s)
        loop_ns.append(time.monotonic_ns() - t0)

    sched = FixedRateScheduler(float(rate), step, spin_s=spin_s, wake=wake)

    async def go():
        task = asyncio.create_task(sched.run())
        await asyncio.sleep(seconds)
        sched.stop()
        await task

    cpu0, wall0 = time.process_time(), time.monotonic()
    asyncio.run(go())
    cpu_s, wall_s = time.process_time() - cpu0, time.monotonic() - wall0
    a = np.asarray(lateness, dtype=float) / 1e6
    loops = sched.stats.loops
    cpu_per_loop_us = cpu_s / max(loops, 1) * 1e6
    period_us = 1e6 / rate
    loop_us = _stats_us(loop_ns)
    from companion.daemon.wakeup import timer_slack_ns

    slack_ns = timer_slack_ns()  # what the scheduler set (companion.daemon.wakeup.set_timer_slack)
    return {"wake": sched.wake_kind, "wake_fallback": sched.wake_fallback, "direct_wake": sched.direct_wake,
            "sched_policy": {os.SCHED_FIFO: "SCHED_FIFO", os.SCHED_RR: "SCHED_RR"}.get(os.sched_getscheduler(0), "SCHED_OTHER"),
            "timer_slack_ns": slack_ns,
            "lateness_ms": {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())},
            "loop_us": loop_us, "loops": loops, "overruns": sched.stats.overruns,
            "missed_deadlines": sched.stats.missed_deadlines, "cpu_pct": 100 * cpu_s / wall_s,
            "cpu_per_loop_us": cpu_per_loop_us,
            "nano": {"cpu_per_loop_us": NANO_FACTOR * cpu_per_loop_us,
                     "pct_of_period": 100 * NANO_FACTOR * cpu_per_loop_us / period_us,
                     "loop_p99_us": NANO_FACTOR * loop_us["p99"],
                     "loop_p99_pct_of_period": 100 * NANO_FACTOR * loop_us["p99"] / period_us}}


async def _close(link) -> None:
    link.conn.close()


def report(r: dict) -> str:
    def f(d):
        return f"p50 {d['p50']:8.1f}  p99 {d['p99']:8.1f}  max {d['max']:8.1f}"

    lines = [f"companion bench loop ({r['iterations']} iterations, load {r['load_avg_1min']:.2f})",
             f"  control step   us  {f(r['step_us'])}",
             f"  full loop      us  {f(r['loop_us'])}   (record drops {r['record_drops']})"]
    if "after_drain" in r["loop_us"]:
        a, o = r["loop_us"]["after_drain"], r["loop_us"]["others"]
        lines.append(f"    the {a['n']} loops right after a drain: p50 {a['p50']:.1f} max {a['max']:.1f}; the other "
                     f"{o['n']}: p50 {o['p50']:.1f} p99 {o['p99']:.1f} max {o['max']:.1f}")
    for k, v in r.get("loop_parts_us", {}).items():
        lines.append(f"    {k:<12} us  {f(v)}" + ("   (after the loop, in its idle time: not in the figure above)"
                                                  if k == "idle_gc" else ""))
    if "gc" in r:
        g, ic = r["gc"]["tight_loop"], r["gc"]["idle_collector"]
        lines.append(f"  gc collections gen 0/1/2 in the tight loops: in the loop {g['in_loop']}, idle {g['idle']}; "
                     f"idle in all {ic['collections']}, longest {ic['max_us']} us; {ic['frozen']} objects frozen")
    lines[0] += (f", pinned to cpu {r['pinned_cpu']}" if r["pinned_cpu"] is not None else "") + \
        (", load generator on the other core" if r["load_generator"] else "")
    for rate, by in r["rates"].items():
        for label, j in by.items():
            lat, lp, nano = j["lateness_ms"], j["loop_us"], j["nano"]
            lines.append(f"  {rate:>3} Hz {label:<15} lateness ms p50 {lat['p50']:6.3f} p99 {lat['p99']:6.3f}  "
                         f"loop us p50 {lp['p50']:6.0f} p99 {lp['p99']:6.0f}  cpu {j['cpu_pct']:5.1f} %  "
                         f"Nano {nano['pct_of_period']:5.1f} % of the period (loop p99 {nano['loop_p99_pct_of_period']:.0f} %)"
                         f"  overruns {j['overruns']}" + (f"  [{j['wake']}: {j['wake_fallback']}]" if j["wake_fallback"] else ""))
    lines.append(f"  RSS {r['rss_mb']:.0f} MB; MCAP {r['mcap_bytes_per_loop']:.0f} B per loop, all channels "
                 f"({r['mcap_records_per_loop']:.1f} records per loop)")
    if "live_view" in r:
        from companion.benchmarks._live_bench import report_lines

        lines += report_lines(r["live_view"], f)
    lines.append(f"  send pymavlink us  {f(r['send_us']['pymavlink'])}   ({r['send_us']['pymavlink']['datagrams_at_peer']} "
                 f"datagrams reached the peer)")
    m = r["send_us"].get("mavsdk")
    if m is not None:
        if "error" in m:
            lines.append(f"  send MAVSDK       {m['error']}")
        else:
            lines.append(f"  send MAVSDK    us  {f(m)}   ({m['datagrams_at_peer']} datagrams reached the peer; "
                         f"MAVSDK / pymavlink p50 = {m['p50'] / r['send_us']['pymavlink']['p50']:.2f})")
    return "\n".join(lines)
