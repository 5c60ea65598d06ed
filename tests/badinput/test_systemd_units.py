"""The systemd units (issue 12, item 6): `systemd-analyze security` exposure <= 2.5 for both,
their real-time and device rules still there, and the daemon's "memory locked" kept by
``companion run --mlockall`` (mlockall(MCL_CURRENT | MCL_FUTURE), companion/daemon/systemd.py).

The system-call filter is checked against what the processes really call: the router forwarding
MAVLink and the daemon running against sitl_mock (each under strace) use no system call the
unit's ``SystemCallFilter=`` lines deny. Only the score test needs systemd-analyze and skips
where it is missing; the filter tests need it too (to expand the groups) and strace.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
UNITS = {"companion.service": ROOT / "systemd/companion.service",
         "companion-router.service": ROOT / "systemd/companion-router.service"}
MAX_EXPOSURE = 2.5
ANALYZE = shutil.which("systemd-analyze")
needs_analyze = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed here")


def directives(unit: pathlib.Path) -> dict[str, list[str]]:
    """``Key=value`` lines of a unit file (a key may repeat), comments and sections dropped."""
    out: dict[str, list[str]] = {}
    for line in unit.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")) and "=" in line:
            key, _, value = line.partition("=")
            out.setdefault(key.strip(), []).append(value.strip())
    return out


def exposure(unit: pathlib.Path) -> float:
    cp = subprocess.run([ANALYZE, "security", "--offline=true", "--no-pager", str(unit)],
                        capture_output=True, text=True)
    m = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", cp.stdout + cp.stderr)
    assert m, cp.stdout + cp.stderr
    return float(m.group(1))


@needs_analyze
@pytest.mark.parametrize("name", sorted(UNITS))
def test_exposure_is_at_most_2_5(name):
    assert exposure(UNITS[name]) <= MAX_EXPOSURE


@needs_analyze
@pytest.mark.parametrize("name", sorted(UNITS))
def test_unit_verifies_without_a_warning(tmp_path, name):
    """`systemd-analyze verify` (ExecStart pointed at this venv's companion): no unknown key, no
    unknown system-call group, nothing ignored (the security score does not see those)."""
    unit = tmp_path / name
    here = str(pathlib.Path(sys.executable).parent / "companion")
    unit.write_text(UNITS[name].read_text().replace("/opt/companion/venv/bin/companion", here))
    cp = subprocess.run([ANALYZE, "verify", str(unit)], capture_output=True, text=True)
    assert cp.returncode == 0 and cp.stdout + cp.stderr == "", cp.stdout + cp.stderr


@pytest.mark.parametrize("name, priority", [("companion.service", 50), ("companion-router.service", 40)])
def test_real_time_and_device_rules_are_kept(name, priority):
    d = directives(UNITS[name])
    assert d["CPUSchedulingPolicy"] == ["fifo"] and d["CPUSchedulingPriority"] == [str(priority)]
    assert int(d["LimitRTPRIO"][0]) >= priority
    assert "RestrictRealtime" not in d or d["RestrictRealtime"] == ["no"]
    assert d.get("PrivateDevices", ["no"]) == ["no"]  # would hide the serial port
    assert d["DevicePolicy"] == ["closed"] and "/dev/ttyTHS1 rw" in d["DeviceAllow"]
    groups = d.get("Group", []) + " ".join(d.get("SupplementaryGroups", [])).split()
    assert "dialout" in groups  # the serial port's group
    assert d["CapabilityBoundingSet"] == [""] and d["NoNewPrivileges"] == ["yes"]


def test_daemon_unit_locks_memory_as_its_comment_promises():
    d = directives(UNITS["companion.service"])
    assert "--mlockall" in d["ExecStart"][0].split() and d["LimitMEMLOCK"] == ["infinity"]
    assert "memory locked" in UNITS["companion.service"].read_text()


def _vmlck_kb(pid: int | str = "self") -> int:
    for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    raise AssertionError("no VmLck in /proc/PID/status")


def _lock_in_child(*prefix: str) -> tuple[bool, str, int]:
    code = ("import json; from companion.daemon.systemd import lock_memory; ok, line = lock_memory(); "
            "vm = [l for l in open('/proc/self/status') if l.startswith('VmLck:')][0].split()[1]; "
            "print(json.dumps([ok, line, int(vm)]))")
    cp = subprocess.run([*prefix, sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert cp.returncode == 0, cp.stderr
    ok, line, vm = json.loads(cp.stdout)
    return ok, line, vm


@pytest.mark.skipif(os.geteuid() != 0, reason="locks memory as root (CAP_IPC_LOCK), as the unit's unlimited limit allows")
def test_lock_memory_locks_every_page():
    ok, line, vm_kb = _lock_in_child()
    assert ok and line.startswith("memory locked: mlockall(MCL_CURRENT | MCL_FUTURE)") and vm_kb > 1000


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None or shutil.which("prlimit") is None,
                    reason="needs root to drop to nobody with a small RLIMIT_MEMLOCK")
def test_lock_memory_refuses_a_finite_limit_with_a_clear_line():
    """Not root, RLIMIT_MEMLOCK 64 KiB: mlockall(MCL_FUTURE) would make later allocations fail,
    so the daemon says why and runs unlocked."""
    ok, line, vm_kb = _lock_in_child("prlimit", "--memlock=65536", "setpriv", "--reuid=65534", "--regid=65534",
                                     "--clear-groups")
    assert not ok and vm_kb == 0
    assert line == ("memory not locked: RLIMIT_MEMLOCK is 65536 bytes (needs unlimited: LimitMEMLOCK=infinity "
                    "in the unit, or `ulimit -l unlimited`); running unlocked")


# ----------------------------------------------------------------------------- system-call filter
_GROUPS: dict[str, set[str]] = {}


def _group(name: str) -> set[str]:
    """The system calls of ``@name``, nested groups expanded (systemd-analyze syscall-filter)."""
    if name not in _GROUPS:
        out = subprocess.run([ANALYZE, "syscall-filter", "--no-pager", name], capture_output=True, text=True,
                             check=True).stdout
        calls: set[str] = set()
        for line in out.splitlines()[1:]:
            item = line.strip()
            if not item or item.startswith("#"):
                continue
            calls |= _group(item) if item.startswith("@") else {item}
        _GROUPS[name] = calls
    return _GROUPS[name]


def allowed_syscalls(unit: pathlib.Path) -> set[str]:
    """What the unit's SystemCallFilter= lines let through: the allow-list, minus each ``~`` line."""
    allowed: set[str] | None = None
    for value in directives(unit)["SystemCallFilter"]:
        deny = value.startswith("~")
        names = set().union(*(_group(n) if n.startswith("@") else {n} for n in value.lstrip("~").split()))
        if deny:
            allowed = (allowed if allowed is not None else set()) - names
        else:
            allowed = (allowed or set()) | names
    assert allowed, "no SystemCallFilter"
    return allowed


def traced_syscalls(trace: pathlib.Path) -> set[str]:
    """System-call names in an ``strace -f`` output file."""
    names = set()
    for line in trace.read_text().splitlines():
        m = re.match(r"^\d+\s+(?:<\.\.\. )?([a-z0-9_]+)(?:\(| resumed>)", line)
        if m:
            names.add(m.group(1))
    return names - {"execve"}  # systemd execs the binary before the filter applies


needs_strace = pytest.mark.skipif(ANALYZE is None or shutil.which("strace") is None,
                                  reason="needs systemd-analyze (filter groups) and strace")


@needs_analyze
def test_the_filter_keeps_what_the_units_need():
    for unit in UNITS.values():
        allowed = allowed_syscalls(unit)
        assert {"epoll_wait", "recvfrom", "sendto", "clock_nanosleep", "ioctl", "openat"} <= allowed
        assert not {"sched_setscheduler", "reboot", "mount", "ptrace", "settimeofday"} & allowed
    assert {"mlockall", "munlockall"} <= allowed_syscalls(UNITS["companion.service"])


def _stop_traced(tracer: subprocess.Popen, trace: pathlib.Path) -> int:
    """SIGTERM to the traced program (strace's child), then wait for strace to exit."""
    child = None
    for task in pathlib.Path(f"/proc/{tracer.pid}/task").iterdir():
        kids = (task / "children").read_text().split()
        if kids:
            child = int(kids[0])
    assert child is not None, trace.read_text()[-2000:]
    os.kill(child, signal.SIGTERM)
    return tracer.wait()


@needs_strace
def test_router_calls_nothing_its_filter_denies(tmp_path):
    """The router between two UDP endpoints forwards real pymavlink frames under strace."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    from companion.procs import free_udp_ports, wait_until

    vehicle_port, gcs_port = free_udp_ports(2)
    stats, trace = tmp_path / "stats.json", tmp_path / "router.strace"
    tracer = subprocess.Popen(["strace", "-f", "-qq", "-o", str(trace), sys.executable, "-m", "companion", "router",
                               "--vehicle", f"udpin://127.0.0.1:{vehicle_port}",
                               "--endpoint", f"gcs=udp://127.0.0.1:{gcs_port}", "--stats-file", str(stats),
                               "--stats-interval", "0.2", "--quiet"], cwd=ROOT, stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255)
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{vehicle_port}", source_system=1, source_component=1)
    try:
        def forwarded() -> bool:
            vehicle.mav.heartbeat_send(2, 12, 0, 0, 0)
            return gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.2) is not None

        wait_until(forwarded, 120, "the router to forward a HEARTBEAT to the GCS endpoint")
        wait_until(stats.exists, 120, "the router's stats file")
    finally:
        rc = _stop_traced(tracer, trace)
        gcs.close()
        vehicle.close()
    assert rc == 0, tracer.stderr.read()
    used = traced_syscalls(trace)
    assert {"recvfrom", "sendto"} & used, sorted(used)
    denied = used - allowed_syscalls(UNITS["companion-router.service"])
    assert denied == set(), f"the router calls {sorted(denied)}, which its SystemCallFilter denies"


@pytest.mark.e2e
@needs_strace
def test_daemon_locks_memory_and_calls_nothing_its_filter_denies(tmp_path):
    """``companion run --mlockall`` (the unit's command line) against sitl_mock, under strace: it
    logs "memory locked", its pages are locked (VmLck), it reaches link and VO up, records, serves
    the control socket, stops cleanly on SIGTERM, and uses no system call its unit denies."""
    from companion.local_stack import daemon_argv, daemon_overrides, daemon_request
    from companion.procs import free_tcp_port, wait_until
    from tests.daemon.harness import Mock

    mock = Mock(tmp_path, {})
    trace, log_path = tmp_path / "daemon.strace", tmp_path / "daemon.log"
    port = free_tcp_port()
    overrides = daemon_overrides(link_port=mock.api_remote, camera_port=mock.camera_port, socket_port=port,
                                 rec_dir=tmp_path / "rec", checkpoint=tmp_path / "adaptation.json")
    argv = daemon_argv(ROOT / "configs/daemon/sitl.yaml", {**overrides, "systemd.watchdog": False}, "--mlockall")
    with log_path.open("w") as log:
        tracer = subprocess.Popen(["strace", "-f", "-qq", "-o", str(trace), *argv], cwd=ROOT, stdout=log,
                                  stderr=subprocess.STDOUT, start_new_session=True)
    try:
        def up() -> bool:
            try:
                s = daemon_request(port, {"cmd": "status"}, 2.0)["status"]
            except (OSError, ValueError, KeyError):
                return False
            return bool(s["vehicle_link_ok"] and s["vo_ok"])

        wait_until(up, 300, "the traced daemon to have its link and VO", interval_s=0.5,
                   diag=lambda: log_path.read_text()[-3000:])
        text = log_path.read_text()
        assert "companion: memory locked: mlockall(MCL_CURRENT | MCL_FUTURE)" in text, text[-3000:]
        child = int(pathlib.Path(f"/proc/{tracer.pid}/task/{tracer.pid}/children").read_text().split()[0])
        assert _vmlck_kb(child) > 10_000  # the interpreter, numpy, pymavlink: all locked
    finally:
        rc = _stop_traced(tracer, trace)
        mock.proc.stop()
    assert rc == 0, log_path.read_text()[-3000:]
    used = traced_syscalls(trace)
    assert "mlockall" in used and {"epoll_wait", "sendto"} <= used, sorted(used)
    denied = used - allowed_syscalls(UNITS["companion.service"])
    assert denied == set(), f"the daemon calls {sorted(denied)}, which its SystemCallFilter denies"
