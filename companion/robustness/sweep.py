"""Run the robustness sweep: cases on local processes or a Ray cluster, then the summary.

:func:`run_case` flies one case (``family.case_scenario``) with every controller through
``sitl_mock.world.offline`` (PX4-like inner loop) and judges it (``judge.judge``); it depends only on its
arguments, so the backends (:func:`run_cases`: in-process for one worker,
``concurrent.futures.ProcessPoolExecutor`` for more, Ray tasks with ``ray_address``) give the
same results, gathered in case order. The batch backend (:func:`run_case_group`, ``batch=``
groups of cases per process) flies Neural-FxSMC through ``sitl_mock.world.batch.run_batch``
(equal to ``offline.run`` to rounding, so the verdicts agree; its Neural-FxSMC batch on the compiled
copy ``sitl_mock.world.law_kernel`` unless ``batch_law="numpy"``). :func:`summarise` builds the JSON of
`companion bench robustness`.
"""

from __future__ import annotations

import concurrent.futures as cf
import pathlib
import sys
import time
from typing import Callable, Iterable

import numpy as np
import yaml

from companion.robustness import family, judge

REPO = pathlib.Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO / "configs" / "vehicle.yaml"
CONTROLLERS = ("neural-fxsmc", "fxsmc", "px4")
#: the subsets the issue's done-when compares on
PAYLOAD_MIN_FRACTION = 0.15
WIND_MIN_N = 1.0
WORST_PER_CONTROLLER = 3


def run_case(seed: int, index: int, controllers: Iterable[str] = CONTROLLERS,
             config: str | pathlib.Path = DEFAULT_CONFIG) -> dict:
    """Fly case ``index`` of ``seed`` with each controller; returns its parameters and verdicts."""
    from sitl_mock.world import offline as sim  # noqa: PLC0415 (a worker imports it once)
    from companion.config import load_controller_config  # noqa: PLC0415
    from sitl_mock.world.scenario import Scenario  # noqa: PLC0415

    params = family.sample_case(seed, index)
    sc = Scenario.from_dict(family.case_scenario(seed, index, params), f"robustness seed {seed} case {index}")
    cfg = load_controller_config(config)
    results, wall = {}, {}
    for name in controllers:
        opts = sim.SimOptions(controller=name, inner="px4", divergence_m=judge.DIVERGENCE_M, stop_on_crash=True)
        t0 = time.perf_counter()
        r = sim.run(sc, opts, config=cfg)
        wall[name] = time.perf_counter() - t0
        tr = r.trace
        stopped = r.metrics.stopped or ("crash: nan" if r.metrics.nonfinite_commands else "")
        results[name] = judge.judge(tr.t_s, tr.p_enu_m, tr.p_ref_enu_m, tr.euler_rad, stopped)
    return {"case": index, "params": params.to_dict(),
            "loaded_hover_thrust": round(family.loaded_hover_thrust(params), 4),
            "results": results, "_wall_s": wall, "_sim_s": family.DURATION_S}


def run_case_group(seed: int, indices: Iterable[int], controllers: Iterable[str] = CONTROLLERS,
                   config: str | pathlib.Path = DEFAULT_CONFIG, duration_s: float | None = None,
                   batch_law: str = "numba") -> list[dict]:
    """:func:`run_case` for a group of cases in one process, the batch backend: the controllers
    the batch simulator steps (``sitl_mock.world.batch.BATCHED``: Neural-FxSMC on the PX4-like
    inner loop) fly every case of the group at once (``run_batch``, the same equations, equal to
    ``offline.run`` to rounding); the others (FxSMC, the PX4 cascade: not batched) fly each case
    through ``offline.run`` as in :func:`run_case`. ``duration_s``: a shorter mission (tests).
    ``batch_law``: the batch's Neural-FxSMC, ``"numba"`` (``sitl_mock.world.law_kernel``, a compiled
    copy, the default) or ``"numpy"`` (companion/control's ``PositionCascadeBatch``, the reference);
    both give the same verdicts (tests/plant/test_batch_law.py)."""
    from sitl_mock.world import batch, offline as sim  # noqa: PLC0415
    from companion.config import load_controller_config  # noqa: PLC0415
    from sitl_mock.world.scenario import Scenario  # noqa: PLC0415

    indices = [int(i) for i in indices]
    params = [family.sample_case(seed, i) for i in indices]
    scs = [Scenario.from_dict(family.case_scenario(seed, i, p), f"robustness seed {seed} case {i}")
           for i, p in zip(indices, params)]
    cfg = load_controller_config(config)
    out = [{"case": i, "params": p.to_dict(), "loaded_hover_thrust": round(family.loaded_hover_thrust(p), 4),
            "results": {}, "_wall_s": {}, "_sim_s": family.DURATION_S if duration_s is None else duration_s}
           for i, p in zip(indices, params)]
    for name in controllers:
        opts = sim.SimOptions(controller=name, inner="px4", divergence_m=judge.DIVERGENCE_M, stop_on_crash=True,
                              duration_s=duration_s, batch_law=batch_law)
        if name in batch.BATCHED["controller"]:
            t0 = time.perf_counter()
            runs = batch.run_batch(scs, opts, config=cfg)
            walls = [(time.perf_counter() - t0) / len(scs)] * len(scs)
        else:
            runs, walls = [], []
            for sc in scs:
                t0 = time.perf_counter()
                runs.append(sim.run(sc, opts, config=cfg))
                walls.append(time.perf_counter() - t0)
        for case, r, w in zip(out, runs, walls):
            tr = r.trace
            stopped = r.metrics.stopped or ("crash: nan" if r.metrics.nonfinite_commands else "")
            case["results"][name] = judge.judge(tr.t_s, tr.p_enu_m, tr.p_ref_enu_m, tr.euler_rad, stopped)
            case["_wall_s"][name] = w
    return out


def _run_batch(jobs: list[tuple], group: int, workers: int, on_done: Callable[[dict], None]) -> list[dict]:
    """Groups of ``group`` cases per process (``workers`` processes), each through :func:`run_case_group`."""
    seed, controllers, config = jobs[0][0], jobs[0][2], jobs[0][3]
    idx = [j[1] for j in jobs]
    groups = [idx[i:i + group] for i in range(0, len(idx), group)]
    out: list[dict] = []
    if workers <= 1:
        for g in groups:
            for case in run_case_group(seed, g, controllers, config):
                out.append(case)
                on_done(case)
        return out
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(run_case_group, seed, g, controllers, config) for g in groups]
        for fut in cf.as_completed(futures):
            for case in fut.result():
                out.append(case)
                on_done(case)
    return out


def _run_local(jobs: list[tuple], workers: int, on_done: Callable[[dict], None], fn: Callable = run_case) -> list[dict]:
    """``fn(*job)`` for every job, in-process (one worker) or on a process pool; ``on_done`` per result."""
    if workers <= 1:
        out = []
        for job in jobs:
            out.append(fn(*job))
            on_done(out[-1])
        return out
    out = []
    with cf.ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(fn, *job) for job in jobs]
        for fut in cf.as_completed(futures):
            out.append(fut.result())
            on_done(out[-1])
    return out


def _run_ray(jobs: list[tuple], address: str, on_done: Callable[[dict], None], fn: Callable = run_case) -> list[dict]:
    """``fn(*job)`` for every job as Ray tasks on the cluster at ``address``."""
    try:
        import ray  # noqa: PLC0415
    except ImportError:
        raise RuntimeError("--ray needs the Ray package: pip install 'neural-fxsmc-companion[sweep]' "
                           "(the optional extra 'sweep', ray>=2.9)") from None
    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    task = ray.remote(num_cpus=1)(fn)
    pending = [task.remote(*job) for job in jobs]
    out = []
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            out.append(ray.get(ref))
            on_done(out[-1])
    return out


def run_jobs(fn: Callable, jobs: list[tuple], workers: int = 1, ray_address: str | None = None,
             on_done: Callable | None = None) -> list:
    """``fn(*job)`` for every job on the sweep's backends (one worker: in-process; more: a local
    process pool; ``ray_address``: Ray tasks), in completion order; ``on_done(result)`` after each.
    ``fn`` must be importable by the workers (a module-level function)."""
    cb = on_done or (lambda result: None)
    return _run_ray(jobs, ray_address, cb, fn) if ray_address else _run_local(jobs, int(workers), cb, fn)


class Progress:
    """Cases done / total, failures so far per controller, ETA: one line on stderr every few seconds."""

    def __init__(self, total: int, controllers: Iterable[str], stream=sys.stderr, every_s: float = 5.0):
        self.total, self.controllers, self.stream, self.every_s = total, tuple(controllers), stream, every_s
        self.done, self.failures = 0, {c: 0 for c in self.controllers}
        self.t0 = self._last = time.monotonic()

    def __call__(self, case: dict) -> None:
        self.done += 1
        for c, v in case["results"].items():
            self.failures[c] += v["reason"] is not None
        now = time.monotonic()
        if now - self._last >= self.every_s or self.done == self.total:
            self._last = now
            rate = (now - self.t0) / self.done
            eta = rate * (self.total - self.done)
            fails = ", ".join(f"{c} {n}" for c, n in self.failures.items())
            print(f"robustness: {self.done}/{self.total} cases, failures so far: {fails}; "
                  f"elapsed {now - self.t0:.0f} s, ETA {eta:.0f} s", file=self.stream, flush=True)


def run_cases(seed: int, indices: Iterable[int], controllers: Iterable[str] = CONTROLLERS,
              config: str | pathlib.Path = DEFAULT_CONFIG, workers: int = 1, ray_address: str | None = None,
              progress: Callable[[dict], None] | None = None, batch: int = 0) -> list[dict]:
    """Every case of ``indices``, on ``workers`` local processes or the Ray cluster at
    ``ray_address`` ("auto": the running one); with ``batch`` > 0, in groups of that many cases
    per process through the batch simulator (:func:`run_case_group`); in case order."""
    controllers = tuple(controllers)
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"controller {c!r}: allowed values {list(CONTROLLERS)}")
    jobs = [(int(seed), int(i), controllers, str(config)) for i in indices]
    cb = progress or (lambda case: None)
    if batch and ray_address:
        raise ValueError("batch groups run on local processes: give batch or ray_address, not both")
    if not jobs:
        return []
    if batch:
        out = _run_batch(jobs, int(batch), int(workers), cb)
    else:
        out = _run_ray(jobs, ray_address, cb) if ray_address else _run_local(jobs, int(workers), cb)
    return sorted(out, key=lambda c: c["case"])


# ------------------------------------------------------------------------------- summary
def _pct(values: list[float]) -> dict:
    if not values:
        return {"p50": None, "p95": None, "n": 0}
    a = np.asarray(values, float)
    return {"p50": round(float(np.percentile(a, 50)), 5), "p95": round(float(np.percentile(a, 95)), 5), "n": len(values)}


def is_payload_case(case: dict) -> bool:
    return case["params"]["payload_fraction"] >= PAYLOAD_MIN_FRACTION


def is_wind_case(case: dict) -> bool:
    return case["params"]["wind_force_n"] >= WIND_MIN_N


def _subset(cases: list[dict], name: str) -> dict:
    if not cases:
        return {"cases": 0, "successes": 0, "success_fraction": None, "hold_rmse_m": _pct([])}
    ok = [c for c in cases if c["results"][name]["reason"] is None]
    holds = [c["results"][name]["hold_rmse_m"] for c in cases if c["results"][name]["hold_rmse_m"] is not None]
    return {"cases": len(cases), "successes": len(ok), "success_fraction": round(len(ok) / len(cases), 4),
            "hold_rmse_m": _pct(holds)}


def rerun_command(scenario_path: str, controller: str, config: str) -> str:
    return f"companion sim {scenario_path} --controller {controller} --inner px4 --config {config}"


def summarise(cases: list[dict], seed: int, controllers: Iterable[str], config: str,
              scenario_dir: pathlib.Path | None = None) -> dict:
    """The sweep's JSON (module docstring of companion.benchmarks.robustness). With
    ``scenario_dir``, every failing and worst case is written there as a scenario YAML and its
    ``companion sim`` command is given."""
    controllers = tuple(controllers)
    written: dict[int, str] = {}

    def scenario_for(case: dict) -> str | None:
        if scenario_dir is None:
            return None
        i = case["case"]
        if i not in written:
            scenario_dir.mkdir(parents=True, exist_ok=True)
            path = scenario_dir / f"case{i:04d}.yaml"
            path.write_text(yaml.safe_dump(family.case_scenario(seed, i), sort_keys=False))
            written[i] = str(path)
        return written[i]

    def entry(case: dict, name: str) -> dict:
        v = case["results"][name]
        e = {"case": case["case"], "reason": v["reason"], "hold_rmse_m": v["hold_rmse_m"],
             "circle_rmse_m": v["circle_rmse_m"], "osc_deg": v["osc_deg"], "max_err_m": v["max_err_m"],
             "loaded_hover_thrust": case["loaded_hover_thrust"], "params": case["params"]}
        path = scenario_for(case)
        if path is not None:
            e["scenario"] = path
            e["command"] = rerun_command(path, name, config)
        return e

    payload = [c for c in cases if is_payload_case(c)]
    wind = [c for c in cases if is_wind_case(c)]
    both = [c for c in payload if is_wind_case(c)]
    out: dict = {"cases": len(cases), "seed": int(seed), "controllers": {}}
    for name in controllers:
        res = [c["results"][name] for c in cases]
        fails = [entry(c, name) for c in cases if c["results"][name]["reason"] is not None]
        flown = [c for c in cases if c["results"][name]["hold_rmse_m"] is not None]
        worst = sorted(flown, key=lambda c: -c["results"][name]["hold_rmse_m"])[:WORST_PER_CONTROLLER]
        reasons: dict[str, int] = {}
        for f in fails:
            reasons[f["reason"]] = reasons.get(f["reason"], 0) + 1
        osc = [r["osc_deg"] for r in res if r["osc_deg"] is not None]
        out["controllers"][name] = {
            "success_fraction": round(sum(r["reason"] is None for r in res) / max(1, len(res)), 4),
            "successes": sum(r["reason"] is None for r in res),
            "failures": fails,
            "failure_reasons": dict(sorted(reasons.items())),
            "hold_rmse_m": _pct([r["hold_rmse_m"] for r in res if r["hold_rmse_m"] is not None]),
            "circle_rmse_m": _pct([r["circle_rmse_m"] for r in res if r["circle_rmse_m"] is not None]),
            "osc_deg": _pct(osc),
            "worst_hold": [entry(c, name) for c in worst],
            "subsets": {"payload": _subset(payload, name), "wind": _subset(wind, name),
                        "payload_and_wind": _subset(both, name)},
        }
    out["subsets"] = {"payload": f"payload_fraction >= {PAYLOAD_MIN_FRACTION}", "wind": f"wind_force_n >= {WIND_MIN_N}",
                      "payload_and_wind": "both"}
    out["family"] = {"mission_s": family.DURATION_S, "plant_dt_s": family.DT_S,
                     "position_rate_hz": family.POSITION_RATE_HZ, "attitude_rate_hz": family.ATTITUDE_RATE_HZ,
                     "mpc_thr_hover": family.MPC_THR_HOVER, "loaded_hover_max": family.LOADED_HOVER_MAX,
                     "oscillation_deg": judge.OSCILLATION_DEG, "divergence_m": judge.DIVERGENCE_M, "config": config}
    return out
