"""The recorder's binary channels as Foxglove reads them: an independent ROS1 decoder
(``mcap-ros1-support``, the genpy code Foxglove's ros1 support mirrors) decodes every /loop, /vo
and /telemetry/NAME message of a real file from the schema text in the file (a full message
definition: /loop carries its VO samples as ``companion/VoSample[] vo``, each with its
``companion/VoClock[] clock``, wire version 3), to the values our own reader gives; and replay's
premise holds: the control step computes with exactly what the /loop record keeps (float32)."""

from __future__ import annotations

import math

import numpy as np
from mcap.reader import make_reader
from mcap_ros1.decoder import DecoderFactory
from pymavlink.dialects.v20 import common as mavlink

from companion.daemon.recorder import Recorder, loop_records, read_mcap
from companion.daemon.q_command import f32_angles, q_d_of_angles
from companion.daemon.records import LoopControl, LoopRecord

V = np.array([0.1, -0.2, 1.0])


YAW_VO = 0.2  # seq 3: q_d is what the daemon sends for its angles (q_command): derived, not written


def _record(seq: int, control: bool) -> LoopRecord:
    q_d = q_d_of_angles(f32_angles(*V), np.float32(YAW_VO).item()) if seq == 3 else [0.9, 0.1, 0.0, 0.42]
    c = LoopControl(adapt=True, ref_p_enu_m=V, ref_v_enu_m_s=V * 0.5, ref_a_enu_m_s2=V * 0.1, ref_yaw_enu_rad=0.3,
                    e_p_enu_m=V, S=V, chi=V, max_phi=0.5, w_hat_norm=V, eps_hat=V, m_hat=0.05, u_p=V * 1.0001,
                    thrust_norm=0.45, q_d_ned_frd=np.array(q_d), rpy_d_rad=V, saturated=False,
                    tilt_clamped=True)
    return LoopRecord(seq=seq, t_mono_ns=10 * seq, deadline_ns=9 * seq, period_s=0.01, mode="engaged",
                      vehicle_mode="OFFBOARD", failsafe="none", vo_age_s=None if seq == 0 else 0.004, p_enu_m=V,
                      v_enu_m_s=np.zeros(3), yaw_enu_rad=0.1, yaw_vo_from_mission_rad=YAW_VO if seq == 3 else math.nan, sent=control,
                      compute_us=80.0, overruns=1, record_drops=2, vo_hold=seq == 2, control=c if control else None)


def _vo(seq: int) -> dict:
    return {"seq": seq, "capture_time_us": 1_000_000 + seq, "stamp_us": 77, "frame": "vio", "pose_var_m2": None,
            "source": "udp", "reset_counter": 1, "quality": 90, "p_enu_m": V, "q_enu_flu": np.array([1.0, 0, 0, 0]),
            "v_enu_m_s": V, "omega_flu_rad_s": np.zeros(3), "accepted": True, "reason": "ok",
            "clock": {"clock": "mapped", "method": "one_way", "converged": True, "offset_s": 1234.5 + (seq >= 2) * 0.25,
                      "drift_ppm": None, "latency_ms": 3.0 + seq, "reacquisitions": 0, "timesync_samples": 0,
                      "timesync_resets": 0, "timesync_rtt_ms": None}}


def _telemetry() -> list[dict]:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = [mavlink.MAVLink_attitude_quaternion_message(5, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [0.0] * 4),
            mavlink.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3),
            mavlink.MAVLink_statustext_message(6, b"hello vehicle", 0, 0)]
    out = []
    for m in msgs:
        m = mav.parse_char(m.pack(mav))  # through the real codec, as the link receives it
        d = m.to_dict()
        d["src"] = [1, 1]
        out.append(d)
    return out


def test_an_independent_ros1_decoder_reads_every_binary_channel(tmp_path):
    with Recorder(tmp_path, flush_interval_s=1.0) as rec:
        for i in range(4):  # as the daemon: the camera's sample, then the loop record that carries it
            rec.offer("/vo", _vo(i), 2_000_000_000 + 10_000_000 * i - 3_000_000)
            rec.offer("/loop", _record(i, control=i != 1), 2_000_000_000 + 10_000_000 * i)
        rec.offer("/vo", {"accepted": False, "reason": "non-finite", "source": "udp"}, 2_100_000_000)  # no loop after
        for d in _telemetry():
            rec.offer("/telemetry", d, 300)
        rec.event("mode", "json stays json")
        path = rec.current_path
    ours = read_mcap(path, strict=True)
    theirs: dict[str, list] = {}
    log_times: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        encodings = {(s.name, s.encoding) for s in reader.get_summary().schemas.values()}
        for schema, channel, _msg, decoded in reader.iter_decoded_messages(
                topics=["/loop", "/vo", "/telemetry/ATTITUDE_QUATERNION", "/telemetry/HEARTBEAT",
                        "/telemetry/STATUSTEXT"]):
            assert channel.message_encoding == "ros1" and schema.encoding == "ros1msg"
            theirs.setdefault(channel.topic, []).append(decoded)
            log_times.setdefault(channel.topic, []).append(_msg.log_time)
    assert ("companion/LoopRecord", "ros1msg") in encodings and ("companion.Event", "jsonschema") in encodings

    loops = theirs["/loop"]
    assert [m.seq for m in loops] == [0, 1, 2, 3] and [m.has_control for m in loops] == [True, False, True, True]
    assert loops[0].mode == "engaged" and loops[0].vehicle_mode == "OFFBOARD" and loops[2].vo_hold
    assert list(loops[0].u_p) == np.float32(V * 1.0001).tolist() and loops[0].thrust_norm == np.float32(0.45)
    # q_d: written when not what the daemon sends for the record's angles, else derived by the reader
    assert [[q.w, q.x, q.y, q.z] for q in loops[0].q_d_ned_frd] == [np.float32([0.9, 0.1, 0.0, 0.42]).tolist()]
    assert list(loops[3].q_d_ned_frd) == [] and ours.messages["/loop"][3][1]["q_d_ned_frd"] == list(
        q_d_of_angles(f32_angles(*loops[3].rpy_d_rad), loops[3].yaw_vo_from_mission_rad))
    assert ours.messages["/loop"][0][1]["q_d_ned_frd"] == np.float32([0.9, 0.1, 0.0, 0.42]).tolist()
    assert math.isnan(loops[0].vo_age_s) and math.isnan(loops[1].thrust_norm) and loops[0].tilt_clamped
    for (_, mine), other, t_log in zip(ours.messages["/loop"], loops, log_times["/loop"]):
        for k in ("seq", "period_s", "sent", "overruns", "record_drops", "mode"):
            assert mine[k] == getattr(other, k), k
        # wire version 2: the times relative to the log time, e_p derived (record_wire's docstring)
        assert mine["t_mono_ns"] == t_log + other.t_mono_after_log_ns and other.t_mono_after_log_ns == 10 * other.seq - t_log
        assert mine["deadline_ns"] == mine["t_mono_ns"] - other.late_ns == 9 * other.seq
        if other.has_control:
            assert mine["e_p_enu_m"] == [p - r for p, r in zip(other.p_enu_m, other.ref_p_enu_m)]
    assert not hasattr(loops[0], "e_p_enu_m") and not hasattr(loops[0], "t_mono_ns")
    (_, r0), (_, r1), _, _ = loop_records(ours)
    assert r0.control is not None and r1.control is None and r0.control.thrust_norm == float(np.float32(0.45))

    # each loop record carries the camera sample received before it: Foxglove plots /loop.vo[0].p_enu_m[0]
    assert [[v.seq for v in m.vo] for m in loops] == [[0], [1], [2], [3]]
    embedded = [(t + m.vo[0].recv_after_log_ns, m.vo[0]) for t, m in zip(log_times["/loop"], loops)]
    assert [t for t, _ in embedded] == [2_000_000_000 + 10_000_000 * i - 3_000_000 for i in range(4)]
    assert [t for t, _ in ours.messages["/vo"][:4]] == [t for t, _ in embedded]  # the /vo log time it had
    assert embedded[0][1].p_enu_m[0] == np.float32(V[0]) and embedded[0][1].frame == "vio"
    # the clock mapping only when it changed (and in full where a file or chunk begins)
    clocks = [v.clock for _, v in embedded]
    assert len(clocks[0]) == 1 and clocks[0][0].offset_s == 1234.5 and clocks[0][0].method == "one_way"
    assert len(clocks[2]) == 1 and clocks[2][0].offset_s == 1234.75 and all(len(c) <= 1 for c in clocks)
    for (_, mine), (t_recv, other), i in zip(ours.messages["/vo"][:4], embedded, range(4)):
        assert mine["capture_time_us"] == t_recv // 1000 - other.capture_before_recv_us == 1_000_000 + other.seq
        assert mine["stamp_us"] == mine["capture_time_us"] - other.stamp_offset_us == 77 and other.stamp_kept
        assert mine["clock"] == dict(_vo(i)["clock"], latency_ms=float(np.float32(3.0 + i)))  # filled in
        assert other.clock_latency_ms == 3.0 + i  # the running mean stays on every sample
    vo = theirs["/vo"]  # a sample no loop record came after: a /vo message of its own, the same type
    assert len(vo) == 1 and not vo[0].has_pose and vo[0].reason == "non-finite" and log_times["/vo"] == [2_100_000_000]
    assert ours.messages["/vo"][4] == (2_100_000_000, {"accepted": False, "reason": "non-finite", "source": "udp"})
    assert len(ours.messages["/vo"]) == 5 and ours.messages["/vo"][0][1]["pose_var_m2"] is None

    att, hb, text = theirs["/telemetry/ATTITUDE_QUATERNION"][0], theirs["/telemetry/HEARTBEAT"][0], \
        theirs["/telemetry/STATUSTEXT"][0]
    assert att.yawspeed == np.float32(0.3) and list(att.src) == [1, 1]
    assert hb.custom_mode == 6 << 16 and hb.base_mode == 129 and text.text == "hello vehicle"
    mine = [m for _, m in ours.messages["/telemetry"]]
    assert [m["mavpackettype"] for m in mine] == ["ATTITUDE_QUATERNION", "HEARTBEAT", "STATUSTEXT"]
    assert mine[1]["custom_mode"] == 6 << 16 and mine[2]["text"] == "hello vehicle" and mine[0]["src"] == [1, 1]
    assert [m["kind"] for _, m in ours.messages["/events"]] == ["mode"]


def test_the_control_step_computes_with_what_the_record_keeps():
    """control_step rounds its inputs to float32 (what /loop keeps): fed the record's values it
    gives the same command bit for bit (what `companion replay` relies on)."""
    from companion.control.cascade import Reference
    from companion.daemon.estimate import EstimateState
    from companion.daemon.loop import control_step, daemon_cascade
    from companion.config import load_controller_config
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[2]
    cfg = load_controller_config(root / "configs/vehicle.yaml")
    a, b = daemon_cascade(cfg, 0.9, 35.0), daemon_cascade(cfg, 0.9, 35.0)
    rng = np.random.default_rng(1)
    for _ in range(50):
        p, v = rng.normal(0, 1, 3) + [0, 0, 1], rng.normal(0, 0.3, 3)
        ref = Reference(np.array([0.1, 0.2, 1.0]) + rng.normal(0, 0.01, 3), rng.normal(0, 0.1, 3), np.zeros(3), 0.2)
        est = EstimateState(True, 0.0, p, v, np.array([1.0, 0, 0, 0]), 0.0, np.zeros(3), 0.05, 0)
        cmd = control_step(a, est, ref, 0.01, True)
        f = lambda x: np.asarray(x, np.float32).astype(float)  # noqa: E731 - the record's wire
        est32 = EstimateState(True, 0.0, f(p), f(v), np.array([1.0, 0, 0, 0]), 0.0, np.zeros(3), float(f(0.05)), 0)
        ref32 = Reference(f(ref.p_enu_m), f(ref.v_enu_m_s), f(ref.a_enu_m_s2), float(f(ref.yaw_enu_rad)))
        again = control_step(b, est32, ref32, 0.01, True)
        np.testing.assert_array_equal(cmd.target.u_p, again.target.u_p)
        assert cmd.thrust_norm == again.thrust_norm and (cmd.q_d_ned_frd == again.q_d_ned_frd).all()
        assert (cmd.q_d_ned_frd == f(cmd.q_d_ned_frd)).all()
