"""The companion daemon: wiring, modes, failsafes, control socket, systemd notify.

One asyncio loop, one clock (``clock_ns``, CLOCK_MONOTONIC by default). Tasks:

- the VO source (UDP datagrams, ODOMETRY from compid 197, or replay) -> gate -> estimate, and
  ODOMETRY forwarded to PX4 (decimated) from boot;
- the link (pymavlink, read by ``add_reader``): heartbeat, TIMESYNC, origin, telemetry;
- the fixed-rate control loop (`companion.daemon.loop`): one `_step` per period, one /loop record per
  step, the command through the latest-value slot to the sender;
- the control socket (JSON lines, docs/daemon.md) and the adaptation checkpoint.

Modes (``Daemon.mode``): ``idle`` (not controlling), ``passive`` (found the vehicle armed at
start: never takes over until told), ``shadow`` (computes and records, sends nothing),
``engaging`` (streams setpoints, requests OFFBOARD, arms for a take-off), ``engaged``
(flying), ``taken_over`` (the pilot left OFFBOARD: bumpless setpoints keep streaming, adaptation
frozen, re-engage only on request), ``landing`` (LAND commanded, nothing streamed).

Failsafes (each an /events record, configured in ``failsafe:``) are listed in docs/daemon.md.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import pathlib
import signal
import socket
import sys
import time
from collections import deque
from dataclasses import replace
from typing import Any, Callable

import numpy as np

from companion.daemon import preflight as pf
from companion.control.cascade import PositionCascade, Reference
from companion.control.neural_fxsmc import NeuralFxSMCState
from companion.daemon.config import DaemonConfig
from companion.daemon.estimate import Estimate
from companion.frames import ned_to_enu, q_ned_frd_from_q_enu_flu
from companion.daemon.link import Link
from companion.daemon.loop import CommandSlot, FixedRateScheduler, control_step
from companion.daemon.recorder import Recorder
from companion.daemon.vo_intake import VoIntake, yaw_enu_of_q_ned_frd
from companion.daemon.vo_sources import (
    CameraMount,
    GateLimits,
    UdpVoSource,
    VoGate,
    VoPose,
    odometry_problem,
    replay_source,
)

TELEMETRY_TYPES = {
    "HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ESTIMATOR_STATUS", "STATUSTEXT", "COMMAND_ACK",
    "SYS_STATUS", "EXTENDED_SYS_STATE", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET", "GPS_GLOBAL_ORIGIN",
}
CONTROLLING = ("engaging", "engaged", "taken_over")
#: Streams of PX4's onboard link the daemon does not use, switched off so that parsing them costs
#: no CPU and a serial link keeps its bandwidth (HIGHRES_IMU, ATTITUDE, VFR_HUD, PX4's ODOMETRY).
UNUSED_STREAMS = (105, 30, 74, 331)
#: How long `engaging` may wait for OFFBOARD and arming after the initial stream.
ENGAGE_TIMEOUT_S = 10.0
#: The GIL hand-over interval while the recorder thread encodes (Python's default 5 ms would
#: let one JSON/zstd burst of the writer thread delay a 4 ms period by a whole interval).
SWITCH_INTERVAL_S = 0.0005


def sd_notify(state: str) -> bool:
    """Send ``state`` to systemd's NOTIFY_SOCKET (a datagram; '@' = abstract namespace). No dependency."""
    addr = os.environ.get("NOTIFY_SOCKET")
    if not addr:
        return False
    if addr.startswith("@"):
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.connect(addr)
            s.sendall(state.encode())
        return True
    except OSError:
        return False


class TakeoffRamp:
    """Reference from ``p0`` straight up by ``altitude_m`` in ``ramp_s`` seconds (constant speed), then held."""

    def __init__(self, p0_enu_m: np.ndarray, yaw_enu_rad: float, altitude_m: float, ramp_s: float) -> None:
        self.p0, self.yaw, self.alt, self.ramp_s = np.asarray(p0_enu_m, float), yaw_enu_rad, altitude_m, ramp_s

    def reference(self, t_s: float) -> Reference:
        f = min(max(t_s / self.ramp_s, 0.0), 1.0)
        vz = self.alt / self.ramp_s if 0.0 <= t_s < self.ramp_s else 0.0
        return Reference(self.p0 + np.array([0.0, 0.0, self.alt * f]), np.array([0.0, 0.0, vz]), np.zeros(3), self.yaw)


class Mission:
    """An uploaded trajectory (``companion.trajectory.from_spec``) with the spec it came from."""

    def __init__(self, spec: dict, start_enu_m: np.ndarray) -> None:
        from companion import trajectory

        self.spec = spec
        self.traj = trajectory.from_spec(spec, tuple(float(x) for x in start_enu_m), where="upload.trajectory")

    def reference(self, t_s: float) -> Reference:
        return self.traj.reference(t_s)


class Daemon:
    def __init__(self, cfg: DaemonConfig, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.cfg = cfg
        self.clock_ns = clock_ns
        self.cascade = PositionCascade(cfg.controller)
        self.estimate = Estimate()
        self.gate = VoGate(GateLimits(cfg.vo.max_jump_m, cfg.vo.max_speed_m_s))
        self.mount = CameraMount.from_rpy_deg(cfg.vo.mount_rpy_deg, cfg.vo.mount_t_m)
        self.recorder = Recorder(cfg.recorder_dir, cfg.as_metadata(), prefix="companion",
                                 rotate_bytes=cfg.recorder_rotate_bytes, flush_interval_s=cfg.recorder_flush_interval_s,
                                 queue_size=cfg.recorder_queue, clock_ns=clock_ns)
        self.link: Link | None = None
        self.scheduler = FixedRateScheduler(cfg.rate_hz, self._guarded_step, clock_ns, spin_s=cfg.spin_s)
        self.step_errors = 0
        self.heartbeat_ok = True
        self.slot = CommandSlot(clock_ns, max_age_ns=int(2e9 / cfg.rate_hz))
        self.mode = "shadow" if cfg.shadow else "idle"
        self.failsafe = "none"
        self.ref_source: Any = None  # object with reference(t_s)
        self.ref_t0_ns = 0
        self.pending_mission: dict | None = None
        self.takeoff: dict | None = None
        self.mode_t0_ns = clock_ns()
        self.last_request_ns = 0
        self.land_seen = False  # PX4 has reported AUTO.LAND since the last LAND request
        self.vo_times: deque = deque(maxlen=400)
        self.vo_rejects = 0
        self.vo_stale_since_ns: int | None = None
        self.vo = VoIntake(cfg.vo, cfg.link.target_sysid)  # sender, clock mapping, yaw alignment
        self.vo_stale_samples = 0  # samples whose mapped capture time was older than vo_stale_s
        self.vo_last_forwarded: VoPose | None = None
        self.ready_sent = False
        self.stop_event = asyncio.Event()
        self.watchdog_every = 0
        self.last_checkpoint_ns = 0
        self.preflight_checks: list[pf.Check] = []
        self.margin_checks = pf.margin_checks(cfg)  # the config's margins against its floors: fixed for a run
        self.px4_setpoint: tuple[int, np.ndarray] | None = None
        self.eps_initialised = False
        self._closers: list[Callable] = []
        self._last_ref = None

    # ------------------------------------------------------------------ events and records
    def event(self, kind: str, detail: str = "") -> None:
        self.recorder.event(kind, detail, seq=self.scheduler.stats.loops, mode=self.mode)
        try:  # best effort: a broken stderr (journald restarted) must not raise into the control loop
            print(f"companion: {kind}: {detail}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass

    def set_mode(self, mode: str, why: str) -> None:
        if mode != self.mode:
            self.event("mode", f"{self.mode} -> {mode}: {why}")
            self.mode = mode
            self.mode_t0_ns = self.clock_ns()

    # ------------------------------------------------------------------ VO
    def on_pose(self, pose: VoPose) -> None:
        # a capture time ahead of our clock would read as age 0 until the clock caught up (the stale
        # failsafe blind) and, once accepted, make the gate reject every later, true pose
        now_us = self.clock_ns() // 1000
        age_s = (now_us - pose.capture_time_us) * 1e-6
        if pose.capture_time_us > now_us + int(self.cfg.failsafe.vo_stale_s * 1e6):
            accepted, reason = False, "capture time in the future"
        elif age_s > self.cfg.failsafe.vo_stale_s:  # judged by the (mapped) capture time, not the arrival
            self.vo_stale_samples += 1
            accepted, reason = False, f"stale: captured {age_s:.3f} s ago (> vo_stale_s {self.cfg.failsafe.vo_stale_s:g})"
        else:
            accepted, reason = self.gate.check(pose)
        rec = pose.record(accepted, reason)
        rec["clock"] = self.vo.clock.stats(now_us)
        self.recorder.offer("/vo", rec)
        if not accepted:
            self.vo_rejects += 1
            return
        self.vo_times.append(pose.capture_time_us)
        if reason == "reset":
            self.event("vo_reset", f"reset_counter {pose.reset_counter}: estimate re-based, reset forwarded")
        self.estimate.update(pose, reason == "reset")
        self.vo_last_forwarded = pose
        if self.link is not None:
            self.link.forward_odometry(pose, pose.pose_var_m2, force=reason == "reset")

    def on_datagram(self, pose: VoPose) -> None:
        """A camera datagram's pose: its capture time mapped (``vo.udp.clock``), heading aligned if configured."""
        pose, ev = self.vo.datagram(pose, self.clock_ns() // 1000)
        if ev:
            self.event("vo_clock", f"camera: {ev}")
        self._aligned_pose(pose)

    def _aligned_pose(self, pose: VoPose) -> None:
        q = self.link.vehicle.q_ned_frd if self.link is not None else (math.nan,) * 4
        fresh = self.link is not None and self.link.now_s() - self.link.vehicle.attitude_t_s < 1.0
        aligned, text = self.vo.align(pose, yaw_enu_of_q_ned_frd(q) if fresh else math.nan)
        if aligned is None:
            self.vo_rejects += 1
            self.recorder.offer("/vo", pose.record(False, text))
            return
        if text:
            self.event("vo_yaw_aligned", text)
        self.on_pose(aligned)

    def on_vo_error(self, text: str, source: str = "udp") -> None:
        self.vo_rejects += 1
        self.recorder.offer("/vo", {"accepted": False, "reason": text, "source": source})

    def vo_rate_hz(self) -> float:
        if len(self.vo_times) < 2:
            return 0.0
        now_us = self.clock_ns() // 1000
        recent = [t for t in self.vo_times if now_us - t < 1_000_000]
        return float(len(recent))

    # ------------------------------------------------------------------ MAVLink in
    def on_message(self, msg) -> None:
        t = msg.get_type()
        if t == "ODOMETRY" and self.cfg.vo.source == "mavlink":
            if self.vo.is_vio(msg):
                problem = odometry_problem(msg)
                if problem:  # a frame this does not read: counted, recorded with the reason
                    self.on_vo_error(problem, source="mavlink")
                    return
                pose, ev = self.vo.odometry(msg, self.mount, self.clock_ns() // 1000)
                if ev:
                    self.event("vo_clock", f"VIO {self.vo.sysid}/{self.vo.compid}: {ev}")
                self._aligned_pose(pose)
                return
            if self.vo.foreign_odometry(msg):  # counted, ignored; one event per sender
                self.event("vo_foreign", f"ODOMETRY from {msg.get_srcSystem()}/{msg.get_srcComponent()} ignored "
                                         f"(VO sender is {self.vo.sysid}/{self.vo.compid}: vo.mavlink.sysid/compid)")
        if t == "TIMESYNC" and self.cfg.vo.source == "mavlink" and self.vo.is_vio(msg):
            self.vo.timesync_answer(msg, self.clock_ns() // 1000)
        if t == "POSITION_TARGET_LOCAL_NED":
            self.px4_setpoint = (self.clock_ns(), ned_to_enu(np.array([msg.x, msg.y, msg.z], float)))
        if t in TELEMETRY_TYPES:
            d = msg.to_dict()
            d["src"] = [msg.get_srcSystem(), msg.get_srcComponent()]
            self.recorder.offer("/telemetry", d)
            if t == "STATUSTEXT":
                print(f"companion: vehicle says: {msg.text}", file=sys.stderr, flush=True)

    # ------------------------------------------------------------------ preflight
    async def read_params(self) -> dict[str, float]:
        out = {}
        for name in (*self.cfg.preflight.params, "MPC_THR_HOVER"):
            try:
                out[name] = await self.link.read_param(name)
            except TimeoutError:
                pass
        return out

    def preflight_inputs(self) -> pf.PreflightInputs:
        q = self.link.vehicle.q_ned_frd
        pose = self.estimate.last_pose
        vo_yaw = pf.yaw_ned_of(q_ned_frd_from_q_enu_flu(pose.q_enu_flu)) if pose is not None else math.nan
        lq = self.link.link_quality()
        return pf.PreflightInputs(dict(self.link.params), lq["rx_hz"], lq["loss_pct"], self.vo_rate_hz(), vo_yaw,
                                  pf.yaw_ned_of(q), vo_clock=self.vo.stats(self.clock_ns() // 1000))

    async def run_preflight(self) -> list[pf.Check]:
        missing = [n for n in self.cfg.preflight.params if n not in self.link.params]
        if missing:
            await self.read_params()
        self.preflight_checks = pf.evaluate(self.preflight_inputs(), self.cfg.preflight) + self.margin_checks
        return self.preflight_checks

    # ------------------------------------------------------------------ commands (socket)
    async def cmd_engage(self, req: dict) -> dict:
        if self.mode in ("engaging", "engaged"):
            return {"ok": True, "detail": f"already {self.mode}"}
        if self.mode == "landing":
            return {"ok": False, "error": "landing: wait until the vehicle has landed and disarmed"}
        if not self.vehicle_link_ok():
            return {"ok": False, "error": f"no vehicle HEARTBEAT in the last {self.cfg.failsafe.heartbeat_timeout_s:g} s "
                                          "(failsafe.heartbeat_timeout_s)"}
        est = self.estimate.state(self.clock_ns() // 1000)
        if not est.valid or est.age_s > self.cfg.failsafe.vo_stale_s:
            return {"ok": False, "error": f"no fresh VO (age {est.age_s:.2f} s)"}
        if not self.link.vehicle.armed:  # on the ground: take PX4's heading again (LOCAL_FRD sources)
            text = self.vo.realign(self.vo_last_forwarded, yaw_enu_of_q_ned_frd(self.link.vehicle.q_ned_frd))
            if text:
                self.event("vo_yaw_aligned", text)
                resets = self.estimate.resets
                for _ in range(20):  # the next pose comes re-based (a VO reset); hold from there
                    await asyncio.sleep(0.05)
                    if self.estimate.resets != resets:
                        break
                est = self.estimate.state(self.clock_ns() // 1000)
        checks = await self.run_preflight()
        failed = [c.name for c in checks if not c.ok]
        if failed and not (self.cfg.preflight.override or req.get("override_preflight") is True):
            self.event("engage_refused", "preflight failed: " + ", ".join(failed))
            return {"ok": False, "error": "preflight failed: " + ", ".join(failed), "preflight": pf.as_json(checks)}
        if failed:
            self.event("preflight_overridden", ", ".join(failed))
        if not self.eps_initialised:
            if "MPC_THR_HOVER" not in self.link.params:
                try:
                    await self.link.read_param("MPC_THR_HOVER")
                except TimeoutError:
                    pass
            self.init_eps_hat()
        takeoff = req.get("takeoff")
        if not self.link.vehicle.armed:
            takeoff = dict(takeoff or {})
            alt = float(takeoff.get("altitude_m", self.cfg.takeoff_alt_m))
            ramp = float(takeoff.get("ramp_s", 4.0))
            if not (0.3 <= alt <= 20.0 and 0.5 <= ramp <= 60.0):
                return {"ok": False, "error": f"takeoff altitude_m {alt} (allowed 0.3..20) or ramp_s {ramp} (0.5..60)"}
            self.takeoff = {"altitude_m": alt, "ramp_s": ramp}
        else:
            self.takeoff = None
        self.hold_here(est)
        self.set_mode("engaging", "requested" + (" (take-off)" if self.takeoff else " (in the air)"))
        return {"ok": True}

    def init_eps_hat(self) -> None:
        """Start eps_hat[z] at minus PX4's hover thrust (MPC_THR_HOVER), unless a checkpoint was restored."""
        hover = self.link.params.get("MPC_THR_HOVER")
        self.eps_initialised = True
        if hover is None or not 0.05 <= hover <= 0.9:
            return
        s = self.cascade.snapshot()
        eps = np.array(s.eps_hat)
        eps[2] = -hover
        self.cascade.restore(NeuralFxSMCState(s.w_hat, eps, s.centres))
        self.recorder.snapshot_requested.set()  # the state changed outside the loop: a replay needs it
        self.event("eps_hat_init", f"eps_hat[z] = -MPC_THR_HOVER = {-hover:.3f}")

    def hold_here(self, est) -> None:
        self.ref_source = TakeoffRamp(est.p_enu_m, est.yaw_enu_rad, 0.0, 1.0)
        self.ref_t0_ns = self.clock_ns()

    def cmd_upload(self, req: dict) -> dict:
        spec = req.get("trajectory")
        if not isinstance(spec, dict):
            return {"ok": False, "error": "upload: 'trajectory' must be a trajectory spec object"}
        try:
            src = Mission(spec, self.estimate.state(self.clock_ns() // 1000).p_enu_m)
            r = src.reference(0.0)
            if not np.all(np.isfinite(r.p_enu_m)):
                raise ValueError("reference at t=0 is not finite")
        except Exception as exc:
            return {"ok": False, "error": f"upload: {exc}"}
        if self.mode == "engaged" and self.takeoff is None:
            self.ref_source, self.ref_t0_ns = src, self.clock_ns()
            self.event("mission_start", json.dumps(spec))
            return {"ok": True, "started": True}
        self.pending_mission = spec
        self.event("mission_pending", json.dumps(spec))
        return {"ok": True, "started": False}

    def cmd_land(self, why: str) -> dict:
        if not self.link.vehicle.armed:
            if self.mode in CONTROLLING:  # an engage (take-off) not armed yet: it must not go on to arm
                self.pending_mission = None
                self.set_mode("idle", f"{why} before the vehicle armed")
            return {"ok": True, "detail": "vehicle disarmed: nothing to land"}
        self.command_land(why)
        return {"ok": True}

    def command_land(self, why: str) -> None:
        self.link.request_land()
        self.last_request_ns = self.clock_ns()
        self.land_seen = False
        self.pending_mission = None
        self.set_mode("landing", why)

    def status(self) -> dict:
        est = self.estimate.state(self.clock_ns() // 1000)
        v = self.link.vehicle if self.link else None
        st = self.scheduler.stats
        ref = self._last_ref
        return {
            "mode": self.mode,
            "failsafe": self.failsafe,
            "vehicle_mode": v.mode if v else "UNKNOWN",
            "armed": bool(v and v.armed),
            "in_offboard": bool(v and v.in_offboard),
            "vo_ok": bool(est.valid and est.age_s <= self.cfg.failsafe.vo_stale_s),
            "vo_age_s": est.age_s if math.isfinite(est.age_s) else None,
            "vo_rate_hz": self.vo_rate_hz(),
            "vo_resets": est.resets,
            "vo_rejected": self.vo_rejects,
            "vo_stale_samples": self.vo_stale_samples,
            "vo_clock": self.vo.stats(self.clock_ns() // 1000),
            "step_errors": self.step_errors,
            "vehicle_link_ok": self.vehicle_link_ok(),
            "p_enu_m": est.p_enu_m.tolist(),
            "v_enu_m_s": est.v_enu_m_s.tolist(),
            "yaw_enu_rad": est.yaw_enu_rad,
            "ref_p_enu_m": None if ref is None else ref.p_enu_m.tolist(),
            "error_m": None if ref is None else float(np.linalg.norm(est.p_enu_m - ref.p_enu_m)),
            "eps_hat": self.cascade.snapshot().eps_hat.tolist(),
            "mission": {"active": isinstance(self.ref_source, Mission),
                        "t_s": (self.clock_ns() - self.ref_t0_ns) * 1e-9, "pending": self.pending_mission is not None},
            "takeoff": self.takeoff,
            "loops": st.loops,
            "overruns": st.overruns,
            "missed_deadlines": st.missed_deadlines,
            "record_drops": self.recorder.drops,
            "setpoints_sent": self.link.stats.setpoints_sent if self.link else 0,
            "odometry_sent": self.link.stats.odometry_sent if self.link else 0,
            "link_errors": self.link.stats.handler_errors if self.link else 0,
            "recording": self.recorder.current_path,
        }

    async def handle_request(self, req: dict) -> dict:
        cmd = req.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": self.status()}
        if cmd == "engage":
            return await self.cmd_engage(req)
        if cmd == "upload":
            return self.cmd_upload(req)
        if cmd == "hold":
            if self.mode != "engaged":
                return {"ok": False, "error": f"hold: not engaged (mode {self.mode})"}
            self.hold_here(self.estimate.state(self.clock_ns() // 1000))
            self.event("hold", "requested")
            return {"ok": True}
        if cmd in ("abort", "land"):
            return self.cmd_land(f"{cmd} requested")
        if cmd == "shadow":
            on = req.get("on", True) is True
            if self.mode in CONTROLLING or self.mode == "landing":
                return {"ok": False, "error": f"shadow: not while {self.mode}"}
            self.set_mode("shadow" if on else "idle", "requested")
            return {"ok": True}
        if cmd == "preflight":
            return {"ok": True, "preflight": pf.as_json(await self.run_preflight())}
        return {"ok": False, "error": f"unknown cmd {cmd!r}; known: status, upload, engage, hold, abort, land, shadow, preflight"}

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                try:
                    req = json.loads(line)
                    if not isinstance(req, dict):
                        raise ValueError("a request is a JSON object")
                    resp = await self.handle_request(req)
                except (ValueError, TypeError) as exc:
                    req, resp = {}, {"ok": False, "error": f"bad request: {exc}"}
                if "id" in req:
                    resp["id"] = req["id"]
                writer.write((json.dumps(resp, default=float) + "\n").encode())
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    # ------------------------------------------------------------------ the loop
    def reference(self, now_ns: int, est) -> Reference:
        if self.mode == "shadow":  # (before the ref_source test: shadow never has one of its own)
            sp = self.px4_setpoint
            # PX4 sends NaN position setpoints while a pilot moves the sticks (velocity control)
            if sp is not None and now_ns - sp[0] < 5e8 and np.all(np.isfinite(sp[1])):
                return Reference.hold(self.estimate.mission_from_vo(sp[1]), est.yaw_enu_rad)
            return Reference.hold(est.p_enu_m, est.yaw_enu_rad)
        if self.mode == "taken_over" or self.ref_source is None:
            return Reference.hold(est.p_enu_m, est.yaw_enu_rad)
        return self.ref_source.reference((now_ns - self.ref_t0_ns) * 1e-9)

    def _failsafes(self, est, now_ns: int) -> bool:
        """Returns True when the loop must not send this period. Switches to landing when due."""
        fs = self.cfg.failsafe
        if est.age_s > fs.vo_stale_s:
            if self.vo_stale_since_ns is None:
                self.vo_stale_since_ns = now_ns
                self.failsafe = "vo_stale"
                self.event("failsafe_vo_stale", f"VO age {est.age_s:.2f} s > {fs.vo_stale_s} s: holding last estimate "
                                                f"for {fs.vo_grace_s} s")
            if (now_ns - self.vo_stale_since_ns) * 1e-9 > fs.vo_grace_s and fs.vo_action == "land":
                self.command_land(f"VO stale beyond the {fs.vo_grace_s} s grace (age {est.age_s:.2f} s)")
                return True
        elif self.vo_stale_since_ns is not None:
            self.vo_stale_since_ns = None
            self.failsafe = "none"
            self.event("vo_recovered", f"VO age {est.age_s:.3f} s")
        if fs.geofence_min_m is not None:
            p = est.p_enu_m
            if np.any(p < np.array(fs.geofence_min_m)) or np.any(p > np.array(fs.geofence_max_m)):
                if self.failsafe != "geofence":  # one event per excursion
                    self.failsafe = "geofence"
                    self.event("failsafe_geofence", f"p_enu_m {np.round(p, 2).tolist()} outside "
                                                    f"{list(fs.geofence_min_m)}..{list(fs.geofence_max_m)}")
                if fs.geofence_action == "land":
                    self.command_land("geofence")
                    return True
            elif self.failsafe == "geofence":
                self.failsafe = "none"
                self.event("geofence_inside", f"p_enu_m {np.round(p, 2).tolist()}")
        return False

    def _transitions(self, now_ns: int, est) -> None:
        v = self.link.vehicle
        in_mode_s = (now_ns - self.mode_t0_ns) * 1e-9
        since_req_s = (now_ns - self.last_request_ns) * 1e-9
        if self.mode == "engaging":
            if in_mode_s > self.cfg.engage_stream_s + ENGAGE_TIMEOUT_S:
                self.set_mode("idle" if not v.armed else "taken_over",
                              f"engage failed: vehicle still {v.mode}, {'armed' if v.armed else 'disarmed'} after "
                              f"{in_mode_s:.0f} s (its STATUSTEXT says why)")
            elif not v.in_offboard:
                if in_mode_s >= self.cfg.engage_stream_s and since_req_s > 0.5:
                    self.link.request_offboard()  # streaming has run for engage_stream_s, as PX4 requires
                    self.last_request_ns = now_ns
            elif not v.armed:
                if since_req_s > 1.0:
                    self.link.arm(True)
                    self.last_request_ns = now_ns
            else:
                if self.takeoff is not None:
                    self.ref_source = TakeoffRamp(est.p_enu_m, est.yaw_enu_rad, self.takeoff["altitude_m"],
                                                  self.takeoff["ramp_s"])
                    self.ref_t0_ns = now_ns
                self.set_mode("engaged", f"vehicle in {v.mode}, armed")
        elif self.mode == "engaged":
            if not v.armed:
                self.set_mode("idle", "vehicle disarmed")
            elif not v.in_offboard:
                self.set_mode("taken_over", f"vehicle left OFFBOARD for {v.mode}: bumpless setpoints, adaptation frozen")
            elif self.takeoff is not None:
                t = (now_ns - self.ref_t0_ns) * 1e-9
                if t >= self.takeoff["ramp_s"]:
                    self.event("takeoff_done", f"at {est.p_enu_m[2]:.2f} m")
                    self.takeoff = None
            elif self.pending_mission is not None:
                spec, self.pending_mission = self.pending_mission, None
                self.ref_source, self.ref_t0_ns = Mission(spec, est.p_enu_m), now_ns
                self.event("mission_start", json.dumps(spec))
        elif self.mode in ("taken_over", "passive"):
            if not v.armed:
                self.set_mode("idle", "vehicle disarmed")
        elif self.mode == "landing":
            if not v.armed:
                self.failsafe = "none"
                self.set_mode("idle", "landed and disarmed")
            elif v.mode == "AUTO.LAND":
                self.land_seen = True
            elif not self.land_seen and since_req_s > 1.0:  # once PX4 has landed-moded, a new mode is the pilot's
                self.link.request_land()
                self.last_request_ns = now_ns

    def vehicle_link_ok(self) -> bool:
        """The vehicle's HEARTBEAT arrived within ``failsafe.heartbeat_timeout_s``."""
        return self.link is not None and self.link.vehicle.heartbeat_fresh(
            self.link.now_s(), self.cfg.failsafe.heartbeat_timeout_s)

    def _guarded_step(self, seq: int, deadline_ns: int, period_s: float) -> None:
        """One loop, never raising into the scheduler: an exception in a step (a bug, an OS error)
        must not end the control loop mid-flight with nobody landing the vehicle. The step's
        setpoint is not sent (PX4 keeps the previous one until COM_OF_LOSS_T), the error is recorded
        as a ``loop_exception`` event, and a daemon that was flying the vehicle commands LAND."""
        try:
            self._step(seq, deadline_ns, period_s)
        except Exception as exc:  # noqa: BLE001 - the loop must survive anything a step raises
            self.step_errors += 1
            try:
                self.event("loop_exception", f"seq {seq}: {type(exc).__name__}: {exc}")
                flown = self.mode in ("engaging", "engaged") or (
                    self.mode == "taken_over" and self.link is not None and self.link.vehicle.in_offboard)
                if flown:
                    self.command_land(f"exception in the control loop: {type(exc).__name__}")
            except Exception:  # noqa: BLE001 - recording or the LAND request failed too; keep looping
                pass

    def _step(self, seq: int, deadline_ns: int, period_s: float) -> None:
        t_start = self.clock_ns()
        now_us = t_start // 1000
        est = self.estimate.state(now_us)
        if self.recorder.snapshot_requested.is_set():
            self.recorder.offer_snapshot(seq - 1, self.cascade.snapshot().to_dict(), t_start)
        if self.link.vehicle.heartbeat_t_s > -math.inf:
            self._transitions(t_start, est)
            link_ok = self.vehicle_link_ok()
            if link_ok != self.heartbeat_ok:  # the vehicle state is frozen while no HEARTBEAT arrives
                self.heartbeat_ok = link_ok
                self.event("vehicle_heartbeat_back" if link_ok else "vehicle_heartbeat_lost",
                           f"no HEARTBEAT for more than {self.cfg.failsafe.heartbeat_timeout_s:g} s" if not link_ok else "")
        controlling = self.mode in CONTROLLING
        # the pilot flies in taken_over: PX4's own failsafes apply, the daemon only streams; but if the
        # pilot switches back to OFFBOARD, PX4 flies that stream, so the daemon's failsafes apply again
        flown = self.mode in ("engaging", "engaged") or (self.mode == "taken_over" and self.link.vehicle.in_offboard)
        blocked = flown and self._failsafes(est, t_start)
        compute = est.valid and (controlling or self.mode == "shadow") and not blocked
        rec: dict[str, Any] = {
            "seq": seq, "t_mono_ns": t_start, "deadline_ns": deadline_ns, "period_s": period_s,
            "mode": self.mode, "vehicle_mode": self.link.vehicle.mode, "failsafe": self.failsafe,
            "vo_age_s": est.age_s if math.isfinite(est.age_s) else None,
            "p_enu_m": est.p_enu_m, "v_enu_m_s": est.v_enu_m_s, "yaw_enu_rad": est.yaw_enu_rad,
            "yaw_vo_from_mission_rad": est.yaw_vo_from_mission_rad,
        }
        sent = False
        if compute:
            ref = self.reference(t_start, est)
            if self.vo_stale_since_ns is not None:
                # VO grace: the last good position is held and the vehicle is levelled at the learned
                # hover thrust (zero error, zero velocity): a frozen velocity fed to the controller
                # would hold a tilt and accelerate the vehicle for the whole grace
                est = replace(est, v_enu_m_s=np.zeros(3))
                ref = Reference.hold(est.p_enu_m, ref.yaw_enu_rad)
                rec.update({"v_enu_m_s": est.v_enu_m_s, "vo_hold": True})  # what the controller saw
            self._last_ref = ref
            adapt = (self.mode == "engaged" and self.link.vehicle.in_offboard and self.link.vehicle.armed
                     and self.failsafe == "none") or (self.mode == "shadow" and self.cfg.shadow_adapt)
            cmd = control_step(self.cascade, est, ref, 1.0 / self.cfg.rate_hz, adapt,
                               self.cfg.failsafe.thrust_max_norm, math.radians(self.cfg.failsafe.tilt_max_deg))
            tgt = cmd.target
            out = tgt.position
            rec.update({
                "adapt": adapt, "ref_p_enu_m": ref.p_enu_m, "ref_v_enu_m_s": ref.v_enu_m_s,
                "ref_a_enu_m_s2": ref.a_enu_m_s2, "ref_yaw_enu_rad": ref.yaw_enu_rad,
                "e_p_enu_m": est.p_enu_m - ref.p_enu_m, "S": out.S, "chi": out.chi, "max_phi": out.max_phi,
                "w_hat_norm": out.w_norm, "eps_hat": out.eps_hat, "m_hat": out.m_hat, "u_p": tgt.u_p,
                "thrust_norm": cmd.thrust_norm,
                "q_d_ned_frd": cmd.q_d_ned_frd, "rpy_d_rad": tgt.euler_d_rad,
                "saturated": bool(tgt.saturated), "tilt_clamped": cmd.tilt_clamped,
            })
            if not cmd.finite:
                if self.failsafe != "nan":  # one event per episode
                    self.failsafe = "nan"
                    self.event("failsafe_nan", f"controller output not finite at seq {seq}: nothing sent")
                if controlling and self.cfg.failsafe.nan_action == "land":
                    self.command_land("NaN in the controller")
            else:
                if self.failsafe == "nan" and self.mode != "landing":
                    self.failsafe = "none"
                if controlling:
                    self.slot.put((cmd.q_d_ned_frd, cmd.thrust_norm))
                    sent = self._send_latest()
            if adapt:
                self._maybe_checkpoint(t_start)
        rec["sent"] = sent
        rec["compute_us"] = (self.clock_ns() - t_start) * 1e-3
        rec["overruns"] = self.scheduler.stats.overruns
        rec["record_drops"] = self.recorder.drops
        self.recorder.offer("/loop", rec, t_start)
        self._notify(est, seq)

    def _send_latest(self) -> bool:
        value = self.slot.take()
        if value is None:
            return False
        q, thrust = value
        return self.link.send_attitude_target(q, thrust)

    def _notify(self, est, seq: int) -> None:
        if not self.ready_sent and self.link.vehicle.heartbeat_t_s > -math.inf and est.valid:
            self.ready_sent = True
            sd_notify("READY=1\nSTATUS=link and VO up")
            self.event("ready", "link and VO up")
        if self.watchdog_every and seq % self.watchdog_every == 0:
            sd_notify("WATCHDOG=1")

    def _maybe_checkpoint(self, now_ns: int) -> None:
        path = self.cfg.checkpoint_path
        if path is None or (now_ns - self.last_checkpoint_ns) * 1e-9 < self.cfg.checkpoint_interval_s:
            return
        self.last_checkpoint_ns = now_ns
        text = json.dumps(self.cascade.snapshot().to_dict())

        def write() -> None:
            tmp = f"{path}.tmp"
            with open(tmp, "w") as f:
                f.write(text)
            os.replace(tmp, path)

        asyncio.get_running_loop().run_in_executor(None, write)

    def restore_checkpoint(self) -> None:
        path = self.cfg.checkpoint_path
        if path is None or not os.path.exists(path):
            return
        try:
            with open(path) as f:
                self.cascade.restore(NeuralFxSMCState.from_dict(json.load(f)))
            self.eps_initialised = True
            self.recorder.snapshot_requested.set()
            self.event("checkpoint_restored", f"{path}: eps_hat {self.cascade.snapshot().eps_hat.round(4).tolist()}")
        except (OSError, ValueError, KeyError) as exc:
            self.event("checkpoint_ignored", f"{path}: {exc}")

    # ------------------------------------------------------------------ lifecycle
    async def _wait_first_heartbeat(self) -> None:
        while self.link.vehicle.heartbeat_t_s == -math.inf:
            await asyncio.sleep(0.05)
        v = self.link.vehicle
        if v.armed and self.mode != "shadow":
            self.set_mode("passive", f"vehicle already armed in {v.mode} at start: never taking over until told")
        else:
            self.event("vehicle", f"heartbeat: {v.mode}, {'armed' if v.armed else 'disarmed'}")
        for msg_id in UNUSED_STREAMS:
            self.link.set_message_interval(msg_id, -1)
        asyncio.create_task(self.read_params())

    async def start(self, serve: bool = True) -> None:
        """Open everything. ``serve=False`` (``companion preflight``): link and VO only, no recording, no socket."""
        cfg = self.cfg
        if serve:
            self.recorder.start()
        self.event("start", f"config {cfg.source}, controller {cfg.controller_path}, {cfg.rate_hz:g} Hz")
        self.restore_checkpoint()
        self.link = Link(cfg.link.url, sysid=cfg.link.sysid, compid=cfg.link.compid,
                         target_sysid=cfg.link.target_sysid, target_compid=cfg.link.target_compid,
                         odometry_rate_hz=cfg.link.odometry_rate_hz, origin_lat_lon_alt=cfg.link.origin_lat_lon_alt,
                         clock_ns=self.clock_ns)
        self.link.on_message.append(self.on_message)
        await self.link.start()
        self._closers.append(self.link.close)
        if cfg.vo.source == "udp":
            src = await UdpVoSource.open(cfg.vo.udp_host, cfg.vo.udp_port, self.mount, self.on_datagram, self.on_vo_error)
            self._closers.append(src.close)
        elif cfg.vo.source == "mavlink" and cfg.vo.mavlink_url is not None:
            vio = Link(cfg.vo.mavlink_url, sysid=cfg.link.sysid, compid=cfg.link.compid, target_sysid=self.vo.sysid,
                       target_compid=self.vo.compid, clock_ns=self.clock_ns)
            vio.on_message.append(self.on_message)
            await vio.start()
            self._closers.append(vio.close)
        elif cfg.vo.source == "replay":
            asyncio.create_task(replay_source(cfg.vo.replay_path, self.on_pose, lambda: self.clock_ns() // 1000))
        if cfg.vo.source == "mavlink" and cfg.vo.timesync_hz > 0:
            task = asyncio.create_task(self._vio_timesync(vio if cfg.vo.mavlink_url is not None else self.link))
            self._closers.insert(0, task.cancel)
        servers = []
        self.servers = servers
        if not serve:
            return
        if cfg.socket_unix:
            path = pathlib.Path(cfg.socket_unix)
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                path.unlink()
            old = os.umask(0o177)
            try:
                servers.append(await asyncio.start_unix_server(self._client, path=str(path)))
            finally:
                os.umask(old)
            os.chmod(path, 0o600)
        if cfg.socket_tcp_port is not None:
            servers.append(await asyncio.start_server(self._client, "127.0.0.1", cfg.socket_tcp_port))
        wd_usec = int(os.environ.get("WATCHDOG_USEC", "0") or 0)
        if cfg.watchdog and wd_usec > 0:
            self.watchdog_every = max(1, int(wd_usec * 1e-6 * cfg.rate_hz / 2))
        asyncio.create_task(self._wait_first_heartbeat())

    async def _vio_timesync(self, link: Link) -> None:
        """TIMESYNC requests (tc1 = 0, ts1 = our clock) at ``vo.mavlink.timesync_hz`` on the VIO's link, as
        PX4 sends them to a companion; answers from the VIO component feed its `VoClock`."""
        period = 1.0 / self.cfg.vo.timesync_hz
        while True:
            try:
                link.conn.mav.timesync_send(0, self.clock_ns())
                link.stats.tx_msgs += 1
            except OSError:
                pass
            await asyncio.sleep(period)

    @property
    def tcp_port(self) -> int | None:
        for s in getattr(self, "servers", []):
            for sock in s.sockets:
                if sock.family == socket.AF_INET:
                    return sock.getsockname()[1]
        return None

    async def run(self) -> None:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        await self.start()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.stop_event.set)
        task = asyncio.create_task(self.scheduler.run())
        print(f"companion: running at {self.cfg.rate_hz:g} Hz, link {self.cfg.link.url}, "
              f"control socket {self.cfg.socket_unix or ''} tcp {self.tcp_port}", file=sys.stderr, flush=True)
        await self.stop_event.wait()
        v = self.link.vehicle
        if self.mode in ("engaging", "engaged") or (self.mode == "taken_over" and v.in_offboard):
            self.command_land("daemon stopping")  # not while the pilot flies (taken_over, not in OFFBOARD)
        self.scheduler.stop()
        await asyncio.wait_for(task, 1.0)
        await self.shutdown()

    async def close_io(self) -> None:
        """Close the link(s) and the VO source."""
        for c in self._closers:
            r = c()
            if asyncio.iscoroutine(r):
                await r

    async def shutdown(self) -> None:
        self.event("stop", f"{self.scheduler.stats.loops} loops, {self.scheduler.stats.overruns} overruns, "
                           f"{self.recorder.drops} record drops")
        for s in getattr(self, "servers", []):
            s.close()
        await self.close_io()
        self.recorder.close()
        if self.cfg.socket_unix and os.path.exists(self.cfg.socket_unix):
            os.unlink(self.cfg.socket_unix)
