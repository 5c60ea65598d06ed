"""Offline closed-loop simulator: a controller cascade on the plant of ``sitl_mock.world.plant``.

One process, no clocks in the loop, deterministic for a scenario seed, faster than real time.
The vehicle starts at rest at the scenario's ``start_enu_m`` (default the origin, on the ground at
z = 0), yaw ``start_yaw_enu_rad``, every adaptive estimate at its initial value (eps_hat = 0);
Neural-FxSMC is never given m or g. A take-off ramp (``takeoff_s``) starts where the vehicle is.

Loop (plant at ``1 / scenario.dt_s``, 1 kHz by default):

- every ``position_every`` plant steps the position controller (``controllers`` below) turns the
  observed state (``sitl_mock.world.scenario.SensorModel``: noise, latency) and the reference into a
  thrust + attitude target (:class:`companion.control.cascade.AttitudeTarget`);
- every ``attitude_every`` plant steps the inner loop turns it into torques: the paper's attitude
  Neural-FxSMC (eq 20-22, ``inner="paper"``) or the PX4-like attitude P + rate PID
  (``inner="px4"``, what PX4 runs on the real vehicle);
- the plant integrates one RK4 step with the commands held (zero-order hold).

The scenario's ``controller:`` section (optional; :class:`LoopSettings`, validated here) sets up
the companion side the way the vehicle runs it::

    controller:
      position_rate_hz: 100      # the daemon's rate (default: SimOptions.position_rate_hz)
      attitude_rate_hz: 250      # PX4's attitude/rate loops (default: SimOptions.attitude_rate_hz)
      record_rate_hz: 50         # trace sampling (default: SimOptions.record_rate_hz)
      hover_thrust_init: 0.5     # MPC_THR_HOVER in the output unit: Neural-FxSMC's eps_hat[z] starts at
                                 # minus it (as the daemon), the PX4 loop's hover estimator starts at it,
                                 # FxSMC / CSMC take it as their nominal hover thrust m0 g0
      vo: {rate_hz: 60, latency_s: 0.045, pos_noise_m: 0.002, vel_noise_m_s: 0.01, phase_s: 0.0}
      px4_gains: {att_p: 1.1, rate_p: 0.8, rate_i: 1.0, rate_d: 1.2}   # x PX4's defaults (inner loop)
      px4_rate_int_limit: 0.3    # MC_RR/PR/YR_INT_LIM: the rate integrators' limit as a fraction of the
                                 # torque limit (default: RateGains.int_limit_rad_s2 times the inertia)
      merge_plant_steps: true    # one RK4 step of 2 dt_s where nothing reads or changes the state at the
                                 # step between (no controller, VO sample or record): ~1/3 fewer steps

With ``vo`` the position controller reads only VO samples: the true position and velocity taken
every ``1 / rate_hz`` (from ``phase_s``), with Gaussian noise, delivered ``latency_s`` later; each
position step uses the newest sample delivered by then (the daemon's estimate holds the last
pose). The inner loop keeps reading the ``sensor`` model (PX4 flies its attitude on the IMU).

Controllers (``controller=``): ``neural-fxsmc`` (H1's PositionCascade), ``fxsmc`` (FxSMC [14],
reconstructed), ``csmc`` (CSMC [1]), ``csmc-nn`` (CSMC + RBFN), ``px4`` (PX4-like position loop;
inner loop always PX4-like). ``network=False`` is the ablation: Neural-FxSMC with W_hat held at 0
(eps_hat still adapts). Thrust is in newtons or normalised per the controller config; the plant
converts normalised thrust with its thrust curve.

Metrics (:class:`SimMetrics`) are computed over the evaluation window, from the end of the
take-off ramp (``trajectory.takeoff_s``) to the end: ``mse_m2`` = mean of |p - p_ref|^2 (the
paper's "MSE (m)" in Table I), per-axis MSE, RMSE, max error, thrust statistics (mean, std, min,
max in the output unit and newtons; ``thrust_cmd_peak`` before clamping), mean |roll_d|,
|pitch_d|, peak torque (after and before clamping), the chattering index (total variation of the
thrust and torque commands per second), the saturated fraction, and the real-time factor.
"""

from __future__ import annotations

import copy
import math
from collections import deque
import pathlib
import sys
import time
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np

from companion.config import ControllerConfig, load_controller_config, load_yaml, parse_controller_config
from companion.control import baselines
from companion.control.baselines import attitude_target
from companion.control.cascade import AttitudeNeuralFxSMC, AttitudeTarget, PositionCascade, Reference
from sitl_mock.world.px4_like import AttitudeGains, AttitudeLoop, HoverThrustParams, PositionControl, RateGains
from companion.trajectory import from_spec
from companion.validate import FILE, Flag, Num, Reader, default_of, setting
from sitl_mock.world.scenario import Scenario, SensorSpec, load_scenario

REPO = pathlib.Path(__file__).resolve().parents[2]
BASE_CONFIG = REPO / "configs" / "sim.yaml"
TUNED_DIR = REPO / "configs" / "tuned"
CONTROLLERS = ("neural-fxsmc", "fxsmc", "csmc", "csmc-nn", "px4")
INNER_LOOPS = ("paper", "px4")


@dataclass(frozen=True)
class SimOptions:
    """How to run a scenario. ``config``: controller YAML (default: ``configs/sim.yaml`` with the
    tuned overrides of ``configs/tuned/neural-fxsmc.yaml``, :func:`load_tuned_config`);
    ``position_rate_hz`` / ``attitude_rate_hz``: controller rates (divide the plant rate);
    ``record_rate_hz``: trace sampling; ``duration_s`` / ``seed``: override the scenario's."""

    controller: str = "neural-fxsmc"
    inner: str | None = None  # default: "paper" (px4 for the px4 controller)
    config: str | pathlib.Path | None = None  # None: configs/sim.yaml + configs/tuned/neural-fxsmc.yaml
    tuned: dict | None = None  # baseline gain overrides; None: configs/tuned/<controller>.yaml
    network: bool = True
    position_rate_hz: float = 200.0
    attitude_rate_hz: float = 1000.0
    record_rate_hz: float = 100.0
    duration_s: float | None = None
    seed: int | None = None
    stop_on_divergence: bool = True
    divergence_m: float = 100.0  # |p - p_ref| beyond which the run is stopped as diverged
    stop_on_crash: bool = False  # stop at a crash: tilt > crash_tilt_deg, ground contact after the take-off
    # ramp + 1 s (after a lift-off: "crash: ground"; never airborne: "no take-off"), a non-finite command
    crash_tilt_deg: float = 60.0


@dataclass(frozen=True)
class SimTrace:
    """Time series at ``record_rate_hz``. World ENU / body FLU; angles rad; thrust in the
    controller's output unit (``thrust_n``: newtons applied); (N, 3) arrays unless noted."""

    t_s: np.ndarray
    p_enu_m: np.ndarray
    p_ref_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    euler_rad: np.ndarray
    euler_d_rad: np.ndarray
    thrust: np.ndarray  # (N,)
    thrust_cmd: np.ndarray  # (N,) before clamping
    thrust_n: np.ndarray  # (N,) applied to the plant
    torque_nm: np.ndarray
    torque_cmd_nm: np.ndarray
    S: np.ndarray
    eps_hat: np.ndarray
    w_norm: np.ndarray
    hover_thrust: np.ndarray  # (N,) the controller's hover-thrust estimate (-eps_hat[z] for Neural-FxSMC)
    mass_kg: np.ndarray  # (N,) plant mass (payloads)
    saturated: np.ndarray  # (N,) bool


@dataclass(frozen=True)
class SimMetrics:
    eval_from_s: float
    mse_m2: float
    mse_axis_m2: tuple[float, float, float]
    rmse_m: float
    max_err_m: float
    final_err_m: float
    thrust_mean: float
    thrust_std: float
    thrust_min: float
    thrust_max: float
    thrust_cmd_peak: float
    thrust_unit: str
    roll_d_mean_abs_rad: float
    pitch_d_mean_abs_rad: float
    tilt_max_rad: float
    torque_peak_nm: float
    torque_cmd_peak_nm: float
    chatter_thrust_per_s: float
    chatter_torque_per_s: float
    saturated_fraction: float
    hover_thrust_final: float
    nonfinite_commands: int
    diverged: bool
    stopped: str = ""  # why it ended early: "", "diverged", "crash: tilt", "crash: ground", "crash: nan", "no take-off"


@dataclass(frozen=True)
class SimResult:
    scenario: str
    controller: str
    inner: str
    network: bool
    seed: int
    duration_s: float
    wall_s: float
    real_time_factor: float
    metrics: SimMetrics
    trace: SimTrace

    def summary(self) -> dict:
        """JSON-serialisable summary (no trace)."""
        return {"scenario": self.scenario, "controller": self.controller, "inner": self.inner,
                "network": self.network, "seed": self.seed, "duration_s": self.duration_s,
                "wall_s": round(self.wall_s, 3), "real_time_factor": round(self.real_time_factor, 2),
                "metrics": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.metrics).items()}}


# ------------------------------------------------------------------------- tuned gains
def tuned_path(controller: str) -> pathlib.Path:
    return TUNED_DIR / f"{controller}.yaml"


def read_overrides(controller: str) -> dict[str, Any]:
    """The tuned overrides of ``controller`` ({} when it has not been tuned)."""
    p = tuned_path(controller)
    if not p.exists():
        return {}
    # a tuning record (companion/commands/tune.py writes it): only its ``overrides`` are read here
    return dict(Reader(load_yaml(p), str(p), "", FILE).sub("overrides").data)


def apply_overrides(raw: dict, overrides: dict[str, Any]) -> dict:
    out = copy.deepcopy(raw)
    for key, value in overrides.items():
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node[part]
        node[parts[-1]] = value
    return out


def load_tuned_config(base: str | pathlib.Path = BASE_CONFIG, overrides: dict[str, Any] | None = None) -> ControllerConfig:
    """``configs/sim.yaml`` with the tuned Neural-FxSMC overrides (``configs/tuned/neural-fxsmc.yaml``)."""
    ov = read_overrides("neural-fxsmc") if overrides is None else overrides
    return parse_controller_config(apply_overrides(load_yaml(base), ov), source=f"{base} + tuned overrides")


# ------------------------------------------------------------------------- loop settings
_GAIN_KEYS = ("att_p", "rate_p", "rate_i", "rate_d")
_GAIN = Num(0.1, 10.0)
_RATE = Num(1.0, 10000.0, unit="Hz")


@dataclass(frozen=True)
class VoSettings:
    """The VO the position controller reads (module docstring): sample rate (Hz), latency (s),
    noise standard deviations (m, m/s), time of the first sample (s)."""

    rate_hz: float = setting(Num(1.0, 1000.0, unit="Hz"))
    latency_s: float = setting(Num(0.0, 1.0, unit="s"), 0.0)
    pos_noise_m: float = setting(Num(0.0, 1.0, unit="m"), 0.0)
    vel_noise_m_s: float = setting(Num(0.0, 10.0, unit="m/s"), 0.0)
    phase_s: float = setting(Num(0.0, 1.0, unit="s"), 0.0)


@dataclass(frozen=True)
class LoopSettings:
    """A scenario's ``controller:`` section (module docstring). ``None``: not given."""

    position_rate_hz: float | None = setting(_RATE, None)
    attitude_rate_hz: float | None = setting(_RATE, None)
    record_rate_hz: float | None = setting(Num(0.1, 10000.0, unit="Hz"), None)
    hover_thrust_init: float | None = setting(Num(0.0, 1e4), None)
    vo: VoSettings | None = None
    px4_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # att_p, rate_p, rate_i, rate_d
    px4_rate_int_limit: float | None = setting(Num(0.0, 1.0), None)
    merge_plant_steps: bool = setting(Flag(), False)

    @classmethod
    def from_scenario(cls, sc: Scenario) -> "LoopSettings":
        """Read through ``companion.validate``: errors name the scenario file and ``controller.<key>``."""
        r = Reader(sc.controller or {}, sc.source, "controller", FILE)
        vo = r.sub("vo").read(VoSettings) if r.has("vo") else None
        gains = default_of(cls, "px4_gains")
        if r.has("px4_gains"):
            g = r.sub("px4_gains")
            gains = tuple(g.get(k, _GAIN, d) for k, d in zip(_GAIN_KEYS, gains))
        r.raw("vo", None), r.raw("px4_gains", None)
        return r.read(cls, vo=vo, px4_gains=gains)


class _VoSampler:
    """VO samples of the true state (``LoopSettings.vo``): taken on the plant's time grid every
    ``1 / rate_hz`` from ``phase_s``, noise added, delivered ``latency_s`` later."""

    def __init__(self, vo: VoSettings, rng: np.random.Generator, p0: np.ndarray):
        self.vo, self.rng = vo, rng
        self._period = 1.0 / vo.rate_hz
        self._next_t = vo.phase_s
        self._pending: deque = deque()
        self.p_enu_m, self.v_enu_m_s = np.array(p0, float), np.zeros(3)  # before the first sample: at rest

    def due(self, t_s: float) -> bool:
        return t_s >= self._next_t - 1e-9

    def sample(self, t_s: float, p_enu_m: np.ndarray, v_enu_m_s: np.ndarray) -> None:
        n = self.rng.standard_normal(6)
        self._pending.append((t_s + self.vo.latency_s, p_enu_m + self.vo.pos_noise_m * n[:3],
                              v_enu_m_s + self.vo.vel_noise_m_s * n[3:]))
        while self._next_t <= t_s + 1e-9:
            self._next_t += self._period

    def latest(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            _, self.p_enu_m, self.v_enu_m_s = self._pending.popleft()
        return self.p_enu_m, self.v_enu_m_s


# ----------------------------------------------------------------------------- controllers
class _PX4Position:
    """Adapter: the PX4-like position loop behind PositionCascade's ``step`` interface.
    Its diagnostics ``S`` is the velocity error (v - v_sp). ``hover_init``: MPC_THR_HOVER in the
    output unit (default half the config's thrust_max)."""

    pc_tilt = math.radians(45.0)

    def __init__(self, config: ControllerConfig, hover_init: float | None = None):
        out = config.output
        self.thrust_unit = "N" if out.thrust_unit == "newton" else "normalized"
        tmax = out.thrust_max
        self._limits = (0.0, tmax, math.tan(self.pc_tilt))
        h0 = 0.5 * tmax if hover_init is None else hover_init
        self.pc = PositionControl(max_thrust=tmax, hover=HoverThrustParams(initial=h0, min_value=0.1 * tmax,
                                                                           max_value=0.9 * tmax))
        self._v_prev: np.ndarray | None = None
        self._a = np.zeros(3)

    def step(self, p_enu_m, v_enu_m_s, ref: Reference, dt_s: float, adapt: bool = True, landed: bool = False):
        if self._v_prev is not None:
            raw = (v_enu_m_s - self._v_prev) / dt_s
            self._a = self._a + (dt_s / (dt_s + 1 / (2 * math.pi * 5.0))) * (raw - self._a)
        self._v_prev = np.array(v_enu_m_s, float)
        t = self.pc.update(p_enu_m, v_enu_m_s, self._a, 0.0, ref.p_enu_m, ref.v_enu_m_s, ref.a_enu_m_s2,
                           ref.yaw_enu_rad, dt_s, landed)
        # PX4 already limited tilt (45 deg) and thrust: the conversion only maps the vector to angles
        return attitude_target(t.thrust_vec_enu, ref.yaw_enu_rad, self._limits, self.thrust_unit,
                               v_enu_m_s - t.vel_sp_enu_m_s, t.hover_thrust)


def make_position_controller(name: str, config: ControllerConfig, tuned: dict | None = None,
                             hover_init: float | None = None):
    """Position controller ``name`` (see :data:`CONTROLLERS`) with the step interface of
    :class:`PositionCascade`: ``step(p, v, ref, dt_s, adapt=True) -> AttitudeTarget``.
    ``tuned``: baseline gain overrides (None: ``configs/tuned/<name>.yaml`` if it exists).
    ``hover_init``: MPC_THR_HOVER in the output unit, the only model knowledge any of them is
    given: Neural-FxSMC's eps_hat[z] starts at minus it, the PX4 loop's hover estimator at it,
    FxSMC and CSMC use it as their nominal hover thrust (m0 g0, g0 = 9.8); None: the defaults
    (eps_hat = 0; half of thrust_max; the Sec IV vehicle's 2.3 kg)."""
    if name == "neural-fxsmc":
        cascade = PositionCascade(config)
        if hover_init is not None:
            snap = cascade.snapshot()
            cascade.restore(replace(snap, eps_hat=np.array([snap.eps_hat[0], snap.eps_hat[1], -hover_init])))
        return cascade
    if name == "px4":
        return _PX4Position(config, hover_init)
    gains = read_overrides(name) if tuned is None else tuned
    if hover_init is not None and name in ("fxsmc", "csmc"):
        nominal = baselines.NominalModel(hover_init / 9.8, 9.8)
        cls = baselines.FxSMC if name == "fxsmc" else baselines.CSMC
        gcls = baselines.FxSMCGains if name == "fxsmc" else baselines.CSMCGains
        return cls(config, gcls(**dict(gains or {})), nominal)
    return baselines.make(name, config, gains)


class _Inner:
    """Inner loop: AttitudeTarget + state -> torques (N m) and the torques before clamping.
    The PX4-like loop is given the plant's bare inertia (its rate gains are tuned to the airframe,
    as a flying PX4 vehicle's are), PX4's default gains times ``gain_scale`` (att P, rate P, I, D)
    and the plant's torque limit (PX4's normalised +-1); ``int_limit``: the rate integrators'
    limit as a fraction of that torque limit (PX4's MC_*R_INT_LIM; None: RateGains' default)."""

    def __init__(self, kind: str, config: ControllerConfig, plant_params, gain_scale=(1.0, 1.0, 1.0, 1.0),
                 int_limit: float | None = None):
        self.kind = kind
        if kind == "paper":
            self.att = AttitudeNeuralFxSMC(config)
        else:
            ka, kp, ki, kd = gain_scale
            ag, rg = AttitudeGains(), RateGains()
            ag = replace(ag, p_rad_s_per_rad=tuple(ka * v for v in ag.p_rad_s_per_rad))
            rg = replace(rg, p=tuple(kp * v for v in rg.p), i=tuple(ki * v for v in rg.i), d=tuple(kd * v for v in rg.d))
            if int_limit is not None:
                rg = replace(rg, int_limit_rad_s2=tuple(int_limit * plant_params.max_torque_nm / j
                                                        for j in plant_params.inertia_kg_m2))
            self.loop = AttitudeLoop(plant_params.inertia_kg_m2, ag, rg, torque_limit_nm=float(plant_params.max_torque_nm))
        self.last_diag = None

    def step(self, q, omega, target: AttitudeTarget, dt_s: float, landed: bool):
        if self.kind == "paper":
            cmd = self.att.step(q, omega, target.euler_d_rad, dt_s, adapt=not landed)
            self.last_diag = cmd.attitude
            return cmd.torque_flu_nm, cmd.torque_cmd_nm
        out = self.loop.step(q, omega, target.q_enu_flu_d, dt_s, landed=landed)
        return out.torque_flu_nm, out.torque_flu_nm


def _thrust_n(thrust: float, config: ControllerConfig, plant) -> float:
    if config.output.thrust_unit == "newton":
        return thrust
    return plant.params.thrust_n_from_norm(thrust)


# ------------------------------------------------------------------------------------- run
def run(scenario: Scenario | str | pathlib.Path, options: SimOptions = SimOptions(),
        config: ControllerConfig | None = None, progress: bool = False) -> SimResult:
    """Fly ``scenario`` with ``options``; returns a :class:`SimResult` (trace + metrics)."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if options.controller not in CONTROLLERS:
        raise ValueError(f"controller = {options.controller!r}: allowed values {list(CONTROLLERS)}")
    inner_kind = options.inner or ("px4" if options.controller == "px4" else "paper")
    if inner_kind not in INNER_LOOPS:
        raise ValueError(f"inner = {inner_kind!r}: allowed values {list(INNER_LOOPS)}")
    loop = LoopSettings.from_scenario(sc)
    cfg = config or (load_tuned_config() if options.config is None else load_controller_config(options.config))
    seed = sc.seed if options.seed is None else options.seed
    duration = sc.duration_s if options.duration_s is None else options.duration_s
    if seed != sc.seed:
        sc = replace(sc, seed=seed)

    dt = sc.dt_s
    rate = 1.0 / dt
    pos_every = _divider(rate, loop.position_rate_hz or options.position_rate_hz, "position_rate_hz")
    att_every = _divider(rate, loop.attitude_rate_hz or options.attitude_rate_hz, "attitude_rate_hz")
    rec_every = _divider(rate, loop.record_rate_hz or options.record_rate_hz, "record_rate_hz")

    plant = sc.make_plant()
    traj = from_spec(sc.trajectory or {"type": "setpoint"}, tuple(plant.state.p_enu_m), source=sc.source)
    sensor = sc.sensor_model()
    sensor_every_step = sc.sensor != SensorSpec()  # its latency buffer needs every state
    vo = None if loop.vo is None else _VoSampler(loop.vo, np.random.default_rng([seed, 3]), plant.state.p_enu_m)
    pos_ctl = make_position_controller(options.controller, cfg, options.tuned, loop.hover_thrust_init)
    inner = _Inner(inner_kind, cfg, plant.params, loop.px4_gains, loop.px4_rate_int_limit)
    sub = getattr(pos_ctl, "subsystem", None)
    if not options.network:
        if sub is None:
            raise ValueError(f"network=False (W_hat held at 0) needs a controller with a network, not {options.controller!r}")
        _zero_network(sub)

    n_steps = int(round(duration * rate))
    n_rec = n_steps // rec_every + 1
    rec = {k: np.zeros((n_rec, 3)) for k in ("p", "pr", "v", "eu", "eud", "tq", "tqc", "S", "eps", "wn")}
    rec1 = {k: np.zeros(n_rec) for k in ("thr", "thrc", "thrn", "hov", "mass", "sat")}
    tv_thrust = tv_torque = 0.0
    prev_thrust = prev_torque = None
    target = None
    ref = None
    torque = torque_cmd = np.zeros(3)
    thrust_n = 0.0
    nonfinite = 0
    diverged = False
    stopped = ""
    crash_cos = math.cos(math.radians(options.crash_tilt_deg))
    airborne_from = float(sc.trajectory.get("takeoff_s", 0.0)) + 1.0 if sc.trajectory else 1.0
    pos_dt = dt * pos_every
    att_dt = dt * att_every
    is_px4 = options.controller == "px4"
    t_wall = time.perf_counter()
    k_rec = 0
    last_progress = t_wall
    obs = None
    merge = loop.merge_plant_steps and not sensor_every_step
    was_airborne = False
    merged = False
    for k in range(n_steps + 1):
        if merged:  # the previous plant step covered this grid step too
            merged = False
            continue
        t = k * dt
        do_pos, do_att, do_rec = k % pos_every == 0, k % att_every == 0, k % rec_every == 0
        st = plant.state if (sensor_every_step or do_pos or do_att or do_rec or (vo is not None and vo.due(t))) else None
        if sensor_every_step:
            obs = sensor.observe(st)
        if vo is not None and vo.due(t):
            vo.sample(t, st.p_enu_m, st.v_enu_m_s)
        if do_pos or do_rec:
            ref = traj.reference(t)
        if do_pos:
            if not sensor_every_step:
                obs = sensor.observe(st)
            p_obs, v_obs = (obs.p_enu_m, obs.v_enu_m_s) if vo is None else vo.latest(t)
            landed = plant.on_ground
            if is_px4:
                target = pos_ctl.step(p_obs, v_obs, ref, pos_dt, landed=landed)
            else:
                target = pos_ctl.step(p_obs, v_obs, ref, pos_dt)
            if not options.network:
                _zero_network(sub)
            thrust_n = _thrust_n(target.thrust, cfg, plant)
            if not math.isfinite(thrust_n):
                nonfinite += 1
                thrust_n = 0.0
            if prev_thrust is not None:
                tv_thrust += abs(target.thrust - prev_thrust)
            prev_thrust = target.thrust
        if do_att:
            if not sensor_every_step:
                obs = sensor.observe(st)
            torque, torque_cmd = inner.step(obs.q_enu_flu, obs.omega_flu_rad_s, target, att_dt, plant.on_ground)
            if not np.all(np.isfinite(torque)):
                nonfinite += 1
                torque = np.zeros(3)
            if prev_torque is not None:
                tv_torque += float(np.abs(torque - prev_torque).sum())
            prev_torque = torque
        if do_rec and k_rec < n_rec:
            i = k_rec
            rec["p"][i], rec["pr"][i], rec["v"][i] = st.p_enu_m, ref.p_enu_m, st.v_enu_m_s
            rec["eu"][i], rec["eud"][i] = st.euler_rad, target.euler_d_rad
            rec["tq"][i], rec["tqc"][i] = torque, torque_cmd
            pdiag = target.position
            rec["S"][i], rec["eps"][i], rec["wn"][i] = pdiag.S, pdiag.eps_hat, pdiag.w_norm
            rec1["thr"][i], rec1["thrc"][i], rec1["thrn"][i] = target.thrust, target.thrust_cmd, thrust_n
            rec1["hov"][i], rec1["mass"][i], rec1["sat"][i] = target.hover_thrust, plant.mass_kg, target.saturated
            k_rec += 1
        if k == n_steps:
            break
        k1 = k + 1
        if (merge and k1 < n_steps and k1 % pos_every and k1 % att_every and k1 % rec_every
                and (vo is None or not vo.due(k1 * dt))):
            plant.step(thrust_n, torque, 2 * dt)
            merged = True
        else:
            plant.step(thrust_n, torque)
        if do_pos:
            p_now = plant.state.p_enu_m
            if options.stop_on_divergence and (not np.all(np.isfinite(p_now))
                                               or float(np.linalg.norm(p_now - ref.p_enu_m)) > options.divergence_m):
                diverged, stopped = True, "diverged"
                break
            if options.stop_on_crash:
                was_airborne = was_airborne or not plant.on_ground
                stopped = _crash(plant, t, airborne_from, crash_cos, nonfinite, was_airborne)
                if stopped:
                    break
        if progress and k % 1000 == 0 and time.perf_counter() - last_progress > 2.0:
            last_progress = time.perf_counter()
            print(f"  sim {sc.name} {options.controller}: t = {t:.0f}/{duration:.0f} s", file=sys.stderr)
    wall = time.perf_counter() - t_wall
    n = k_rec
    trace = SimTrace(np.arange(n) * dt * rec_every, rec["p"][:n], rec["pr"][:n], rec["v"][:n],
                     rec["eu"][:n], rec["eud"][:n], rec1["thr"][:n], rec1["thrc"][:n], rec1["thrn"][:n],
                     rec["tq"][:n], rec["tqc"][:n], rec["S"][:n], rec["eps"][:n], rec["wn"][:n], rec1["hov"][:n],
                     rec1["mass"][:n], rec1["sat"][:n].astype(bool))
    sim_t = k * dt
    eval_from = float(sc.trajectory.get("takeoff_s", 0.0)) if sc.trajectory else 0.0
    metrics = _metrics(trace, eval_from, tv_thrust, tv_torque, max(sim_t, dt), target.thrust_unit, nonfinite, diverged,
                       stopped)
    return SimResult(sc.name, options.controller, inner_kind, options.network, seed, sim_t, wall,
                     sim_t / wall if wall > 0 else math.inf, metrics, trace)


def _crash(plant, t_s: float, airborne_from_s: float, crash_cos: float, nonfinite: int, was_airborne: bool) -> str:
    """The crash checks of ``SimOptions.stop_on_crash``: "" or the reason."""
    if nonfinite:
        return "crash: nan"
    q = plant.state.q_enu_flu
    if 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]) < crash_cos:  # cos(tilt): body z . world z
        return "crash: tilt"
    if t_s >= airborne_from_s and plant.on_ground:
        return "crash: ground" if was_airborne else "no take-off"
    return ""


def _zero_network(sub) -> None:
    """The ablation: W_hat back to zero after every update (eps_hat keeps adapting)."""
    if hasattr(sub, "snapshot"):  # Neural-FxSMC: through its public snapshot/restore
        state = sub.snapshot()
        sub.restore(replace(state, w_hat=np.zeros_like(state.w_hat)))
    else:
        sub.w_hat = np.zeros_like(sub.w_hat)


def _divider(rate: float, want_hz: float, key: str) -> int:
    n = rate / want_hz
    if want_hz <= 0 or abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ValueError(f"{key} = {want_hz!r}: must divide the plant rate {rate:g} Hz")
    return int(round(n))


def _metrics(tr: SimTrace, eval_from: float, tv_thrust: float, tv_torque: float, sim_t: float, unit: str,
             nonfinite: int, diverged: bool, stopped: str = "") -> SimMetrics:
    m = tr.t_s >= eval_from - 1e-9
    if not m.any():
        m = np.ones_like(tr.t_s, dtype=bool)
    err = tr.p_enu_m[m] - tr.p_ref_enu_m[m]
    e2 = np.sum(err * err, axis=1)
    thr = tr.thrust[m]
    tilt = np.arccos(np.clip(np.cos(tr.euler_rad[m, 0]) * np.cos(tr.euler_rad[m, 1]), -1, 1))
    f = lambda x: float(x)  # noqa: E731
    return SimMetrics(
        eval_from_s=eval_from, mse_m2=f(e2.mean()), mse_axis_m2=tuple(f(v) for v in (err * err).mean(axis=0)),
        rmse_m=f(math.sqrt(e2.mean())), max_err_m=f(math.sqrt(e2.max())), final_err_m=f(math.sqrt(e2[-1])),
        thrust_mean=f(thr.mean()), thrust_std=f(thr.std()), thrust_min=f(thr.min()), thrust_max=f(thr.max()),
        thrust_cmd_peak=f(tr.thrust_cmd.max()), thrust_unit=unit,
        roll_d_mean_abs_rad=f(np.abs(tr.euler_d_rad[m, 0]).mean()),
        pitch_d_mean_abs_rad=f(np.abs(tr.euler_d_rad[m, 1]).mean()), tilt_max_rad=f(tilt.max()),
        torque_peak_nm=f(np.abs(tr.torque_nm).max()), torque_cmd_peak_nm=f(np.abs(tr.torque_cmd_nm).max()),
        chatter_thrust_per_s=tv_thrust / sim_t, chatter_torque_per_s=tv_torque / sim_t,
        saturated_fraction=f(tr.saturated.mean()), hover_thrust_final=f(tr.hover_thrust[-1]),
        nonfinite_commands=nonfinite, diverged=diverged, stopped=stopped,
    )


def report(result: SimResult) -> str:
    """Human-readable summary of a run."""
    m = result.metrics
    u = m.thrust_unit
    lines = [
        f"scenario {result.scenario}: controller {result.controller} (inner loop {result.inner}"
        f"{', W_hat held at 0' if not result.network else ''}), seed {result.seed}",
        f"  simulated {result.duration_s:.1f} s in {result.wall_s:.1f} s wall: real-time factor {result.real_time_factor:.1f}x",
        f"  tracking from t = {m.eval_from_s:g} s: MSE {m.mse_m2:.5f} m^2 (x {m.mse_axis_m2[0]:.5f}, y {m.mse_axis_m2[1]:.5f},"
        f" z {m.mse_axis_m2[2]:.5f}), RMSE {m.rmse_m:.4f} m, max {m.max_err_m:.4f} m, final {m.final_err_m:.4f} m",
        f"  thrust [{u}]: mean {m.thrust_mean:.3f}, std {m.thrust_std:.3f}, min {m.thrust_min:.3f}, max {m.thrust_max:.3f},"
        f" peak command before clamping {m.thrust_cmd_peak:.3f}; hover estimate at end {m.hover_thrust_final:.3f}",
        f"  attitude: mean |roll_d| {math.degrees(m.roll_d_mean_abs_rad):.2f} deg, mean |pitch_d|"
        f" {math.degrees(m.pitch_d_mean_abs_rad):.2f} deg, max tilt {math.degrees(m.tilt_max_rad):.1f} deg",
        f"  torque: peak {m.torque_peak_nm:.3f} N m (command before clamping {m.torque_cmd_peak_nm:.3f});"
        f" chattering (total variation per s): thrust {m.chatter_thrust_per_s:.3f} {u}/s, torque {m.chatter_torque_per_s:.3f} N m/s",
        f"  saturated {100 * m.saturated_fraction:.1f}% of the time; non-finite commands {m.nonfinite_commands}"
        f"{'; DIVERGED' if m.diverged else ''}{'; stopped: ' + m.stopped if m.stopped and not m.diverged else ''}",
    ]
    return "\n".join(lines)


def plot(result: SimResult, outdir: pathlib.Path) -> list[pathlib.Path]:
    """Position vs reference, S, eps_hat, |W_hat|, thrust and torques: one PNG."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    tr = result.trace
    fig, ax = plt.subplots(6, 1, figsize=(9, 15), sharex=True)
    for i, c in enumerate("xyz"):
        ax[0].plot(tr.t_s, tr.p_enu_m[:, i], label=c)
        ax[0].plot(tr.t_s, tr.p_ref_enu_m[:, i], "--", color=f"C{i}", lw=0.8)
        ax[1].plot(tr.t_s, tr.S[:, i], label=f"S_{c}")
        ax[2].plot(tr.t_s, tr.eps_hat[:, i], label=f"eps_hat_{c}")
        ax[3].plot(tr.t_s, tr.w_norm[:, i], label=f"|W_hat|_{c}")
        ax[5].plot(tr.t_s, tr.torque_nm[:, i], label=f"tau_{c}", lw=0.7)
    ax[4].plot(tr.t_s, tr.thrust, label=f"thrust [{result.metrics.thrust_unit}]")
    ax[4].plot(tr.t_s, tr.hover_thrust, "--", label="hover estimate")
    for a, yl in zip(ax, ["position [m] (dashed: ref)", "S", "eps_hat", "|W_hat| columns", "thrust", "torque [N m]"]):
        a.set_ylabel(yl)
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle(f"{result.scenario}: {result.controller} (inner {result.inner}{', no network' if not result.network else ''})")
    fig.tight_layout()
    outdir.mkdir(parents=True, exist_ok=True)
    path = outdir / f"sim_{result.scenario}_{result.controller}{'' if result.network else '_nonet'}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return [path]
