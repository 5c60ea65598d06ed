"""The companion daemon: wiring, lifecycle and the step.

One asyncio loop, one clock (``clock_ns``, CLOCK_MONOTONIC by default). Tasks:

- the VO source (UDP datagrams, ODOMETRY from compid 197, or replay) -> gate -> estimate, and
  ODOMETRY forwarded to PX4 (decimated) from boot;
- the link (pymavlink, read by ``add_reader``): heartbeat, TIMESYNC, origin, telemetry;
- the fixed-rate control loop (`companion.daemon.loop`): one `Daemon._step` per period, one
  `LoopRecord` (companion.daemon.records) per step on /loop, the command sent from the step;
- the control socket (companion.daemon.control_socket) and the adaptation checkpoint.

Modes, their transitions and the failsafes are tables in companion.daemon.modes; systemd
notify in companion.daemon.systemd. The package's contract: companion/daemon/README.md.
"""

from __future__ import annotations

import asyncio
import math
import signal
import sys
import time
from collections import deque
from dataclasses import fields, replace
from typing import Any, Callable

import numpy as np

from companion.control.cascade import Reference
from companion.control.neural_fxsmc import NeuralFxSMCState
from companion.daemon import live_view, modes
from companion.daemon import preflight as pf
from companion.daemon.checkpointing import Checkpointing
from companion.daemon.config import DaemonConfig
from companion.daemon.control_socket import ControlSocket
from companion.daemon.estimate import Estimate, EstimateState
from companion.daemon.gc_idle import IdleCollector, freeze_start_up
from companion.daemon.inputs import Inputs
from companion.daemon.link import Link, signing_of
from companion.daemon.loop import FixedRateScheduler, VelocityContinuity, control_step, daemon_cascade
from companion.daemon.modes import CONTROLLING, Failsafe, Mode
from companion.daemon.recorder import Recorder
from companion.daemon.records import LoopControl, LoopRecord
from companion.daemon.systemd import Notifier, watchdog_every_loops
from companion.daemon.vo_intake import EventLimiter, VoIntake
from companion.daemon.vo_sources import (
    CameraMount,
    GateLimits,
    UdpVoSource,
    VoGate,
    VoPose,
    replay_source,
)
from companion.frames import q_ned_frd_from_q_enu_flu
from companion.trajectory import TakeoffRamp


def _fields_if_plain(cls) -> frozenset | None:
    """The field names of a frozen dataclass `built` may fill directly (no ``__post_init__``, no slots)."""
    ok = not hasattr(cls, "__post_init__") and "__slots__" not in cls.__dict__
    return frozenset(f.name for f in fields(cls)) if ok else None


_LOOP_FIELDS, _CONTROL_FIELDS = _fields_if_plain(LoopRecord), _fields_if_plain(LoopControl)


def built(cls, names: frozenset | None, kw: dict):
    """``cls(**kw)`` for a frozen dataclass, without its per-field ``object.__setattr__`` (~4-9 us a
    record): an equal record (the same ``__dict__``, still frozen) when ``kw`` names every field; the
    constructor otherwise (a field added with a default, a check in ``__post_init__``)."""
    if names is None or kw.keys() != names:
        return cls(**kw)
    o = object.__new__(cls)
    o.__dict__.update(kw)
    return o


#: Streams of PX4's onboard link the daemon does not use, switched off so that parsing them costs
#: no CPU and a serial link keeps its bandwidth (HIGHRES_IMU, ATTITUDE, VFR_HUD, PX4's ODOMETRY).
UNUSED_STREAMS = (105, 30, 74, 331)
#: The GIL hand-over interval while the recorder thread encodes (Python's default 5 ms would
#: let one JSON/zstd burst of the writer thread delay a 4 ms period by a whole interval).
SWITCH_INTERVAL_S = 0.0005


class Daemon(Inputs, Checkpointing):
    """The daemon (module docstring); its inputs (VO, MAVLink) in companion.daemon.inputs."""

    def __init__(self, cfg: DaemonConfig, clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self.cfg = cfg
        self.clock_ns = clock_ns
        self.cascade = daemon_cascade(cfg.controller, cfg.failsafe.thrust_max_norm, cfg.failsafe.tilt_max_deg)
        self.v_continuity = VelocityContinuity()  # restarts the acceleration feedback's filter (loop.py)
        self.estimate = Estimate()
        self.gate = VoGate(GateLimits.of(cfg.vo))
        self.mount = CameraMount.from_rpy_deg(cfg.vo.mount_rpy_deg, cfg.vo.mount_t_m)
        self.recorder = Recorder(cfg.recorder_dir, cfg.as_metadata(), prefix="companion",
                                 rotate_bytes=cfg.recorder_rotate_bytes, flush_interval_s=cfg.recorder_flush_interval_s,
                                 queue_size=cfg.recorder_queue, max_total_bytes=cfg.recorder_max_total_bytes,
                                 rejections_per_s=cfg.recorder_rejections_per_s, clock_ns=clock_ns)
        self.link: Link | None = None
        self.scheduler = FixedRateScheduler(cfg.rate_hz, self._guarded_step, clock_ns, spin_s=cfg.spin_s)
        self.step_errors = 0
        self.gc_idle = IdleCollector()  # collections after the step, not in it (companion.daemon.gc_idle)
        self.heartbeat_ok = True
        self.mode = Mode.SHADOW if cfg.shadow else Mode.IDLE
        self.px4_has_it = False  # taken_over because PX4 took the vehicle: nothing streamed (modes.px4_took_it)
        self.failsafe = Failsafe.NONE
        self.ref_source: Any = None  # object with reference(t_s)
        self.ref_t0_ns = 0
        self.pending_mission: dict | None = None
        self.takeoff: dict | None = None
        self.mode_t0_ns = clock_ns()
        self.last_request_ns = 0
        self.land_seen = False  # PX4 has reported AUTO.LAND since the last LAND request
        # land/abort always win over a pending engage (control_socket.ControlSocket.engage / land)
        self.abort_gen = 0  # bumped by every land/abort request; a pending engage that sees it change stops
        self.abort_why = ""  # the last land/abort request ("land requested")
        self.engage_pending: str | None = None  # what a pending engage awaits (None: no engage pending)
        self.arm_requested_ns: int | None = None  # when this engage sent ARM (companion.daemon.modes)
        self.abort_guard_until_ns = 0  # until then a vehicle reporting armed in idle is landed (modes._idle)
        self.vo_times: deque = deque(maxlen=400)
        self.vo_rejects = 0
        self.vo_stale_since_ns: int | None = None
        self.deadline_history: deque = deque(maxlen=8192)  # (t_ns, loops, missed deadlines) per step
        self.deadline_miss_pct = math.nan  # % of the deadlines missed over failsafe.deadline_window_s
        self.vo = VoIntake(cfg.vo, cfg.link.target_sysid)  # sender, clock mapping, yaw alignment
        self.vo_stale_samples = 0  # samples whose mapped capture time was older than vo_stale_s
        self.vo_future_samples = 0  # samples whose mapped capture time was ahead of the arrival (vo.gate.max_future_s)
        self._reset_events = EventLimiter()  # vo_reset_rejected events: at most one every 5 s
        self._jump_events = EventLimiter()  # vo_jump_rejected events: at most one every 5 s
        self.vo_last_forwarded: VoPose | None = None
        self.notifier = Notifier()
        self.stop_event = asyncio.Event()
        self.init_checkpointing()
        self.preflight_checks: list[pf.Check] = []
        self.margin_checks = pf.margin_checks(cfg)  # the config's margins against its floors: fixed for a run
        self.px4_setpoint: tuple[int, np.ndarray] | None = None
        self.eps_initialised = False
        self._closers: list[Callable] = []
        self._last_ref = None
        self.socket = ControlSocket(self)
        self.live_view: live_view.LiveView | None = None  # live_view.enabled (companion.daemon.live_view)

    # ------------------------------------------------------------------ events and records
    def event(self, kind: str, detail: str = "") -> None:
        self.recorder.event(kind, detail, seq=self.scheduler.stats.loops, mode=self.mode)
        try:  # best effort: a broken stderr (journald restarted) must not raise into the control loop
            print(f"companion: {kind}: {detail}", file=sys.stderr, flush=True)
        except (OSError, ValueError):
            pass

    def set_mode(self, mode: Mode, why: str) -> None:
        if mode != self.mode:
            self.event("mode", f"{self.mode} -> {mode}: {why}")
            self.mode = Mode(mode)
            self.mode_t0_ns = self.clock_ns()
        self.px4_has_it = False  # set again by modes._px4_takes_it; any other transition ends it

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
                                  pf.yaw_ned_of(q), vo_clock=self.vo.stats(self.clock_ns() // 1000),
                                  origin_set=self.link.vehicle.origin_set if self.link.origin_required else None)

    async def run_preflight(self) -> list[pf.Check]:
        missing = [n for n in self.cfg.preflight.params if n not in self.link.params]
        if missing:
            await self.read_params()
        self.preflight_checks = pf.evaluate(self.preflight_inputs(), self.cfg.preflight) + self.margin_checks
        return self.preflight_checks

    # ------------------------------------------------------------------ commands (companion.daemon.control_socket)
    async def handle_request(self, req: dict) -> dict:
        return await self.socket.handle(req)

    async def cmd_engage(self, req: dict) -> dict:
        return await self.socket.engage(req)

    def status(self) -> dict:
        return self.socket.status()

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

    def command_land(self, why: str) -> None:
        self.link.request_land()
        self.last_request_ns = self.clock_ns()
        self.land_seen = False
        self.pending_mission = None
        self.set_mode(Mode.LANDING, why)

    # ------------------------------------------------------------------ the loop
    def reference(self, now_ns: int, est) -> Reference:
        if self.mode == Mode.SHADOW:  # (before the ref_source test: shadow never has one of its own)
            sp = self.px4_setpoint
            # PX4 sends NaN position setpoints while a pilot moves the sticks (velocity control)
            if sp is not None and now_ns - sp[0] < 5e8 and np.all(np.isfinite(sp[1])):
                return Reference.hold(self.estimate.mission_from_vo(sp[1]), est.yaw_enu_rad)
            return Reference.hold(est.p_enu_m, est.yaw_enu_rad)
        if self.mode == Mode.TAKEN_OVER or self.ref_source is None:
            return Reference.hold(est.p_enu_m, est.yaw_enu_rad)
        return self.ref_source.reference((now_ns - self.ref_t0_ns) * 1e-9)


    def vehicle_link_ok(self) -> bool:
        """The vehicle's HEARTBEAT arrived within ``failsafe.heartbeat_timeout_s``."""
        return self.link is not None and self.link.vehicle.heartbeat_fresh(
            self.link.now_s(), self.cfg.failsafe.heartbeat_timeout_s)

    def flies_our_stream(self) -> bool:
        """Is PX4 flying the daemon's stream (companion.daemon.modes.flies_our_stream)?"""
        return modes.flies_our_stream(self.mode, self.link is not None and self.link.vehicle.in_offboard, self.px4_has_it)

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
                if self.flies_our_stream():
                    self.command_land(f"exception in the control loop: {type(exc).__name__}")
            except Exception:  # noqa: BLE001 - recording or the LAND request failed too; keep looping
                pass
        self.gc_idle.after_step()  # after the send and the records: in the period's idle time

    def _step(self, seq: int, deadline_ns: int, period_s: float) -> None:
        t_start = self.clock_ns()
        est = self.estimate.state(t_start // 1000)
        if self.recorder.snapshot_requested.is_set():
            self.recorder.offer_snapshot(seq - 1, self.cascade.snapshot().to_dict(), t_start)
        if self.link.vehicle.heartbeat_t_s > -math.inf:
            modes.transitions(self, t_start, est)
            link_ok = self.vehicle_link_ok()
            if link_ok != self.heartbeat_ok:  # the vehicle state is frozen while no HEARTBEAT arrives
                self.heartbeat_ok = link_ok
                self.event("vehicle_heartbeat_back" if link_ok else "vehicle_heartbeat_lost",
                           f"no HEARTBEAT for more than {self.cfg.failsafe.heartbeat_timeout_s:g} s" if not link_ok else "")
        self.deadline_miss_pct = modes.deadline_miss_pct(self, t_start)  # every step: the deadline failsafe's window
        controlling = self.mode in CONTROLLING and not self.px4_has_it  # PX4 has it: nothing streamed
        # the pilot flies in taken_over: PX4's own failsafes apply, the daemon only streams; but if the
        # pilot switches back to OFFBOARD, PX4 flies that stream, so the daemon's failsafes apply again
        blocked = self.flies_our_stream() and modes.failsafes(self, est, t_start)
        compute = est.valid and (controlling or self.mode == Mode.SHADOW) and not blocked
        mode, vehicle_mode, failsafe = self.mode, self.link.vehicle.mode, self.failsafe  # as the loop began
        est_in, hold, control, sent = est, False, None, False
        if compute:
            est, hold, control, sent = self._control(seq, t_start, est, controlling)
        self.recorder.offer("/loop", built(LoopRecord, _LOOP_FIELDS, dict(
            seq=seq, t_mono_ns=t_start, deadline_ns=deadline_ns, period_s=period_s, mode=mode, vehicle_mode=vehicle_mode,
            failsafe=failsafe, vo_age_s=est_in.age_s if math.isfinite(est_in.age_s) else None, p_enu_m=est_in.p_enu_m,
            v_enu_m_s=est.v_enu_m_s, yaw_enu_rad=est_in.yaw_enu_rad, yaw_vo_from_mission_rad=est_in.yaw_vo_from_mission_rad,
            vo_hold=hold, vo_resets=est_in.resets, control=control, sent=sent, compute_us=(self.clock_ns() - t_start) * 1e-3,
            overruns=self.scheduler.stats.overruns, record_drops=self.recorder.drops)), t_start)
        if self.notifier.loop(seq, self.link.vehicle.heartbeat_t_s > -math.inf and est.valid):
            self.event("ready", "link and VO up")

    def _control(self, seq: int, t_start: int, est: EstimateState, controlling: bool):
        """Reference, controller, NaN failsafe and send; returns ``(est the controller saw, vo_hold,
        LoopControl, sent)``."""
        ref = self.reference(t_start, est)
        hold = self.vo_stale_since_ns is not None
        if hold:
            # VO grace: the last good position is held and the vehicle is levelled at the learned
            # hover thrust (zero error, zero velocity): a frozen velocity fed to the controller
            # would hold a tilt and accelerate the vehicle for the whole grace
            est = replace(est, v_enu_m_s=np.zeros(3))
            ref = Reference.hold(est.p_enu_m, ref.yaw_enu_rad)
        self._last_ref = ref
        v = self.link.vehicle
        adapt = (self.mode == Mode.ENGAGED and v.in_offboard and v.armed and self.failsafe == Failsafe.NONE
                 and modes.vehicle_silent_s(self) <= modes.ADAPT_SILENCE_S) or (
            self.mode == Mode.SHADOW and self.cfg.shadow_adapt)
        cmd = control_step(self.cascade, est, ref, 1.0 / self.cfg.rate_hz, adapt,
                           self.v_continuity.check(seq, est.resets, hold))
        tgt = cmd.target
        out = tgt.position
        control = built(LoopControl, _CONTROL_FIELDS, dict(
            adapt=adapt, ref_p_enu_m=ref.p_enu_m, ref_v_enu_m_s=ref.v_enu_m_s, ref_a_enu_m_s2=ref.a_enu_m_s2,
            ref_yaw_enu_rad=ref.yaw_enu_rad, e_p_enu_m=est.p_enu_m - ref.p_enu_m, S=out.S, chi=out.chi,
            max_phi=out.max_phi, w_hat_norm=out.w_norm, eps_hat=out.eps_hat, m_hat=out.m_hat, u_p=tgt.u_p,
            thrust_norm=cmd.thrust_norm, q_d_ned_frd=cmd.q_d_ned_frd, rpy_d_rad=tgt.euler_d_rad,
            saturated=bool(tgt.saturated), tilt_clamped=bool(tgt.tilt_saturated and self.cascade.tilt_bound_by_extra)))
        modes.nan_failsafe(self, cmd.finite, controlling, seq)
        sent = bool(cmd.finite and controlling and self.link.send_attitude_target(cmd.q_d_ned_frd, cmd.thrust_norm))
        if adapt:
            self._maybe_checkpoint(t_start)
        return est, hold, control, sent

    # ------------------------------------------------------------------ lifecycle
    async def _wait_first_heartbeat(self) -> None:
        while self.link.vehicle.heartbeat_t_s == -math.inf:
            await asyncio.sleep(0.05)
        v = self.link.vehicle
        if v.armed and self.mode != Mode.SHADOW:
            self.set_mode(Mode.PASSIVE, f"vehicle already armed in {v.mode} at start: never taking over until told")
        else:
            self.event("vehicle", f"heartbeat: {v.mode}, {'armed' if v.armed else 'disarmed'}")
        for msg_id in UNUSED_STREAMS:
            self.link.set_message_interval(msg_id, -1)
        for msg_id, hz in ((31, self.cfg.link.attitude_rate_hz), (32, self.cfg.link.local_position_rate_hz)):
            if hz is not None:  # ATTITUDE_QUATERNION, LOCAL_POSITION_NED at the configured rates
                self.link.set_message_interval(msg_id, 1e6 / hz)
        asyncio.create_task(self.read_params())

    async def start(self, serve: bool = True) -> None:
        """Open everything. ``serve=False`` (``companion preflight``): link and VO only, no recording, no socket."""
        cfg = self.cfg
        if serve:
            self.live_view = live_view.open_for(cfg.live_view, self.recorder)  # fed by the writer thread
            self.recorder.start()
        self.event("start", f"config {cfg.source}, controller {cfg.controller_path}, {cfg.rate_hz:g} Hz")
        for kind, detail in live_view.notices(self.live_view) if self.live_view else ():
            self.event(kind, detail)
        self.restore_checkpoint()
        self.link = Link(cfg.link.url, sysid=cfg.link.sysid, compid=cfg.link.compid,
                         target_sysid=cfg.link.target_sysid, target_compid=cfg.link.target_compid,
                         odometry_rate_hz=cfg.link.odometry_rate_hz, origin_lat_lon_alt=cfg.link.origin_lat_lon_alt,
                         clock_ns=self.clock_ns, vehicle_address=cfg.link.vehicle_address, rx_budget=cfg.link.rx_budget,
                         rx_budget_ms=cfg.link.rx_budget_ms, signing=signing_of(cfg.link))
        self.link.on_event = self.event
        self.link.on_message.append(self.on_message)
        await self.link.start()
        self._closers.append(self.link.close)
        if cfg.vo.source == "udp":
            src = await UdpVoSource.open(cfg.vo.udp_host, cfg.vo.udp_port, self.mount, self.on_datagram, self.on_vo_error,
                                         accept=self.vo_sender_ok)
            self._closers.append(src.close)
        elif cfg.vo.source == "mavlink" and cfg.vo.mavlink_url is not None:
            vio = Link(cfg.vo.mavlink_url, sysid=cfg.link.sysid, compid=cfg.link.compid, target_sysid=self.vo.sysid,
                       target_compid=self.vo.compid, clock_ns=self.clock_ns, rx_budget=cfg.link.rx_budget,
                       rx_budget_ms=cfg.link.rx_budget_ms)  # pinned to the first address the VIO's ids speak from
            vio.on_event = lambda kind, detail: self.event(f"vio_{kind}", detail)
            vio.on_message.append(self.on_message)
            await vio.start()
            self._closers.append(vio.close)
        elif cfg.vo.source == "replay":
            asyncio.create_task(replay_source(cfg.vo.replay_path, self.on_pose, lambda: self.clock_ns() // 1000))
        if cfg.vo.source == "mavlink" and cfg.vo.timesync_hz > 0:
            task = asyncio.create_task(self._vio_timesync(vio if cfg.vo.mavlink_url is not None else self.link))
            self._closers.insert(0, task.cancel)
        if not serve:
            return
        await self.socket.open(cfg.socket_unix, cfg.socket_tcp_port)
        self.notifier.every = watchdog_every_loops(cfg.rate_hz, cfg.watchdog)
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
        return self.socket.tcp_port

    async def run(self) -> None:
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        await self.start()
        freeze_start_up()  # the start-up heap out of every later collection (companion.daemon.gc_idle)
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self.stop_event.set)
        task = asyncio.create_task(self.scheduler.run())
        print(f"companion: running at {self.cfg.rate_hz:g} Hz, link {self.cfg.link.url}, "
              f"control socket {self.cfg.socket_unix or ''} tcp {self.tcp_port}", file=sys.stderr, flush=True)
        await self.stop_event.wait()
        if self.flies_our_stream():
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
        self.socket.close(self.cfg.socket_unix)
        await self.close_io()
        self.recorder.close()
        if self.live_view is not None:
            self.live_view.close()
