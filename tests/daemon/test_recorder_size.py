"""Bytes per loop of the recorder's binary channels (wire version 3, companion.daemon.record_wire:
the VO samples inside /loop) on a realistic synthetic flight, every VO sample offered to the
recorder in its file, and files of wire versions 1 and 2 (main before issue 14's log-size work
and before version 3) still read as they were written.

The size is deterministic (fixed data, fixed chunking): the file is written with the recorder's
own encoding (`encode_message`, `VoBundler`: which record carries which sample, the clock state
reset at each flush), chunk size, zstd level and flush interval, the flushes placed by log time
instead of the wall clock (the recorder's are by the wall clock, which would make the count
depend on the machine's load)."""

from __future__ import annotations

import inspect
import io
import math

import numpy as np
from mcap.writer import CompressionType, Writer
from pymavlink.dialects.v20 import common as mavlink

from companion.daemon.mcap_bytes import ZSTD_LEVEL, writer_zstd
from companion.daemon.mcap_size import size_report
from companion.daemon.recorder import Recorder, loop_records, read_mcap
from companion.daemon.recorder_topics import CHANNELS, encode_message
from companion.daemon.recorder_vo import HOLD_NS, MAX_HELD, VoBundler
from companion.daemon.records import LoopControl, LoopRecord
from companion.daemon.ros1_codec import Layout

#: asserted below (measured 326.8 on this flight; 390.4 with wire version 2, 441.9 written as
#: main wrote it before, wire version 1, zstd level 3, 0.25 s flushes); the demo's file: README "Recording"
SYNTHETIC_BOUND_B_PER_LOOP = 340


def _flight(n_loops: int, seed: int = 7):
    """(topic, log time ns, object) as the daemon offers them: 100 Hz loops with a control part,
    a 200 Hz camera (mm noise), ATTITUDE_QUATERNION at 50 Hz and LOCAL_POSITION_NED at ~33 Hz."""
    rng = np.random.default_rng(seed)
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    f32 = lambda a: np.asarray(a, np.float32).astype(float)  # noqa: E731 - what control_step computes with
    t0, out, vo_seq, eps, w = 10**12, [], 0, np.array([1e-4, 2e-4, -0.4]), np.array([6e-7, 2e-6, 1.2e-6])
    for k in range(n_loops):
        t = t0 + k * 10_000_000 + int(rng.integers(0, 300_000))
        ref = np.array([0.5 + 0.3 * math.cos(k / 300), 0.5 + 0.3 * math.sin(k / 300), 1.5])
        for j in range(2):  # the camera's samples since the last loop
            p = ref + rng.normal(0, 0.002, 3)
            q = np.array([0.7071, 0, 0, 0.7071]) + rng.normal(0, 1e-3, 4)
            ta = t - 5_000_000 * (1 - j) - 1_000_000
            clock = {"clock": "sender", "method": "one-way", "converged": True, "offset_s": 38428.825018,
                     "drift_ppm": None, "latency_ms": round(0.85 + 0.01 * math.sin(vo_seq / 50), 6),
                     "timesync_rtt_ms": None, "reacquisitions": 0, "timesync_samples": 0, "timesync_resets": 0}
            capture = ta // 1000 - 900 - int(rng.integers(0, 200))
            out.append(("/vo", ta, {
                "seq": vo_seq, "capture_time_us": capture, "stamp_us": capture - 38428825018, "frame": "vio",
                "pose_var_m2": 4e-6, "source": "udp", "reset_counter": 0, "quality": 100, "p_enu_m": p,
                "q_enu_flu": q / np.linalg.norm(q), "v_enu_m_s": rng.normal(0, 0.01, 3),
                "omega_flu_rad_s": rng.normal(0, 0.01, 3), "accepted": True, "reason": "ok", "clock": clock}))
            vo_seq += 1
        if k % 2 == 0:
            m = mavlink.MAVLink_attitude_quaternion_message(k * 10, *(np.array([0.7071, 0, 0, 0.7071])
                                                                      + rng.normal(0, 1e-3, 4)),
                                                            *rng.normal(0, 0.01, 3), [0.0] * 4)
            out.append(("/telemetry", t - 2_000_000, dict(mav.parse_char(m.pack(mav)).to_dict(), src=[1, 1])))
        if k % 3 == 0:
            m = mavlink.MAVLink_local_position_ned_message(k * 10, *(ref[[1, 0, 2]] * [1, 1, -1] + rng.normal(0, 0.002, 3)),
                                                           *rng.normal(0, 0.01, 3))
            out.append(("/telemetry", t - 3_000_000, dict(mav.parse_char(m.pack(mav)).to_dict(), src=[1, 1])))
        last_vo = next(o for tp, _, o in reversed(out) if tp == "/vo")
        p, v = f32(last_vo["p_enu_m"]), f32(last_vo["v_enu_m_s"])  # the estimate: the last sample's
        eps, w = eps + rng.normal(0, 1e-7, 3), w + rng.normal(0, 1e-9, 3)
        S = rng.normal(0, 0.005, 3)
        u = np.array([0.0, 0.0, 0.4]) + rng.normal(0, 0.002, 3)
        qd = np.array([1.0, 0, 0, 0]) + np.append(0, rng.normal(0, 1e-3, 3))
        c = LoopControl(adapt=True, ref_p_enu_m=f32(ref), ref_v_enu_m_s=np.zeros(3), ref_a_enu_m_s2=np.zeros(3),
                        ref_yaw_enu_rad=float(f32(math.pi / 2)), e_p_enu_m=p - f32(ref), S=S, chi=S * S * 0.1,
                        max_phi=0.85 + rng.normal(0, 1e-3), w_hat_norm=w, eps_hat=eps, m_hat=-eps[2] / 9.80665,
                        u_p=u, thrust_norm=float(u[2] + rng.normal(0, 1e-4)), q_d_ned_frd=f32(qd / np.linalg.norm(qd)),
                        rpy_d_rad=np.append(rng.normal(0, 0.003, 2), math.pi / 2), saturated=False, tilt_clamped=False)
        out.append(("/loop", t, LoopRecord(
            seq=k, t_mono_ns=t, deadline_ns=t0 + k * 10_000_000, period_s=0.01 + rng.normal(0, 5e-5), mode="engaged",
            vehicle_mode="OFFBOARD", failsafe="none", vo_age_s=float(rng.integers(900, 5000)) * 1e-6, p_enu_m=p,
            v_enu_m_s=v, yaw_enu_rad=math.pi / 2 + rng.normal(0, 1e-3), yaw_vo_from_mission_rad=0.0, sent=True,
            compute_us=float(rng.integers(300_000, 900_000)) * 1e-3, overruns=3, record_drops=0, control=c)))
    return out


def _write_as_the_recorder(items, flush_every_s: float) -> bytes:
    defaults = inspect.signature(Recorder).parameters
    buf = io.BytesIO()
    zstd = writer_zstd()
    zstd.set_level(ZSTD_LEVEL)
    try:
        w = Writer(buf, chunk_size=defaults["chunk_bytes"].default, compression=CompressionType.ZSTD,
                   enable_data_crcs=True)
        w.start(profile="", library="test")
        ids = {}
        for topic, (name, enc, data, msg_enc) in CHANNELS.items():
            ids[topic] = w.register_channel(topic, msg_enc, w.register_schema(name, enc, data))
        seqs: dict[str, int] = {}
        bundler = VoBundler()

        def add(topic, t, obj, vo=()):
            e = encode_message(topic, obj, t, vo, bundler.state)
            n = seqs[e.channel_topic] = seqs.get(e.channel_topic, -1) + 1
            w.add_message(ids[e.channel_topic], log_time=t, publish_time=t, data=e.data, sequence=n)

        last_flush = items[0][1]
        for topic, t, obj in items:
            if topic == "/vo":
                for s in bundler.hold(t, obj):
                    add("/vo", *s)
            elif topic == "/loop":
                alone, vo = bundler.take_for(t)
                for s in alone:
                    add("/vo", *s)
                add(topic, t, obj, vo)
            else:
                add(topic, t, obj)
            if t - last_flush >= flush_every_s * 1e9:
                w.flush()
                bundler.state.reset()
                last_flush = t
        for s in bundler.take_all():
            add("/vo", *s)
        w.finish()
    finally:
        zstd.set_level(None)
    return buf.getvalue()


def test_bytes_per_loop_of_a_realistic_flight_stay_under_the_bound(tmp_path):
    n = 1000
    items = _flight(n)
    flush_s = inspect.signature(Recorder).parameters["flush_interval_s"].default
    blob = _write_as_the_recorder(items, flush_s)
    path = tmp_path / "synthetic.mcap"
    path.write_bytes(blob)
    c = read_mcap(path, strict=True)
    assert len(c.messages["/loop"]) == n and len(c.messages["/vo"]) == 2 * n
    per_loop = len(blob) / n
    assert per_loop <= SYNTHETIC_BOUND_B_PER_LOOP, f"{per_loop:.1f} B per loop"
    report = size_report(str(path))  # the README's command (python -m companion.daemon.mcap_size)
    assert report["bytes_per_loop"] == per_loop and "/vo" not in report["channels"] and report["vo_samples"] == 2 * n
    # the same file read back is what was offered: nothing the wire leaves out is lost
    recs = [o for tp, _, o in items if tp == "/loop"]
    for (t, r), o in zip(loop_records(c), recs):
        assert t == o.t_mono_ns and r.t_mono_ns == o.t_mono_ns and r.deadline_ns == o.deadline_ns
        np.testing.assert_array_equal(r.control.e_p_enu_m, o.control.e_p_enu_m)  # p - ref of float32 values
        np.testing.assert_array_equal(r.control.u_p, np.float32(o.control.u_p))  # float32 (version 3)
    vos = [o for tp, _, o in items if tp == "/vo"]
    assert [t for t, _ in c.messages["/vo"]] == [t for tp, t, _ in items if tp == "/vo"]  # their receive times
    for (_, m), o in zip(c.messages["/vo"], vos):
        assert (m["seq"], m["capture_time_us"], m["stamp_us"]) == (o["seq"], o["capture_time_us"], o["stamp_us"])
        assert m["clock"] == dict(o["clock"], latency_ms=float(np.float32(o["clock"]["latency_ms"])))


# --------------------------------------------------------------------- wire version 1
_V1_LOOP = ([("int64", 0, "seq"), ("int64", 0, "t_mono_ns"), ("int64", 0, "deadline_ns"), ("float32", 0, "period_s"),
             ("float32", 0, "vo_age_s"), ("float32", 3, "p_enu_m"), ("float32", 3, "v_enu_m_s"),
             ("float32", 0, "yaw_enu_rad"), ("float32", 0, "yaw_vo_from_mission_rad"), ("bool", 0, "sent"),
             ("float32", 0, "compute_us"), ("int64", 0, "overruns"), ("int64", 0, "record_drops"),
             ("bool", 0, "vo_hold"), ("int64", 0, "vo_resets"), ("bool", 0, "has_control"), ("bool", 0, "adapt"),
             ("float32", 3, "ref_p_enu_m"), ("float32", 3, "ref_v_enu_m_s"), ("float32", 3, "ref_a_enu_m_s2"),
             ("float32", 0, "ref_yaw_enu_rad"), ("float32", 3, "e_p_enu_m"), ("float32", 3, "S"), ("float32", 3, "chi"),
             ("float32", 0, "max_phi"), ("float32", 3, "w_hat_norm"), ("float32", 3, "eps_hat"), ("float32", 0, "m_hat"),
             ("float64", 3, "u_p"), ("float64", 0, "thrust_norm"), ("float32", 4, "q_d_ned_frd"),
             ("float32", 3, "rpy_d_rad"), ("bool", 0, "saturated"), ("bool", 0, "tilt_clamped")],
            ("mode", "vehicle_mode", "failsafe"))
_V1_VO = ([("int64", 0, "seq"), ("int64", 0, "capture_time_us"), ("int64", 0, "stamp_us"), ("int32", 0, "reset_counter"),
           ("int32", 0, "quality"), ("float32", 0, "pose_var_m2"), ("float32", 3, "p_enu_m"), ("float32", 4, "q_enu_flu"),
           ("float32", 3, "v_enu_m_s"), ("float32", 3, "omega_flu_rad_s"), ("bool", 0, "accepted"), ("bool", 0, "has_pose"),
           ("bool", 0, "has_clock"), ("bool", 0, "clock_converged"), ("float64", 0, "clock_offset_s"),
           ("float32", 0, "clock_drift_ppm"), ("float32", 0, "clock_latency_ms"), ("float32", 0, "clock_timesync_rtt_ms"),
           ("int32", 0, "clock_reacquisitions"), ("int32", 0, "clock_timesync_samples"), ("int32", 0, "clock_timesync_resets")],
          ("frame", "source", "reason", "clock_clock", "clock_method"))


def _v1_values(layout: Layout, d: dict) -> list:
    """A version-1 message's fixed values in its layout's order (a field not in ``d``: 0)."""
    out = []
    for _, count, name in layout.fields:
        v = d.get(name, [0] * count if count else 0)
        out.extend(v) if count else out.append(v)
    return out


def test_a_wire_version_1_file_reads_as_it_was_written(tmp_path):
    """The layouts main wrote before wire version 2 (their schema text is in each file): every field
    as written, ``e_p_enu_m`` included (read, not derived), and a JSON /loop beside them."""
    loop, vo = Layout("companion/LoopRecord", *_V1_LOOP), Layout("companion/VoSample", *_V1_VO)
    lv = _v1_values(loop, {"seq": 7, "t_mono_ns": 123_456_789, "deadline_ns": 123_000_000, "period_s": 0.01,
                           "vo_age_s": 0.004, "p_enu_m": [0.5, 0.25, 1.5], "sent": True, "compute_us": 80.0,
                           "overruns": 1, "vo_resets": 2, "has_control": True, "adapt": True,
                           "ref_p_enu_m": [0.5, 0.0, 1.5], "e_p_enu_m": [0.0, 0.25, 0.0], "eps_hat": [0.0, 0.0, -0.4],
                           "u_p": [0.4000000001, 0.4000000001, 1.0], "thrust_norm": 0.0, "q_d_ned_frd": [1, 0, 0, 0]})
    vv = _v1_values(vo, {"seq": 3, "capture_time_us": 1_000_000, "stamp_us": 77, "quality": 100, "pose_var_m2": 4e-6,
                         "p_enu_m": [0.5, 0.25, 1.5], "q_enu_flu": [1, 0, 0, 0], "accepted": True, "has_pose": True,
                         "has_clock": True, "clock_converged": True, "clock_offset_s": 1234.5, "clock_latency_ms": 0.75})
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD)
    w.start(profile="", library="main 0e92e32")
    cl = w.register_channel("/loop", "ros1", w.register_schema(loop.name, "ros1msg", loop.schema_bytes))
    cv = w.register_channel("/vo", "ros1", w.register_schema(vo.name, "ros1msg", vo.schema_bytes))
    cj = w.register_channel("/loop_json", "json", w.register_schema("companion.LoopRecord", "jsonschema", b"{}"))
    w.add_message(cl, log_time=555, publish_time=555, data=loop.encode(lv, ("engaged", "OFFBOARD", "none")))
    w.add_message(cv, log_time=556, publish_time=556, data=vo.encode(vv, ("vio", "udp", "ok", "sender", "one-way")))
    w.add_message(cj, log_time=557, publish_time=557, data=b'{"seq": 8, "t_mono_ns": 5, "e_p_enu_m": [0.1, 0, 0]}')
    w.finish()
    path = tmp_path / "v1.mcap"
    path.write_bytes(buf.getvalue())
    c = read_mcap(path, strict=True)
    (_, m), = c.messages["/loop"]
    assert (m["seq"], m["t_mono_ns"], m["deadline_ns"], m["mode"]) == (7, 123_456_789, 123_000_000, "engaged")
    assert m["e_p_enu_m"] == [0.0, 0.25, 0.0] and m["u_p"] == [0.4000000001, 0.4000000001, 1.0] and m["vo_resets"] == 2
    r = LoopRecord.from_dict(m)
    assert r.control is not None and r.control.thrust_norm == 0.0 and r.overruns == 1
    (_, v), = c.messages["/vo"]
    assert (v["seq"], v["capture_time_us"], v["stamp_us"], v["quality"]) == (3, 1_000_000, 77, 100)
    assert v["clock"]["offset_s"] == 1234.5 and v["clock"]["latency_ms"] == 0.75 and v["clock"]["method"] == "one-way"
    assert c.messages["/loop_json"][0][1]["e_p_enu_m"] == [0.1, 0, 0]


def _chunks(path) -> list:
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def test_the_recorder_compresses_at_its_level_and_other_writers_at_zstds_default(tmp_path):
    """The recorder's chunks are zstd at `ZSTD_LEVEL` (its writer thread's level); an mcap writer on
    another thread (here the test's) still compresses at zstandard's default: the stand-in for
    mcap.writer's zstandard module is per thread."""
    import zstandard

    with Recorder(tmp_path / "rec", flush_interval_s=1.0) as rec:
        for topic, t, obj in _flight(200):
            rec.offer(topic, obj, t)
        path = rec.current_path
    assert rec.drops == 0
    at_level = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
    chunks = _chunks(path)
    assert chunks and all(c.compression == "zstd" for c in chunks)
    default_total = 0
    for c in chunks:
        raw = zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)
        assert c.data == at_level.compress(raw)
        default_total += len(zstandard.compress(raw))
    assert sum(len(c.data) for c in chunks) < default_total  # not the default level's output
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="test")
        cid = w.register_channel("/x", "json", w.register_schema("s", "jsonschema", b"{}"))
        for i in range(300):
            w.add_message(cid, log_time=i, publish_time=i, data=b'{"i": %d, "pad": "%s"}' % (i, b"x" * (i % 37)))
        w.finish()
    (c,) = _chunks(other)
    raw = zstandard.ZstdDecompressor().decompress(c.data, max_output_size=c.uncompressed_size)
    assert c.data == zstandard.compress(raw)
