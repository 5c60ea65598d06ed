"""The compiled simulator (sitl_mock/world/batch.py, fast.py, kernel.py) against the reference
Python path (``offline.run(..., backend="python")``).

Every vehicle of a batch, and ``offline.run``'s compiled path for one vehicle, must fly what the
Python loop flies for its scenario, to rounding (the kernel's pieces are the reference's
operations in the same order: kernel_fns.py). Checked on the robustness family (per-vehicle
airframes, thrust curves, motor lag, PX4 gains, VO, payloads, wind with gusts, merged plant
steps), on hover_payload (sensor noise and latency, a payload in flight; the whole 45 s flight
behind --soak) and with the other position controllers. Not compiled -> a clear error.
"""

import dataclasses
import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from companion.config import load_controller_config
from companion.robustness import family, judge, sweep
from sitl_mock.world import offline
from sitl_mock.world.scenario import Scenario, load_scenario

FIELDS = ("p_enu_m", "v_enu_m_s", "euler_rad", "thrust", "thrust_n", "torque_nm", "eps_hat", "w_norm", "mass_kg")


def _max_diff(a, b) -> float:
    assert a.trace.t_s.shape == b.trace.t_s.shape and a.metrics.stopped == b.metrics.stopped
    return max(float(np.max(np.abs(getattr(a.trace, f) - getattr(b.trace, f)))) for f in FIELDS)


def _metrics_close(a, b) -> bool:
    """Every metric equal (strings, counts) or within 1e-9 (relative) (floats, tuples of floats)."""
    for f in dataclasses.fields(a.metrics):
        x, y = np.asarray(getattr(a.metrics, f.name)), np.asarray(getattr(b.metrics, f.name))
        if x.dtype.kind in "fc":
            if not np.allclose(x, y, rtol=1e-9, atol=1e-12, equal_nan=True):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


def test_family_batch_equals_single_runs():
    cfg = load_controller_config(sweep.DEFAULT_CONFIG)
    scs = [Scenario.from_dict(family.case_scenario(0, i), f"case {i}") for i in range(4)]
    assert any(s.payloads for s in scs) and any(s.wind is not None for s in scs)
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", divergence_m=judge.DIVERGENCE_M,
                              stop_on_crash=True, duration_s=8.0)  # take-off, wind from 3 s, payloads at 4-6 s
    batch = offline.run_batch(scs, opts, config=cfg)
    ref = replace(opts, backend="python")
    for sc, b in zip(scs, batch):
        a = offline.run(sc, ref, config=cfg)
        assert a.backend == "python" and b.backend == "numba"
        assert _max_diff(a, b) < 1e-9, sc.name
        assert b.trace.p_enu_m[-1, 2] > 0.5  # airborne: the comparison covers a flight
    assert len({round(float(b.trace.p_enu_m[-1, 0]), 6) for b in batch}) == len(batch)  # rows differ


def _hover_payload(duration_s):
    sc = load_scenario("hover_payload")
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=duration_s)
    a = offline.run(sc, replace(opts, backend="python"))
    return a, offline.run(sc, opts), offline.run_batch([sc], opts)[0]


def test_hover_payload_compiled_and_batch_of_one_equal_python_take_off():
    a, c, b = _hover_payload(6.0)  # noisy, delayed sensor; take-off ramp to 4 s
    assert c.backend == "numba"
    assert _max_diff(a, c) < 1e-9 and _max_diff(a, b) < 1e-9 and a.trace.p_enu_m[-1, 2] > 0.8
    assert _metrics_close(a, c)


@pytest.mark.soak
def test_hover_payload_compiled_equals_python_whole_flight():
    a, c, b = _hover_payload(None)  # 45 s, payload attached at 15 s and released at 30 s
    assert np.ptp(a.trace.mass_kg) > 0.3
    assert _max_diff(a, c) < 1e-9 and _max_diff(a, b) < 1e-9


@pytest.mark.parametrize("controller", ["fxsmc", "px4", "csmc-nn"])
def test_other_controllers_compiled_equal_python(controller):
    cfg = load_controller_config(sweep.DEFAULT_CONFIG)
    sc = Scenario.from_dict(family.case_scenario(0, 2), "case 2")
    opts = offline.SimOptions(controller=controller, inner="px4", divergence_m=judge.DIVERGENCE_M,
                              stop_on_crash=True, duration_s=5.0)
    a, c = offline.run(sc, replace(opts, backend="python"), config=cfg), offline.run(sc, opts, config=cfg)
    assert c.backend == "numba" and _max_diff(a, c) < 1e-9 and a.metrics == c.metrics


def test_a_stopped_flight_stops_at_the_same_step():
    sc = load_scenario("hover_payload")  # a 2 cm bound: "diverged" in the take-off
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=6.0, divergence_m=0.02)
    a, c = offline.run(sc, replace(opts, backend="python")), offline.run(sc, opts)
    assert a.metrics.stopped == c.metrics.stopped == "diverged" and a.duration_s == c.duration_s < 6.0
    assert _max_diff(a, c) < 1e-9


def test_not_batched_raises_naming_it():
    sc = load_scenario("hover_slosh")
    with pytest.raises(NotImplementedError, match="slosh"):
        offline.run_batch([sc], offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=0.1))
    with pytest.raises(NotImplementedError, match="slosh"):
        offline.run(sc, offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=0.1, backend="numba"))
    r = offline.run(sc, offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=0.1))
    assert r.backend == "python"  # the default flies what the kernel does not cover on the Python path, and says so
    with pytest.raises(ValueError, match="backend"):
        offline.run(sc, offline.SimOptions(backend="fast"))
    with pytest.raises(NotImplementedError, match="'fxsmc'"):
        offline.run_batch([load_scenario("hover")], offline.SimOptions(controller="fxsmc", inner="px4"))
    with pytest.raises(NotImplementedError, match="inner 'paper'"):
        offline.run_batch([load_scenario("hover")], offline.SimOptions(controller="neural-fxsmc"))


def test_sweep_batch_backend_gives_the_same_verdicts():
    controllers = ("neural-fxsmc",)
    group = sweep.run_case_group(0, [0, 1], controllers, duration_s=6.0)
    for case in group:
        sc = Scenario.from_dict(family.case_scenario(0, case["case"]), "x")
        opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", divergence_m=judge.DIVERGENCE_M,
                                  stop_on_crash=True, duration_s=6.0)
        r = offline.run(sc, replace(opts, backend="python"), config=load_controller_config(sweep.DEFAULT_CONFIG))
        tr = r.trace
        assert case["results"]["neural-fxsmc"] == judge.judge(tr.t_s, tr.p_enu_m, tr.p_ref_enu_m, tr.euler_rad,
                                                              r.metrics.stopped)


def test_bench_sim_runs_short():
    out = subprocess.run([sys.executable, "-m", "companion", "bench", "sim", "--json", "--duration", "1",
                          "--batch-duration", "0.2", "--sizes", "1,3", "--rotorpy-duration", "0.05"],
                         capture_output=True, text=True, check=True)
    res = json.loads(out.stdout)
    assert [b["n"] for b in res["batch"]] == [1, 3] and all(b["vehicle_s_per_s"] > 0 for b in res["batch"])
    assert res["one_flight"]["real_time_factor"] > 0 and res["hover_plant"]["rotorpy"]["real_time_factor"] > 0
    assert set(res["goals"]) == {"one_flight_rtf", "batch_vehicle_s_per_s"}
    assert res["jit"]["compile_or_load_s"] > 0 and res["one_flight"]["backend"] == "numba"
    assert res["one_flight_python"]["real_time_factor"] > 0


def test_slow_position_loop_fast_vo_long_latency_compiled_equals_python():
    """Long segments (a 25 Hz position loop: 20 plant steps per kernel call) with 250 Hz VO and
    80 ms latency: the queue of VO samples waiting in the kernel is at its fullest."""
    d = family.case_scenario(0, 1)
    d["controller"].update(position_rate_hz=25.0, record_rate_hz=25.0)
    d["controller"]["vo"].update(rate_hz=250.0, latency_s=0.08)
    sc = Scenario.from_dict(d, "slow loop")
    opts = offline.SimOptions(controller="neural-fxsmc", inner="px4", duration_s=4.0)
    cfg = load_controller_config(sweep.DEFAULT_CONFIG)
    a, c = offline.run(sc, replace(opts, backend="python"), config=cfg), offline.run(sc, opts, config=cfg)
    assert c.backend == "numba" and _max_diff(a, c) < 1e-9 and _metrics_close(a, c)
