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
import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field

import yaml

REPO = pathlib.Path(__file__).resolve().parents[2]


def free_udp_ports(n: int) -> list[int]:
    """``n`` distinct free UDP ports on 127.0.0.1 (bound together while chosen, so they differ)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Proc:
    name: str
    popen: subprocess.Popen
    log: pathlib.Path


@dataclass
class Stack:
    """Processes started in their own process groups; `stop_all` ends them, newest first."""

    run_dir: pathlib.Path
    procs: list[Proc] = field(default_factory=list)

    def start(self, name: str, argv: list[str]) -> Proc:
        """Start ``argv`` in a new session (its own process group), output to ``RUN_DIR/NAME.log``.

        The process ids go to ``RUN_DIR/pids.json`` as they start, so that anyone can check
        afterwards that none is left running.
        """
        log = self.run_dir / f"{name}.log"
        with open(log, "wb") as fh:
            env = dict(os.environ, PYTHONUNBUFFERED="1")
            popen = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     cwd=REPO, env=env, start_new_session=True, preexec_fn=_die_with_parent)
        proc = Proc(name, popen, log)
        self.procs.append(proc)
        pids = self.run_dir / "pids.json"
        known = json.loads(pids.read_text()) if pids.exists() else {}
        known[name] = popen.pid
        pids.write_text(json.dumps(known))
        return proc

    def check_alive(self) -> None:
        for p in self.procs:
            code = p.popen.poll()
            if code is not None and p.name != "mission":
                raise RuntimeError(f"{p.name} exited with code {code}; last lines of {p.log}:\n{tail(p.log)}")

    def stop(self, proc: Proc, grace_s: float = 8.0) -> int | None:
        if proc.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.popen.pid, signal.SIGTERM)
            try:
                proc.popen.wait(grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.popen.pid, signal.SIGKILL)
                proc.popen.wait(5)
        # Anything the process left in its group (a child it spawned) goes too.
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.popen.pid, signal.SIGKILL)
        return proc.popen.returncode

    def stop_all(self) -> dict[str, int | None]:
        codes = {}
        for proc in reversed(self.procs):
            codes[proc.name] = self.stop(proc)
        return codes

    def __enter__(self) -> "Stack":
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()


def _die_with_parent() -> None:
    """In the child, before exec: SIGTERM when the process that started it dies, even by SIGKILL
    (Linux ``prctl(PR_SET_PDEATHSIG)``), so a killed demo or test leaves nothing running."""
    import ctypes

    PR_SET_PDEATHSIG = 1
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def tail(path: pathlib.Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def wait_until(pred, timeout_s: float, what: str, stack: Stack | None = None, interval_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if stack is not None:
            stack.check_alive()
        value = pred()
        if value:
            return value
        time.sleep(interval_s)
    raise TimeoutError(f"timed out after {timeout_s:.0f} s waiting for {what}")


@dataclass(frozen=True)
class Ports:
    """Every loopback port of one demo (all chosen free)."""

    mock_api_listen: int  # the mock listens here (router -> mock)
    mock_api_remote: int  # the mock sends here (mock -> router's vehicle endpoint)
    mock_gcs_listen: int
    mock_gcs_remote: int
    camera: int  # VIO datagrams mock -> daemon
    mock_control: int
    daemon_link: int  # router -> daemon (the daemon's udpin)
    mavsdk: int  # router -> MAVSDK (udpin)
    gcs: int  # router -> a ground station (udpin)
    daemon_socket: int  # the daemon's control socket (TCP loopback)

    @classmethod
    def choose(cls) -> "Ports":
        udp = free_udp_ports(9)
        return cls(*udp, free_tcp_port())


#: The mock's camera stamps on its own clock and its VIO world's heading is this far off the
#: vehicle's (sitl_mock's defaults, issue 10); the truth is mapped into the mission frame with it.
CAMERA_FRAME_YAW_DEG = 30.0


def mock_config(ports: Ports, run_dir: pathlib.Path) -> dict:
    """The mock in vision-only mode, on the demo's ports, with its ground truth in the run dir."""
    return {
        "position_source": "vision",
        "host": "127.0.0.1",
        "links": {
            "api": {"listen_port": ports.mock_api_listen, "remote_port": ports.mock_api_remote, "mode": "onboard"},
            "gcs": {"listen_port": ports.mock_gcs_listen, "remote_port": ports.mock_gcs_remote, "mode": "normal"},
        },
        "camera": {"enabled": True, "port": ports.camera, "frame_yaw_deg": CAMERA_FRAME_YAW_DEG},
        "control_port": ports.mock_control,
        "truth": {"path": str(run_dir / "truth.mcap"), "rate_hz": 100},
        # PX4's offboard-loss action Land: a dead daemon lands the vehicle (what preflight requires).
        "params": {"COM_OBL_RC_ACT": 4},
    }


def daemon_overrides(ports: Ports, run_dir: pathlib.Path) -> dict[str, object]:
    return {
        "link.url": f"udpin:127.0.0.1:{ports.daemon_link}",
        "vo.udp.port": ports.camera,
        "socket.unix": None,
        "socket.tcp_port": ports.daemon_socket,
        "recorder.dir": str(run_dir / "daemon"),
        "checkpoint.path": str(run_dir / "daemon" / "adaptation.json"),
        "systemd.watchdog": False,
    }


def router_argv(ports: Ports, stats: pathlib.Path, vehicle_url: str | None = None) -> list[str]:
    """The router between the mock's API link (``vehicle_url``, default UDP) and the others."""
    return [sys.executable, "-m", "companion", "router",
            "--vehicle", vehicle_url or f"udpin://127.0.0.1:{ports.mock_api_remote}",
            "--endpoint", f"daemon=udp://127.0.0.1:{ports.daemon_link}",
            "--endpoint", f"mavsdk=udp://127.0.0.1:{ports.mavsdk}",
            "--endpoint", f"gcs=udp://127.0.0.1:{ports.gcs}",
            "--stats-file", str(stats), "--stats-interval", "0.5", "--quiet"]


def daemon_argv(daemon_config: pathlib.Path, overrides: dict) -> list[str]:
    sets = []
    for key, value in overrides.items():
        sets += ["--set", f"{key}={json.dumps(value)}"]
    return [sys.executable, "-m", "companion", "run", "--config", str(daemon_config), *sets]


def start_stack(stack: Stack, ports: Ports, daemon_config: pathlib.Path, mock_extra: dict | None = None,
                daemon_extra: dict | None = None, vehicle_url: str | None = None, say=lambda msg: None) -> None:
    """Start mock, router and daemon in the stack and wait until each is up.

    ``mock_extra`` / ``daemon_extra`` add to the generated mock config / daemon overrides;
    ``vehicle_url`` replaces the router's UDP link to the mock (e.g. a serial pty bridged to it).
    """
    run_dir = stack.run_dir
    cfg = mock_config(ports, run_dir)
    cfg.update(mock_extra or {})
    mock_cfg = run_dir / "mock.yaml"
    mock_cfg.write_text(yaml.safe_dump(cfg, sort_keys=False))
    stats = run_dir / "router.json"
    say("starting sitl_mock (vision-only)")
    stack.start("mock", [sys.executable, "-m", "sitl_mock", "--config", str(mock_cfg)])
    say("starting the router")
    stack.start("router", router_argv(ports, stats, vehicle_url))
    wait_until(lambda: _router_heard_vehicle(stats), 30, "the router to hear the vehicle", stack)
    say("starting the daemon")
    stack.start("daemon", daemon_argv(daemon_config, {**daemon_overrides(ports, run_dir), **(daemon_extra or {})}))
    wait_until(lambda: _daemon_answers(ports.daemon_socket), 30, "the daemon's control socket", stack)


def _router_heard_vehicle(stats: pathlib.Path) -> bool:
    try:
        return json.loads(stats.read_text())["endpoints"]["vehicle"]["rx_msgs"] > 0
    except (OSError, ValueError, KeyError):
        return False


def _daemon_answers(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0) as s:
            s.sendall(b'{"cmd": "status"}\n')
            return s.makefile().readline().strip().startswith("{")
    except OSError:
        return False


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
    stack = Stack(run_dir)
    try:
        start_stack(stack, ports, args.daemon_config.resolve(), say=say)
        say(f"flying {args.mission.name} ({mission.duration_s:.0f} s + landing)")
        fly = stack.start("mission", [sys.executable, "-m", "companion", "fly", str(args.mission.resolve()),
                                      "--mavlink", f"udpin://127.0.0.1:{ports.mavsdk}",
                                      "--daemon", f"tcp://127.0.0.1:{ports.daemon_socket}", "--json"])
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
    if args.json:
        json.dump(summary, sys.stdout, indent=2, default=str)
        sys.stdout.write("\n")
    else:
        print(_report(summary))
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
