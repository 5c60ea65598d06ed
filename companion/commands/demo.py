"""`companion demo`: the whole product on one machine, as real processes over UDP loopback.

It starts four processes, each in its own process group, on free loopback ports:

1. ``sitl-mock`` in vision-only mode (the PX4 stand-in and its VIO camera),
2. ``companion router`` between the mock's offboard-API link and the daemon, MAVSDK and a
   ground-station port,
3. ``companion run`` (the daemon: VO in, Neural-FxSMC, setpoints out, MCAP),
4. ``companion fly configs/missions/demo.yaml`` (MAVSDK + the daemon socket: take-off, setpoint
   jumps, circle, land),

waits for the mission, stops everything (mission, daemon, router, mock, in that order; SIGTERM
to each group, SIGKILL after a grace period; also on Ctrl-C or SIGTERM), then analyses the
daemon's MCAP and prints a summary. The run directory ``runs/<UTC timestamp>/`` keeps the MCAP,
a PNG plot, every process's log, the configs it generated and ``summary.json``.
"""

from __future__ import annotations

import contextlib
import json
import pathlib
import signal
import sys
import time

from companion.local_stack import CAMERA_FRAME_YAW_DEG, Ports, start_stack
from companion.procs import REPO, Stack, tail
from companion.commands._output import emit


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="the whole product on this machine: mock, router, daemon, a mission",
                              description=__doc__)
    p.add_argument("--mission", type=pathlib.Path, default=REPO / "configs" / "missions" / "demo.yaml")
    p.add_argument("--daemon-config", type=pathlib.Path, default=REPO / "configs" / "daemon" / "sitl.yaml")
    p.add_argument("--runs", type=pathlib.Path, default=pathlib.Path("runs"), help="parent of the run directory (default ./runs)")
    p.add_argument("--timeout", type=float, default=110.0, metavar="S", help="give up after S seconds (default 110)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.set_defaults(func=run)


def _stderr(line: str) -> None:
    """Progress on stderr; a closed stderr (``| head``) must not stop the clean-up."""
    try:
        print(line, file=sys.stderr, flush=True)
    except (BrokenPipeError, ValueError):
        pass


def _on_sigterm(signum, frame):
    raise KeyboardInterrupt


def run(args) -> int:
    from companion import analysis
    from companion.missions import MissionError, load_mission

    t_start = time.monotonic()
    wall_minus_mono_s = time.time() - time.monotonic()
    try:
        mission = load_mission(args.mission)
    except MissionError as exc:
        print(f"companion demo: {exc}", file=sys.stderr)
        return 2
    run_dir = (args.runs / time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())).resolve()
    run_dir.mkdir(parents=True, exist_ok=True)

    def say(msg: str) -> None:
        _stderr(f"[demo {time.monotonic() - t_start:5.1f} s] {msg}")

    say(f"run directory {run_dir}")
    signal.signal(signal.SIGTERM, _on_sigterm)
    ports = Ports.choose()
    mission_json = run_dir / "mission.json"
    error = None
    interrupted = False
    codes: dict = {}
    stack = Stack(run_dir, pids_file=run_dir / "pids.json", grace_s=8.0)
    try:
        start_stack(stack, ports, args.daemon_config.resolve(), say=say)
        say(f"flying {args.mission.name} ({mission.duration_s:.0f} s + landing)")
        fly = stack.start("mission", [sys.executable, "-m", "companion", "fly", str(args.mission.resolve()),
                                      "--mavlink", f"udpin://127.0.0.1:{ports.mavsdk}",
                                      "--daemon", f"tcp://127.0.0.1:{ports.daemon_socket}", "--json"],
                          watch=False)  # it ends by itself; its exit code is judged below
        shown, last_phase, n_progress = 0, None, 0
        while fly.popen.poll() is None:
            stack.check_alive()
            if time.monotonic() - t_start > args.timeout:
                raise TimeoutError(f"the mission did not finish within --timeout {args.timeout:.0f} s")
            lines = fly.log.read_text(errors="replace").splitlines()
            for line in lines[shown:]:
                phase = line[1:9] if line.startswith("[") else None
                if line.startswith("fly:") or (phase and (phase != last_phase or n_progress % 5 == 0)):
                    _stderr(f"  {line}")  # 1 Hz of the mission's 5 Hz progress
                if phase:
                    last_phase, n_progress = phase, n_progress + 1
            shown = len(lines)
            time.sleep(0.2)
        if fly.popen.returncode != 0:
            error = f"the mission failed (exit {fly.popen.returncode}); see {fly.log}:\n{tail(fly.log)}"
    except KeyboardInterrupt:
        error = "interrupted"
        interrupted = True
        say("interrupted: stopping every process")
    except (RuntimeError, TimeoutError, OSError) as exc:
        error = str(exc)
        say(f"failed: {exc}")
    finally:
        codes = stack.stop_all()
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    say("all processes stopped: " + ", ".join(f"{k} exit {v}" for k, v in codes.items()))

    summary: dict = {"run_dir": str(run_dir), "ok": error is None, "error": error, "exit_codes": codes}
    log_text = (run_dir / "mission.log").read_text(errors="replace") if (run_dir / "mission.log").exists() else ""
    start = log_text.find("{\n")
    if start >= 0:
        with contextlib.suppress(ValueError):
            summary["mission"] = json.loads(log_text[start:log_text.rfind("}") + 1])
            mission_json.write_text(json.dumps(summary["mission"], indent=2))
    with contextlib.suppress(OSError, ValueError):
        summary["router"] = json.loads((run_dir / "router.json").read_text())
    try:
        files = analysis.run_files(run_dir / "daemon")
        rec = analysis.load_run(files)
        summary["flight"] = analysis.metrics(rec)
        summary["preflight_overridden"] = [e.get("detail", "") for e in rec.events if e.get("kind") == "preflight_overridden"]
        summary["truth"] = _truth_summary(rec, run_dir / "truth.mcap", wall_minus_mono_s)
        summary["plots"] = [str(p) for p in analysis.plot(rec, run_dir, name="flight")]
        summary["mcap"] = [str(f) for f in files]
    except (FileNotFoundError, ValueError) as exc:
        summary["flight"] = None
        summary.setdefault("problems", []).append(f"no flight record: {exc}")
    summary["wall_time_s"] = round(time.monotonic() - t_start, 1)
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    emit(summary, args.json, _report, default=str)
    return 0 if error is None else 130 if interrupted else 1


def _truth_summary(rec, path: pathlib.Path, wall_minus_mono_s: float) -> dict | None:
    """Tracking judged by the mock's ground truth, and whether the vehicle ended landed and disarmed."""
    from companion import analysis
    from sitl_mock.truth import read_truth

    try:
        truth = read_truth(path)
        status = read_truth(path, "/status")
    except Exception as exc:  # a mock killed before it finished its file
        return {"error": f"{path}: {exc}"}
    if not truth:
        return None
    out = analysis.truth_metrics(rec, truth, wall_minus_mono_s, CAMERA_FRAME_YAW_DEG)
    if status:
        out["landed_disarmed_at_end"] = bool(status[-1].get("landed")) and not status[-1].get("armed")
    return out


def _report(s: dict) -> str:
    from companion import analysis

    lines = [f"demo {'completed' if s['ok'] else 'FAILED'} in {s['wall_time_s']} s; run directory {s['run_dir']}"]
    if s.get("error"):
        lines.append(f"error: {s['error']}")
    for ph in (s.get("mission") or {}).get("phases", []):
        rmse = "n/a" if ph["rmse_m"] is None else f"{ph['rmse_m']:.3f} m"
        lines.append(f"  phase {ph['name']:>8s}: {ph['duration_s']:5.1f} s, RMSE {rmse}, max {ph['max_error_m']:.3f} m (daemon estimate vs reference)")
    if s.get("flight"):
        lines.append(analysis.report(s["flight"]))
    t = s.get("truth") or {}
    if t.get("truth_mse_m2") is not None:
        lines.append(f"ground truth     MSE {t['truth_mse_m2']:.4f} m^2, RMSE {t['truth_rmse_m']:.4f} m, max "
                     f"{t['truth_max_error_m']:.4f} m (mock's true position vs reference; VO estimate within "
                     f"{t['frame_agreement_m']:.3f} m of it)")
    if "landed_disarmed_at_end" in t:
        lines.append(f"landed and disarmed at the end: {'yes' if t['landed_disarmed_at_end'] else 'NO'}")
    for detail in s.get("preflight_overridden", []):
        lines.append(f"preflight checks overridden: {detail}")
    for name, e in ((s.get("router") or {}).get("endpoints") or {}).items():
        lines.append(f"router {name:8s} rx {e['rx_msgs']:7d} tx {e['tx_msgs']:7d} drops {e['tx_drops']} "
                     f"seq_lost {e['seq_lost']} seq_repeats {e.get('seq_repeats', 0)} crc_errors {e['crc_errors']}")
    for p in s.get("plots", []):
        lines.append(f"plot: {p}")
    for p in s.get("mcap", []):
        lines.append(f"mcap: {p}")
    for p in s.get("problems", []):
        lines.append(f"problem: {p}")
    return "\n".join(lines)
