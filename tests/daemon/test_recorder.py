"""Recorder: real MCAP files read back with the mcap reader, including after a real SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from mcap.reader import make_reader

from companion.daemon.recorder import Recorder, read_mcap

CHILD = r"""
import sys, time
from companion.daemon.recorder import Recorder
rec = Recorder(sys.argv[1], {"daemon": {"rate_hz": 100}}, flush_interval_s=0.25)
rec.start()
t0 = time.monotonic()
seq = 0
while True:
    rec.offer("/loop", {"seq": seq, "t_mono_ns": time.monotonic_ns(), "period_s": 0.01, "compute_us": 50.0,
                        "mode": "hover", "failsafe": "none", "sent": True, "u_p": [0.0, 0.0, 0.5]})
    print(seq, flush=True)
    seq += 1
    time.sleep(max(0.0, t0 + seq * 0.01 - time.monotonic()))
"""

RAW_DEFAULT_CHILD = r"""
import sys, time, json
from mcap.writer import Writer
f = open(sys.argv[1] + "/raw.mcap", "wb")
w = Writer(f)
w.start()
sid = w.register_schema("s", "jsonschema", b"{}")
cid = w.register_channel("/loop", "json", sid)
seq = 0
while True:
    w.add_message(cid, log_time=seq, publish_time=seq, data=json.dumps({"seq": seq, "pad": "x" * 300}).encode())
    print(seq, flush=True)
    seq += 1
    time.sleep(0.01)
"""


def _run_and_kill(code: str, outdir, produced: int) -> int:
    """Run ``code`` until it has printed sequence number ``produced`` (an event, not a time), then SIGKILL it."""
    proc = subprocess.Popen([sys.executable, "-c", code, str(outdir)], stdout=subprocess.PIPE, text=True)
    last = -1
    try:
        while last < produced:
            line = proc.stdout.readline()
            if not line:
                break
            last = int(line)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(5)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return last


def test_sigkill_loses_under_one_second(tmp_path):
    last_produced = _run_and_kill(CHILD, tmp_path, 300)
    assert last_produced == 300
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) == 1
    contents = read_mcap(files[0])
    assert not contents.complete  # no footer: it really was killed
    seqs = [m["seq"] for _, m in contents.messages["/loop"]]
    assert seqs == list(range(len(seqs)))  # contiguous from the start
    lost = last_produced - seqs[-1]
    print(f"SIGKILL at seq {last_produced}: last readable {seqs[-1]}, lost {lost} loops (100 Hz)")
    assert 0 <= lost <= 100  # at most the last second of loops at 100 Hz
    assert json.loads(contents.metadata["config"]["daemon"]) == {"rate_hz": 100}


def test_default_mcap_writer_leaves_nothing_after_sigkill(tmp_path):
    """The failure mode the recorder's flushing exists for (why the test above can fail)."""
    last = _run_and_kill(RAW_DEFAULT_CHILD, tmp_path, 150)
    assert last == 150
    contents = read_mcap(tmp_path / "raw.mcap")
    assert contents.messages["/loop"] == []


def test_clean_close_rotation_snapshot_and_reader(tmp_path):
    rec = Recorder(tmp_path, {"controller": {"k1": [1.0, 2.0]}}, rotate_bytes=64 * 1024, flush_interval_s=0.01,
                   compression="none")
    with rec:
        for seq in range(3000):
            if rec.snapshot_requested.is_set():
                rec.offer_snapshot(seq - 1, {"eps_hat": np.array([0.0, 0.0, -0.5]), "w_hat": np.zeros((2, 3))})
            rec.offer("/loop", {"seq": seq, "t_mono_ns": seq, "period_s": 0.01, "compute_us": 1.0, "mode": "hover",
                                "failsafe": "none", "sent": True}, log_time_ns=seq)
            rec.offer("/events", {"kind": "pad", "detail": "y" * 200, "nan": float("nan")}, log_time_ns=seq)
            if seq % 50 == 0:  # let the writer thread drain (nothing dropped, no file forced full at the end)
                assert rec.wait_for(lambda r: r.pending == 0, 30)
    assert rec.drops == 0
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3, "rotation by size"
    all_seqs = []
    for path in files:
        with open(path, "rb") as f:  # the official seeking reader needs the footer: a clean close
            reader = make_reader(f)
            topics = {ch.topic for ch in reader.get_summary().channels.values()}
            assert {"/loop", "/vo", "/events", "/telemetry", "/controller/snapshot"} <= topics
            assert {s.encoding for s in reader.get_summary().schemas.values()} == {"jsonschema", "ros1msg"}
        c = read_mcap(path)
        assert c.complete
        snaps = c.messages["/controller/snapshot"]
        loops = [m["seq"] for _, m in c.messages["/loop"]]
        assert snaps, f"{path.name}: no controller snapshot"
        assert snaps[0][1]["state"]["eps_hat"] == [0.0, 0.0, -0.5]
        # a replay of this file alone starts after the snapshot's loop
        assert loops[0] <= snaps[0][1]["seq"] + 1 <= loops[-1]
        assert c.messages["/events"][-1][1]["nan"] is None  # NaN written as null, still valid JSON
        assert c.messages["/loop"][0][1]["mode"] == "hover" and c.messages["/loop"][0][1]["vo_age_s"] is None
        all_seqs += loops
    assert all_seqs == list(range(3000))


def test_full_queue_counts_drops(tmp_path):
    rec = Recorder(tmp_path, queue_size=10)  # not started: nothing drains
    accepted = sum(rec.offer("/events", {"kind": "x"}) for _ in range(25))
    assert accepted == 10 and rec.drops == 15


def test_each_rotated_file_begins_with_its_snapshot(tmp_path):
    """When a file is full the next one begins with the controller snapshot, before any loop record,
    so every rotated file replays alone; the producer answers the first request late here, and
    files stay bounded at twice rotate_bytes."""
    rec = Recorder(tmp_path, rotate_bytes=64 * 1024, flush_interval_s=0.01, compression="none")
    pad = "y" * 2000
    with rec:
        for seq in range(160):
            if seq >= 50 and rec.snapshot_requested.is_set():  # ~100 KB in before the first answer
                rec.offer_snapshot(seq - 1, {"eps_hat": [0.0, 0.0, -0.4]})
            rec.offer("/events", {"kind": "pad", "detail": pad}, log_time_ns=seq)
            rec.offer("/loop", {"seq": seq, "t_mono_ns": seq, "period_s": 0.01, "compute_us": 1.0, "mode": "m",
                                "failsafe": "none", "sent": True}, log_time_ns=seq)
            time.sleep(0.001)
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 3, "rotation by size"
    for path in files[1:]:
        c = read_mcap(path)
        snaps, loops = c.messages["/controller/snapshot"], c.messages["/loop"]
        assert snaps, f"{path.name}: no controller snapshot"
        assert loops and snaps[0][1]["seq"] + 1 == loops[0][1]["seq"], f"{path.name}: a loop record before its snapshot"
    assert all(p.stat().st_size < 2 * 64 * 1024 + 8 * 1024 for p in files)


def _sample(seq: int, t_ns: int, offset_s: float = 100.5) -> dict:
    capture = t_ns // 1000 - 800
    return {"seq": seq, "capture_time_us": capture, "stamp_us": capture - 100_500_000, "frame": "vio",
            "pose_var_m2": 4e-6, "source": "udp", "reset_counter": 0, "quality": 100, "p_enu_m": [0.5, 0.25, seq * 0.125],
            "q_enu_flu": [1.0, 0.0, 0.0, 0.0], "v_enu_m_s": [0.0, 0.0, 0.0], "omega_flu_rad_s": [0.0, 0.0, 0.0],
            "accepted": True, "reason": "ok",
            "clock": {"clock": "sender", "method": "one-way", "converged": seq > 5, "offset_s": offset_s,
                      "drift_ppm": None, "latency_ms": 0.8, "reacquisitions": 0, "timesync_samples": 0,
                      "timesync_resets": 0, "timesync_rtt_ms": None}}


def test_every_vo_sample_offered_is_in_the_file(tmp_path):
    """Wire version 3 carries the VO samples inside the next /loop record; none is lost where no
    record comes: before the loop starts, a stretch without records longer than HOLD_NS, more than
    MAX_HELD at once, a record too far away for the int32 of ns, a record that does not encode,
    and the samples still held when the recorder closes (each then a /vo message of its own)."""
    from companion.daemon.mcap_size import size_report
    from companion.daemon.recorder_vo import HOLD_NS, MAX_HELD

    items, seq, t = [], 0, 10**9

    def vo(k=1, dt=5_000_000, **kw):
        nonlocal seq, t
        for _ in range(k):
            t += dt
            items.append(("/vo", t, _sample(seq, t, **kw)))
            seq += 1

    def loop(n, dt=10_000_000):
        nonlocal t
        t += dt
        items.append(("/loop", t, {"seq": n, "t_mono_ns": t, "period_s": 0.01, "mode": "hover", "sent": True}))

    vo(3)  # before the loop starts
    for n in range(20):  # the loop runs: two samples a record
        vo(2)
        loop(n, 1_000_000)
    vo(int(3 * HOLD_NS / 5_000_000))  # the loop stopped: held longer than HOLD_NS
    vo(MAX_HELD + 5, dt=10_000)  # a burst
    vo(1)
    loop(20, 3 * 10**9)  # 3 s after the sample: beyond the int32 of ns
    vo(2, offset_s=100.625)  # a new clock mapping: these samples write it
    items.append(("/loop", t + 1, {"seq": 99, "t_mono_ns": t + 1, "overruns": 2**70}))  # does not encode (int64):
    # its samples still go in, each with the clock the failed record would have carried
    items.append(("/loop", t + 2, {"seq": "not a number"}))  # nor does this one
    vo(1, offset_s=100.75)
    items.append(("/vo", t + 3, {"accepted": False, "reason": "non-finite", "source": "udp"}))
    loop(21)
    vo(4)  # held at close
    with Recorder(tmp_path, flush_interval_s=1.0, clock_ns=lambda: 0) as rec:
        for topic, t_ns, obj in items:
            rec.offer(topic, obj, t_ns)
        path = rec.current_path
    c = read_mcap(path, strict=True)
    offered = [(t_ns, obj) for topic, t_ns, obj in items if topic == "/vo"]
    got = c.messages["/vo"]
    assert [t_ns for t_ns, _ in got] == [t_ns for t_ns, _ in offered]
    for (_, m), (_, o) in zip(got, offered):
        if "seq" not in o:
            assert m == o
            continue
        assert (m["seq"], m["capture_time_us"], m["stamp_us"], m["p_enu_m"]) == \
            (o["seq"], o["capture_time_us"], o["stamp_us"], o["p_enu_m"])
        assert m["clock"] == dict(o["clock"], latency_ms=float(np.float32(0.8)))
    assert [m["seq"] for _, m in c.messages["/loop"]] == list(range(22))
    assert rec.stats.written == len(items) - 2 and rec.stats.lost == 2  # the records that did not encode
    alone = size_report(path)["channels"]["/vo"][0]
    assert 0 < alone < len(offered) - 40  # the loop's 40 samples rode inside its records
