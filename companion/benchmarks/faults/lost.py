"""Loop records lost, counted from what the daemon's MCAP files hold (read back through
companion.daemon.recorder's `read_mcap` / `loop_records`, so this does not depend on the wire).

The loop's ``seq`` counts the loops the daemon ran (one /loop record offered per loop, a missed
deadline makes no loop and no seq: companion.daemon.loop.FixedRateScheduler), so a record the
daemon made and its file lacks is a missing seq number:

* **seq gaps**: numbers missing between two records of one daemon process (a full queue, a failed
  write, a file cut by a crash); a case's window counts each gap that overlaps it, whole;
* **after the file's last record**: numbers below the daemon's own loop counter (``status.loops``,
  sampled by the rig at 5 Hz) that no record of that process carries: a recording that stopped
  while the daemon ran on. Compared by seq number, not by time (the counter is read at an unknown
  moment between the status request and its reply).

Read the files once the daemon has stopped (`companion.benchmarks.faults.runner` does): a running
daemon's file lacks its last ~0.5 s (the writer's queue and the chunk not flushed yet). Reading them
while the daemon ran, and comparing the counter with the records between two status samples' times,
is how this harness once reported 4, 15, 33 loops "lost" in the last case of a run from files that
held every loop (link_silence_3s: 2324 of 2324, 1722 of 1722; vehicle_reboot: 3457 of 3457).

``record_drops`` is what the loop records themselves say: the recorder's drop counter (every topic:
/loop, /vo, telemetry; a full queue or a failed write) as it was when each loop record was made.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass

#: the daemon's loop rate in the fault rig (configs/daemon/sitl.yaml): periods per second of a window
RATE_HZ = 100.0


@dataclass(frozen=True)
class Loop:
    """What the count needs of one /loop record."""

    seq: int
    t_mono_ns: int
    record_drops: int
    saturated: bool = False


def read_loops(rec_dir: pathlib.Path) -> list[tuple[str, list[Loop], object]]:
    """Every daemon recording in ``rec_dir`` (oldest first): its path, its /loop records and whether
    it is complete (or ``"unreadable: ..."``), read back with the mcap reader (a truncated file too)."""
    from companion.daemon.recorder import loop_records, read_mcap

    out = []
    for path in sorted(pathlib.Path(rec_dir).glob("*.mcap"), key=lambda p: p.stat().st_mtime):
        try:
            c = read_mcap(path)
        except Exception as exc:  # noqa: BLE001 - an unreadable file loses all of its records
            out.append((str(path), [], f"unreadable: {type(exc).__name__}: {exc}"))
            continue
        loops = [Loop(r.seq, r.t_mono_ns, r.record_drops, bool(r.control is not None and r.control.saturated))
                 for _, r in loop_records(c)]
        out.append((str(path), loops, c.complete))
    return out


def runs_of(files) -> list[list[Loop]]:
    """The /loop records of each daemon process, oldest first (a restart starts seq at 0 again;
    the files of one process continue its seq), each run in seq order."""
    runs: list[list[Loop]] = []
    cur: list[Loop] = []
    for _, loops, _ in files:
        for m in loops:
            if cur and m.seq <= cur[-1].seq:
                runs.append(cur)
                cur = []
            cur.append(m)
    if cur:
        runs.append(cur)
    return runs


def _counter_of(runs: list[list[Loop]], status) -> list[list[tuple[int, int]]]:
    """Each run's ``(t_ns, loops)`` status samples: those taken from its first record until the next
    run's first record (a sample of a new process before its first record counts few loops and adds
    nothing)."""
    out: list[list[tuple[int, int]]] = [[] for _ in runs]
    starts = [run[0].t_mono_ns for run in runs]
    for t, loops in status:
        i = max((k for k, t0 in enumerate(starts) if t0 <= t), default=None)
        if i is not None and loops is not None:
            out[i].append((int(t), int(loops)))
    return out


@dataclass(frozen=True)
class Gap:
    """``n`` loops the file lacks, made between ``t_after_ns`` (the record before them) and
    ``t_before_ns`` (the record after them, or the counter sample that counted them)."""

    t_after_ns: int
    t_before_ns: int
    n: int
    tail: bool  # after the file's last record (known from the counter)

    def times(self) -> list[float]:
        """Each lost loop's estimated time (ns), evenly between the two ends (the loop's rate)."""
        k_end = self.n if self.tail else self.n + 1  # a tail's last loop is the counter's
        return [self.t_after_ns + k * (self.t_before_ns - self.t_after_ns) / k_end for k in range(1, self.n + 1)]


def missing(run: list[Loop], counter: list[tuple[int, int]] = ()) -> list[Gap]:
    """The loops of ``run`` that its file lacks: the seq gaps between its records, and the numbers
    after its last record up to the loop counter's samples (``(t_ns, loops)``)."""
    gaps = [Gap(a.t_mono_ns, b.t_mono_ns, b.seq - a.seq - 1, False) for a, b in zip(run, run[1:]) if b.seq - a.seq > 1]
    last_seq, last_t = run[-1].seq, run[-1].t_mono_ns
    for t, loops in sorted(counter):
        top = loops - 1  # seq of the last loop the counter had counted
        if top > last_seq and t > last_t:
            gaps.append(Gap(last_t, t, top - last_seq, True))
            last_seq, last_t = top, t
    return gaps


def lost_in(runs: list[list[Loop]], t0_ns: int, t1_ns: int, status=(), rate_hz: float = RATE_HZ) -> dict:
    """The loop records lost around ``t0_ns`` .. ``t1_ns`` (each daemon process on its own): every
    gap that overlaps the window counts whole (a full disk also loses the unflushed loops made just
    before its onset); ``records_lost`` = ``seq_gaps`` + ``after_last_record`` (module docstring);
    ``record_drops``, the rise of the loop records' drop counter over the window; ``loop_share``,
    the loops the daemon ran in the window (present or lost) per period (missed deadlines lower it)."""
    counters = _counter_of(runs, status)
    gaps = after = ran = drops = 0
    for run, counter in zip(runs, counters):
        for g in missing(run, counter):
            if g.t_after_ns < t1_ns and g.t_before_ns > t0_ns:
                if g.tail:
                    after += g.n
                else:
                    gaps += g.n
                ran += sum(1 for t in g.times() if t0_ns <= t <= t1_ns)
        inside = [m for m in run if t0_ns <= m.t_mono_ns <= t1_ns]
        ran += len(inside)
        if inside:
            before = [m.record_drops for m in run if m.t_mono_ns < t0_ns]
            drops += inside[-1].record_drops - (before[-1] if before else 0)
    share = ran / max(1.0, (t1_ns - t0_ns) * 1e-9 * rate_hz)
    return {"records_lost": gaps + after, "seq_gaps": gaps, "after_last_record": after,
            "record_drops": max(0, drops), "loop_share": round(share, 3)}
