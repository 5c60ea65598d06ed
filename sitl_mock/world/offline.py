"""Offline closed-loop simulator: a controller cascade on the plant of ``sitl_mock.world.plant``.

One process, no clocks in the loop, deterministic for a scenario seed, faster than real time.
The vehicle starts at rest at the scenario's ``start_enu_m`` (default the origin, on the ground at
z = 0), yaw ``start_yaw_enu_rad``, every adaptive estimate at its initial value (eps_hat = 0);
Neural-FxSMC is never given m or g. A take-off ramp (``takeoff_s``) starts where the vehicle is.

Loop (plant at ``1 / scenario.dt_s``, 1 kHz by default):

- every ``position_every`` plant steps the position controller (``sitl_mock.world.controllers``) turns the
  observed state (``sitl_mock.world.sensors.SensorModel``: noise, latency) and the reference into a
  thrust + attitude target (:class:`companion.control.cascade.AttitudeTarget`);
- every ``attitude_every`` plant steps the inner loop turns it into torques: the paper's attitude
  Neural-FxSMC (eq 20-22, ``inner="paper"``) or the PX4-like attitude P + rate PID
  (``inner="px4"``, what PX4 runs on the real vehicle);
- the plant integrates one RK4 step with the commands held (zero-order hold).

The scenario's ``controller:`` section (``sitl_mock.world.loop_settings``) sets the rates, the
hover-thrust start, the VO the position controller reads and the PX4 gains. The position
controllers are ``sitl_mock.world.controllers``, the inner loop ``sitl_mock.world.inner_loop``
(the one the MAVLink mock flies too), tuned gains ``sitl_mock.world.tuned``, the trace, metrics,
report and plot ``sitl_mock.world.results``.

Backends (``SimOptions.backend``): this module's loop is the reference (``"python"``); by default a
case the compiled loop covers (PX4-like inner loop, rigid plant, payloads, wind, sensor, VO) runs
there (``sitl_mock.world.batch.run_compiled``: the same loop with everything between two
controller steps in one numba call, equal to this one to rounding; docs/simulation.md "Backends").
"""

from __future__ import annotations

import math
import pathlib
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from companion.config import ControllerConfig, load_controller_config
from companion.trajectory import from_spec
from sitl_mock.world.controllers import CONTROLLERS, make_inner_loop, make_position_controller, zero_network
from sitl_mock.world.inner_loop import KINDS as INNER_LOOPS
from sitl_mock.world.loop_settings import LoopSettings
from sitl_mock.world.results import SimResult, SimTrace, metrics
from sitl_mock.world.scenario import Scenario, load_scenario
from sitl_mock.world.sensors import SensorSpec, VoSampler
from sitl_mock.world.tuned import load_tuned_config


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
    # "numba": the compiled loop (sitl_mock.world.batch.run_compiled: plant + PX4-like inner loop in a numba
    # kernel; an ImportError naming the pip command without numba); "python": this module's loop (the
    # reference); None: "numba" where the kernel covers the case (inner "px4", rigid plant, payloads, wind,
    # sensor, VO: sitl_mock.world.fast.check_compiled), "python" otherwise. SimResult.backend says which ran.
    backend: str | None = None
    # run_batch's Neural-FxSMC batch on the compiled loop: "numba" (sitl_mock.world.law_kernel, a compiled copy of
    # PositionCascadeBatch.step, equal to it to rounding: tests/plant/test_batch_law.py) or "numpy" (the reference,
    # companion.control's PositionCascadeBatch itself). offline.run (one vehicle) always flies its own controller.
    batch_law: str = "numba"


def _thrust_n(thrust: float, config: ControllerConfig, plant) -> float:
    if config.output.thrust_unit == "newton":
        return thrust
    return plant.params.thrust_n_from_norm(thrust)


# ------------------------------------------------------------------------------------- run
def run(scenario: Scenario | str | pathlib.Path, options: SimOptions = SimOptions(),
        config: ControllerConfig | None = None, progress: bool = False) -> SimResult:
    """Fly ``scenario`` with ``options``; returns a :class:`SimResult` (trace + metrics)."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if _compiled(sc, options):
        from sitl_mock.world.batch import run_compiled  # noqa: PLC0415 (batch imports this module)

        return run_compiled([sc], options, config, progress=progress)[0]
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
    vo = None if loop.vo is None else VoSampler(loop.vo, np.random.default_rng([seed, 3]), plant.state.p_enu_m)
    pos_ctl = make_position_controller(options.controller, cfg, options.tuned, loop.hover_thrust_init)
    inner = make_inner_loop(inner_kind, cfg, plant.params, loop.px4_gains, loop.px4_rate_int_limit)
    sub = getattr(pos_ctl, "subsystem", None)
    if not options.network:
        if sub is None:
            raise ValueError(f"network=False (W_hat held at 0) needs a controller with a network, not {options.controller!r}")
        zero_network(sub)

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
                zero_network(sub)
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
            out = inner.step(obs.q_enu_flu, obs.omega_flu_rad_s, target.q_enu_flu_d, att_dt, plant.on_ground,
                             euler_d_rad=target.euler_d_rad)
            torque, torque_cmd = out.torque_flu_nm, out.torque_cmd_nm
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
    result_metrics = metrics(trace, eval_from, tv_thrust, tv_torque, max(sim_t, dt), target.thrust_unit, nonfinite,
                             diverged, stopped)
    return SimResult(sc.name, options.controller, inner_kind, options.network, seed, sim_t, wall,
                     sim_t / wall if wall > 0 else math.inf, result_metrics, trace)


BACKENDS = (None, "numba", "python")


def _compiled(sc: Scenario, options: SimOptions) -> bool:
    """Whether :func:`run` takes the compiled loop (``SimOptions.backend``)."""
    if options.backend not in BACKENDS:
        raise ValueError(f"backend = {options.backend!r}: allowed values {list(BACKENDS)}")
    if options.backend == "python":
        return False
    try:
        from sitl_mock.world import kernel_jit  # noqa: F401, PLC0415  (numba, or an ImportError naming the pip command)
        from sitl_mock.world.fast import check_compiled  # noqa: PLC0415
    except ImportError as exc:  # no numba: the default takes the Python path and says so once
        if options.backend == "numba":
            raise
        _warn_python_path(exc)
        return False

    inner = options.inner or ("px4" if options.controller == "px4" else "paper")
    try:
        check_compiled(sc, inner)
    except NotImplementedError:
        if options.backend == "numba":
            raise
        return False
    return True


_WARNED: list[str] = []


def _warn_python_path(exc: ImportError) -> None:
    if not _WARNED:
        _WARNED.append(str(exc))
        print(f"sim: {exc}; running the Python path (about 8x slower, the same results)", file=sys.stderr)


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


def _divider(rate: float, want_hz: float, key: str) -> int:
    n = rate / want_hz
    if want_hz <= 0 or abs(n - round(n)) > 1e-6 or round(n) < 1:
        raise ValueError(f"{key} = {want_hz!r}: must divide the plant rate {rate:g} Hz")
    return int(round(n))


def run_batch(scenarios, options: SimOptions = SimOptions(), config: ControllerConfig | None = None) -> list[SimResult]:
    """:func:`run` for many scenarios at once (``sitl_mock.world.batch.run_batch``: one batch axis
    through the same equations; each result equals :func:`run` of its scenario to rounding).
    Raises ``NotImplementedError`` naming what is not batched (controller, inner loop, disturbance)."""
    from sitl_mock.world.batch import run_batch as _run_batch  # noqa: PLC0415 (batch imports this module)

    return _run_batch(scenarios, options, config)
