"""Replay a daemon MCAP log through the controller: exactly (``companion replay``), or open loop through
another configuration into a new MCAP (``companion replay --config OTHER.yaml --out NEW.mcap``).

Exact replay: the controller is rebuilt from the file's own ``config`` metadata (the controller YAML
text and the failsafe limits, folded in as the daemon does: `companion.daemon.loop.daemon_cascade`),
restored from the file's first ``/controller/snapshot`` (W_hat, eps_hat after loop ``seq``), and
stepped through every later loop record that computed a command (`LoopRecord.control`), with the
recorded estimate, reference, adaptation flag and period (``1 / rate_hz``, as the daemon). The
acceleration feedback's filter restarts where the daemon's did: the daemon's own
`companion.daemon.loop.VelocityContinuity` is fed the records' ``seq``, ``vo_resets`` and
``vo_hold`` (records without ``vo_resets``, written before it existed, read 0: a VO reset in such a
file is not seen), and the filter also sees the velocities of the control steps before the first
snapshot (it is not part of the snapshot; a file that begins mid-flight, e.g. a rotated file read
alone, starts it fresh where the daemon's had memory). The recorded ``u_p``, ``thrust_norm`` and
``q_d_ned_frd`` must come out again; `replay` returns the largest differences (0 = exact). Files of
wire version 3 (issue 14) record ``u_p`` and ``thrust_norm`` in float32 (as ``q_d_ned_frd``; the
thrust reaches PX4 as a float32 anyway): the replayed values are compared after the same rounding,
so EXACT means bit for bit at the recorded precision; older files (float64) are compared as they are.

What-if (`replay_config`): the same logged inputs (open loop: the estimate does not respond to the
new commands) through the controller of ``OTHER.yaml`` with the file's failsafe limits. Its state
starts from the first snapshot's ``eps_hat`` (and ``W_hat`` when the network is the same: equal RBF
centres; else the new configuration's own initial W_hat) and takes the logged state again only where
the daemon changed it outside the loop (the snapshot after an ``eps_hat_init`` or
``checkpoint_restored`` event); otherwise it adapts on its own. The new file, written through the
daemon's `Recorder`, has every ``/loop`` record (those that computed a command with the new
``LoopControl``, ``sent`` only if the new command is finite, ``compute_us`` the offline controller
step on this machine), the ``/events``, a ``/controller/snapshot`` of the new state wherever the
original has one, and the config metadata with the new controller's text: `companion analyze` reads
it and `replay` replays it exactly.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import shutil
import tempfile
import time

import numpy as np

OUTSIDE_CHANGES = ("eps_hat_init", "checkpoint_restored")  # the daemon changed the state outside the loop


def _load(path: str):
    """(contents, config dict, controller config, failsafe dict, rate_hz, {seq: (log_ns, state)})."""
    import yaml

    from companion.config import parse_controller_config
    from companion.daemon.recorder import read_mcap

    c = read_mcap(path)
    meta = c.metadata.get("config")
    if meta is None:
        raise ValueError(f"{path}: no 'config' metadata (not a daemon recording)")
    try:
        cfg = {k: json.loads(v) for k, v in meta.items()}
    except (ValueError, RecursionError) as exc:
        raise ValueError(f"{path}: the config metadata is not valid JSON ({type(exc).__name__})") from None
    controller = parse_controller_config(yaml.safe_load(cfg["controller_yaml"]), source=f"{path}:controller_yaml")
    snaps = c.messages.get("/controller/snapshot", [])
    if not snaps:
        raise ValueError(f"{path}: no /controller/snapshot message to start from")
    # a snapshot after loop s is restored before loop s + 1 (the daemon also snapshots after it
    # changes the state outside the loop: eps_hat initialised, checkpoint restored)
    by_seq = {int(m["seq"]): (t, m["state"]) for t, m in snaps}
    return c, cfg, controller, cfg["failsafe"], float(cfg["rate_hz"]), by_seq


def _inputs(r):
    """The estimate and reference the controller saw in record ``r`` (`EstimateState`, `Reference`)."""
    from companion.control.cascade import Reference
    from companion.daemon.estimate import EstimateState

    k = r.control
    yaw_vo = 0.0 if math.isnan(r.yaw_vo_from_mission_rad) else r.yaw_vo_from_mission_rad
    est = EstimateState(True, 0.0, r.p_enu_m, r.v_enu_m_s, np.array([1.0, 0, 0, 0]), r.yaw_enu_rad, np.zeros(3),
                        yaw_vo, r.vo_resets)
    return est, Reference(k.ref_p_enu_m, k.ref_v_enu_m_s, k.ref_a_enu_m_s2, k.ref_yaw_enu_rad)


def _prime_accel(cascade, r, dt_s: float, continuous: bool) -> None:
    """Feed the acceleration filter a control step that is not replayed (before the first snapshot)."""
    if cascade.accel is not None:
        cascade.accel.update(r.v_enu_m_s, dt_s, continuous)


def replay(path: str) -> dict:
    """Re-run every recorded control step of ``path``; the largest |difference| per output."""
    from companion.control.neural_fxsmc import NeuralFxSMCState
    from companion.daemon.loop import VelocityContinuity, control_step, daemon_cascade
    from companion.daemon.recorder import loop_records

    c, _, controller, fs, rate_hz, by_seq = _load(path)
    first = min(by_seq)
    cascade = daemon_cascade(controller, float(fs["thrust_max_norm"]), float(fs["tilt_max_deg"]))
    continuity = VelocityContinuity()
    n = unreplayed = 0
    worst = {"u_p": 0.0, "thrust_norm": 0.0, "q_d_ned_frd": 0.0}
    prev, synced = None, True
    f32_outputs = c.wire_versions.get("/loop", 1) >= 3
    for _, r in loop_records(c):
        if prev is not None and r.seq != prev + 1:
            synced = False  # the state after a gap is unknown until the next snapshot
        prev = r.seq
        if r.seq - 1 in by_seq:
            cascade.restore(NeuralFxSMCState.from_dict(by_seq[r.seq - 1][1]))
            synced = True
        k = r.control
        if k is None:
            continue
        continuous = continuity.check(r.seq, r.vo_resets, r.vo_hold)  # as the daemon, every control step
        if r.seq <= first:
            _prime_accel(cascade, r, 1.0 / rate_hz, continuous)
            continue
        if not synced:
            unreplayed += 1
            continue
        est, ref = _inputs(r)
        cmd = control_step(cascade, est, ref, 1.0 / rate_hz, k.adapt, continuous,
                           round_to_wire=c.encodings.get("/loop") != "json")  # a JSON log kept float64 inputs
        n += 1
        if math.isnan(k.thrust_norm):  # a non-finite command was recorded (and not sent)
            worst["thrust_norm"] = max(worst["thrust_norm"], 0.0 if not cmd.finite else math.inf)
            continue
        u_p, thrust = cmd.target.u_p, cmd.thrust_norm
        if f32_outputs:  # wire version 3 records them in float32: compared after the same rounding
            u_p, thrust = _f32(u_p), float(_f32(thrust))
        worst["u_p"] = max(worst["u_p"], float(np.max(np.abs(u_p - k.u_p))))
        worst["thrust_norm"] = max(worst["thrust_norm"], abs(thrust - k.thrust_norm))
        worst["q_d_ned_frd"] = max(worst["q_d_ned_frd"], float(np.max(np.abs(cmd.q_d_ned_frd - k.q_d_ned_frd))))
    return {"file": str(path), "from_seq": first, "snapshots": len(by_seq), "steps": n, "max_abs_diff": worst,
            "complete_file": c.complete, "unreplayed_after_gap": unreplayed, "problems": [str(p) for p in c.problems]}


def _f32(x):
    """``x`` rounded to float32 and back (float64): what wire version 3 records of u_p and thrust_norm."""
    return np.asarray(x, dtype=np.float32).astype(np.float64)


def loop_control(cascade, est, ref, adapt: bool, cmd):
    """The `LoopControl` of one step, as the daemon records it (companion.daemon.app)."""
    from companion.daemon.records import LoopControl

    tgt = cmd.target
    out = tgt.position
    return LoopControl(
        adapt=adapt, ref_p_enu_m=ref.p_enu_m, ref_v_enu_m_s=ref.v_enu_m_s, ref_a_enu_m_s2=ref.a_enu_m_s2,
        ref_yaw_enu_rad=ref.yaw_enu_rad, e_p_enu_m=est.p_enu_m - ref.p_enu_m, S=out.S, chi=out.chi,
        max_phi=out.max_phi, w_hat_norm=out.w_norm, eps_hat=out.eps_hat, m_hat=out.m_hat, u_p=tgt.u_p,
        thrust_norm=cmd.thrust_norm, q_d_ned_frd=cmd.q_d_ned_frd, rpy_d_rad=tgt.euler_d_rad,
        saturated=bool(tgt.saturated), tilt_clamped=bool(tgt.tilt_saturated and cascade.tilt_bound_by_extra))


def _adopt(cascade, state: dict) -> bool:
    """Take the logged ``eps_hat`` (and ``W_hat`` if the RBF centres are the same); True if W_hat too."""
    from companion.control.neural_fxsmc import NeuralFxSMCState

    logged = NeuralFxSMCState.from_dict(state)
    own = cascade.snapshot()
    same_net = logged.centres.shape == own.centres.shape and bool(np.array_equal(logged.centres, own.centres))
    cascade.restore(NeuralFxSMCState(logged.w_hat if same_net else own.w_hat, logged.eps_hat, own.centres))
    return same_net


def replay_config(path: str, config_path: str, out_path: str) -> dict:
    """Open-loop what-if of ``path`` through the controller file ``config_path`` into ``out_path``
    (module docstring); returns what was done and the largest command differences to the original."""
    from companion.config import load_controller_config
    from companion.daemon.loop import VelocityContinuity, control_step, daemon_cascade
    from companion.daemon.recorder import Recorder, loop_records

    c, cfg, _, fs, rate_hz, by_seq = _load(path)
    controller = load_controller_config(config_path)
    if controller.output.thrust_unit != "normalized":
        raise ValueError(f"{config_path}: output.thrust_unit: {controller.output.thrust_unit}; allowed: normalized "
                         f"(the daemon sends normalized thrust to PX4)")
    cascade = daemon_cascade(controller, float(fs["thrust_max_norm"]), float(fs["tilt_max_deg"]))
    first, dt_s = min(by_seq), 1.0 / rate_hz
    events = list(c.messages.get("/events", []))
    outside = sorted(t for t, e in events if e.get("kind") in OUTSIDE_CHANGES)
    snap_times = sorted(t for t, _ in by_seq.values())
    adopt_at = {first} | {s for s, (t, _) in by_seq.items()
                          if any(t == min((u for u in snap_times if u >= o), default=None) for o in outside)}
    meta = dict(cfg, controller_yaml=pathlib.Path(config_path).read_text(), controller_path=str(config_path),
                controller=dataclasses.asdict(controller), replay_of=str(path))
    records = loop_records(c)
    out_path = pathlib.Path(out_path)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix=".replay-", dir=out_path.parent))
    continuity = VelocityContinuity()
    n = non_finite = 0
    same_net = None
    worst = {"u_p": 0.0, "thrust_norm": 0.0, "rpy_d_rad": 0.0}
    try:
        rec = Recorder(tmp, meta, prefix="replay", rotate_bytes=1 << 40, flush_interval_s=1.0,
                       queue_size=len(records) + len(events) + len(by_seq) + 16)
        with rec:
            ei = 0
            for log_ns, r in records:
                while ei < len(events) and events[ei][0] <= log_ns:
                    rec.offer("/events", dict(events[ei][1]), log_time_ns=events[ei][0])
                    ei += 1
                if r.seq - 1 in by_seq:
                    t_snap, state = by_seq[r.seq - 1]
                    if r.seq - 1 in adopt_at:
                        same_net = _adopt(cascade, state) if same_net is None else (_adopt(cascade, state) and same_net)
                    rec.offer("/controller/snapshot", {"seq": r.seq - 1, "state": cascade.snapshot().to_dict()}, t_snap)
                k = r.control
                if k is not None:
                    continuous = continuity.check(r.seq, r.vo_resets, r.vo_hold)
                    if r.seq <= first:
                        _prime_accel(cascade, r, dt_s, continuous)
                    else:
                        est, ref = _inputs(r)
                        t0 = time.perf_counter_ns()
                        cmd = control_step(cascade, est, ref, dt_s, k.adapt, continuous)
                        took_us = (time.perf_counter_ns() - t0) * 1e-3
                        new = loop_control(cascade, est, ref, k.adapt, cmd)
                        n += 1
                        non_finite += not cmd.finite
                        if cmd.finite and math.isfinite(k.thrust_norm):
                            worst["u_p"] = max(worst["u_p"], float(np.max(np.abs(new.u_p - k.u_p))))
                            worst["thrust_norm"] = max(worst["thrust_norm"], abs(new.thrust_norm - k.thrust_norm))
                            worst["rpy_d_rad"] = max(worst["rpy_d_rad"], float(np.max(np.abs(new.rpy_d_rad[:2] - k.rpy_d_rad[:2]))))
                        r = dataclasses.replace(r, control=new, sent=bool(r.sent and cmd.finite), compute_us=took_us)
                rec.offer("/loop", r, log_time_ns=log_ns)
            for t, e in events[ei:]:
                rec.offer("/events", dict(e), log_time_ns=t)
        st = rec.stats
        if rec.drops or st.lost or st.error_count or len(st.files) != 1:
            raise OSError(f"{out_path}: the recorder did not write every record (drops {rec.drops}, lost {st.lost}, "
                          f"errors {st.error_count}: {st.errors[-1] if st.errors else ''}, files {len(st.files)})")
        pathlib.Path(st.files[0]).replace(out_path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"file": str(path), "config": str(config_path), "out": str(out_path), "from_seq": first, "steps": n,
            "non_finite_commands": non_finite, "snapshots_adopted": sorted(adopt_at & set(by_seq)),
            "w_hat_adopted": bool(same_net), "max_abs_diff_from_original": worst,
            "complete_file": c.complete, "problems": [str(p) for p in c.problems]}
