"""What keeps the recorder's resources bounded (companion.daemon.recorder): the total size of its
log directory, and the rate of rejection records a flood of bad input would write.

`LogDirectory` knows this recorder's files (``{prefix}-*.mcap`` of its directory, earlier runs
included) and deletes the oldest (modification time, then name) until the total is under the
cap, never the file being written; files of other prefixes or extensions are never touched. (A
companion computer without a real-time clock that boots in 1970 stamps new files older than the
previous run's: its newest files would go first; set the clock, or give each boot its own
``recorder.dir``.)

`RejectionLimiter` is a token bucket per topic on the producer's clock: ``rate_per_s`` records a
second, a burst of one second's worth; what it refuses is counted, in all (``suppressed``) and
since the writer last summarised it (`take_pending`, guarded by a lock: the writer thread reads it).
"""

from __future__ import annotations

import pathlib
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

#: error texts kept (the newest); every error is counted in ``RecorderStats.error_count``
MAX_ERRORS = 16


@dataclass
class RecorderStats:
    """Counters read by the daemon's status and the tests. ``drops`` counts every record offered
    and not in a file: a full queue (``queue_full``) or lost to a failed file (``lost``: the
    unflushed chunk of a file whose write failed, the whole of a file deleted under the recorder,
    everything offered while no file could be opened). Rejection records over the rate limit are
    ``suppressed`` (per topic), not dropped: their count is recorded (``records_suppressed`` events)."""

    written: int = 0
    queue_full: int = 0  # written by the producer only
    lost: int = 0  # written by the writer thread only
    files: deque = field(default_factory=lambda: deque(maxlen=64))
    errors: deque = field(default_factory=lambda: deque(maxlen=MAX_ERRORS))
    error_count: int = 0
    flushes: int = 0
    failing_since_s: float | None = None  # monotonic time of the failure while no file is open
    resumed: int = 0
    deleted_files: int = 0
    deleted_bytes: int = 0

    @property
    def drops(self) -> int:
        return self.queue_full + self.lost




class LogDirectory:
    """This recorder's closed files and their sizes; `trim` enforces ``max_total_bytes``."""

    def __init__(self, directory: pathlib.Path, prefix: str, max_total_bytes: int) -> None:
        self.directory, self.prefix, self.max_total_bytes = directory, prefix, max_total_bytes
        self.closed: dict[pathlib.Path, int] = {}

    def scan(self) -> None:
        for p in self.directory.glob(f"{self.prefix}-*.mcap"):
            self.add(p)

    def add(self, path: pathlib.Path) -> None:
        try:
            self.closed[path] = path.stat().st_size
        except OSError:
            self.closed.pop(path, None)

    def trim(self, current: pathlib.Path, current_bytes: int) -> list[tuple[pathlib.Path, int, OSError | None]]:
        """Delete the oldest closed files while the total exceeds the cap; what was deleted (or
        failed to be: the error) as ``(path, bytes, error)``."""
        total = sum(self.closed.values()) + current_bytes
        out: list[tuple[pathlib.Path, int, OSError | None]] = []
        if total <= self.max_total_bytes:
            return out

        def age(p: pathlib.Path) -> tuple[int, str]:
            try:
                return p.stat().st_mtime_ns, p.name
            except OSError:
                return 0, p.name

        for old in sorted((p for p in self.closed if p != current), key=age):
            size = self.closed.pop(old)
            try:
                old.unlink()
            except FileNotFoundError:
                pass  # gone already: no longer counted
            except OSError as exc:
                out.append((old, size, exc))
                continue
            else:
                out.append((old, size, None))
            total -= size
            if total <= self.max_total_bytes:
                break
        return out


class RejectionLimiter:
    """Token bucket per topic (module docstring)."""

    def __init__(self, rate_per_s: float, clock_ns: Callable[[], int]) -> None:
        if not rate_per_s > 0:
            raise ValueError(f"recorder.rejections_per_s: {rate_per_s}: allowed > 0")
        self.rate_per_s, self.clock_ns = float(rate_per_s), clock_ns
        self.suppressed: dict[str, int] = {}
        self._tokens: dict[str, tuple[float, int]] = {}
        self._pending: dict[str, int] = {}
        self._lock = threading.Lock()

    def allow(self, topic: str) -> bool:
        now = self.clock_ns()
        rate = self.rate_per_s
        tokens, t0 = self._tokens.get(topic, (rate, now))
        tokens = min(rate, tokens + max(0, now - t0) * 1e-9 * rate)
        if tokens >= 1.0:
            self._tokens[topic] = (tokens - 1.0, now)
            return True
        self._tokens[topic] = (tokens, now)
        with self._lock:
            self._pending[topic] = self._pending.get(topic, 0) + 1
            self.suppressed[topic] = self.suppressed.get(topic, 0) + 1
        return False

    def take_pending(self) -> dict[str, int]:
        """Counts refused since the last call, per topic (the writer thread summarises them)."""
        with self._lock:
            pending, self._pending = self._pending, {}
        return pending


class Sinks:
    """Who else gets every message as written (the live view, companion.daemon.live_view):
    ``sink(channel_topic, log_time_ns, data)`` on the recorder's writer thread, also while no file
    is open. A sink that raises is counted in ``errors`` and never costs a record."""

    def __init__(self) -> None:
        self._sinks: list[Callable[[str, int, bytes], None]] = []
        self.errors = 0

    def add(self, sink: Callable[[str, int, bytes], None]) -> None:
        self._sinks.append(sink)

    def __bool__(self) -> bool:
        return bool(self._sinks)

    def __call__(self, topic: str, t_ns: int, data: bytes) -> None:
        for sink in self._sinks:
            try:
                sink(topic, t_ns, data)
            except Exception:  # noqa: BLE001 - a viewer's failure must not cost a record
                self.errors += 1


class FileEvents:
    """The recorder's own events about its files (a mixin of companion.daemon.recorder.Recorder,
    whose state it uses): recording resumed, old logs deleted, rejections suppressed."""

    def _retry(self, now: float) -> None:
        """Try a new file (`_resume`); a failure is one more error (`_fail`), nothing else."""
        try:
            self._resume(now)
        except Exception as exc:  # noqa: BLE001 - as any failed open
            self._fail(exc)

    def _resume(self, now: float) -> None:
        """No file is open: try a new one; the first record says how long and how much was lost."""
        self._open_next()
        st = self.stats
        lost = st.lost - self._lost_at_failure
        self._write_event(self.clock_ns(), "recording_resumed",
                          f"after {now - st.failing_since_s:.1f} s without a file: {lost} records lost, "
                          f"{st.error_count} errors in all (first: {self._first_error}; last: {st.errors[-1]})",
                          lost=lost)
        st.failing_since_s = None
        st.resumed += 1
        self._rotate_pending = False
        self.snapshot_requested.set()  # this file must replay alone

    def _enforce_cap(self) -> None:
        """The directory's total under ``max_total_bytes``: the oldest files deleted, each an event."""
        for old, size, err in self._logs.trim(pathlib.Path(self.stats.files[-1]), self._stream.tell()):
            if err is not None:
                self._write_event(self.clock_ns(), "log_delete_failed", f"{old.name}: {err}")
                continue
            self.stats.deleted_files += 1
            self.stats.deleted_bytes += size
            self._write_event(self.clock_ns(), "log_deleted", f"{old.name} ({size} bytes): the logs exceeded "
                              f"recorder.max_total_mb ({self.max_total_bytes / 2**20:g} MiB)", file=old.name, bytes=size)

    def _summarise_suppressed(self) -> None:
        total = self._limiter.suppressed
        for topic, n in self._limiter.take_pending().items():
            self._write_event(self.clock_ns(), "records_suppressed",
                              f"{topic}: {n} rejection records not written (over recorder.rejections_per_s "
                              f"{self._limiter.rate_per_s:g}); {total.get(topic, 0)} in all",
                              topic=topic, count=n, total=total.get(topic, 0))
