"""End-to-end harness: sitl_mock (vision-only) and the daemon as separate processes on free ports,
a scripted pilot on the GCS link (pymavlink MANUAL_CONTROL), clients for both control endpoints.

Judging is by the mock's ground truth (its control endpoint ``status`` and its truth MCAP). The
camera's VIO world starts at the vehicle with x forward, read by the daemon as north-west-up, so a
mission-frame point maps to the plant's ENU frame by `Flight.mission_to_plant`.
"""

from __future__ import annotations

import contextlib
import math
import os
import pathlib
import socket
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from companion import procs
from companion.local_stack import MockPorts, daemon_argv, daemon_overrides, daemon_request, mock_argv, mock_request
from companion.procs import free_tcp_port, free_udp_port  # noqa: F401 (the daemon tests take them from here)

ROOT = procs.REPO
PY = sys.executable
SCENARIO = ROOT / "configs/scenarios/hover.yaml"  # the realistic-rotor rigid body (J_r = 1.2e-5)


class Proc(procs.Proc):
    """`companion.procs.Proc`, with the Popen also under the name these tests use (``p``)."""

    @property
    def p(self):
        return self.popen


def _start(name: str, argv: list[str], log: pathlib.Path) -> Proc:
    started = procs.start(name, argv, log)
    return Proc(started.name, started.popen, started.log)


class Mock:
    def __init__(self, tmp: pathlib.Path, params: dict[str, float], config: pathlib.Path | None = None,
                 name: str = "mock", extra: list[str] = (), scenario: pathlib.Path | None = SCENARIO) -> None:
        """``scenario`` None: the mock's default (its config's camera, and its airframe if any)."""
        self.ports = MockPorts.choose()
        self.api_port, self.api_remote, self.gcs_port, self.gcs_remote = (
            self.ports.api_port, self.ports.api_remote, self.ports.gcs_port, self.ports.gcs_remote)
        self.camera_port, self.control_port = self.ports.camera_port, self.ports.control_port
        self.truth = tmp / f"{name}-truth.mcap"
        args = ["--vision", *(["--scenario", str(scenario)] if scenario else []), "-v", "--truth", str(self.truth)]
        if config is not None:
            args += ["--config", str(config)]
        for k, v in params.items():
            args += ["--param", f"{k}={v}"]
        self.proc = _start(name, mock_argv(self.ports, *args, *extra), tmp / f"{name}.log")

    def request(self, req: dict, timeout_s: float = 2.0) -> dict:
        return mock_request(self.control_port, req, timeout_s)

    def status(self) -> dict:
        """The mock's status; a request lost (or refused while the mock starts) is sent again,
        up to five times."""
        for _ in range(5):
            try:
                return self.request({"cmd": "status"})
            except (socket.timeout, ConnectionError):
                time.sleep(0.2)  # a refused request returns at once: do not spin
        raise AssertionError(f"mock control endpoint silent; log:\n{self.proc.text()[-3000:]}")


class Daemon:
    def __init__(self, tmp: pathlib.Path, mock: Mock, extra: list[str] = (), name: str = "daemon") -> None:
        self.tmp = tmp
        self.mock = mock
        self.tcp_port = free_tcp_port()
        self.rec_dir = tmp / f"{name}-rec"
        self.name = name
        overrides = daemon_overrides(link_port=mock.api_remote, camera_port=mock.camera_port, socket_port=self.tcp_port,
                                     rec_dir=self.rec_dir, checkpoint=tmp / "adaptation.json")
        self.args = daemon_argv(ROOT / "configs/daemon/sitl.yaml", overrides, *extra)
        self.start()

    def start(self) -> None:
        self.proc = _start(self.name, self.args, self.tmp / f"{self.name}.log")

    def request(self, req: dict, timeout_s: float = 5.0) -> dict:
        return daemon_request(self.tcp_port, req, timeout_s)

    def status(self) -> dict:
        r = self.request({"cmd": "status"})
        assert r["ok"], r
        return r["status"]

    def wait_socket(self, timeout_s: float = 60.0) -> None:
        """Until the control socket answers; a daemon that exits meanwhile fails at once."""
        procs.wait_until(lambda: _answers(self.status), timeout_s, "the daemon's control socket", watch=self.proc,
                         interval_s=0.2, diag=lambda: self.proc.text()[-3000:])


#: Hang guard for one answer of either control endpoint (wall seconds). A poll is a read: one that
#: goes unanswered is asked again until this passes (the process alive); a command (engage, payload,
#: wind, upload, land: not repeatable) is sent once and waits this long for its answer. Before,
#: test_airframe_e2e's fixture gave each of a flight's ~4000 requests 2 s (mock) or 5 s (daemon) and
#: no second try: one late answer on a loaded machine was enough to end the flight mid-mission with
#: the daemon engaged (as its vo_60ms flight once ended: "engaged -> landing: daemon stopping").
ANSWER_GUARD_S = 60.0


class Endpoints:
    """The fixture's requests to the mock's and the daemon's control endpoints (`ANSWER_GUARD_S`),
    with the slowest answer and the unanswered tries of each kind (printed with the flight's table)."""

    def __init__(self, mock: Mock, daemon: Daemon | None = None) -> None:
        self.mock, self.daemon = mock, daemon
        self.slowest_s: dict[str, float] = {}
        self.retries: dict[str, int] = {}

    def _note(self, kind: str, t0: float) -> None:
        self.slowest_s[kind] = max(self.slowest_s.get(kind, 0.0), time.monotonic() - t0)

    def _read(self, kind: str, part, ask) -> dict:
        t0 = time.monotonic()
        while True:
            if not part.proc.alive():
                raise AssertionError(f"{kind}: the process exited:\n{part.proc.text()[-3000:]}")
            try:
                r = ask()
                self._note(kind, t0)
                return r
            except (OSError, ValueError) as exc:  # unanswered (timeout, refused) or a cut answer
                self.retries[kind] = self.retries.get(kind, 0) + 1
                if time.monotonic() - t0 > ANSWER_GUARD_S:
                    raise AssertionError(f"{kind}: no answer for {ANSWER_GUARD_S:g} s ({type(exc).__name__}: {exc}); "
                                         f"log:\n{part.proc.text()[-3000:]}") from exc
                time.sleep(0.1)

    def mock_status(self) -> dict:
        r = self._read("mock status", self.mock, lambda: self.mock.request({"cmd": "status"}))
        assert r["ok"], r  # (the endpoint answers a status it could not build with ok false and why)
        return r

    def daemon_status(self) -> dict:
        r = self._read("daemon status", self.daemon, lambda: self.daemon.request({"cmd": "status"}))
        assert r["ok"], r
        return r["status"]

    def mock_command(self, req: dict) -> dict:
        t0 = time.monotonic()
        r = self.mock.request(req, timeout_s=ANSWER_GUARD_S)
        self._note(f"mock {req['cmd']}", t0)
        return r

    def daemon_command(self, req: dict) -> dict:
        t0 = time.monotonic()
        r = self.daemon.request(req, timeout_s=ANSWER_GUARD_S)
        self._note(f"daemon {req['cmd']}", t0)
        return r

    def summary(self) -> str:
        return ", ".join(f"{k} {v * 1e3:.1f} ms" + (f" ({self.retries[k]} unanswered)" if self.retries.get(k) else "")
                         for k, v in sorted(self.slowest_s.items()))


def _answers(request) -> dict | None:
    """``request()``, or None while there is nobody to answer (refused, silent, half-started)."""
    try:
        return request()
    except (OSError, ValueError):
        return None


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


#: PX4 parameters of the piloted flights (test_e2e, test_abort_e2e): height from vision, offboard
#: loss -> Land after 0.5 s, disarm 2 s after landing; COM_RC_OVERRIDE bit 1: sticks take over from
#: OFFBOARD (PX4 default 1: auto modes only)
PILOTED_PARAMS = {"EKF2_HGT_REF": 3, "COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 0.5, "COM_DISARM_LAND": 2.0,
                  "COM_RC_OVERRIDE": 3}
#: VO stale after 0.35 s, grace 1 s (defaults 0.2 s, 0.5 s): on this shared 2-core machine the mock
#: runs up to its max_behind_s = 0.25 s behind the wall clock, and its camera's capture times with it.
SLOW_MOCK_SETS = ("--set", "failsafe.vo_stale_s=0.35", "--set", "failsafe.vo_grace_s=1.0")


@dataclass
class PilotedStack:
    """sitl_mock, the scripted pilot on its GCS link and the daemon, all up (`piloted_stack`)."""

    mock: Mock
    pilot: Pilot
    daemon: Daemon

    def diag(self) -> str:
        """Both status answers and the daemon's log tail, for a wait that fails."""
        return (f"daemon: {try_or_none(self.daemon.status)}\nmock: {try_or_none(self.mock.status)}\n"
                f"daemon log:\n{self.daemon.proc.text()[-2500:]}")


@contextlib.contextmanager
def piloted_stack(tmp: pathlib.Path, daemon_extra=(), mock_config: pathlib.Path | None = None):
    """The piloted e2e rig: sitl_mock (vision-only, `PILOTED_PARAMS`, ``mock_config``), a `Pilot` and
    the daemon (`SLOW_MOCK_SETS`, then ``daemon_extra``) as processes; yields a `PilotedStack` once
    the mock answers and the daemon's control socket does; stops the daemon (its latest process, a
    test may restart it), the pilot and the mock on the way out."""
    mock = Mock(tmp, PILOTED_PARAMS, config=mock_config)
    pilot = daemon = None
    try:
        wait_for("mock up", lambda: try_or_none(mock.status), 15)
        pilot = Pilot(mock)
        daemon = Daemon(tmp, mock, [*SLOW_MOCK_SETS, *daemon_extra])
        daemon.wait_socket()
        yield PilotedStack(mock, pilot, daemon)
    finally:
        if daemon is not None:
            daemon.proc.stop()
        if pilot is not None:
            pilot.close()
        mock.proc.stop()


def try_or_none(f):
    """``f()``, or None when the process behind it is not answering (yet): for diagnostics and polls."""
    try:
        return f()
    except (OSError, AssertionError):
        return None


def _try_status(mock: Mock, timeout_s: float = 60.0) -> dict:
    """Wait until the mock's control endpoint answers; a mock that exits meanwhile fails at once."""
    return procs.wait_until(lambda: _answers(lambda: mock.request({"cmd": "status"}, timeout_s=0.5)), timeout_s,
                            "the mock's control endpoint", watch=mock.proc, interval_s=0.2,
                            diag=lambda: mock.proc.text()[-3000:])


def wait_for(what: str, pred, timeout_s: float, period_s: float = 0.2, diag=None):
    """`companion.procs.wait_until` with these tests' argument order."""
    return procs.wait_until(pred, timeout_s, what, interval_s=period_s, diag=diag)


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
