"""End-to-end harness: sitl_mock (vision-only) and the daemon as separate processes on free ports,
a scripted pilot on the GCS link (pymavlink MANUAL_CONTROL), clients for both control endpoints.

Judging is by the mock's ground truth (its control endpoint ``status`` and its truth MCAP). The
camera's VIO world starts at the vehicle with x forward, read by the daemon as north-west-up, so a
mission-frame point maps to the plant's ENU frame by `Flight.mission_to_plant`.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[2]
PY = sys.executable
SCENARIO = ROOT / "configs/scenarios/hover.yaml"  # the realistic-rotor rigid body (J_r = 1.2e-5)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Proc:
    """A child process with its stderr in a file; stopped by `stop` (terminate, then kill)."""

    def __init__(self, args: list[str], log: pathlib.Path, env: dict | None = None) -> None:
        self.log = log
        self.f = open(log, "ab")
        self.p = subprocess.Popen(args, stdout=self.f, stderr=self.f, cwd=ROOT, env={**os.environ, **(env or {})})

    def alive(self) -> bool:
        return self.p.poll() is None

    def kill9(self) -> None:
        os.kill(self.p.pid, signal.SIGKILL)
        self.p.wait(5)

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(5)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self.f.close()

    def text(self) -> str:
        return self.log.read_text(errors="replace")


class Mock:
    def __init__(self, tmp: pathlib.Path, params: dict[str, float], config: pathlib.Path | None = None,
                 name: str = "mock", extra: list[str] = (), scenario: pathlib.Path | None = SCENARIO) -> None:
        """``scenario`` None: the mock's default (its config's camera, and its airframe if any)."""
        self.api_port, self.api_remote, self.gcs_port, self.gcs_remote = (free_udp_port() for _ in range(4))
        self.camera_port, self.control_port = free_udp_port(), free_udp_port()
        self.truth = tmp / f"{name}-truth.mcap"
        args = [PY, "-m", "sitl_mock", "--vision", *(["--scenario", str(scenario)] if scenario else []), "-v",
                "--api-port", str(self.api_port), "--api-remote-port", str(self.api_remote),
                "--gcs-port", str(self.gcs_port), "--gcs-remote-port", str(self.gcs_remote),
                "--camera-port", str(self.camera_port), "--control-port", str(self.control_port),
                "--truth", str(self.truth)]
        if config is not None:
            args += ["--config", str(config)]
        for k, v in params.items():
            args += ["--param", f"{k}={v}"]
        self.proc = Proc([*args, *extra], tmp / f"{name}.log")

    def request(self, req: dict, timeout_s: float = 2.0) -> dict:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(timeout_s)
            s.sendto(json.dumps(req).encode(), ("127.0.0.1", self.control_port))
            return json.loads(s.recvfrom(1 << 16)[0])

    def status(self) -> dict:
        for _ in range(5):
            try:
                return self.request({"cmd": "status"})
            except (socket.timeout, ConnectionError):
                time.sleep(0.2)
        raise AssertionError(f"mock control endpoint silent; log:\n{self.proc.text()[-3000:]}")


class Daemon:
    def __init__(self, tmp: pathlib.Path, mock: Mock, extra: list[str] = (), name: str = "daemon") -> None:
        self.tmp = tmp
        self.mock = mock
        self.tcp_port = free_tcp_port()
        self.rec_dir = tmp / f"{name}-rec"
        self.name = name
        self.args = [PY, "-m", "companion", "run", "--config", str(ROOT / "configs/daemon/sitl.yaml"),
                     "--set", f"link.url=udpin:127.0.0.1:{mock.api_remote}",
                     "--set", f"vo.udp.port={mock.camera_port}",
                     "--set", f"socket.tcp_port={self.tcp_port}", "--set", "socket.unix=null",
                     "--set", f"recorder.dir={self.rec_dir}",
                     "--set", f"checkpoint.path={tmp / 'adaptation.json'}",
                     *extra]
        self.start()

    def start(self) -> None:
        self.proc = Proc(self.args, self.tmp / f"{self.name}.log")

    def request(self, req: dict, timeout_s: float = 5.0) -> dict:
        with socket.create_connection(("127.0.0.1", self.tcp_port), timeout=timeout_s) as s:
            s.sendall((json.dumps(req) + "\n").encode())
            return json.loads(s.makefile().readline())

    def status(self) -> dict:
        r = self.request({"cmd": "status"})
        assert r["ok"], r
        return r["status"]

    def wait_socket(self, timeout_s: float = 15.0) -> None:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if not self.proc.alive():
                raise AssertionError(f"daemon exited:\n{self.proc.text()[-3000:]}")
            try:
                self.status()
                return
            except OSError:
                time.sleep(0.2)
        raise AssertionError(f"daemon socket not up in {timeout_s} s:\n{self.proc.text()[-3000:]}")


class Pilot:
    """Scripted pilot on the GCS link: MANUAL_CONTROL at 20 Hz (sticks settable), commands."""

    def __init__(self, mock: Mock) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mock.gcs_remote}", dialect="common",
                                               source_system=255, source_component=190)
        self.sticks = (0.0, 0.0, 0.5, 0.0)  # pitch, roll, throttle 0..1, yaw
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                try:
                    while self.conn.recv_msg() is not None:  # learns the vehicle's address, drains
                        pass
                except OSError:
                    pass
                if self.conn.mav_count:
                    x, y, z, r = self.sticks
                    self.conn.mav.manual_control_send(1, int(x * 1000), int(y * 1000), int(z * 1000), int(r * 1000), 0)
            time.sleep(0.05)

    def command(self, command: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        with self._lock:
            self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


def _try_status(mock: Mock, timeout_s: float = 15.0) -> dict:
    """Wait until the mock's control endpoint answers."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            return mock.request({"cmd": "status"}, timeout_s=0.5)
        except (OSError, ValueError):
            time.sleep(0.2)
    raise AssertionError(f"mock not up in {timeout_s} s:\n{mock.proc.text()[-3000:]}")


def wait_for(what: str, pred, timeout_s: float, period_s: float = 0.2, diag=None):
    t_end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < t_end:
        last = pred()
        if last:
            return last
        time.sleep(period_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}" + (f"\n{diag()}" if diag else ""))


def mission_to_plant(p_mission, p0_plant, yaw0_plant_rad: float) -> np.ndarray:
    """A mission-frame (ENU read from the VIO world) point in the plant's ENU frame.

    The VIO world is the camera's start pose (x forward = plant yaw0); the daemon reads it as
    north-west-up, so mission = Rz(pi/2 - yaw0) (plant - p0), hence plant = p0 + Rz(yaw0 - pi/2) mission.
    """
    a = yaw0_plant_rad - math.pi / 2
    c, s = math.cos(a), math.sin(a)
    x, y, z = p_mission
    return np.asarray(p0_plant, float) + np.array([c * x - s * y, s * x + c * y, z])


def truth_window(mock: Mock, seconds: float, period_s: float = 0.05) -> np.ndarray:
    """Sample the mock's true position for ``seconds`` from its control endpoint."""
    out = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        out.append(mock.status()["p_enu_m"])
        time.sleep(period_s)
    return np.array(out)


def rmse(samples: np.ndarray, target: np.ndarray) -> float:
    d = samples - np.asarray(target)[None, :]
    return float(math.sqrt(np.mean(np.sum(d * d, axis=1))))
