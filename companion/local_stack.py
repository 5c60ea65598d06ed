"""The product on one machine: sitl_mock, the router and the daemon as processes on free loopback
ports. What `companion demo`, `python -m sitl_mock.bench` and the end-to-end tests share: the
ports each process uses, the command lines and generated configs that put them on those ports,
the requests that tell when each is up, and :func:`start_stack` (mock, router, daemon, each
waited for). The processes themselves are `companion.procs`'.
"""

from __future__ import annotations

import json
import pathlib
import socket
import sys
from dataclasses import dataclass

import yaml

from companion.procs import Stack, free_tcp_port, free_udp_ports, wait_until

#: The mock's camera stamps on its own clock and its VIO world's heading is this far off the
#: vehicle's (sitl_mock's defaults, issue 10); the truth is mapped into the mission frame with it.
CAMERA_FRAME_YAW_DEG = 30.0


@dataclass(frozen=True)
class MockPorts:
    """The six UDP ports of one sitl_mock (PX4 SITL's in brackets)."""

    api_port: int  # the mock listens here (14580)
    api_remote: int  # the mock sends here: the offboard-API client listens (14540)
    gcs_port: int  # (18570)
    gcs_remote: int  # (14550)
    camera_port: int  # the companion listens here for VIO datagrams
    control_port: int  # the mock's JSON control endpoint

    @classmethod
    def choose(cls) -> MockPorts:
        return cls(*free_udp_ports(6))

    def args(self) -> list[str]:
        """sitl_mock's command-line options for these ports."""
        return ["--api-port", str(self.api_port), "--api-remote-port", str(self.api_remote),
                "--gcs-port", str(self.gcs_port), "--gcs-remote-port", str(self.gcs_remote),
                "--camera-port", str(self.camera_port), "--control-port", str(self.control_port)]


def mock_argv(ports: MockPorts, *args: str) -> list[str]:
    """``python -m sitl_mock`` on ``ports`` with further options ``args``."""
    return [sys.executable, "-m", "sitl_mock", *ports.args(), *args]


def mock_request(port: int, req: dict, timeout_s: float = 2.0) -> dict:
    """One request to the mock's JSON control endpoint (UDP ``port``) and its answer.
    Raises OSError (``socket.timeout`` when it does not answer) or ValueError (not JSON)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout_s)
        s.sendto(json.dumps(req).encode(), ("127.0.0.1", port))
        return json.loads(s.recvfrom(1 << 16)[0])


def daemon_request(port: int, req: dict, timeout_s: float = 5.0) -> dict:
    """One request to the daemon's control socket (TCP ``port``, one JSON line each way)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as s:
        s.sendall((json.dumps(req) + "\n").encode())
        return json.loads(s.makefile().readline())


def daemon_answers(port: int) -> bool:
    """Whether the daemon's control socket answers a ``status`` request."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=1.0) as s:
            s.sendall(b'{"cmd": "status"}\n')
            return s.makefile().readline().strip().startswith("{")
    except OSError:
        return False


def daemon_overrides(*, link_port: int, camera_port: int, socket_port: int, rec_dir: pathlib.Path,
                     checkpoint: pathlib.Path) -> dict[str, object]:
    """The daemon's ``--set`` overrides that put it on these ports and files (no Unix socket)."""
    return {
        "link.url": f"udpin:127.0.0.1:{link_port}",
        "vo.udp.port": camera_port,
        "socket.unix": None,
        "socket.tcp_port": socket_port,
        "socket.tcp_allow": True,  # loopback TCP, no peer credentials: a local test/demo stack
        "recorder.dir": str(rec_dir),
        "checkpoint.path": str(checkpoint),
    }


def daemon_argv(daemon_config: pathlib.Path, overrides: dict, *extra: str) -> list[str]:
    """``python -m companion run --config daemon_config`` with each override as ``--set``."""
    sets = []
    for key, value in overrides.items():
        sets += ["--set", f"{key}={json.dumps(value)}"]
    return [sys.executable, "-m", "companion", "run", "--config", str(daemon_config), *sets, *extra]


@dataclass(frozen=True)
class Ports:
    """Every loopback port of one stack (all chosen free): the mock's, and the router's endpoints."""

    mock: MockPorts  # api_remote is the router's vehicle endpoint; camera_port the daemon's VO
    daemon_link: int  # router -> daemon (the daemon's udpin)
    mavsdk: int  # router -> MAVSDK (udpin)
    gcs: int  # router -> a ground station (udpin)
    daemon_socket: int  # the daemon's control socket (TCP loopback)

    @classmethod
    def choose(cls) -> Ports:
        udp = free_udp_ports(9)
        return cls(MockPorts(*udp[:6]), *udp[6:], free_tcp_port())

    def daemon_overrides(self, run_dir: pathlib.Path) -> dict[str, object]:
        """The daemon behind the router, recording to ``RUN_DIR/daemon``, no systemd watchdog."""
        return {**daemon_overrides(link_port=self.daemon_link, camera_port=self.mock.camera_port,
                                   socket_port=self.daemon_socket, rec_dir=run_dir / "daemon",
                                   checkpoint=run_dir / "daemon" / "adaptation.json"),
                "systemd.watchdog": False}


def mock_config(ports: Ports, run_dir: pathlib.Path) -> dict:
    """The mock in vision-only mode, on the stack's ports, with its ground truth in the run dir."""
    m = ports.mock
    return {
        "position_source": "vision",
        "host": "127.0.0.1",
        "links": {
            "api": {"listen_port": m.api_port, "remote_port": m.api_remote, "mode": "onboard"},
            "gcs": {"listen_port": m.gcs_port, "remote_port": m.gcs_remote, "mode": "normal"},
        },
        "camera": {"enabled": True, "port": m.camera_port, "frame_yaw_deg": CAMERA_FRAME_YAW_DEG},
        "control_port": m.control_port,
        "truth": {"path": str(run_dir / "truth.mcap"), "rate_hz": 100},
        # PX4's offboard-loss action Land: a dead daemon lands the vehicle (what preflight requires).
        "params": {"COM_OBL_RC_ACT": 4},
    }


def router_argv(ports: Ports, stats: pathlib.Path, vehicle_url: str | None = None, *extra: str) -> list[str]:
    """The router between the mock's API link (``vehicle_url``, default UDP) and the others;
    ``extra``: more options (``--signing-key FILE``)."""
    return [sys.executable, "-m", "companion", "router",
            "--vehicle", vehicle_url or f"udpin://127.0.0.1:{ports.mock.api_remote}",
            "--endpoint", f"daemon=udp://127.0.0.1:{ports.daemon_link}",
            "--endpoint", f"mavsdk=udp://127.0.0.1:{ports.mavsdk}",
            "--endpoint", f"gcs=udp://127.0.0.1:{ports.gcs}",
            "--stats-file", str(stats), "--stats-interval", "0.5", "--quiet", *extra]


def router_heard_vehicle(stats: pathlib.Path) -> bool:
    """Whether the router's stats file counts a frame from the vehicle."""
    try:
        return json.loads(stats.read_text())["endpoints"]["vehicle"]["rx_msgs"] > 0
    except (OSError, ValueError, KeyError):
        return False


def start_stack(stack: Stack, ports: Ports, daemon_config: pathlib.Path, mock_extra: dict | None = None,
                daemon_extra: dict | None = None, vehicle_url: str | None = None, say=lambda msg: None,
                router_extra: tuple[str, ...] = ()) -> None:
    """Start mock, router and daemon in the stack (logs and configs in its ``log_dir``) and wait
    until each is up; a process that exits meanwhile raises `companion.procs.ProcessExited`.

    ``mock_extra`` / ``daemon_extra`` add to the generated mock config / daemon overrides;
    ``vehicle_url`` replaces the router's UDP link to the mock (e.g. a serial pty bridged to it);
    ``router_extra``: more router options.
    """
    run_dir = stack.log_dir
    cfg = mock_config(ports, run_dir)
    cfg.update(mock_extra or {})
    mock_cfg = run_dir / "mock.yaml"
    mock_cfg.write_text(yaml.safe_dump(cfg, sort_keys=False))
    stats = run_dir / "router.json"
    say("starting sitl_mock (vision-only)")
    stack.start("mock", [sys.executable, "-m", "sitl_mock", "--config", str(mock_cfg)])
    say("starting the router")
    stack.start("router", router_argv(ports, stats, vehicle_url, *router_extra))
    wait_until(lambda: router_heard_vehicle(stats), 30, "the router to hear the vehicle", watch=stack)
    say("starting the daemon")
    stack.start("daemon", daemon_argv(daemon_config, {**ports.daemon_overrides(run_dir), **(daemon_extra or {})}))
    wait_until(lambda: daemon_answers(ports.daemon_socket), 30, "the daemon's control socket", watch=stack)

