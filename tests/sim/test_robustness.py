"""`companion bench robustness`: the oscillation detector, the family, determinism across
backends (in-process, 2 local processes, Ray), a configuration that must fail, the JSON schema."""

import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import yaml

from sitl_mock.world import offline as sim
from companion.robustness import family, judge, sweep
from companion.trajectory import from_spec
from sitl_mock.world.scenario import Scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]
VEHICLE = ROOT / "configs" / "vehicle.yaml"
FS_HZ = 50.0  # the sweep's trace rate
DEG = math.radians(1.0)


def _t(duration_s=10.0):
    return np.arange(int(duration_s * FS_HZ)) / FS_HZ


# ------------------------------------------------------------------ the oscillation detector
@pytest.mark.parametrize("freq_hz", [0.5, 0.8, 1.5, 3.0, 8.0])
def test_detector_finds_a_sustained_oscillation_on_top_of_trim_and_drift(freq_hz):
    """A 6 deg sine (limit cycle) riding on a 12 deg trim into the wind and a slow 3 deg drift:
    measured within 5 % of 6 deg at 0.5-8 Hz; the same without the sine: below 0.5 deg."""
    t = _t()
    trim = 12 * DEG + 3 * DEG * t / t[-1]
    amp = judge.sustained_amplitude(trim + 6 * DEG * np.sin(2 * math.pi * freq_hz * t + 0.3))
    assert 0.95 * 6 * DEG < amp < 1.05 * 6 * DEG, math.degrees(amp)
    assert judge.sustained_amplitude(trim) < 0.5 * DEG


def test_detector_ignores_transients_that_do_not_last():
    """Ringing that decays (15 deg, time constant 1.2 s), a single 10 deg gust bump and 1 deg of
    noise are not sustained: each stays below 5 deg; a steady 4 deg oscillation stays below too."""
    t = _t()
    rng = np.random.default_rng(0)
    ringing = 15 * DEG * np.exp(-t / 1.2) * np.sin(2 * math.pi * 0.8 * t)
    gust = np.where((t > 3) & (t < 5), 10 * DEG * 0.5 * (1 - np.cos(math.pi * (t - 3))), 0.0)
    for x in (ringing, gust, rng.normal(0, 1 * DEG, t.size), 4 * DEG * np.sin(2 * math.pi * t)):
        assert judge.sustained_amplitude(x) < 5 * DEG
    assert judge.sustained_amplitude(ringing + 7 * DEG * np.sin(2 * math.pi * 0.8 * t)) > 5 * DEG


def test_judge_flags_oscillation_only_in_the_final_hold_window():
    """judge(): a 7 deg roll oscillation in the last 10 s of the long hold fails the case; the
    same oscillation ending before that window does not. RMSEs come from the hold tails after the
    payload hold and from the circle after its first 2 s (errors elsewhere do not count)."""
    t = np.arange(0, family.DURATION_S + 1e-9, 1 / FS_HZ)
    p_ref = np.zeros((t.size, 3))
    p = p_ref + 0.01
    payload_hold, circle = family.WINDOWS[0], [w for w in family.WINDOWS if w.kind == "circle"][0]
    p[(t >= payload_hold.t0_s) & (t < payload_hold.t1_s)] += 0.5
    p[(t >= circle.t0_s) & (t < circle.t0_s + judge.CIRCLE_SKIP_S)] += 0.3
    eu = np.zeros((t.size, 3))
    final = [w for w in family.WINDOWS if w.kind == "hold"][-1]
    assert final.t1_s - final.t0_s == family.LONG_HOLD_S
    late = t >= final.t1_s - judge.OSC_WINDOW_S
    eu[late, 0] = 7 * DEG * np.sin(2 * math.pi * 0.8 * t[late])
    v = judge.judge(t, p, p_ref, eu, "")
    assert v["reason"] == "oscillation" and v["osc_deg"] == pytest.approx(7.0, rel=0.1)
    assert v["hold_rmse_m"] == pytest.approx(math.sqrt(3) * 0.01, abs=1e-5)
    assert v["circle_rmse_m"] == pytest.approx(math.sqrt(3) * 0.01, abs=1e-5)
    assert v["max_err_m"] == pytest.approx(math.sqrt(3) * 0.51, abs=1e-4)
    early = t < final.t1_s - judge.OSC_WINDOW_S - 1
    eu[:, 0] = np.where(early, 7 * DEG * np.sin(2 * math.pi * 0.8 * t), 0.0)
    assert judge.judge(t, p, p_ref, eu, "")["reason"] is None
    assert judge.judge(t[:100], p[:100], p_ref[:100], eu[:100], "crash: tilt")["reason"] == "crash: tilt"


# ------------------------------------------------------------------------------ the family
def test_case_is_a_pure_function_of_seed_and_index_and_stays_in_range():
    a = [family.sample_case(7, i) for i in range(200)]
    assert family.sample_case(7, 123) == a[123]  # drawn alone, the same
    assert family.sample_case(8, 123) != a[123]
    for c in a:
        assert 0.8 <= c.mass_kg <= 3.0 and 0.3 <= c.hover_thrust <= 0.75 and 0 <= c.thrust_model_factor <= 1
        assert 0.02 <= c.motor_tau_s <= 0.08 and 0.5 <= c.inertia_scale <= 2.0
        assert all(0.7 <= g <= 1.3 for g in (c.att_p, c.rate_p, c.rate_i, c.rate_d))
        assert 0.01 <= c.vo_latency_s <= 0.08 and 30 <= c.vo_rate_hz <= 200
        assert 0 <= c.payload_fraction <= 0.35 and math.hypot(*c.payload_offset_flu_m[:2]) <= 0.08
        assert family.loaded_hover_thrust(c) <= family.LOADED_HOVER_MAX + 1e-9
        assert 0 <= c.wind_force_n <= 2.0
        plant = Scenario.from_dict(family.case_scenario(7, 0, c)).plant
        # the airframe hovers at its hover thrust through its own thrust curve
        assert plant.thrust_norm_from_n(plant.mass_kg * plant.gravity_m_s2) == pytest.approx(c.hover_thrust)
    assert max(c.payload_fraction for c in a) > 0.3 and max(c.wind_force_n for c in a) > 1.9


def test_mission_sequence_and_loop_settings():
    """The mission: take-off to (0, 0, 1), 0.5 m jumps, the long hold, a circle from the last
    point; bad loop settings name the key."""
    traj = from_spec(family.MISSION)
    assert np.allclose(traj.reference(family.TAKEOFF_S).p_enu_m, [0, 0, 1])
    circle = [w for w in family.WINDOWS if w.kind == "circle"][0]
    r0, r1 = traj.reference(circle.t0_s - 0.01).p_enu_m, traj.reference(circle.t0_s).p_enu_m
    assert np.allclose(r0, r1) and np.allclose(r1, family.POINTS_ENU_M[-1])
    assert np.linalg.norm(traj.reference(circle.t0_s + 2.5).p_enu_m - r1) == pytest.approx(0.9 * math.sqrt(2))
    d = family.case_scenario(0, 0)
    d["controller"]["vo"]["lag_s"] = 0.1
    with pytest.raises(ValueError, match="vo.lag_s"):
        sim.run(Scenario.from_dict(d), sim.SimOptions(controller="px4", config=VEHICLE))


# --------------------------------------------------------------- sweeps: backends and schema
@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """Two cases, two controllers, flown in this process (one worker)."""
    out = tmp_path_factory.mktemp("sweep")
    cases = sweep.run_cases(3, range(2), ("px4", "neural-fxsmc"), str(VEHICLE), workers=1)
    return out, cases


def test_cli_json_with_two_workers_equals_one_worker_and_has_the_schema(local_sweep):
    out, cases = local_sweep
    p = subprocess.run([sys.executable, "-m", "companion", "bench", "robustness", "--cases", "2", "--seed", "3",
                        "--workers", "2", "--controllers", "px4,neural-fxsmc", "--config", str(VEHICLE),
                        "--out", str(out), "--json"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "robustness: 2/2 cases" in p.stderr and "ETA" in p.stderr
    got = json.loads(p.stdout)
    assert got == json.loads((out / "robustness.json").read_text())
    assert got == sweep.summarise(cases, 3, ("px4", "neural-fxsmc"), str(VEHICLE), out)  # same seed: same JSON
    assert got["cases"] == 2 and got["seed"] == 3 and set(got["controllers"]) == {"px4", "neural-fxsmc"}
    for c in got["controllers"].values():
        assert 0.0 <= c["success_fraction"] <= 1.0
        assert set(c["hold_rmse_m"]) >= {"p50", "p95"} and set(c["circle_rmse_m"]) >= {"p50", "p95"}
        assert c["hold_rmse_m"]["n"] >= 1 and c["hold_rmse_m"]["p50"] <= c["hold_rmse_m"]["p95"]
        for f in c["failures"] + c["worst_hold"]:
            assert set(f) >= {"case", "reason", "params", "scenario", "command"}
            assert set(f["params"]) == set(family.CaseParams.__dataclass_fields__)
            assert pathlib.Path(f["scenario"]).exists() and f["command"].startswith("companion sim ")
        assert set(c["subsets"]) == {"payload", "wind", "payload_and_wind"}


def test_a_written_case_re_flies_with_companion_sim(local_sweep):
    """The scenario YAML of a listed case, flown by `companion sim` as the printed command says
    (in process: sim.run), gives the same trace the sweep judged."""
    out, cases = local_sweep
    path = out / "case0000.yaml"
    assert path.exists()
    r = sim.run(path, sim.SimOptions(controller="px4", inner="px4", config=VEHICLE, stop_on_crash=True,
                                     divergence_m=judge.DIVERGENCE_M))
    v = judge.judge(r.trace.t_s, r.trace.p_enu_m, r.trace.p_ref_enu_m, r.trace.euler_rad, r.metrics.stopped)
    assert v == cases[0]["results"]["px4"]


def test_ray_backend_equals_local(local_sweep):
    import ray  # the test extra installs it: a missing ray fails here, loudly

    _, cases = local_sweep
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        got = sweep.run_cases(3, [1], ("px4", "neural-fxsmc"), str(VEHICLE), ray_address="auto")
    finally:
        ray.shutdown()
    strip = lambda c: {k: v for k, v in c.items() if not k.startswith("_")}  # noqa: E731
    assert [strip(c) for c in got] == [strip(cases[1])]


def test_missing_ray_names_the_extra():
    code = ("import sys; sys.modules['ray'] = None\n"
            "from companion.cli import main\n"
            "sys.exit(main(['bench', 'robustness', '--cases', '1', '--ray', 'auto']))")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 2 and "sweep" in p.stderr and "ray" in p.stderr.lower(), p.stderr


def test_a_too_stiff_position_loop_is_reported_as_a_failure(tmp_path):
    """The check can fail: x/y Lambda 5x configs/vehicle.yaml's against PX4's attitude loop
    limit-cycles at the tilt limit, and case 3 of seed 0, flown cleanly with the shipped gains,
    fails as an oscillation (its hold RMSE alone would not show it)."""
    stiff = tmp_path / "stiff.yaml"
    data = yaml.safe_load(VEHICLE.read_text())
    lam = data["position"]["lambda"]
    data["position"]["lambda"] = [5 * lam[0], 5 * lam[1], lam[2]]
    stiff.write_text(yaml.safe_dump(data))
    bad = sweep.run_case(0, 3, ("neural-fxsmc",), stiff)["results"]["neural-fxsmc"]
    good = sweep.run_case(0, 3, ("neural-fxsmc",), VEHICLE)["results"]["neural-fxsmc"]
    assert good["reason"] is None and good["osc_deg"] < 2.0
    assert bad["reason"] in ("oscillation", "diverged", "crash: tilt"), bad
    assert bad["osc_deg"] is None or bad["osc_deg"] > judge.OSCILLATION_DEG
