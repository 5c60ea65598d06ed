"""The fault rig: sitl_mock, the fault proxy and the daemon as real processes on loopback.

::

    sitl_mock --MAVLink--> proxy[link] --> daemon (udpin)      (and back, through the proxy)
    sitl_mock --VIO UDP--> proxy[vo]   --> daemon (vo.udp)
    the daemon's recording on a small tmpfs (disk-full fault), when this process may mount one

A sampler thread reads the mock's ground truth (its control endpoint, 20 Hz) and the daemon's
status (5 Hz) into time-stamped lists (CLOCK_MONOTONIC, shared by every process on the machine):
the cases in `companion.benchmarks.faults.cases` are judged on those and on the daemon's MCAP.
"""

from __future__ import annotations

import contextlib
import json
import math
import pathlib
import socket
import shutil
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from companion.daemon.config import load_daemon_config
from companion.local_stack import daemon_argv, daemon_overrides, daemon_request, mock_argv, mock_request, MockPorts
from companion.procs import REPO, Stack, free_tcp_port, free_udp_ports, wait_until

#: PX4 parameters of the vehicle: height from vision, offboard loss -> Land after PX4's default
#: 1 s (preflight requires <= 1 s), quick disarm after landing, sticks may take over.
MOCK_PARAMS = {"EKF2_HGT_REF": 3, "COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 1.0, "COM_DISARM_LAND": 2.0}
#: As tests/daemon/test_e2e.py: on this shared 2-core machine the mock runs up to 0.25 s behind
#: the wall clock, and its camera's capture times with it (defaults 0.2 s / 0.5 s).
DAEMON_SETS = {"failsafe.vo_stale_s": 0.35, "failsafe.vo_grace_s": 1.0, "systemd.watchdog": False}
SCENARIO = REPO / "configs/scenarios/hover.yaml"
DAEMON_CONFIG = REPO / "configs/daemon/sitl.yaml"
TMPFS_MB = 64
FLIGHT_ALT_M = 1.5


@dataclass
class Sample:
    t_ns: int
    data: dict


@dataclass
class Rig:
    run_dir: pathlib.Path
    say: object = print
    disk: str = "none"  # how the recording disk can be filled: "tmpfs" | "directory"
    samples: list[Sample] = field(default_factory=list)  # mock status
    dstat: list[Sample] = field(default_factory=list)  # daemon status
    notes: list[str] = field(default_factory=list)

    # ------------------------------------------------------------------ processes
    def start(self) -> Rig:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.rec_dir = self.run_dir / "rec"
        self.rec_dir.mkdir(exist_ok=True)
        self._mount_tmpfs()
        self.ports = MockPorts.choose()
        self.daemon_link, self.daemon_vo, self.proxy_port = free_udp_ports(3)
        self.tcp_port = free_tcp_port()
        self.stack = Stack(self.run_dir, grace_s=10.0)
        self.stack.start("proxy", [sys.executable, "-m", "companion.benchmarks.faults.proxy",
                                   "--control-port", str(self.proxy_port),
                                   "--link", f"{self.ports.api_remote}:{self.daemon_link}",
                                   "--vo", f"{self.ports.camera_port}:{self.daemon_vo}"])
        wait_until(lambda: self._try(lambda: self.proxy({"cmd": "stats"})), 30, "the fault proxy", watch=self.stack)
        self.mock_starts = 0
        self.start_mock()
        self.daemon_args = daemon_argv(DAEMON_CONFIG, {
            **daemon_overrides(link_port=self.daemon_link, camera_port=self.daemon_vo, socket_port=self.tcp_port,
                               rec_dir=self.rec_dir, checkpoint=self.run_dir / "adaptation.json"),
            **DAEMON_SETS})
        self.start_daemon()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def start_mock(self) -> None:
        self.mock_starts += 1
        truth = self.run_dir / f"truth-{self.mock_starts}.mcap"
        args = ["--vision", "--scenario", str(SCENARIO), "-v", "--truth", str(truth)]
        for k, v in MOCK_PARAMS.items():
            args += ["--param", f"{k}={v}"]
        self.stack.start("mock", mock_argv(self.ports, *args))
        first = wait_until(lambda: self._try(self.mock_status_now), 60, "the mock's control endpoint", watch=self.stack)
        self.home = np.array(first["p_enu_m"])  # where this vehicle started (true ENU, m)
        if self.mock_starts > 1:
            self.proxy({"cmd": "reset_vo"})  # a new camera: its VIO world starts again at the vehicle

    def start_daemon(self, wait: bool = True) -> None:
        self.stack.start("daemon", self.daemon_args)
        if wait:
            self.wait_daemon()

    def restart_daemon(self) -> None:
        """SIGTERM (a clean stop), then the same daemon again."""
        proc = next((p for p in self.stack.procs if p.name == "daemon"), None)
        if proc is not None:
            proc.stop(10.0)
            self.stack.procs.remove(proc)
        self.start_daemon()

    def reset_vehicle(self, why: str) -> None:
        """A fresh vehicle at home (the mock killed and started again) and a fresh daemon (it sends
        the GPS origin once per run: a new PX4 would get none)."""
        self.notes.append(f"vehicle and daemon restarted: {why}")
        self.stack.kill9(self.stack.get("mock"))
        self.start_mock()
        self.restart_daemon()

    def wait_daemon(self) -> None:
        wait_until(lambda: self._try(self.daemon_status_now), 60, "the daemon's control socket", watch=self.stack,
                   diag=lambda: self.stack.get("daemon").tail())

    def proc(self, name: str):
        return self.stack.get(name)

    def _mount_tmpfs(self) -> None:
        """The daemon's recording directory on a TMPFS_MB tmpfs (filled by the disk-full fault)."""
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_MB}m", "tmpfs", str(self.rec_dir)],
                           capture_output=True, text=True)
        if r.returncode == 0:
            self.disk = "tmpfs"
        else:
            self.disk = "directory"
            self.notes.append(f"no tmpfs ({r.stderr.strip()}): disk full is the recording directory removed")

    def close(self) -> dict:
        if hasattr(self, "_stop"):
            self._stop.set()
            self._thread.join(5)
        codes = self.stack.stop_all() if hasattr(self, "stack") else {}
        return codes

    def keep_recordings(self) -> None:
        """Copy the daemon's recordings off the tmpfs (to RUN_DIR/daemon-rec) before it goes."""
        if self.disk == "tmpfs" and hasattr(self, "rec_dir"):
            dst = self.run_dir / "daemon-rec"
            dst.mkdir(exist_ok=True)
            for f in self.rec_dir.glob("*.mcap"):
                with contextlib.suppress(OSError):
                    shutil.copy2(f, dst / f.name)

    def unmount(self) -> None:
        if self.disk == "tmpfs":
            subprocess.run(["umount", "-l", str(self.rec_dir)], capture_output=True)

    # ------------------------------------------------------------------ requests
    @staticmethod
    def _try(f):
        try:
            return f()
        except (OSError, ValueError, KeyError):
            return None

    def proxy(self, req: dict) -> dict:
        for attempt in range(5):
            try:
                r = mock_request(self.proxy_port, req, timeout_s=1.0)
                break
            except socket.timeout:
                if attempt == 4:
                    raise
        if not r.get("ok"):
            raise RuntimeError(f"fault proxy refused {req}: {r.get('error')}")
        return r

    def fault(self, route: str, kind: str, duration_s: float | None, **args) -> int:
        """Arm a fault in the proxy now; its onset (ns, CLOCK_MONOTONIC)."""
        return int(self.proxy({"cmd": "fault", "route": route, "kind": kind, "duration_s": duration_s, **args})["t_on_ns"])

    def wait_faults_over(self, guard_s: float = 60.0) -> int:
        """Until the proxy has no fault running; the time it saw that (ns)."""
        r = wait_until(lambda: (lambda a: a if not a["active"] else None)(self.proxy({"cmd": "active"})), guard_s,
                       "the injected fault to end", watch=self.stack, interval_s=0.05)
        return int(r["now_ns"])

    def mock_status_now(self) -> dict:
        r = mock_request(self.ports.control_port, {"cmd": "status"}, timeout_s=1.0)
        if not r.get("ok"):
            raise ValueError(r)
        return r

    def mock_cmd(self, req: dict) -> dict:
        r = mock_request(self.ports.control_port, req, timeout_s=2.0)
        if not r.get("ok"):
            raise RuntimeError(f"mock refused {req}: {r.get('error')}")
        return r

    def daemon_status_now(self) -> dict:
        r = daemon_request(self.tcp_port, {"cmd": "status"}, timeout_s=2.0)
        if not r.get("ok"):
            raise ValueError(r)
        return r["status"]

    def daemon_cmd(self, req: dict) -> dict:
        return daemon_request(self.tcp_port, req, timeout_s=10.0)

    # ------------------------------------------------------------------ sampling
    def _sample(self) -> None:
        k = 0
        while not self._stop.is_set():
            t = time.monotonic_ns()
            m = self._try(self.mock_status_now)
            if m is not None:
                self.samples.append(Sample(t, m))
            if k % 4 == 0:
                d = self._try(self.daemon_status_now)
                if d is not None:
                    self.dstat.append(Sample(time.monotonic_ns(), d))
            k += 1
            self._stop.wait(max(0.0, 0.05 - (time.monotonic_ns() - t) * 1e-9))

    def truth(self) -> dict:
        """The latest ground-truth sample (waits for the first)."""
        wait_until(lambda: self.samples, 30, "a ground-truth sample", watch=self.stack)
        return self.samples[-1].data

    def daemon(self) -> dict | None:
        return self.dstat[-1].data if self.dstat else None

    def since(self, t_ns: int) -> list[Sample]:
        return [s for s in self.samples[-4000:] if s.t_ns >= t_ns]

    def dsince(self, t_ns: int) -> list[Sample]:
        return [s for s in self.dstat[-1000:] if s.t_ns >= t_ns]

    # ------------------------------------------------------------------ flight
    def flying(self) -> bool:
        m, d = self.truth(), self.daemon()
        return bool(m["armed"] and m["nav_state"] == "Offboard" and d and d["mode"] == "engaged"
                    and d["takeoff"] is None and d["failsafe"] == "none")

    def takeoff(self, alt_m: float = FLIGHT_ALT_M) -> None:
        """Engage with a take-off from the ground; until the take-off is done in OFFBOARD."""
        self.wait_grounded()
        def ready():
            d, e = self.daemon_status_now(), self.truth()["estimate"]
            return (d["vo_ok"] and d["vehicle_link_ok"] and d["vo_clock"]["converged"] and e["ev_fusing"]
                    and e["xy_valid"] and e["global_valid"] and d["vo_rate_hz"] >= min_vo_rate_hz)
        # (VO just re-acquired, e.g. after vo_jump_no_reset: the preflight's VO rate needs a full second of it)
        min_vo_rate_hz = load_daemon_config(DAEMON_CONFIG).preflight.min_vo_rate_hz
        wait_until(lambda: self._try(ready), 60, "VO up, fused, origin set; the vehicle's HEARTBEAT", watch=self.stack,
                   diag=lambda: json.dumps([self.truth(), self.daemon()]))
        wait_until(lambda: self._try(lambda: self.daemon_status_now()["mode"] == "idle"), 60, "the daemon idle",
                   watch=self.stack, diag=lambda: json.dumps(self.daemon()))
        r = self.daemon_cmd({"cmd": "engage", "takeoff": {"altitude_m": alt_m, "ramp_s": 3.0}})
        if not r.get("ok"):
            raise RuntimeError(f"engage refused: {r}")
        wait_until(lambda: self._try(lambda: self.flying() and self.daemon_status_now()["takeoff"] is None), 60,
                   "take-off done in OFFBOARD", watch=self.stack, diag=lambda: json.dumps([self.truth(), self.daemon()]))

    def settle(self, speed_m_s: float = 0.1, window_s: float = 1.0, guard_s: float = 30.0) -> np.ndarray:
        """Until the vehicle has hovered (true speed under ``speed_m_s`` for ``window_s``) in the
        daemon's hands; the mean true position of that window (ENU, m)."""
        def still():
            if not self.flying():
                return None
            t_end = self.samples[-1].t_ns
            win = [s for s in self.since(t_end - int(window_s * 1e9))]
            if len(win) < window_s * 10 or win[0].t_ns > t_end - window_s * 0.9e9:
                return None
            v = max(float(np.linalg.norm(s.data["v_enu_m_s"])) for s in win)
            return [np.mean([s.data["p_enu_m"] for s in win], axis=0)] if v < speed_m_s else None
        return wait_until(lambda: self._try(still) if self.samples else None, guard_s, "a settled hover",
                          watch=self.stack, diag=lambda: json.dumps([self.truth(), self.daemon()]))[0]

    def on_ground(self) -> bool:
        m = self.truth()
        return bool(m["landed"] and not m["armed"])

    def wait_grounded(self, guard_s: float = 60.0) -> int:
        """Until landed and disarmed (truth); the first sample that saw it (ns)."""
        wait_until(self.on_ground, guard_s, "landed and disarmed", watch=self.stack, interval_s=0.05,
                   diag=lambda: json.dumps([self.truth(), self.daemon()]))
        t = self.samples[-1].t_ns
        for s in reversed(self.samples[-2000:]):
            if not (s.data["landed"] and not s.data["armed"]):
                break
            t = s.t_ns
        return t

    def far_from_home(self, limit_m: float = 2.0) -> bool:
        """On the ground more than ``limit_m`` (horizontally) from where the vehicle started, or
        with the daemon's estimate near the geofence: a take-off from there would not be a fair start."""
        m, d = self.truth(), self.daemon()
        off = float(np.linalg.norm(np.subtract(m["p_enu_m"][:2], self.home[:2])))
        est = max(abs(x) for x in d["p_enu_m"][:2]) if d else 0.0
        return off > limit_m or est > limit_m

    def land(self) -> None:
        """End a flight: ask the daemon to land (or leave PX4 to it), until on the ground and idle."""
        if not self.on_ground():
            with contextlib.suppress(OSError, ValueError):
                self.daemon_cmd({"cmd": "land"})
        self.wait_grounded()


def tail_lost(loops, t_end_ns: int, rate_hz: float = 100.0) -> tuple[int, float]:
    """Records a crashed daemon made but its file lost: loops between its last record (``loops``:
    companion.benchmarks.faults.lost.Loop or LoopRecord) and its end (``t_end_ns``), at the loop
    rate (the dead daemon's counter cannot be asked); and that span (s)."""
    if not loops:
        return -1, math.inf
    span = (t_end_ns - loops[-1].t_mono_ns) * 1e-9
    return max(0, int(math.floor(span * rate_hz))), span
