"""The fault harness's "records lost" is what the daemon's MCAP files show (seq gaps, the records'
drop counter, seq numbers below the daemon's loop counter that no record carries), read back from
real files written by the daemon's Recorder; a status sample stamped late is no loss (the harness
once reported 4 and 33 loops lost from files that held every loop)."""

from __future__ import annotations

import numpy as np

from companion.benchmarks.faults.lost import lost_in, read_loops, runs_of
from companion.daemon.modes import Failsafe, Mode
from companion.daemon.recorder import Recorder
from companion.daemon.records import LoopRecord

MS = 1_000_000
T1, T2 = 1_000 * MS, 2_000 * MS  # the first loop of each daemon process (CLOCK_MONOTONIC ns)


def _loop(seq: int, t0_ns: int, drops: int) -> LoopRecord:
    return LoopRecord(seq=seq, t_mono_ns=t0_ns + seq * 10 * MS, deadline_ns=t0_ns + seq * 10 * MS, period_s=0.01,
                      mode=Mode.ENGAGED, vehicle_mode="OFFBOARD", failsafe=Failsafe.NONE, vo_age_s=0.02,
                      p_enu_m=np.zeros(3), v_enu_m_s=np.zeros(3), yaw_enu_rad=0.0, yaw_vo_from_mission_rad=0.0,
                      sent=True, compute_us=90.0, record_drops=drops)


def _offer(rec: Recorder, seqs, t0_ns: int) -> list[bool]:
    return [rec.offer("/loop", _loop(s, t0_ns, rec.drops), t0_ns + s * 10 * MS) for s in seqs]


def _files(tmp_path):
    """Process 1: loops 0-29, its queue full for loops 8-10 (the Recorder drops them: queue_size 8,
    the writer not started yet); process 2 (seq from 0 again): loops 0-9 recorded, then its
    recording stops while the daemon runs on."""
    rec = Recorder(tmp_path, queue_size=8)
    assert all(_offer(rec, range(8), T1)) and not any(_offer(rec, range(8, 11), T1))  # a real drop, counted
    rec.start()
    for k in range(11, 30, 4):
        assert rec.wait_for(lambda r: r.pending == 0, 10.0)
        assert all(_offer(rec, range(k, min(k + 4, 30)), T1))
    rec.close()
    with Recorder(tmp_path, prefix="restarted") as rec2:  # (its own name: both start within a second)
        assert all(_offer(rec2, range(10), T2))
    return read_loops(tmp_path)


def test_seq_gaps_and_record_drops_from_a_real_mcap(tmp_path):
    files = _files(tmp_path)
    assert len(files) == 2 and all(complete is True for _, _, complete in files)
    runs = runs_of(files)
    assert [(run[0].seq, run[-1].seq, len(run)) for run in runs] == [(0, 29, 27), (0, 9, 10)]
    whole = lost_in(runs, T1, T1 + 290 * MS)
    assert whole["records_lost"] == whole["seq_gaps"] == 3 and whole["record_drops"] == 3, whole
    assert whole["loop_share"] == round(30 / 29, 3), whole  # 30 loops ran (3 of them lost) in 29 periods
    # the lost loops lie between seq 7 (70 ms) and 11 (110 ms): a window holding only them counts them
    assert lost_in(runs, T1 + 75 * MS, T1 + 105 * MS)["seq_gaps"] == 3
    assert lost_in(runs, T1 + 100 * MS, T1 + 290 * MS)["seq_gaps"] == 3  # a gap overlapping the window: whole
    assert lost_in(runs, T1, T1 + 70 * MS)["records_lost"] == 0
    after = lost_in(runs, T1 + 115 * MS, T1 + 290 * MS)
    assert after["records_lost"] == 0 and after["record_drops"] == 0, after  # the counter did not rise there


def test_the_loop_counter_counts_by_seq_not_by_the_samples_time(tmp_path):
    runs = runs_of(_files(tmp_path))
    # status samples stamped 300 ms after the counter was read (a slow reply): every loop is in the file
    late = [(T1 + 100 * MS + 300 * MS, 11), (T1 + 290 * MS + 300 * MS, 30)]
    r = lost_in(runs, T1, T1 + 600 * MS, status=late)
    assert r["records_lost"] == 3 and r["after_last_record"] == 0, r  # only the dropped three
    # process 2's recording stopped after seq 9; its counter at 2.2 s says 15 loops ran: 5 lost
    stopped = [(T2 + 50 * MS, 6), (T2 + 200 * MS, 15)]
    r2 = lost_in(runs, T2, T2 + 300 * MS, status=late + stopped)
    assert (r2["records_lost"], r2["seq_gaps"], r2["after_last_record"]) == (5, 0, 5), r2
    assert lost_in(runs, T1, T1 + 600 * MS, status=late + stopped)["after_last_record"] == 0  # process 1's file: whole
