"""`companion bench sim`: how fast the offline simulator is, side by side in one run.

- the kernel's JIT compile time (or, once numba's cache exists, its load time), measured apart
  by ``fast.warm_up()`` before any figure, so it is in none of them;
- one flight: ``offline.run`` of ``hover_payload`` (Neural-FxSMC, PX4-like inner loop), its
  real-time factor (simulated s per wall s), on the compiled loop and on the Python reference
  path (``backend="python"``) in the same run;
- batch throughput: ``offline.run_batch`` (sitl_mock/world/batch.py) on the first N cases of the
  robustness family (seed 0: the sweep's airframes, payloads, wind, VO; Neural-FxSMC on the
  PX4-like inner loop), in simulated vehicle-seconds per wall second, N = 1, 16, 256 (``--sizes``),
  beside the single path (``offline.run``, compiled and Python) on the same case;
- rotorpy (the reference simulator of tests/plant/test_rotorpy.py, same set-up) holding the
  hover: its Multirotor stepped at 1 kHz with the hover thrust, beside our RigidBodyPlant on the
  same inputs (plant only: rotorpy has no PX4-like loop).

One core (the caller may pin it), wall time by ``time.perf_counter``; ``uptime`` load printed.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import replace

import numpy as np

NAME = "sim"
HELP = "offline simulator speed: one-flight real-time factor, batch vehicle-s per wall s at N = 1, 16, 256, rotorpy"
GOALS = {"one_flight_rtf": 50.0, "batch_vehicle_s_per_s": 2000.0}


def add_arguments(parser) -> None:
    parser.add_argument("--duration", type=float, default=None,
                        help="simulated seconds of the one flight (default: the scenario's 45 s)")
    parser.add_argument("--batch-duration", type=float, default=10.0,
                        help="simulated seconds per vehicle in the batch runs (default 10)")
    parser.add_argument("--sizes", default="1,16,256", help="batch sizes N (default 1,16,256)")
    parser.add_argument("--rotorpy-duration", type=float, default=5.0, help="simulated seconds of the rotorpy hover (default 5)")


def rotorpy_vehicle(params):
    """rotorpy's Multirotor matching ``params`` (PlantParams), in its ``cmd_ctbm`` abstraction
    (collective thrust + body moments), aero off, a 0.1 ms motor lag, at rest at 10 m with the
    rotors at hover speed; returns ``(vehicle, initial_state)``. rotorpy: world z up, body z along
    thrust, quaternion [x, y, z, w] (tests/plant/test_rotorpy.py cross-checks the plant on it)."""
    from rotorpy.vehicles.multirotor import Multirotor  # noqa: PLC0415 (test extra)

    d = params.arm_length_m
    s = math.sqrt(0.5)
    quad = {
        "mass": params.mass_kg, "Ixx": params.inertia_kg_m2[0], "Iyy": params.inertia_kg_m2[1],
        "Izz": params.inertia_kg_m2[2], "Ixy": 0.0, "Ixz": 0.0, "Iyz": 0.0,
        "num_rotors": 4,
        "rotor_pos": {"r1": d * np.array([s, -s, 0]), "r2": d * np.array([-s, s, 0]),
                      "r3": d * np.array([s, s, 0]), "r4": d * np.array([-s, -s, 0])},
        "rotor_directions": np.array([1, 1, -1, -1]),
        "k_eta": params.k_f, "k_m": params.k_f * params.drag_to_thrust_m,
        "tau_m": 1e-4, "rotor_speed_min": 0.0, "rotor_speed_max": params.rotor_speed_max_rad_s * 1.5,
    }
    hover_w = math.sqrt(params.hover_thrust_n / 4 / params.k_f)
    init = {"x": np.array([0.0, 0.0, 10.0]), "v": np.zeros(3), "q": np.array([0.0, 0.0, 0.0, 1.0]),
            "w": np.zeros(3), "wind": np.zeros(3), "rotor_speeds": np.full(4, hover_w)}
    return Multirotor(quad, initial_state=init, control_abstraction="cmd_ctbm", aero=False,
                      integrator_kwargs={"method": "RK45", "rtol": 1e-8, "atol": 1e-10}), init


def _hover_plants(duration_s: float) -> dict:
    """rotorpy and RigidBodyPlant holding the hover thrust at 1 kHz for ``duration_s``."""
    from sitl_mock.world.plant import PlantParams, RigidBodyPlant  # noqa: PLC0415

    params = PlantParams(mass_kg=2.3, gravity_m_s2=9.81, rotor_inertia_kg_m2=0.0,
                         drag_xyz_n_s_m=(0.0, 0.0, 0.0), drag_pqr_nm_s_rad=(0.0, 0.0, 0.0))
    steps, dt = int(round(duration_s / 1e-3)), 1e-3
    out: dict = {"duration_s": duration_s, "dt_s": dt}
    try:
        vehicle, state = rotorpy_vehicle(params)
    except ImportError as exc:
        out["rotorpy"] = {"error": f"rotorpy not installed ({exc}); pip install -e '.[test]'"}
    else:
        state = {k: np.array(v, float) for k, v in state.items()}
        cmd = {"cmd_thrust": params.hover_thrust_n, "cmd_moment": np.zeros(3)}
        t0 = time.perf_counter()
        for _ in range(steps):
            state = vehicle.step(state, cmd, dt)
        wall = time.perf_counter() - t0
        out["rotorpy"] = {"wall_s": wall, "real_time_factor": duration_s / wall, "z_m": float(state["x"][2])}
    plant = RigidBodyPlant(params, p_enu_m=(0.0, 0.0, 10.0))
    t0 = time.perf_counter()
    for _ in range(steps):
        plant.step(params.hover_thrust_n, (0.0, 0.0, 0.0), dt)
    wall = time.perf_counter() - t0
    out["ours_plant"] = {"wall_s": wall, "real_time_factor": duration_s / wall, "z_m": float(plant.state.p_enu_m[2])}
    return out


def _family(n: int, duration_s: float):
    from companion.robustness import family, judge  # noqa: PLC0415
    from sitl_mock.world import offline  # noqa: PLC0415
    from sitl_mock.world.scenario import Scenario  # noqa: PLC0415

    scs = [Scenario.from_dict(family.case_scenario(0, i), f"robustness seed 0 case {i}") for i in range(n)]
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", divergence_m=judge.DIVERGENCE_M,
                              stop_on_crash=True, duration_s=duration_s)
    return scs, opts


def run(args) -> dict:
    from companion.config import load_controller_config  # noqa: PLC0415
    from sitl_mock.world import offline  # noqa: PLC0415

    sizes = [int(s) for s in str(args.sizes).split(",") if s.strip()]
    if not sizes or min(sizes) < 1:
        raise SystemExit(f"companion bench sim: --sizes {args.sizes!r}: comma-separated integers >= 1")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"bench sim: load average {load:.2f} ...", file=sys.stderr)
    from sitl_mock.world import fast  # noqa: PLC0415 (numba: an ImportError naming the pip command without it)

    jit_s = fast.warm_up()  # compile, or load numba's cache: timed apart, never inside a throughput figure
    print(f"bench sim: kernel compiled / loaded in {jit_s:.2f} s", file=sys.stderr)
    one_opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=args.duration)
    one = offline.run("hover_payload", one_opts)
    ref = offline.run("hover_payload", replace(one_opts, backend="python"))
    flight = lambda r: {"scenario": "hover_payload", "controller": "neural-fxsmc", "inner": "px4",  # noqa: E731
                        "backend": r.backend, "sim_s": r.duration_s, "wall_s": r.wall_s, "real_time_factor": r.real_time_factor}
    res: dict = {"load_average": load, "jit": {"compile_or_load_s": jit_s, "cache": _cache_state()},
                 "one_flight": flight(one), "one_flight_python": flight(ref)}
    cfg = load_controller_config("configs/vehicle.yaml")
    batch = []
    for n in sizes:
        scs, opts = _family(n, args.batch_duration)
        t0 = time.perf_counter()
        rs = offline.run_batch(scs, opts, config=cfg)
        wall = time.perf_counter() - t0
        sim = sum(r.duration_s for r in rs)
        batch.append({"n": n, "vehicle_s": sim, "wall_s": wall, "vehicle_s_per_s": sim / wall})
        print(f"bench sim: batch N = {n}: {sim / wall:.0f} vehicle-s per wall s", file=sys.stderr)
    scs, opts = _family(1, args.batch_duration)
    res["batch"] = batch
    for key, o in (("single_path_family", opts), ("single_path_family_python", replace(opts, backend="python"))):
        t0 = time.perf_counter()
        r = offline.run(scs[0], o, config=cfg)
        wall = time.perf_counter() - t0
        res[key] = {"n": 1, "backend": r.backend, "vehicle_s": r.duration_s, "wall_s": wall,
                    "vehicle_s_per_s": r.duration_s / wall}
    res["hover_plant"] = _hover_plants(args.rotorpy_duration)
    best = max(b["vehicle_s_per_s"] for b in batch)
    res["goals"] = {"one_flight_rtf": {"goal": GOALS["one_flight_rtf"], "value": one.real_time_factor,
                                       "met": one.real_time_factor >= GOALS["one_flight_rtf"]},
                    "batch_vehicle_s_per_s": {"goal": GOALS["batch_vehicle_s_per_s"], "value": best,
                                              "met": best >= GOALS["batch_vehicle_s_per_s"]}}
    return res


def _cache_state() -> str:
    """Whether numba's cache files of the kernel exist (a first run compiles, later ones load)."""
    import pathlib  # noqa: PLC0415

    d = pathlib.Path(__file__).resolve().parents[2] / "sitl_mock" / "world" / "__pycache__"
    return f"{len(list(d.glob('kernel*.nbi')))} kernel index files in {d}"


def report(res: dict) -> str:
    o, g, p = res["one_flight"], res["goals"], res["one_flight_python"]
    lines = [f"kernel compile / cache load: {res['jit']['compile_or_load_s']:.2f} s (not in the figures below)",
             f"one flight ({o['scenario']}, {o['controller']} on the {o['inner']} inner loop, {o['sim_s']:.0f} s, "
             f"{o['backend']}): real-time factor {o['real_time_factor']:.1f} (goal >= {g['one_flight_rtf']['goal']:.0f}: "
             f"{'met' if g['one_flight_rtf']['met'] else 'not met'}); the Python reference path: {p['real_time_factor']:.1f}",
             f"{'batch N':<10}{'vehicle-s':>12}{'wall s':>10}{'vehicle-s / s':>16}"]
    for b in res["batch"]:
        lines.append(f"{b['n']:<10}{b['vehicle_s']:>12.0f}{b['wall_s']:>10.2f}{b['vehicle_s_per_s']:>16.1f}")
    s = res["single_path_family"]
    lines.append(f"{'single':<10}{s['vehicle_s']:>12.0f}{s['wall_s']:>10.2f}{s['vehicle_s_per_s']:>16.1f}   (offline.run, same family)")
    s = res["single_path_family_python"]
    lines.append(f"{'python':<10}{s['vehicle_s']:>12.0f}{s['wall_s']:>10.2f}{s['vehicle_s_per_s']:>16.1f}   "
                 "(offline.run backend='python', the reference)")
    lines.append(f"batch goal >= {g['batch_vehicle_s_per_s']['goal']:.0f} vehicle-s / s: "
                 f"{'met' if g['batch_vehicle_s_per_s']['met'] else 'not met'} (best {g['batch_vehicle_s_per_s']['value']:.0f})")
    h = res["hover_plant"]
    rp = h.get("rotorpy", {})
    rp_s = f"{rp['real_time_factor']:.2f}" if "real_time_factor" in rp else rp.get("error", "-")
    lines.append(f"hover, plant only ({h['duration_s']:g} s at 1 kHz): rotorpy real-time factor {rp_s}, "
                 f"RigidBodyPlant {h['ours_plant']['real_time_factor']:.1f}")
    return "\n".join(lines)
