"""Table I metrics, step responses, chattering, timing and phases of `companion analyze`, on MCAP files
written by the daemon's recorder from known `LoopRecord`s, checked against values worked out by hand;
and the same on files cut by a crash mid-chunk (real writer, real reader, real CLI)."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import pytest

from companion import analysis
from companion.daemon.recorder import Recorder
from companion.daemon.records import LoopControl, LoopRecord

from ._util import PYTHON, REPO

N, JUMP, T0_NS, DT_NS = 300, 100, 10**9, 10**7
Z3 = np.zeros(3)

#: positions, references and attitude targets are float32 in the records (companion.daemon.record_wire)
F32 = 1e-6


def _px(i: int) -> float:
    """x after the 0 -> 0.5 m jump at loop JUMP: up to 0.6 in 10 loops, 0.57 for 10, then 0.5."""
    k = i - JUMP
    if k < 0:
        return 0.0
    return 0.06 * k if k <= 10 else (0.57 if k <= 20 else 0.5)


def _loop(i: int, hold=()) -> LoopRecord:
    ref = np.array([0.0 if i < JUMP else 0.5, 0.0, 1.0])
    p = np.array([_px(i), 0.1, 1.0])  # y 0.1 m off the reference throughout
    if i in hold:  # a VO grace: the daemon holds the reference at the held position
        ref = p
    late_ns = 10_000_000 if i % 60 == 30 else 2_000_000  # 5 loops 10 ms late, the others 2 ms
    control = None if i < 5 else LoopControl(
        adapt=True, ref_p_enu_m=ref, ref_v_enu_m_s=Z3, ref_a_enu_m_s2=Z3, ref_yaw_enu_rad=0.0, e_p_enu_m=p - ref,
        S=np.array([0.01 * i, 0.0, 0.0]), chi=Z3, max_phi=0.5, w_hat_norm=np.array([1e-3, 0.0, 0.0]),
        eps_hat=np.array([0.0, 0.0, -0.41]), m_hat=0.04, u_p=Z3, thrust_norm=0.40 if i % 2 else 0.42,
        q_d_ned_frd=np.array([1.0, 0, 0, 0]), rpy_d_rad=np.array([0.1 if i % 2 else -0.1, -0.05, 0.0]),
        saturated=False, tilt_clamped=False)
    return LoopRecord(vo_hold=i in hold, seq=i, t_mono_ns=T0_NS + i * DT_NS + late_ns, deadline_ns=T0_NS + i * DT_NS, period_s=0.01,
                      mode="engaging" if i < 50 else "engaged", vehicle_mode="OFFBOARD", failsafe="none", vo_age_s=0.01,
                      p_enu_m=p, v_enu_m_s=Z3, yaw_enu_rad=0.0, yaw_vo_from_mission_rad=0.0, sent=i >= 10,
                      compute_us=900.0 if i % 60 == 30 else 250.0, control=control)


def _write(directory, n=N, start=0, hold=(), **kw):
    with Recorder(directory, {"rate_hz": 100}, queue_size=n + 100, **kw) as rec:
        for i in range(start, n):
            r = _loop(i, hold)
            rec.offer("/loop", r, log_time_ns=r.t_mono_ns)
            if i == 80:
                rec.offer("/events", {"kind": "mission_start", "detail": json.dumps({"type": "jumps"})},
                          log_time_ns=r.t_mono_ns)
    assert rec.drops == 0
    return sorted(directory.glob("*.mcap"))


def test_table1_metrics_are_the_hand_computed_values(tmp_path):
    m = analysis.metrics(analysis.load_run(_write(tmp_path)))
    flown = range(10, N)
    # thrust alternates 0.42 (even i) / 0.40 (odd): 145 + 145 loops -> 0.41; |roll_d| 0.1, |pitch_d| 0.05
    t_avg = (float(np.float32(0.42)) + float(np.float32(0.40))) / 2  # thrust_norm is float32 since wire version 3
    assert math.isclose(m["t_avg"], t_avg, rel_tol=1e-12) and m["t_avg_newton"] is None
    assert "newtons not derivable" in m["t_avg_unit"]
    assert math.isclose(m["mean_abs_roll_d_rad"], 0.1, rel_tol=F32) and math.isclose(m["mean_abs_pitch_d_rad"], 0.05, rel_tol=F32)
    mse = sum((_px(i) - (0.0 if i < JUMP else 0.5)) ** 2 + 0.01 for i in flown) / len(flown)
    assert math.isclose(m["mse_m2"], mse, rel_tol=F32) and math.isclose(m["rmse_m"], math.sqrt(mse), rel_tol=F32)
    # every step of 10 ms (the 5 late loops shift by 8 ms: 10 pairs at 18 / 2 ms, sum still 289 * 10 ms)
    c = m["chatter"]
    step = float(np.float32(0.42)) - float(np.float32(0.40))  # float32 values (wire version 3)
    assert math.isclose(c["thrust_norm_per_s"], step * 289 / 2.89, rel_tol=1e-9)
    assert math.isclose(c["roll_d_rad_per_s"], 0.2 * 289 / 2.89, rel_tol=F32) and c["pitch_d_rad_per_s"] == 0.0
    # 295 loops 2 ms late and 5 loops 10 ms: p50 2, p99 (rank 296.01 of 0..299) 10; compute 250 / 900 us
    assert m["jitter_ms"] == pytest.approx({"p50": 2.0, "p99": 10.0}, abs=1e-6)
    assert m["compute_us"] == {"p50": 250.0, "p99": 900.0}
    # the jump: peak 0.6 (0.1 m, 20 % over), last outside 10 % of 0.5 m is 0.57 at k = 20: settled at k = 21
    (j,) = m["jumps"]
    assert (j["axis"], j["from_m"], j["to_m"], j["seq"]) == ("x", 0.0, 0.5, JUMP)
    assert j["overshoot_m"] == pytest.approx(0.1, abs=F32) and j["overshoot_pct"] == pytest.approx(20.0)
    assert j["settled"] and j["settling_s"] == pytest.approx(0.21, abs=1e-9)
    names = [p["phase"] for p in m["phases"]]
    assert names == ["engaging", "engaged", "engaged:jumps"]
    ph = m["phases"][2]
    first = 80  # the event is logged at loop 80's start: loop 80 is the phase's first
    assert ph["flown_loops"] == N - first and len(ph["jumps"]) == 1
    mse_jumps = sum((_px(i) - (0.0 if i < JUMP else 0.5)) ** 2 + 0.01 for i in range(first, N)) / (N - first)
    assert math.isclose(ph["mse_m2"], mse_jumps, rel_tol=F32)
    assert m["phases"][0]["flown_loops"] == 40 and m["phases"][0]["t_avg"] == pytest.approx(0.41)
    sk = m["skipped"]
    assert sk["file_problems"] == [] and sk["seq_gaps"] == [] and sk["loops_not_flown"] == 10


def test_entering_and_leaving_a_vo_hold_is_not_a_setpoint_jump(tmp_path):
    m = analysis.metrics(analysis.load_run(_write(tmp_path, hold=range(200, 210))))
    assert [(j["axis"], j["seq"]) for j in m["jumps"]] == [("x", JUMP)]  # the y reference moved 0.1 m twice


def test_a_file_cut_mid_chunk_is_read_up_to_the_cut_and_says_what_it_skipped(tmp_path):
    # two files of one run (as after a rotation: the seq continues), the second cut by a crash
    files = _write(tmp_path / "a", n=1500, chunk_bytes=8 * 1024) + _write(tmp_path / "b", n=3000, start=1500,
                                                                          chunk_bytes=8 * 1024)
    last = files[-1]
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])  # the crash: no footer, the cut inside a chunk
    run = analysis.load_run(files)
    m = analysis.metrics(run)
    assert not m["complete"] and m["skipped"]["file_problems"], m["skipped"]
    assert any("truncated" in p for p in m["skipped"]["file_problems"])
    n = m["loops"]
    assert 1500 < n < 3000 and m["seq_contiguous"] and m["seq_first"] == 0 and m["seq_last"] == n - 1
    # the metrics are those of the loops that were read (the flight's first n loops, computed by hand)
    flown = range(10, n)
    assert math.isclose(m["mse_m2"], sum((_px(i) - (0.0 if i < JUMP else 0.5)) ** 2 + 0.01 for i in flown) / len(flown), rel_tol=F32)
    assert math.isclose(m["t_avg"], np.mean([float(np.float32(0.40 if i % 2 else 0.42)) for i in flown]),
                        rel_tol=1e-12)
    out = subprocess.run([PYTHON, "-m", "companion", "analyze", *map(str, files)], capture_output=True, text=True,
                         cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "skipped: " in out.stderr and last.name in out.stderr and "truncated" in out.stderr
    assert "Table I" in out.stdout and f"{len(m['skipped']['file_problems'])} file problems" in out.stdout


def test_compare_prints_both_runs_and_draws_one_plot(tmp_path):
    a = _write(tmp_path / "a")[0]
    b = _write(tmp_path / "b", n=200)[0]
    out = subprocess.run([PYTHON, "-m", "companion", "analyze", str(a), str(b), "--compare", "--json",
                          "--plot", str(tmp_path / "plots")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    runs = json.loads(out.stdout, parse_constant=lambda c: pytest.fail(f"not JSON: {c}"))["runs"]  # no NaN/Infinity
    assert [r["loops"] for r in runs] == [N, 200] and runs[0]["files"] == [str(a)]
    png = tmp_path / "plots" / f"{a.stem}.png"
    assert png.read_bytes()[:4] == b"\x89PNG"
