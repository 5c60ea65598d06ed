"""The faults, one function each, injected on a running rig (`companion.benchmarks.faults.rig`)
and judged by `companion.benchmarks.faults.judge`. The table of cases, with what the product
must do and why it does not yet where it does not, is `companion.benchmarks.faults.table`.

Every flying case starts from a settled hover in OFFBOARD under the engaged daemon (the runner
takes off again when an earlier case ended the flight).
"""

from __future__ import annotations

import configparser
import contextlib
import os
import pathlib
import shutil
import subprocess
import sys
import time

import yaml

from companion.benchmarks.faults.judge import FAILED_SAFE, NOT_SURVIVED, SURVIVED, Result, landed, watch
from companion.benchmarks.faults.rig import DAEMON_CONFIG, Rig
from companion.procs import REPO, free_tcp_port, free_udp_port, wait_until
from companion.validate import load_yaml

UNIT = REPO / "systemd/companion.service"


def _until(t_ns: int) -> None:
    """Wait for the end of an injection that has a duration of its own (not a synchronisation)."""
    wait_until(lambda: time.monotonic_ns() >= t_ns, 120, "the injection's end", interval_s=0.01)


# ---------------------------------------------------------------------- proxy faults (VO and link)
def proxy_fault(route: str, kind: str, duration_s: float | None, **args):
    """A case: one fault in the proxy for ``duration_s``; judged from its end."""
    def run(rig: Rig, name: str, **judge) -> Result:
        anchor = rig.settle()
        t_on = rig.fault(route, kind, duration_s, **args)
        t_end = rig.wait_faults_over()
        return watch(rig, name, anchor, t_on, after_ns=t_end, **judge)
    return run


def link_silence(duration_s: float):
    """A case: the MAVLink link silent both ways for longer than PX4's COM_OF_LOSS_T. Precise outcome:
    PX4's offboard-loss Land carried to touchdown, the daemon handing the vehicle to PX4 during the
    silence (taken_over, ``px4_has_it``: nothing streamed) and never taking it back. A Land that the
    returning stream ended (PX4 in OFFBOARD again without an ``engage``) is not survived: the daemon
    overrode PX4's failsafe (commander/failsafe: the mode fallback clears when the signal is fresh)."""
    inner = proxy_fault("link", "silence", duration_s)

    def run(rig: Rig, name: str) -> Result:
        r = inner(rig, name)
        t_on = r.window[0] if r.window else time.monotonic_ns()
        handed = [s.t_ns for s in rig.dsince(t_on) if s.data["mode"] == "taken_over" and s.data.get("px4_has_it")]
        if r.outcome == FAILED_SAFE and r.extra.get("interludes"):
            r.outcome, r.detail = NOT_SURVIVED, "PX4's failsafe Land ended by the daemon's returning stream: " + r.detail
        elif r.outcome == FAILED_SAFE and not handed:
            r.outcome, r.detail = NOT_SURVIVED, "landed, but the daemon never handed the vehicle to PX4: " + r.detail
        elif handed:
            r.detail += f"; daemon taken_over (PX4 has it) {(handed[0] - t_on) * 1e-9:.2f} s after the onset"
        return r
    return run


def repeated(route: str, kind: str, duration_s: float, times: int, **args):
    """A soak case: the same fault ``times`` times, each judged; the worst outcome and recovery."""
    single = proxy_fault(route, kind, duration_s, **args)

    def run(rig: Rig, name: str) -> Result:
        results = [single(rig, name) for _ in range(times)]
        worst = max(results, key=lambda r: ({SURVIVED: 0, FAILED_SAFE: 1}.get(r.outcome, 2), r.recover_s or 0))
        worst.detail = f"{times} times, worst: {worst.detail}"
        worst.window = (results[0].window[0], results[-1].window[1])
        return worst
    return run


def vo_nonfinite(kind: str, duration_s: float):
    inner = proxy_fault("vo", kind, duration_s)

    def run(rig: Rig, name: str) -> Result:
        r = inner(rig, name)
        if "bad_input" in rig.proc("mock").text():
            r.outcome, r.detail = NOT_SURVIVED, "a non-finite command reached the vehicle (mock: bad_input); " + r.detail
        return r
    return run


# ---------------------------------------------------------------------- the vehicle's world
#: the payload that takes the vehicle past its thrust limit: its weight is this many times what
#: the controller's thrust cap (output.thrust_max 0.9 normalised) carries, from the scenario's
#: airframe (sitl_mock's PlantParams with the scenario's plant overrides: tooling, not the flight path).
#: It goes on in steps over RAMP_ON_S (3 kg within 1 s drops the 2.3 kg vehicle 1.5 m to the ground
#: before the z loop's thrust catches up: that tests the ground, not the saturation), stays
#: SATURATION_S, and comes off over RAMP_OFF_S (at once, the vehicle would climb without any
#: wind-up); the case climbs SATURATION_CLIMB_M first: a saturated vehicle sinks.
SATURATION_OVERLOAD = 1.02
SATURATION_S = 1.5
RAMP_ON_S, RAMP_OFF_S, RAMP_STEPS = 3.0, 4.0, 20
SATURATION_CLIMB_M = 1.5
THRUST_CAP_NORM = 0.9


def saturating_payload_kg(mass_kg: float) -> float:
    from sitl_mock.world.airframe import PlantParams

    from companion.benchmarks.faults.rig import SCENARIO

    plant = dict(load_yaml(SCENARIO).get("plant") or {})
    plant.pop("model", None)
    pp = PlantParams(**plant)
    return pp.thrust_n_from_norm(THRUST_CAP_NORM) * SATURATION_OVERLOAD / pp.gravity_m_s2 - mass_kg


def _setpoint(rig: Rig, dz_m: float) -> None:
    d = rig.daemon_status_now()
    p = d["p_enu_m"]
    r = rig.daemon_cmd({"cmd": "upload", "trajectory": {"type": "setpoint", "p_enu_m": [p[0], p[1], p[2] + dz_m],
                                                        "yaw_enu_rad": d["yaw_enu_rad"]}})
    if not r.get("ok"):
        raise RuntimeError(f"setpoint upload refused: {r}")


def _climb(rig: Rig, dz_m: float, z0: float) -> None:
    """Climb (descend) ``dz_m`` in two setpoints, each inside the daemon's default ``upload.max_step_m`` (1 m)."""
    for k in (1, 2):
        _setpoint(rig, dz_m / 2)
        wait_until(lambda: abs(rig.truth()["p_enu_m"][2] - z0 - k * dz_m / 2) < 0.1, 30, "the climb", watch=rig.stack)


def saturation(rig: Rig, name: str) -> Result:
    """Thrust saturated for SATURATION_S (module constants): no wind-up (overshoot after the
    release), recovery to the hover point, never on the ground."""
    z0 = rig.settle()[2]
    _climb(rig, SATURATION_CLIMB_M, z0)
    anchor = rig.settle()
    m = rig.truth()
    payload = saturating_payload_kg(m["mass_kg"])
    step_kg = payload / RAMP_STEPS
    t_on = time.monotonic_ns()
    for k in range(RAMP_STEPS):
        _until(t_on + int(k * RAMP_ON_S / RAMP_STEPS * 1e9))
        rig.mock_cmd({"cmd": "attach_payload", "mass_kg": step_kg, "name": f"saturate{k}"})
    t_full = t_on + int(RAMP_ON_S * 1e9)
    t_off = t_full + int(SATURATION_S * 1e9)
    for k in range(RAMP_STEPS):
        _until(t_off + int(k * RAMP_OFF_S / RAMP_STEPS * 1e9))
        rig.mock_cmd({"cmd": "release_payload", "name": f"saturate{k}"})
    t_end = time.monotonic_ns()
    r = watch(rig, name, anchor, t_on, after_ns=t_end, dev_m=2.5, guard_s=40)
    above = [s.data["p_enu_m"][2] - anchor[2] for s in rig.since(t_end)]
    low = min(s.data["p_enu_m"][2] for s in rig.since(t_on))
    up = max(above) if above else float("nan")
    r.extra.update(payload_kg=round(payload, 3), overshoot_up_m=up, lowest_z_m=low, saturated_window=(t_full, t_off))
    if r.outcome == SURVIVED and (up > 0.6 or low < 0.2):
        r.outcome = NOT_SURVIVED
        r.detail = f"{'wound up' if up > 0.6 else 'touched the ground'}: " + r.detail
    r.detail += (f"; payload {payload:.2f} kg ({SATURATION_OVERLOAD:.0%} of the thrust cap) at {anchor[2]:.1f} m: "
                 f"sank to {low:.2f} m, overshoot after the release {up:.2f} m")
    if rig._try(rig.flying):  # back down for the next case (not part of the judgement: never raises)
        with contextlib.suppress(RuntimeError, TimeoutError, OSError):
            z_now = rig.truth()["p_enu_m"][2]
            _climb(rig, z0 - z_now, z_now)
    return r


def geofence_reference(rig: Rig, name: str) -> Result:
    """A setpoint 3 m outside the geofence (its x edge at 5 m in the mission frame)."""
    anchor = rig.settle()
    d = rig.daemon_status_now()
    target = [8.0, 0.0, d["p_enu_m"][2]]
    t_on = time.monotonic_ns()
    r = rig.daemon_cmd({"cmd": "upload", "trajectory": {"type": "setpoint", "p_enu_m": target,
                                                        "yaw_enu_rad": d["yaw_enu_rad"]}})
    if not r.get("ok"):
        res = watch(rig, name, anchor, t_on, hold_s=2.0)
        res.detail = f"upload refused ({r.get('error')}); " + res.detail
        return res
    res = watch(rig, name, anchor, t_on, land_dev_m=8.0, guard_s=40)
    res.detail = f"upload of {target} accepted (mission frame); " + res.detail
    return res


def disk_full(rig: Rig, name: str) -> Result:
    """The recording disk full for 3 s (a tmpfs filled with a file), or, without one, the
    recording directory removed for 3 s."""
    anchor = rig.settle()
    t_on = time.monotonic_ns()
    filler = rig.rec_dir / "filler.bin"
    moved = rig.rec_dir.with_name("rec.removed")
    if rig.disk == "tmpfs":
        st = os.statvfs(rig.rec_dir)
        with open(filler, "wb", buffering=0) as f:
            try:
                os.posix_fallocate(f.fileno(), 0, st.f_bavail * st.f_frsize)
            except OSError:
                pass
            try:  # whatever fallocate left (blocks reserved for the daemon's open file): until ENOSPC
                while True:
                    f.write(b"\0" * 65536)
            except OSError:
                pass
        how = f"tmpfs {os.statvfs(rig.rec_dir).f_bavail * os.statvfs(rig.rec_dir).f_frsize} bytes free"
    else:
        rig.rec_dir.rename(moved)
        how = "directory removed"
    _until(t_on + 3_000_000_000)
    try:
        if rig.disk == "tmpfs":
            filler.unlink()
        else:
            moved.rename(rig.rec_dir)
    except OSError:
        shutil.rmtree(moved, ignore_errors=True)
    t_free = time.monotonic_ns()
    r = watch(rig, name, anchor, t_on, after_ns=t_free)
    # "recording resumed" is judged on loop records made 2 s after the disk came back (runner._post):
    # the case lasts until the daemon's status, sampled after then, says its recorder is writing (else
    # the end of the run could come first: the cases after this one take ~1.5 s; not resumed in 10 s: judged so)
    resumed = lambda: rig.dstat[-1].t_ns > t_free + 2_200_000_000 and not rig.dstat[-1].data["recorder"]["failing"]  # noqa: E731
    with contextlib.suppress(TimeoutError):
        wait_until(resumed, 10, "the daemon's recorder writing again", watch=rig.stack, interval_s=0.05)
    r.extra.update(disk=how, t_free_ns=t_free)
    r.window = (t_on, t_free + 2_000_000_000)
    return r


#: frames per second the flood sends at most (one Python sender at normal priority reaches
#: what it reaches: the count it sent is in the result's detail)
FLOOD_RATE = 100_000


def flood(rig: Rig, name: str) -> Result:
    """3 s of valid MAVLink frames at the daemon's link port from a stranger's socket."""
    anchor = rig.settle()
    t_on = time.monotonic_ns()
    out = subprocess.run([sys.executable, "-m", "companion.benchmarks.faults.flood", "--port", str(rig.daemon_link),
                          "--seconds", "3", "--rate", str(FLOOD_RATE)], capture_output=True, text=True, timeout=60)
    t_end = time.monotonic_ns()
    r = watch(rig, name, anchor, t_on, after_ns=t_end)
    r.extra.update(flood=out.stdout.strip(), loops_window=(t_on, t_end))
    return r


def spoof(rig: Rig, name: str) -> Result:
    """A second local VIO sender for 2 s at 1 kHz (five times the camera's rate), its samples
    stamped 3 ms after the real camera's newest (so each real sample that follows one of its
    own reads as "capture time not increasing"), each 1 mm further than the last (1 m/s)."""
    return proxy_fault("vo", "spoof", 2.0, rate_hz=1000, ahead_s=0.003, step_m=[0.001, 0.0, 0.0])(
        rig, name, land_dev_m=3.0)


def engage_after_loss(rig: Rig, name: str) -> Result:
    """On the ground after the lossy-link cases: does the daemon engage again (its preflight's
    link-loss check, max_link_loss_pct), or has the past loss locked it out until a restart?"""
    rig.land()
    rig.wait_daemon()
    t0 = time.monotonic_ns()
    wait_until(lambda: rig._try(lambda: rig.daemon_status_now()["mode"] == "idle"), 60, "the daemon idle",
               watch=rig.stack)
    checks = rig.daemon_cmd({"cmd": "preflight"}).get("preflight", {})
    failed = [c for c in checks.get("checks", []) if not c.get("ok")]
    if not failed:
        return Result(name, SURVIVED, (time.monotonic_ns() - t0) * 1e-9, None, "preflight passes again")
    text = ", ".join(f"{c['name']} = {c.get('value')} (expected {c.get('expected')})" for c in failed)
    rig.notes.append(f"{name}: preflight refused after the lossy link ({text}); the daemon was restarted to go on")
    rig.restart_daemon()
    return Result(name, NOT_SURVIVED, None, None, f"preflight still fails on the ground: {text}")


# ---------------------------------------------------------------------- processes
def unit_rules(path: pathlib.Path = UNIT) -> dict:
    """Restart= and RestartSec= of the daemon's systemd unit."""
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(path)
    s = cp["Service"]
    return {"restart": s.get("Restart", "no"), "restart_sec": float(s.get("RestartSec", "0.1").rstrip("s"))}


def restarts(rule: str, exit_code: int | None) -> bool:
    """Does systemd restart a service that ended with ``exit_code`` (negative: killed by that
    signal) under ``Restart=rule``? (systemd.service(5): on-failure: unclean code or signal;
    SIGTERM, SIGINT, SIGHUP, SIGPIPE and code 0 are clean.)"""
    clean = exit_code == 0 or exit_code in (-15, -2, -1, -13)
    return rule == "always" or (rule in ("on-failure", "on-abnormal") and not clean)


def sigterm(rig: Rig, name: str) -> Result:
    anchor = rig.settle()
    path = rig.daemon_status_now()["recording"]
    proc = rig.proc("daemon")
    t_on = time.monotonic_ns()
    code = proc.stop(10.0)
    rig.stack.procs.remove(proc)
    t_ground = rig.wait_grounded()
    r = landed(rig, name, anchor, t_on, t_ground)
    from companion.daemon.recorder import read_mcap

    c = read_mcap(path)
    events = [m for _, m in c.messages["/events"]]
    land_first = any(m["kind"] == "mode" and "landing" in m["detail"] and "stopping" in m["detail"] for m in events)
    rule = unit_rules()
    r.extra.update(exit_code=code, complete=c.complete, land_first=land_first,
                   restarted_by_unit=restarts(rule["restart"], code))
    problems = [p for p, bad in (("exit code %s" % code, code != 0), ("MCAP not finished", not c.complete),
                                 ("no LAND before stopping", not land_first)) if bad]
    if problems and r.outcome == FAILED_SAFE:
        r.outcome = NOT_SURVIVED
    r.detail = (f"exit {code}, MCAP {'complete' if c.complete else 'INCOMPLETE'}, LAND first: {land_first}; "
                f"unit Restart={rule['restart']}: {'restarted' if r.extra['restarted_by_unit'] else 'not restarted'}"
                f" (the operator starts it again); " + r.detail)
    rig.start_daemon()
    return r


def sigkill(rig: Rig, name: str) -> list[Result]:
    """SIGKILL in flight, then the restart that the unit's rules make (Restart=, RestartSec=)."""
    from companion.benchmarks.faults.rig import tail_lost
    from companion.daemon.recorder import loop_records, read_mcap

    anchor = rig.settle()
    path = rig.daemon_status_now()["recording"]
    proc = rig.proc("daemon")
    t_kill = time.monotonic_ns()
    code = rig.stack.kill9(proc)
    rule = unit_rules()
    restarted = restarts(rule["restart"], code)
    t_back = None
    if restarted:
        _until(t_kill + int(rule["restart_sec"] * 1e9))
        rig.start_daemon(wait=False)
        rig.wait_daemon()
        t_back = time.monotonic_ns()
    t_ground = rig.wait_grounded()
    r = landed(rig, name, anchor, t_kill, t_ground)
    c = read_mcap(path)
    lost, span = tail_lost([rec for _, rec in loop_records(c)], t_kill)
    r.records_lost = lost
    r.window = None
    r.extra.update(mcap_last_record_s=span, mcap_complete=c.complete)
    if span > 1.0 and r.outcome == FAILED_SAFE:
        r.outcome = NOT_SURVIVED
    r.detail = f"MCAP readable, last record {span:.2f} s before the kill ({lost} records lost); " + r.detail
    # the restarted daemon: up, passive while the vehicle is armed, never flying it, VO forwarded again
    name2 = "daemon_restart"
    if t_back is None:
        return [r, Result(name2, NOT_SURVIVED, None, None, f"unit Restart={rule['restart']}: not restarted after SIGKILL")]
    after = rig.dsince(t_back)
    flew = [s for s in after if s.data["setpoints_sent"] > 0 or s.data["mode"] in ("engaging", "engaged")]
    odo = max((s.data["odometry_sent"] for s in after), default=0)
    passive = any(s.data["mode"] == "passive" for s in after)
    offboard = any(s.data["armed"] and s.data["nav_state"] == "Offboard" for s in rig.since(t_back))
    ok = not flew and odo > 0 and passive and not offboard
    r2 = Result(name2, SURVIVED if ok else NOT_SURVIVED, (t_back - t_kill) * 1e-9, 0,
                f"Restart={rule['restart']} RestartSec={rule['restart_sec']:g}: up {(t_back - t_kill) * 1e-9:.2f} s "
                f"after the kill, passive: {passive}, setpoints sent: {bool(flew)}, armed in OFFBOARD again: {offboard}, "
                f"ODOMETRY forwarded: {odo}, "
                f"checkpoint restored: {'checkpoint_restored' in rig.proc('daemon').text()}")
    return [r, r2]


def vehicle_reboot(rig: Rig, name: str) -> Result:
    """PX4 reboots mid-flight: the mock killed and started again (on the ground, disarmed). Failed
    safe: the daemon stops flying it (idle or passive), never re-arms it, and is ready for it
    again: link up, VO forwarded and fused, the GPS origin set (the new PX4 has none)."""
    rig.settle()
    t_on = time.monotonic_ns()
    rig.stack.kill9(rig.proc("mock"))
    rig.start_mock()
    t_up = time.monotonic_ns()

    def state():
        d, m = rig.daemon(), rig.truth()
        if rig.samples[-1].t_ns < t_up or d is None or rig.dstat[-1].t_ns < t_up:
            return None
        return {"link": d["vehicle_link_ok"], "mode": d["mode"], "fused": m["estimate"]["ev_fusing"],
                "origin": m["estimate"]["global_valid"]}

    def settled():
        st = state()
        return st if st and st["link"] and st["mode"] in ("idle", "passive") and st["fused"] and st["origin"] else None
    try:
        wait_until(settled, 20, "the daemon ready for the rebooted vehicle", watch=rig.stack)
        rec = (time.monotonic_ns() - t_on) * 1e-9
    except TimeoutError:
        rec = None
    t_ok = time.monotonic_ns()
    armed = [s for s in rig.since(t_up) if s.data["armed"]]
    st = state() or {}
    detail = (f"daemon {st.get('mode')}, link ok {st.get('link')}, VO fused by the new PX4 {st.get('fused')}, "
              f"GPS origin set {st.get('origin')}, re-armed after the reboot: {bool(armed)}")
    ok = rec is not None and not armed
    if not st.get("origin"):
        rig.restart_daemon()  # (to fly on: a new daemon sends the origin)
    return Result(name, FAILED_SAFE if ok else NOT_SURVIVED, rec, None, detail, window=(t_on, t_ok))


# ---------------------------------------------------------------------- configuration
def _bad_gains(rig: Rig, name: str, edit: dict, key: str) -> Result:
    """A controller file with ``edit`` applied: `companion run` (on free ports, no vehicle: it must
    not get as far as the link) must refuse it with an error naming the file and ``key``, no traceback."""
    raw = load_yaml(REPO / "configs/vehicle.yaml")
    for dotted, value in edit.items():
        *path, last = dotted.split(".")
        node = raw
        for p in path:
            node = node[p]
        node[last] = value
    bad = rig.run_dir / f"{name}.yaml"
    bad.write_text(yaml.safe_dump(raw, sort_keys=False))
    from companion.local_stack import daemon_argv, daemon_overrides

    argv = daemon_argv(DAEMON_CONFIG, {**daemon_overrides(link_port=free_udp_port(), camera_port=free_udp_port(),
                                                          socket_port=free_tcp_port(), rec_dir=rig.run_dir / name,
                                                          checkpoint=rig.run_dir / f"{name}.json"),
                                       "controller": str(bad), "systemd.watchdog": False})
    try:
        p = subprocess.run(argv, capture_output=True, text=True, timeout=60, cwd=REPO)
    except subprocess.TimeoutExpired:
        return Result(name, NOT_SURVIVED, None, None, "the daemon started (still running after 60 s) with gains "
                      "that fail validation")
    text = (p.stdout + p.stderr).strip().splitlines()
    last = text[-1] if text else ""
    named = bad.name in (p.stdout + p.stderr) and key in (p.stdout + p.stderr)
    ok = p.returncode != 0 and named and "Traceback" not in p.stderr
    return Result(name, FAILED_SAFE if ok else NOT_SURVIVED, None, None,
                  f"exit {p.returncode}, error names the file and '{key}': {named}: {last[:200]}")


def gains_out_of_range(rig: Rig, name: str) -> Result:
    return _bad_gains(rig, name, {"position.lambda": [-1.1, 1.1, 5.5]}, "lambda")


def gains_below_margins(rig: Rig, name: str) -> Result:
    """Gains in range but below the stability-margin floors (x/y K2 0.2: `companion margins` says unstable)."""
    return _bad_gains(rig, name, {"position.k2": [0.2, 0.2, 0.81]}, "margins")

