"""The vehicle process: the simulated world behind PX4's MAVLink endpoints, in real time.

The MAVLink shell over ``sitl_mock.world``: the plant (and its scenario) is the world; around it
the PX4 stand-ins (:mod:`~sitl_mock.estimator` EKF2, :mod:`~sitl_mock.commander` with
:mod:`~sitl_mock.failsafe` and :mod:`~sitl_mock.land_detector`, :mod:`~sitl_mock.flight_modes`
and their controllers), the VIO camera (:mod:`~sitl_mock.camera`, sent by
:mod:`~sitl_mock.vio_link`), and the I/O: MAVLink links (:mod:`~sitl_mock.links`), handlers
(:mod:`~sitl_mock.mavlink_rx`), telemetry (:mod:`~sitl_mock.telemetry`), the JSON control endpoint
(:mod:`~sitl_mock.control_endpoint`) and the truth MCAP (:mod:`~sitl_mock.truth`). The command
line is ``sitl_mock/__main__.py``.

One asyncio loop, one clock. Every tick (``physics.tick_s``, 5 ms) the physics runs the fixed-size
batch of 1 kHz steps that brings simulation time to ``speed x`` wall time (inner loop at
``inner_hz``, position loop at ``position_hz``, commander at ``commander_hz``), then the camera
datagrams, telemetry and parameter replies due go out; incoming MAVLink is handled as it
arrives (non-blocking datagram callbacks). If the physics cannot keep up, the deficit beyond
``max_behind_s`` is dropped (simulation time then runs slower than real time) and reported:
every 10 s a line on stderr gives the real-time factor, CPU use and the time lost; the same goes
to the truth MCAP's /events and the control endpoint's ``status``.
"""

from __future__ import annotations

import asyncio
import json
import math
import signal
import sys
import time
from dataclasses import replace

import numpy as np

from companion.frames import euler_from_quat, quat_to_rot
from sitl_mock import telemetry
from sitl_mock.battery import Battery
from sitl_mock.camera import CameraFaults, VioCamera
from sitl_mock.commander import Commander
from sitl_mock.config import ConfigError, MockConfig
from sitl_mock.control_endpoint import ControlEndpoint, RuntimeWind
from sitl_mock.estimator import Estimator
from sitl_mock.flight_modes import ControlOutput, FlightModeManager
from sitl_mock.links import MavlinkInstance
from sitl_mock.mavlink_rx import COMPID, SYSID, MavlinkReceiver
from sitl_mock.nav_states import nav_name
from sitl_mock.params import ParamStore
from sitl_mock.timesync import Timesync
from sitl_mock.truth import TruthRecorder
from sitl_mock.vio_link import VioOutput
from sitl_mock.world.scenario import Scenario

#: The airframe flown without ``--scenario``: the paper's Sec IV vehicle with a real F450 rotor's
#: inertia. The paper's J_r = 0.016 kg m^2 (about J_x) makes the rigid body's gyroscopic coupling
#: destabilise lateral hover (docs/simulation.md); it stays available in the eq (13) scenarios.
DEFAULT_SCENARIO = {"name": "default", "plant": {"model": "rigid", "rotor_inertia_kg_m2": 1.2e-5}}
REPORT_EVERY_S = 10.0


class Vehicle:
    """Everything behind the MAVLink links. ``run()`` is the real-time loop.

    Read by telemetry and the control endpoint: the clock (``t_s``, ``t_us``, ``t_ms``), the
    world (``plant``, ``truth``, ``wind``, ``battery``, ``specific_force_flu``), the PX4 stand-ins
    (``estimator`` and its output ``est``, ``commander``, ``flight_modes`` and their output
    ``control``, ``params``, ``timesync``, ``origin``), the ``camera`` and the real-time figures
    (``rtf``, ``cpu_load``, ``lost_s``).
    """

    def __init__(self, cfg: MockConfig, scenario: Scenario, speed: float = 1.0, duration_s: float = 0.0,
                 verbose: bool = False):
        if not (math.isfinite(speed) and 0.05 <= speed <= 20.0):
            raise ConfigError(f"--speed {speed}: allowed range [0.05, 20]")
        if cfg.airframe and any(getattr(scenario.plant, k) != v for k, v in cfg.airframe.items()):
            # (main() builds the scenario with the airframe, so payload mass fractions are of its mass)
            scenario = replace(scenario, plant=replace(scenario.plant, **cfg.airframe))
        cs = scenario.camera
        if scenario.source != "<dict>":  # a scenario file's camera section sets rate, noise and latency
            cfg = replace(cfg, camera=replace(cfg.camera, rate_hz=cs.rate_hz, pos_noise_m=cs.pos_noise_m,
                                              latency_s=cs.latency_s))
        self.cfg, self.scenario, self.speed, self.duration_s, self.verbose = cfg, scenario, speed, duration_s, verbose
        self.plant = scenario.make_plant()
        self.wind = RuntimeWind()  # set_wind (control endpoint); a plant hook from the first set_wind on
        pp = self.plant.params
        self.dt_s = 1.0 / cfg.physics_hz
        self.inner_div = max(1, round(cfg.physics_hz / cfg.inner_hz))
        self.pos_div = max(1, round(cfg.physics_hz / cfg.position_hz))
        self.cmd_div = max(1, round(cfg.physics_hz / cfg.commander_hz))
        self.truth_div = max(1, round(cfg.physics_hz / cfg.truth_rate_hz))
        overrides = {"MPC_THR_HOVER": round(pp.thrust_norm_from_n(pp.hover_thrust_n), 3)}
        if cfg.position_source == "vision":
            overrides.update({"EKF2_GPS_CTRL": 0, "EKF2_EV_CTRL": 15, "EKF2_HGT_REF": 3})
        overrides.update(cfg.params)
        self.params = ParamStore(overrides)
        self.estimator = Estimator(self.params, cfg.position_source, cfg.mag_declination_deg,
                                   self.dt_s * self.inner_div, np.random.default_rng([cfg.seed, 8]))
        neural = None
        if cfg.attitude_controller == "neural_fxsmc":
            from companion.config import load_controller_config
            from companion.control.cascade import AttitudeNeuralFxSMC

            neural = AttitudeNeuralFxSMC(load_controller_config(cfg.controller_config), seed=cfg.seed)
        self.flight_modes = FlightModeManager(self.params, pp.inertia_kg_m2, pp.max_torque_nm,
                                              pp.thrust_n_from_norm, attitude_neural=neural)
        self.commander = Commander(self.params, self.statustext, on_arm=self.flight_modes.reset)
        faults = CameraFaults(tuple((d.start_s, d.duration_s) for d in cs.dropouts),
                              tuple((r.t_s, r.jump_m, r.yaw_jump_rad) for r in cs.relocalisations))
        self.camera = VioCamera(cfg.camera, faults, np.random.default_rng([cfg.seed, 9])) if cfg.camera.enabled else None
        self.vio_out = VioOutput(cfg.camera, cfg.host, self.camera, SYSID) if self.camera is not None else None
        self.timesync = Timesync()
        self.origin = (cfg.home_lat_deg, cfg.home_lon_deg, cfg.home_alt_m)
        self.battery = Battery()
        self.step_i = 0
        st = self.plant.state
        self.truth = st
        self.est = self.estimator.update(0.0, st.p_enu_m, st.v_enu_m_s, st.q_enu_flu, st.omega_flu_rad_s)
        self.control = ControlOutput(0.0, np.zeros(3), 0.0, st.q_enu_flu, np.zeros(3))
        self.specific_force_flu = np.array([0.0, 0.0, pp.gravity_m_s2])
        self._prev_v = st.v_enu_m_s.copy()
        self.links: list[MavlinkInstance] = []
        self.rx = MavlinkReceiver(self)
        self.truth_rec = TruthRecorder(cfg.truth_path) if cfg.truth_path else None
        self._last_status: tuple | None = None
        self.cpu_load = 0.0
        self.rtf = 1.0
        self.lost_s = 0.0
        self.dropped_bad = 0
        self._text_id = 0
        self._stop = asyncio.Event()
        self.wall0 = 0.0

    # ------------------------------------------------------------------ clock
    @property
    def t_s(self) -> float:
        return self.step_i * self.dt_s

    @property
    def t_us(self) -> int:
        return int(self.step_i * self.dt_s * 1e6)

    @property
    def t_ms(self) -> int:
        return int(self.step_i * self.dt_s * 1e3)

    def mono_us(self, t_s: float) -> int:
        """CLOCK_MONOTONIC (us) at which simulation time ``t_s`` is (or was) due."""
        return int((self.wall0 + t_s / self.speed) * 1e6)

    def stop(self) -> None:
        """End ``run()`` after the current tick (SIGINT, SIGTERM, the endpoint's ``shutdown``)."""
        self._stop.set()

    # ------------------------------------------------------------------ events
    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link, as PX4's mavlink_log does; also to the truth log."""
        raw = text.encode()[:200]
        chunks = [raw[i:i + 50] for i in range(0, len(raw), 50)] or [b""]
        self._text_id = (self._text_id % 65535) + 1 if len(chunks) > 1 else 0
        for link in self.links:  # MAVLink 2 chunking (id, chunk_seq) as PX4 does for long texts
            for seq, chunk in enumerate(chunks):
                link.send(link.mav.statustext_encode(severity, chunk, self._text_id, seq))
        self.event("statustext", text)
        if self.verbose:
            print(f"sitl-mock [{self.t_s:8.3f}] {text}", file=sys.stderr)

    def event(self, kind: str, text: str) -> None:
        if self.truth_rec:
            self.truth_rec.write("/events", self.t_s, {"kind": kind, "text": text})

    # ------------------------------------------------------------------ physics
    def physics(self, n: int) -> None:
        """``n`` physics steps; the estimator, commander and flight modes at their rates."""
        plant, cmdr, fm, est_ = self.plant, self.commander, self.flight_modes, self.estimator
        inner_dt = self.dt_s * self.inner_div
        cam = self.camera
        for _ in range(n):
            i = self.step_i
            if i % self.inner_div == 0:
                st = plant.state
                self.truth = st
                t = self.t_s
                est_.record_truth(t, st.p_enu_m, float(euler_from_quat(st.q_enu_flu)[2]))
                self.est = est_.update(t, st.p_enu_m, st.v_enu_m_s, st.q_enu_flu, st.omega_flu_rad_s)
                a = (st.v_enu_m_s - self._prev_v) / inner_dt
                self._prev_v = st.v_enu_m_s
                self.specific_force_flu = quat_to_rot(st.q_enu_flu).T @ (a + [0.0, 0.0, plant.params.gravity_m_s2])
                if i % self.cmd_div == 0:
                    cmdr.update(t, self.est, plant.on_ground, fm.last_thrust_norm, fm.hover_thrust_norm)
                self.control = fm.control(t, self.est, inner_dt, i % self.pos_div == 0, cmdr)
                self.battery.update(self.control.thrust_norm, inner_dt)
            if cam is not None and cam.due(self.t_s):
                st = plant.state
                cam.capture(self.t_s, self.mono_us(self.t_s), st.p_enu_m, st.v_enu_m_s, st.q_enu_flu,
                            st.omega_flu_rad_s)
            if self.truth_rec is not None and i % self.truth_div == 0:
                self._record_truth()
            plant.step(self.control.thrust_n, self.control.torque_flu_nm, self.dt_s)
            self.step_i += 1

    def _record_truth(self) -> None:
        st, e, ap = self.plant.state, self.est, self.commander
        self.truth_rec.write("/truth", self.t_s, {
            "p_enu_m": st.p_enu_m.tolist(), "v_enu_m_s": st.v_enu_m_s.tolist(), "q_enu_flu": st.q_enu_flu.tolist(),
            "omega_flu_rad_s": st.omega_flu_rad_s.tolist(), "thrust_n": float(self.control.thrust_n),
            "torque_flu_nm": self.control.torque_flu_nm.tolist(), "on_ground": bool(self.plant.on_ground),
            "mass_kg": float(self.plant.mass_kg), "wind_force_enu_n": self.wind.force_at_rest_enu_n(self.t_s)})
        if self.step_i % (2 * self.truth_div) == 0:
            self.truth_rec.write("/estimate", self.t_s, {
                "p_enu_m": e.p_enu_m.tolist(), "v_enu_m_s": e.v_enu_m_s.tolist(), "q_enu_flu": e.q_enu_flu.tolist(),
                "xy_valid": e.xy_valid, "z_valid": e.z_valid, "global_valid": e.global_valid,
                "ev_fusing": e.ev_fusing, "flags": e.flags, "reset_counter": e.reset_counter})
        status = (ap.armed, ap.nav, ap.user_mode, ap.failsafe_action, ap.landed)
        if status != self._last_status or self.step_i % int(self.cfg.physics_hz) == 0:
            self._last_status = status
            self.truth_rec.write("/status", self.t_s, {
                "armed": ap.armed, "nav_state": nav_name(ap.nav), "user_mode": nav_name(ap.user_mode),
                "failsafe": ap.failsafe_action.name, "landed": ap.landed})
    # ------------------------------------------------------------------ output
    def io(self) -> None:
        """What is due after a physics batch: camera samples, telemetry streams, parameters."""
        t = self.t_s
        if self.camera is not None:
            api = self.links[0] if self.links else None
            for sample in self.camera.poll(t):
                self.vio_out.send(sample, t, api)
        for link in self.links:
            for name in link.due(t):
                msg = telemetry.ENCODERS[name](link.mav, self)
                if msg is not None:
                    link.send(msg)
        self.rx.send_queued_params()

    # ------------------------------------------------------------------ loop
    async def _open(self, loop: asyncio.AbstractEventLoop) -> None:
        """The sockets: the two MAVLink links, the VIO board's, the control endpoint's."""
        host = self.cfg.host
        for lc in (self.cfg.api, self.cfg.gcs):
            link = MavlinkInstance(lc, host, self.rx.on_message, SYSID, COMPID)
            await loop.create_datagram_endpoint(lambda link=link: link, local_addr=(host, lc.listen_port))
            self.links.append(link)
        self.rx.sign_control.attach_links(self.links)  # MAVLink 2 signing as PX4 (sitl_mock.sign_control)
        if self.vio_out is not None:
            await self.vio_out.open(loop)
        if self.cfg.control_port:
            await loop.create_datagram_endpoint(lambda: ControlEndpoint(self), local_addr=(host, self.cfg.control_port))

    async def run(self) -> dict:
        """Real time until ``stop()`` or ``duration_s``; returns the run summary."""
        loop = asyncio.get_running_loop()
        await self._open(loop)
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self.stop)
        host = self.cfg.host
        print(f"sitl-mock: {self.cfg.position_source} position source, {self.cfg.attitude_controller} attitude loop; "
              f"api udp {host}:{self.cfg.api.listen_port} -> {self.cfg.api.remote_port}, "
              f"gcs {host}:{self.cfg.gcs.listen_port} -> {self.cfg.gcs.remote_port}, camera -> "
              f"{self.cfg.camera.port if self.camera else 'off'}, control {self.cfg.control_port or 'off'}, "
              f"speed {self.speed}", file=sys.stderr, flush=True)

        cfg = self.cfg
        max_batch = int(round(cfg.max_behind_s / self.dt_s))
        self.wall0 = time.monotonic()
        next_tick = self.wall0
        rep_wall, rep_sim, rep_cpu = self.wall0, 0.0, time.process_time()
        start_cpu, start_wall = rep_cpu, self.wall0
        last_wall, last_cpu, worst_gap, worst_gap_cpu = self.wall0, time.process_time(), 0.0, 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            cpu_now = time.process_time()
            if now - last_wall > worst_gap:  # longest stall between ticks, and our CPU time in it
                worst_gap, worst_gap_cpu = now - last_wall, cpu_now - last_cpu
            last_wall, last_cpu = now, cpu_now
            behind = (now - self.wall0) * self.speed - self.t_s
            if behind > cfg.max_behind_s:
                skip = behind - cfg.max_behind_s
                self.wall0 += skip / self.speed
                self.lost_s += skip
                behind = cfg.max_behind_s
            n = min(max_batch, int(behind / self.dt_s + 1e-9))
            if n > 0:
                self.physics(n)
                self.io()
            if now - rep_wall >= REPORT_EVERY_S:
                cpu = time.process_time()
                self.rtf = (self.t_s - rep_sim) / (now - rep_wall)
                self.cpu_load = (cpu - rep_cpu) / (now - rep_wall)
                text = (f"t={self.t_s:.1f}s rtf={self.rtf:.3f} (target {self.speed}) cpu={100 * self.cpu_load:.0f}% "
                        f"behind_total={self.lost_s:.3f}s longest_tick_gap={1e3 * worst_gap:.0f}ms "
                        f"(own cpu {1e3 * worst_gap_cpu:.0f}ms)")
                worst_gap = 0.0
                if self.lost_s > 0:
                    text += " FALLING BEHIND"
                print(f"sitl-mock: {text}", file=sys.stderr, flush=True)
                self.event("realtime", text)
                rep_wall, rep_sim, rep_cpu = now, self.t_s, cpu
            if self.duration_s and self.t_s >= self.duration_s:
                break
            next_tick += cfg.tick_s
            delay = next_tick - time.monotonic()
            if delay < -cfg.tick_s:
                next_tick, delay = time.monotonic(), 0.0
            await asyncio.sleep(max(0.0, delay))
        wall = time.monotonic() - start_wall
        summary = {"sim_s": round(self.t_s, 3), "wall_s": round(wall, 3),
                   "rtf": round(self.t_s / wall, 4) if wall > 0 else None,
                   "cpu": round((time.process_time() - start_cpu) / wall, 4) if wall > 0 else None,
                   "lost_s": round(self.lost_s, 3), "speed": self.speed,
                   "truth": cfg.truth_path or None, "truth_messages": self.truth_rec.count if self.truth_rec else 0}
        self.event("exit", json.dumps(summary))
        return summary

    def close(self) -> None:
        self.rx.sign_control.stop()  # PX4 stores the signing timestamp at stop
        if self.truth_rec:
            self.truth_rec.finish()
        if self.vio_out is not None:
            self.vio_out.close()

