"""The vehicle process: plant + estimator + autopilot + camera behind PX4's MAVLink endpoints.

One asyncio loop, one clock. Every tick (``physics.tick_s``, 5 ms) the physics runs the fixed-size
batch of 1 kHz steps that brings simulation time to ``speed x`` wall time (inner loop at
``inner_hz``, position loop at ``position_hz``, commander at ``commander_hz``), then the camera
datagrams, telemetry and parameter replies due go out; incoming MAVLink is handled as it
arrives (non-blocking datagram callbacks). If the physics cannot keep up, the deficit beyond
``max_behind_s`` is dropped (simulation time then runs slower than real time) and reported:
every 10 s a line on stderr gives the real-time factor, CPU use and the time lost; the same goes
to the truth MCAP's /events and the control endpoint's ``status``.

Handled messages follow src/modules/mavlink/mavlink_receiver.cpp (cited per handler); the
conformance table in docs/sitl_mock.md lists what is and is not handled.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import socket
import sys
import time
from dataclasses import dataclass, replace

import numpy as np
from pymavlink.dialects.v20 import common as m

from companion import vo
from companion.frames import (
    euler_from_quat,
    frd_to_flu,
    ned_to_enu,
    q_enu_flu_from_q_ned_frd,
    quat_normalize,
    quat_to_rot,
    yaw_ned_to_enu,
)
from sitl_mock import telemetry
from sitl_mock.autopilot import (
    FORCE_MAGIC,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    Autopilot,
    ControlOutput,
    Sticks,
)
from sitl_mock.camera import MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, CameraFaults, VioCamera, odometry_fields
from sitl_mock.config import ConfigError, MockConfig, load_config
from sitl_mock.estimator import MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_NED, Estimator, VisionSample
from sitl_mock.links import Link, interval_us
from sitl_mock.modes import PREVENT_ARM, REQUIREMENTS, Nav, nav_from_request, nav_name
from sitl_mock.params import ParamError, ParamStore, decode_value, encode_value
from sitl_mock.world.body import Wrench
from sitl_mock.world.disturbances import GustSpec, WindDisturbance, WindSpec
from sitl_mock.world.scenario import Scenario, ScenarioError, load_scenario

#: The airframe flown without ``--scenario``: the paper's Sec IV vehicle with a real F450 rotor's
#: inertia. The paper's J_r = 0.016 kg m^2 (about J_x) makes the rigid body's gyroscopic coupling
#: destabilise lateral hover (docs/simulation.md); it stays available in the eq (13) scenarios.
DEFAULT_SCENARIO = {"name": "default", "plant": {"model": "rigid", "rotor_inertia_kg_m2": 1.2e-5}}
from sitl_mock.timesync import Timesync
from sitl_mock.truth import TruthRecorder

SYSID, COMPID = 1, 1
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32  # MAVLink common; missing from older pymavlink
REPORT_EVERY_S = 10.0


@dataclass
class Battery:
    """A 4S pack drained by the collective thrust (crude; for SYS_STATUS/BATTERY_STATUS)."""

    capacity_mah: float = 5000.0
    consumed_mah: float = 0.0
    current_a: float = 0.5

    @property
    def remaining(self) -> float:
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return 4 * (3.6 + 0.6 * self.remaining) - 0.01 * self.current_a

    def update(self, thrust_norm: float, dt_s: float) -> None:
        self.current_a = 0.5 + 40.0 * thrust_norm**1.5
        self.consumed_mah += self.current_a * dt_s / 3.6


class RuntimeWind:
    """Wind switched on, changed or off in flight by the control endpoint's ``set_wind``.

    The model is the scenario's (:class:`sitl_mock.world.disturbances.WindDisturbance`: force
    ``drag_n_s_m * (v_wind - v)``, seeded 1-cos gusts along the steady direction), stated in the
    force it puts on a vehicle at rest: ``force_enu_n`` (N, world ENU) is the steady force
    (v_wind = force / drag), ``gust_n`` (N) the peak force a gust adds along it. The gusts are
    drawn from ``numpy.random.default_rng([seed, 12])`` starting at the command's simulation time,
    so the same command at the same time gives the same wind. Force 0 and gust 0 switch it off.
    """

    KEYS = {"cmd", "force_enu_n", "gust_n", "gust_duration_s", "gust_mean_interval_s", "drag_n_s_m", "seed"}

    def __init__(self) -> None:
        self.active: WindDisturbance | None = None
        self.request: dict | None = None
        self.hooked = False

    @staticmethod
    def _num(req: dict, key: str, default: float, lo: float, hi: float, lo_open: bool = False) -> float:
        v = req.get(key, default)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
        if not ok or (lo_open and v <= lo):
            raise ValueError(f"set_wind: {key} = {v!r}: allowed range {'(' if lo_open else '['}{lo}, {hi}]")
        return float(v)

    def set(self, req: dict, t_s: float, default_seed: int) -> None:
        extra = sorted(set(req) - self.KEYS)
        if extra:
            raise ValueError(f"set_wind: unknown key {extra[0]!r} (known: {sorted(self.KEYS - {'cmd'})})")
        f = req.get("force_enu_n", [0.0, 0.0, 0.0])
        if not (isinstance(f, (list, tuple)) and len(f) == 3 and all(
                isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and abs(a) <= 50 for a in f)):
            raise ValueError(f"set_wind: force_enu_n = {f!r}: must be a list of three numbers in [-50, 50] N")
        gust = self._num(req, "gust_n", 0.0, 0.0, 50.0)
        dur = self._num(req, "gust_duration_s", 2.0, 0.0, 60.0, lo_open=True)
        interval = self._num(req, "gust_mean_interval_s", 4.0, 0.0, 3600.0, lo_open=True)
        drag = self._num(req, "drag_n_s_m", 0.35, 0.0, 100.0, lo_open=True)
        seed = req.get("seed", default_seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
            raise ValueError(f"set_wind: seed = {seed!r}: must be an integer in [0, 2^31)")
        steady = math.hypot(*f)
        if gust > 0 and steady < 1e-9:
            raise ValueError(f"set_wind: force_enu_n = {list(f)!r}: must be non-zero when gust_n > 0 (it sets the "
                             "gusts' side)")
        if steady < 1e-9 and gust == 0:
            self.active, self.request = None, None
            return
        spec = WindSpec(tuple(a / drag for a in f), drag, t_s, math.inf,
                        GustSpec(gust / drag, dur, interval) if gust > 0 else None)
        self.active = WindDisturbance(spec, np.random.default_rng([seed, 12]), math.inf)
        self.request = {"force_enu_n": [float(a) for a in f], "gust_n": gust, "gust_duration_s": dur,
                        "gust_mean_interval_s": interval, "drag_n_s_m": drag, "seed": seed, "since_s": t_s}

    def force_at_rest_enu_n(self, t_s: float) -> list[float]:
        """The wind's force on a vehicle at rest now (N, ENU): steady + the gust in progress."""
        w = self.active
        if w is None:
            return [0.0, 0.0, 0.0]
        k = w.spec.drag_n_s_m
        return [k * a for a in w.wind_enu_m_s(t_s)]

    def describe(self, t_s: float) -> dict | None:
        if self.request is None:
            return None
        return {**self.request, "now_force_enu_n": self.force_at_rest_enu_n(t_s)}

    def __call__(self, state, dt_s: float) -> Wrench:
        return Wrench() if self.active is None else self.active(state, dt_s)


class Vehicle:
    """Everything behind the MAVLink links. ``run()`` is the real-time loop."""

    def __init__(self, cfg: MockConfig, scenario: Scenario, speed: float = 1.0, duration_s: float = 0.0,
                 verbose: bool = False):
        if not (math.isfinite(speed) and 0.05 <= speed <= 20.0):
            raise ConfigError(f"--speed {speed}: allowed range [0.05, 20]")
        if cfg.airframe and any(getattr(scenario.plant, k) != v for k, v in cfg.airframe.items()):
            # (main() builds the scenario with the airframe, so payload mass fractions are of its mass)
            scenario = replace(scenario, plant=replace(scenario.plant, **cfg.airframe))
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
        self.autopilot = Autopilot(self.params, pp.inertia_kg_m2, pp.max_torque_nm, pp.thrust_n_from_norm,
                                   self.statustext, attitude_neural=neural)
        cs = scenario.camera
        if scenario.source != "<dict>":  # a scenario file's camera section sets rate, noise and latency
            cfg = replace(cfg, camera=replace(cfg.camera, rate_hz=cs.rate_hz, pos_noise_m=cs.pos_noise_m,
                                              latency_s=cs.latency_s))
            self.cfg = cfg
        faults = CameraFaults(tuple((d.start_s, d.duration_s) for d in cs.dropouts),
                              tuple((r.t_s, r.jump_m, r.yaw_jump_rad) for r in cs.relocalisations))
        self.camera = VioCamera(cfg.camera, faults, np.random.default_rng([cfg.seed, 9])) if cfg.camera.enabled else None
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
        self.links: list[Link] = []
        self._param_queue: list[tuple[Link, str]] = []
        self._cam_sock: socket.socket | None = None
        self._odo_link = None
        self._odo_transport = None
        self._odo_last_t = -math.inf
        self._vio_api_mav = m.MAVLink(None, srcSystem=SYSID, srcComponent=MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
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

    def can_arm_now(self) -> bool:
        ap = self.autopilot
        return PREVENT_ARM not in REQUIREMENTS[ap.nav] and ap.can_run(ap.nav, self.t_s)

    # ------------------------------------------------------------------ physics
    def physics(self, n: int) -> None:
        plant, ap, est_ = self.plant, self.autopilot, self.estimator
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
                    ap.update(t, self.est, plant.on_ground)
                self.control = ap.control(t, self.est, inner_dt, i % self.pos_div == 0)
                self.battery.update(self.control.thrust_norm, inner_dt)
            if cam is not None and self.t_s + 1e-9 >= cam._next_t:
                st = plant.state
                cam.capture(self.t_s, self.mono_us(self.t_s), st.p_enu_m, st.v_enu_m_s, st.q_enu_flu,
                            st.omega_flu_rad_s)
            if self.truth_rec is not None and i % self.truth_div == 0:
                self._record_truth()
            plant.step(self.control.thrust_n, self.control.torque_flu_nm, self.dt_s)
            self.step_i += 1

    def _record_truth(self) -> None:
        st, e, ap = self.plant.state, self.est, self.autopilot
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
        t = self.t_s
        if self.camera is not None:
            for sample in self.camera.poll(t):
                self._send_camera(sample)
        for link in self.links:
            for name in link.due(t):
                msg = telemetry.ENCODERS[name](link.mav, self)
                if msg is not None:
                    link.send(msg)
        for _ in range(min(20, len(self._param_queue))):
            link, name = self._param_queue.pop(0)
            self._send_param(link, name)

    def _send_camera(self, sample: vo.VoSample) -> None:
        try:
            self._cam_sock.sendto(vo.encode(sample), (self.cfg.host, self.cfg.camera.port))
        except OSError:
            pass
        cam = self.cfg.camera
        if self._odo_link is None and not cam.odometry_on_api:
            return
        if cam.odometry_rate_hz > 0:  # a VIO board's ODOMETRY rate (30-50 Hz), decimated from the camera's
            t = self.t_s
            if t - self._odo_last_t < 1.0 / cam.odometry_rate_hz - 0.5 / cam.rate_hz:
                return
            self._odo_last_t = t
        fields = odometry_fields(sample)
        if self._odo_link is not None:
            mav, addr = self._odo_link
            try:
                self._odo_transport.sendto(mav.odometry_encode(**fields).pack(mav), addr)
                mav.seq = (mav.seq + 1) % 256
            except (OSError, AttributeError):
                pass
        if cam.odometry_on_api and self.links:  # the VIO component on the vehicle's link, as PX4 forwards it
            api, mav = self.links[0], self._vio_api_mav
            try:
                api.transport.sendto(mav.odometry_encode(**fields).pack(mav), api.remote)
                mav.seq = (mav.seq + 1) % 256
            except (OSError, AttributeError):
                pass

    def _send_param(self, link: Link, name: str) -> None:
        spec = self.params.spec(name)
        value, ptype = encode_value(spec, self.params[name])
        link.send(link.mav.param_value_encode(name.encode(), value, ptype, len(self.params.names),
                                              self.params.index(name)))

    # ------------------------------------------------------------------ input
    def on_message(self, link: Link, msg) -> None:
        handler = getattr(self, "_on_" + msg.get_type().lower(), None)
        if handler is None:
            return
        try:
            handler(link, msg)
        except Exception as exc:  # bad input never stops the vehicle; it is counted and logged
            self.dropped_bad += 1
            self.event("bad_input", f"{msg.get_type()}: {type(exc).__name__}: {exc}")
            if self.verbose:
                print(f"sitl-mock: rejected {msg.get_type()}: {type(exc).__name__}: {exc}", file=sys.stderr)

    @staticmethod
    def _for_us(msg) -> bool:
        return msg.target_system in (0, SYSID) and msg.target_component in (0, COMPID)

    def _on_set_attitude_target(self, link, msg) -> None:
        """mavlink_receiver.cpp handle_message_set_attitude_target: q + thrust, or rates + thrust."""
        if not self._for_us(msg):
            return
        mask = msg.type_mask
        attitude = not mask & m.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
        rates = not mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE and not (
            mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE)
        # thrust is 0 when ignored (PX4 publishes a zero-initialised setpoint); THRUST_BODY_SET uses
        # the body thrust vector instead (multicopter: collective = -thrust_body[2], FRD)
        if mask & ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET and attitude:
            thrust = -float(msg.thrust_body[2])
        else:
            thrust = 0.0 if mask & m.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE else float(msg.thrust)
        if not math.isfinite(thrust):
            raise ValueError(f"thrust {msg.thrust!r} is not finite")
        if attitude:
            q = np.asarray(msg.q, float)
            if not np.all(np.isfinite(q)):
                raise ValueError(f"q {list(q)} is not finite")
            yaw_rate = 0.0 if mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else float(msg.body_yaw_rate)
            self.autopilot.set_offboard(self.t_s, kind="attitude", q_d_enu_flu=q_enu_flu_from_q_ned_frd(
                quat_normalize(q)), thrust_norm=thrust, yaw_rate_enu_rad_s=-yaw_rate if math.isfinite(yaw_rate) else 0.0)
        elif rates:
            w = np.array([msg.body_roll_rate, msg.body_pitch_rate,
                          0.0 if mask & m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE else msg.body_yaw_rate])
            if not np.all(np.isfinite(w)):
                raise ValueError(f"body rates {list(w)} not finite")
            self.autopilot.set_offboard(self.t_s, kind="rates", rates_flu_rad_s=frd_to_flu(w), thrust_norm=thrust)

    def _on_set_position_target_local_ned(self, link, msg) -> None:
        """handle_message_set_position_target_local_ned, MAV_FRAME_LOCAL_NED only."""
        if not self._for_us(msg) or msg.coordinate_frame != m.MAV_FRAME_LOCAL_NED:
            return
        mask = msg.type_mask
        pos = None if mask & 0b111 else ned_to_enu(np.array([msg.x, msg.y, msg.z], float))
        vel = None if mask & 0b111000 else ned_to_enu(np.array([msg.vx, msg.vy, msg.vz], float))
        if pos is None and vel is None:
            return
        yaw = float("nan") if mask & 1024 else yaw_ned_to_enu(float(msg.yaw))
        self.autopilot.set_offboard(self.t_s, kind="position" if pos is not None else "velocity", p_enu_m=pos,
                                    v_enu_m_s=vel, yaw_enu_rad=yaw)

    def _on_manual_control(self, link, msg) -> None:
        """handle_message_manual_control: x pitch, y roll, z throttle (0..1000), r yaw."""
        if msg.target not in (0, SYSID) or int(self.params["COM_RC_IN_MODE"]) in (0, 4):
            return  # RcInMode: 0 = RC only (the mock has no RC), 4 = stick input disabled
        vals = [msg.x / 1000.0, msg.y / 1000.0, msg.z / 1000.0, msg.r / 1000.0]
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("non-finite stick value")
        x, y, z, r = (max(-1.0, min(1.0, v)) for v in vals)
        self.autopilot.set_sticks(self.t_s, Sticks(pitch=x, roll=y, throttle=max(0.0, z), yaw=r))

    def _on_odometry(self, link, msg) -> None:
        """handle_message_odometry: LOCAL_NED / LOCAL_FRD pose, stamped through TIMESYNC."""
        if msg.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
            self.event("odometry_rejected", f"Local frame {msg.frame_id} not supported")
            return
        if msg.estimator_type not in (m.MAV_ESTIMATOR_TYPE_UNKNOWN, m.MAV_ESTIMATOR_TYPE_VISION,
                                      m.MAV_ESTIMATOR_TYPE_VIO):
            # MOCAP goes to mocap_odometry, which EKF2 does not fuse; anything else is an error
            self.event("odometry_rejected", f"Estimator source {msg.estimator_type} not supported")
            return
        q = np.asarray(msg.q, float)
        yaw = None
        if np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5:
            yaw = float(euler_from_quat(quat_normalize(q))[2])
        t_vehicle_us = self.timesync.sync_stamp(int(msg.time_usec), self.t_us)
        self.estimator.fuse_vision(VisionSample(t_vehicle_us * 1e-6, np.array([msg.x, msg.y, msg.z], float), yaw,
                                                msg.frame_id, msg.reset_counter, int(msg.quality)))

    def _on_set_gps_global_origin(self, link, msg) -> None:
        """handle_message_set_gps_global_origin: sets the EKF origin (vision-only set-ups)."""
        if msg.target_system not in (0, SYSID) or self.cfg.position_source == "gps":
            return
        self.origin = (msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3)
        self.estimator.set_origin()
        self.event("origin", f"global origin set to {self.origin}")
        for lk in self.links:
            lk.send(telemetry.gps_global_origin(lk.mav, self))

    def _on_timesync(self, link, msg) -> None:
        """MavlinkTimesync: answer requests with our clock; filter answers to ours."""
        if msg.tc1 == 0:
            link.send(link.mav.timesync_encode(self.t_us * 1000, msg.ts1))
        elif msg.tc1 > 0:
            self.timesync.update(self.t_us, msg.tc1, msg.ts1)

    def _on_param_request_list(self, link, msg) -> None:
        if msg.target_system in (0, SYSID):
            self._param_queue.extend((link, n) for n in self.params.names)

    def _on_param_request_read(self, link, msg) -> None:
        if msg.target_system not in (0, SYSID):
            return
        names = self.params.names
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(link, names[msg.param_index])
        elif msg.param_id in names:
            self._send_param(link, msg.param_id)

    def _on_param_set(self, link, msg) -> None:
        """mavlink_parameters.cpp: value bytes reinterpreted for int32; echoed by PARAM_VALUE."""
        if msg.target_system not in (0, SYSID):
            return
        name = msg.param_id
        try:
            spec = self.params.spec(name)
        except ParamError:
            self.statustext(3, f"[pm] unknown param: {name}")
            return
        try:
            value = self.params.set(name, decode_value(spec, msg.param_value))
            self.autopilot.param_changed(name)
            self.event("param", f"{name} = {value}")
        except ParamError as exc:
            self.statustext(4, f"[pm] {exc}")
        for lk in self.links:
            self._send_param(lk, name)

    def _on_set_mode(self, link, msg) -> None:
        if msg.target_system in (0, SYSID) and msg.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            nav = nav_from_request((msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF)
            if nav is not None:
                self.autopilot.request_mode(self.t_s, nav)

    def _on_command_long(self, link, msg) -> None:
        self._command(link, msg, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7])

    def _on_command_int(self, link, msg) -> None:
        self._command(link, msg, [msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z])

    def _command(self, link: Link, msg, p: list[float]) -> None:
        """Commander::handle_command + MavlinkReceiver (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL)."""
        if msg.target_system not in (0, SYSID) or msg.target_component not in (0, COMPID):
            return
        cmd, ap, t = msg.command, self.autopilot, self.t_s
        pi = [int(round(x)) if math.isfinite(x) and abs(x) < 2**31 else 0 for x in p]  # NaN = "unset"
        result = MAV_RESULT_UNSUPPORTED
        after = None
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            result = ap.request_arm(t, pi[0] == 1, pi[1] == FORCE_MAGIC)
        elif cmd == m.MAV_CMD_DO_SET_MODE:
            nav = nav_from_request(pi[1], pi[2]) if pi[0] & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED else None
            if nav is None:
                self.statustext(4, f"Mode main={pi[1]} sub={pi[2]} not supported by sitl_mock")
                result = MAV_RESULT_DENIED
            else:
                result = ap.request_mode(t, nav)
        elif cmd == m.MAV_CMD_NAV_TAKEOFF:
            alt = None
            if math.isfinite(p[6]) and ap.home_enu_m is not None:
                alt = p[6] - (self.origin[2] + ap.home_enu_m[2])
            result = ap.request_takeoff(t, alt)
        elif cmd == m.MAV_CMD_NAV_LAND:
            result = ap.request_mode(t, Nav.AUTO_LAND)
        elif cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = ap.request_mode(t, Nav.AUTO_RTL)
        elif cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = MAV_RESULT_ACCEPTED, "AUTOPILOT_VERSION"
        elif cmd == m.MAV_CMD_REQUEST_MESSAGE:
            name = next((k for k in telemetry.ENCODERS if getattr(m, f"MAVLINK_MSG_ID_{k}") == pi[0]), None)
            if name is None:
                result = MAV_RESULT_UNSUPPORTED
            elif telemetry.ENCODERS[name](link.mav, self) is None:
                result = MAV_RESULT_FAILED  # e.g. HOME_POSITION before there is a home
            else:
                result, after = MAV_RESULT_ACCEPTED, name
        elif cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = MAV_RESULT_ACCEPTED if link.set_interval(pi[0], p[1] if math.isfinite(p[1]) else 0) else MAV_RESULT_UNSUPPORTED
        elif cmd == m.MAV_CMD_GET_MESSAGE_INTERVAL:
            link.send(link.mav.message_interval_encode(pi[0], int(interval_us(link, pi[0]))))
            result = MAV_RESULT_ACCEPTED
        link.send(link.mav.command_ack_encode(cmd, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
        if after:
            link.send(telemetry.ENCODERS[after](link.mav, self))

    # ------------------------------------------------------------------ control endpoint
    def control_request(self, req: dict) -> dict:
        """JSON control endpoint (tests): status, payloads, camera faults, shutdown."""
        cmd = req.get("cmd")
        if cmd in ("status", "truth"):
            st, ap, e = self.plant.state, self.autopilot, self.est
            cam = self.camera
            return {"ok": True, "t_s": self.t_s, "armed": ap.armed, "nav_state": nav_name(ap.nav),
                    "user_mode": nav_name(ap.user_mode), "failsafe": ap.failsafe_action.name, "landed": ap.landed,
                    "p_enu_m": st.p_enu_m.tolist(), "v_enu_m_s": st.v_enu_m_s.tolist(),
                    "q_enu_flu": st.q_enu_flu.tolist(), "on_ground": self.plant.on_ground,
                    "mass_kg": self.plant.mass_kg,
                    "airframe": self.cfg.airframe_name or ("scenario" if not self.cfg.airframe else "unnamed"),
                    "hover_thrust_norm": self.plant.params.thrust_norm_from_n(
                        self.plant.mass_kg * self.plant.params.gravity_m_s2),
                    "wind": self.wind.describe(self.t_s),
                    "estimate": {"p_enu_m": e.p_enu_m.tolist(), "xy_valid": e.xy_valid, "z_valid": e.z_valid,
                                 "global_valid": e.global_valid, "ev_fusing": e.ev_fusing,
                                 "reset_counter": e.reset_counter,
                                 "yaw_misalignment_rad": self.estimator.yaw_misalignment_rad(),
                                 "ev_sample_age_s": self.estimator.last_sample_age_s},
                    "timesync_converged": self.timesync.converged, "rtf": self.rtf, "cpu": self.cpu_load,
                    "lost_s": self.lost_s,
                    "camera": None if cam is None else {
                        "sent": cam.sent, "dropped": cam.dropped, "reset_counter": cam.reset_counter,
                        "frame_yaw_deg": self.cfg.camera.frame_yaw_deg, "clock": self.cfg.camera.clock,
                        "clock_reboots": cam.clock.reboots,
                        # the VIO clock minus this machine's CLOCK_MONOTONIC now (s): what a companion maps
                        "clock_offset_now_s": (cam.clock.now_us(int(time.monotonic() * 1e6), jitter=False)
                                               - int(time.monotonic() * 1e6)) * 1e-6}}
        if cmd == "attach_payload":
            self.plant.attach_payload(float(req["mass_kg"]), req.get("offset_flu_m", (0.0, 0.0, 0.0)),
                                      str(req.get("name", "payload")))
        elif cmd == "release_payload":
            if not self.plant.release_payload(str(req.get("name", "payload"))):
                return {"ok": False, "error": f"no payload named {req.get('name', 'payload')!r}"}
        elif cmd == "set_wind":
            self.wind.set(req, self.t_s, self.cfg.seed)
            if not self.wind.hooked:  # (no hook before: hooks cost a state build per physics step)
                self.plant.add_disturbance(self.wind)
                self.wind.hooked = True
        elif cmd == "camera_cut":
            if self.camera is None:
                return {"ok": False, "error": "camera disabled (camera.enabled: false)"}
            d = req.get("duration_s")
            self.camera.cut_until_s = math.inf if d is None else self.t_s + float(d)
        elif cmd == "camera_restore":
            if self.camera is not None:
                self.camera.cut_until_s = -math.inf
        elif cmd == "camera_reset":
            if self.camera is not None:
                st = self.plant.state
                p_c, r_wc, _, _ = self.camera._camera_pose(st.p_enu_m, st.v_enu_m_s, st.q_enu_flu, st.omega_flu_rad_s)
                self.camera._rebase(p_c, r_wc)
                self.camera._bump_reset(self.t_s)
        elif cmd == "camera_reboot":
            if self.camera is None:
                return {"ok": False, "error": "camera disabled (camera.enabled: false)"}
            st = self.plant.state
            self.camera.reboot(self.t_s, self.mono_us(self.t_s), st.p_enu_m, st.v_enu_m_s, st.q_enu_flu,
                               st.omega_flu_rad_s)
        elif cmd == "shutdown":
            self._stop.set()
        else:
            return {"ok": False, "error": f"unknown cmd {cmd!r}; known: status, attach_payload, release_payload, "
                                          "set_wind, camera_cut, camera_restore, camera_reset, camera_reboot, shutdown"}
        self.event("control", json.dumps(req))
        return {"ok": True, "t_s": self.t_s}

    # ------------------------------------------------------------------ loop
    async def run(self) -> dict:
        loop = asyncio.get_running_loop()
        host = self.cfg.host
        for lc in (self.cfg.api, self.cfg.gcs):
            link = Link(lc, host, self.on_message, SYSID, COMPID)
            await loop.create_datagram_endpoint(lambda link=link: link, local_addr=(host, lc.listen_port))
            self.links.append(link)
        self._cam_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._cam_sock.setblocking(False)
        if self.camera is not None and self.cfg.camera.odometry_port:
            mav = m.MAVLink(None, srcSystem=SYSID, srcComponent=MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
            mav.robust_parsing = True
            self._odo_link = (mav, (host, self.cfg.camera.odometry_port))
            vehicle = self

            class VioPort(asyncio.DatagramProtocol):
                """The VIO component's own port: ODOMETRY out; TIMESYNC requests answered on its clock."""

                def datagram_received(self, data, addr):
                    cam = vehicle.camera
                    if not vehicle.cfg.camera.timesync or cam is None:
                        return
                    for msg in mav.parse_buffer(data) or []:
                        if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                            now_ns = cam.clock.now_us(int(time.monotonic() * 1e6), jitter=False) * 1000
                            vehicle._odo_transport.sendto(mav.timesync_encode(now_ns, msg.ts1).pack(mav), addr)
                            mav.seq = (mav.seq + 1) % 256

            self._odo_transport, _ = await loop.create_datagram_endpoint(VioPort, local_addr=(host, 0))
        if self.cfg.control_port:
            vehicle = self

            class Control(asyncio.DatagramProtocol):
                def connection_made(self, transport):
                    self.transport = transport

                def datagram_received(self, data, addr):
                    try:
                        reply = vehicle.control_request(json.loads(data))
                    except (ValueError, KeyError, TypeError) as exc:
                        reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                    self.transport.sendto(json.dumps(reply).encode(), addr)

            await loop.create_datagram_endpoint(Control, local_addr=(host, self.cfg.control_port))
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, self._stop.set)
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
        if self.truth_rec:
            self.truth_rec.finish()
        if self._cam_sock:
            self._cam_sock.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl-mock", description=__doc__.split("\n")[0])
    p.add_argument("--config", help="mock config YAML (or a name in configs/mock/, e.g. 'vision')")
    p.add_argument("--scenario", help="scenario YAML (configs/scenarios/): wind, payloads, camera faults")
    p.add_argument("--speed", type=float, default=1.0, help="simulation speed relative to real time (default 1)")
    p.add_argument("--vision", action="store_true", help="vision-only position source (GPS off, EKF2_EV_CTRL)")
    p.add_argument("--api-port", type=int, help="offboard-API link listen port (PX4: 14580)")
    p.add_argument("--api-remote-port", type=int, help="offboard-API link remote port (PX4: 14540)")
    p.add_argument("--gcs-port", type=int, help="GCS link listen port (PX4: 18570)")
    p.add_argument("--gcs-remote-port", type=int, help="GCS link remote port (PX4: 14550)")
    p.add_argument("--camera-port", type=int, help="UDP port of the companion for VIO datagrams (default 14660)")
    p.add_argument("--no-camera", action="store_true", help="no VIO camera")
    p.add_argument("--odometry-port", type=int, help="also send the camera as MAVLink ODOMETRY to this port")
    p.add_argument("--camera-clock", choices=("own", "monotonic"),
                   help="camera stamps: its own clock (default: since boot + offset, drifting) or CLOCK_MONOTONIC")
    p.add_argument("--control-port", type=int, help="JSON control endpoint UDP port (0: off; default 14670)")
    p.add_argument("--truth", metavar="MCAP", help="write ground truth to this MCAP file")
    p.add_argument("--attitude-controller", choices=("px4", "neural_fxsmc"))
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="PX4 parameter override")
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float, default=0.0, help="stop after this much simulation time (s)")
    p.add_argument("--json", action="store_true", help="print the run summary as JSON on stdout at exit")
    p.add_argument("-v", "--verbose", action="store_true", help="echo STATUSTEXT on stderr")
    return p


def config_from_args(args) -> MockConfig:
    cfg = load_config(args.config)
    kw = {}
    if args.vision:
        kw["position_source"] = "vision"
    for flag, link, field_ in (("api_port", "api", "listen_port"), ("api_remote_port", "api", "remote_port"),
                               ("gcs_port", "gcs", "listen_port"), ("gcs_remote_port", "gcs", "remote_port")):
        v = getattr(args, flag)
        if v is not None:
            if not 1 <= v <= 65535:
                raise ConfigError(f"--{flag.replace('_', '-')} {v}: allowed range [1, 65535]")
            kw[link] = replace(kw.get(link, getattr(cfg, link)), **{field_: v})
    cam = cfg.camera
    if args.camera_port is not None:
        cam = replace(cam, port=args.camera_port)
    if args.odometry_port is not None:
        cam = replace(cam, odometry_port=args.odometry_port)
    if args.no_camera:
        cam = replace(cam, enabled=False)
    if args.camera_clock is not None:
        cam = replace(cam, clock=args.camera_clock)
    kw["camera"] = cam
    if args.control_port is not None:
        kw["control_port"] = args.control_port
    if args.truth:
        kw["truth_path"] = args.truth
    if args.attitude_controller:
        kw["attitude_controller"] = args.attitude_controller
    if args.seed is not None:
        kw["seed"] = args.seed
    params = dict(cfg.params)
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"--param {item!r}: expected NAME=NUMBER") from None
        if not sep:
            raise ConfigError(f"--param {item!r}: expected NAME=NUMBER")
    kw["params"] = params
    return replace(cfg, **kw)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = config_from_args(args)
        overrides = dict(cfg.airframe) or None  # the config's airframe replaces the scenario's plant keys
        scenario = (load_scenario(args.scenario, overrides) if args.scenario
                    else Scenario.from_dict(DEFAULT_SCENARIO, plant_overrides=overrides))
        vehicle = Vehicle(cfg, scenario, args.speed, args.duration, args.verbose)
    except (ConfigError, ScenarioError, ParamError, ValueError) as exc:
        print(f"sitl-mock: {exc}", file=sys.stderr)
        return 2
    try:
        summary = asyncio.run(vehicle.run())
    except OSError as exc:
        print(f"sitl-mock: cannot open a port: {exc}", file=sys.stderr)
        return 1
    finally:
        vehicle.close()
    print(f"sitl-mock: exit after {summary['sim_s']} s simulated in {summary['wall_s']} s: rtf {summary['rtf']}, "
          f"cpu {summary['cpu']}, lost {summary['lost_s']} s", file=sys.stderr)
    if args.json:
        print(json.dumps(summary))
    return 0
