"""`companion replay`: exact through a VO grace and a VO reset with the acceleration feedback on (the
filter restarts where the daemon's `VelocityContinuity` restarted it), and `--config` what-ifs whose
commands differ from the original as eq (18) predicts. The logs are written by the daemon's recorder
from the daemon's own control step (companion.daemon.loop) on synthetic inputs; no flight."""

from __future__ import annotations

import json
import math
import subprocess

import numpy as np
import yaml

from companion import analysis
from companion.config import load_controller_config
from companion.control.cascade import Reference
from companion.daemon.estimate import EstimateState
from companion.daemon.loop import VelocityContinuity, control_step, daemon_cascade
from companion.daemon.recorder import Recorder, loop_records, read_mcap
from companion.daemon.records import LoopRecord
from companion.replay import loop_control, replay, replay_config
from companion.control.neural_fxsmc import NeuralFxSMCState

from ._util import PYTHON, REPO

VEHICLE = REPO / "configs" / "vehicle.yaml"
N, HOLD, RESET, JUMP = 600, (300, 340), 340, 100
FS = {"thrust_max_norm": 0.9, "tilt_max_deg": 35.0}


def _inputs(i: int):
    """Estimate (p, v, resets, vo_hold) and reference of loop i: hover at 1 m, a jump to (0.4, -0.3, 1.2)
    at JUMP followed at 0.6 s, a VO grace (position held, velocity zero) and a VO reset after it that
    re-bases the estimate (a velocity step the vehicle did not make)."""
    t = (i - JUMP) * 0.01
    target = np.array([0.4, -0.3, 1.2]) if i >= JUMP else np.array([0.0, 0.0, 1.0])
    start = np.array([0.0, 0.0, 1.0])
    decay = math.exp(-t / 0.6) if i >= JUMP else 1.0
    wobble = 0.02 * np.array([math.sin(0.05 * i), math.cos(0.07 * i), 0.0])
    p = target + (start - target) * decay + wobble if i >= JUMP else start + wobble
    v = (-(start - target) * decay / 0.6 if i >= JUMP else np.zeros(3)) + 0.02 * np.array(
        [0.05 * math.cos(0.05 * i), -0.07 * math.sin(0.07 * i), 0.0]) * 100
    hold = HOLD[0] <= i < HOLD[1]
    if i >= RESET:
        v = v + np.array([0.3, -0.2, 0.0])  # the re-based estimate's velocity jumps at the reset
    ref = Reference(target, np.zeros(3), np.zeros(3), 0.0)
    if hold:
        p, v = _inputs(HOLD[0] - 1)[0], np.zeros(3)
        ref = Reference.hold(p, 0.0)
    return p, v, int(i >= RESET), hold, ref


def _fly(directory, config=VEHICLE, continuous_always=False):
    """Run the daemon's control step on `_inputs` and record it as the daemon does; returns (file, commands)."""
    controller = load_controller_config(config)
    cascade = daemon_cascade(controller, FS["thrust_max_norm"], FS["tilt_max_deg"])
    s = cascade.snapshot()
    cascade.restore(NeuralFxSMCState(s.w_hat, np.array([0.0, 0.0, -0.4]), s.centres))  # eps_hat_init
    continuity, cmds = VelocityContinuity(), []
    meta = {"controller_yaml": config.read_text(), "failsafe": FS, "rate_hz": 100}
    with Recorder(directory, meta, queue_size=2 * N) as rec:
        rec.offer_snapshot(-1, cascade.snapshot().to_dict(), 10**9)
        for i in range(N):
            p, v, resets, hold, ref = _inputs(i)
            est = EstimateState(True, 0.0, p, v, np.array([1.0, 0, 0, 0]), 0.0, np.zeros(3), 0.0, resets)
            cont = continuity.check(i, resets, hold)
            cmd = control_step(cascade, est, ref, 0.01, not hold, True if continuous_always else cont)
            cmds.append(cmd)
            t_ns = 10**9 + i * 10**7
            rec.offer("/loop", LoopRecord(
                seq=i, t_mono_ns=t_ns, deadline_ns=t_ns, period_s=0.01, mode="engaged", vehicle_mode="OFFBOARD",
                failsafe="none", vo_age_s=0.01, p_enu_m=p, v_enu_m_s=v, yaw_enu_rad=0.0, yaw_vo_from_mission_rad=0.0,
                sent=cmd.finite, compute_us=100.0, vo_hold=hold, vo_resets=resets,
                control=loop_control(cascade, est, ref, not hold, cmd)), t_ns)
    assert rec.drops == 0
    (path,) = directory.glob("*.mcap")
    return path, cmds


def test_replay_is_exact_across_a_vo_grace_and_reset_with_the_acceleration_feedback_on(tmp_path):
    assert any(load_controller_config(VEHICLE).position.accel_feedback), "the check needs accel_feedback on"
    path, cmds = _fly(tmp_path / "a")
    r = replay(str(path))
    assert r["steps"] == N and r["max_abs_diff"] == {"u_p": 0.0, "thrust_norm": 0.0, "q_d_ned_frd": 0.0}, r
    # the restarts matter in this log: had the filter never restarted, the commands would differ
    _, unrestarted = _fly(tmp_path / "b", continuous_always=True)
    worst = max(float(np.max(np.abs(a.target.u_p - b.target.u_p))) for a, b in zip(cmds, unrestarted))
    assert worst > 1e-3, worst


def test_halved_lambda_changes_the_commands_as_eq_18_predicts(tmp_path):
    orig, _ = _fly(tmp_path / "orig")
    raw = yaml.safe_load(VEHICLE.read_text())
    lam = np.array(raw["position"]["lambda"], float)
    raw["position"]["lambda"] = (lam / 2).tolist()
    halved = tmp_path / "halved.yaml"
    halved.write_text(yaml.safe_dump(raw))
    new = tmp_path / "halved.mcap"
    out = subprocess.run([PYTHON, "-m", "companion", "replay", str(orig), "--config", str(halved), "--out", str(new),
                          "--json"], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["steps"] == N and res["w_hat_adopted"] and res["non_finite_commands"] == 0
    a = [r.control for _, r in loop_records(read_mcap(orig))]
    b = [r.control for _, r in loop_records(read_mcap(new))]
    assert len(a) == len(b) == N and not any(k.saturated for k in a + b)
    # eq (18) u = -m_hat Lambda S - |W^T Phi| sig^chi(S) - eps_hat (+ m_hat a_ref - m_hat K_a a_f): the
    # inputs are the same (open loop), so S, a_f and the update laws (19) (no Lambda in them) are too,
    # and halving Lambda adds exactly m_hat Lambda S / 2 to u_p (to float32: the records keep m_hat,
    # S and, since wire version 3, u_p as float32: one float32 rounding of each u_p; companion.daemon.record_wire)
    for ka, kb in zip(a, b):
        assert np.allclose(kb.S, ka.S, atol=1e-12) and np.allclose(kb.eps_hat, ka.eps_hat, atol=1e-12)
        ulps = np.spacing(np.abs(np.float32(ka.u_p))).astype(float) + np.spacing(np.abs(np.float32(kb.u_p))).astype(float)
        predicted = ka.m_hat * lam / 2 * ka.S
        assert np.all(np.abs(kb.u_p - ka.u_p - predicted) <= 1e-6 * np.abs(predicted) + ulps + 1e-12)
    out = subprocess.run([PYTHON, "-m", "companion", "analyze", str(orig), str(new), "--compare", "--json"],
                         capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 0, out.stderr
    mo, mn = json.loads(out.stdout)["runs"]
    assert [(j["axis"], j["seq"]) for j in mo["jumps"]] == [("x", JUMP), ("y", JUMP), ("z", JUMP)]
    assert mn["jumps"] == mo["jumps"]  # the same positions: the same step responses
    assert mn["mse_m2"] == mo["mse_m2"]  # open loop: the logged estimate does not respond to the new commands
    # a weaker linear term on the same surface: smaller attitude targets and a calmer thrust
    assert mn["mean_abs_roll_d_rad"] < mo["mean_abs_roll_d_rad"] and mn["mean_abs_pitch_d_rad"] < mo["mean_abs_pitch_d_rad"]
    assert mn["chatter"]["thrust_norm_per_s"] < mo["chatter"]["thrust_norm_per_s"]
    assert (mn["thrust_norm"]["max"] - mn["thrust_norm"]["min"]) < (mo["thrust_norm"]["max"] - mo["thrust_norm"]["min"])
    # the what-if file is a daemon log of its own: it replays exactly with the controller it names
    r = replay(str(new))
    assert r["steps"] == N and all(v == 0.0 for v in r["max_abs_diff"].values()), r
    assert analysis.load_run([new]).complete


def test_replay_config_names_a_bad_controller_file(tmp_path):
    orig, _ = _fly(tmp_path / "orig")
    bad = tmp_path / "bad.yaml"
    raw = yaml.safe_load(VEHICLE.read_text())
    raw["position"]["lambda"] = [-1.0, 1.0, 1.0]
    bad.write_text(yaml.safe_dump(raw))
    out = subprocess.run([PYTHON, "-m", "companion", "replay", str(orig), "--config", str(bad), "--out",
                          str(tmp_path / "x.mcap")], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert out.returncode == 2 and "bad.yaml" in out.stderr and "lambda" in out.stderr, out.stderr
    assert not (tmp_path / "x.mcap").exists()
