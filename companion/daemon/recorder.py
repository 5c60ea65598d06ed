"""MCAP recorder: every loop, VO sample, telemetry item and event (/loop, /vo, telemetry: binary
``ros1``, companion.daemon.record_wire; events, snapshots: JSON). One writer thread owns the file and
encodes in batches (recorder_topics.encode_message); the VO samples ride in the next /loop record
(wire version 3, companion.daemon.recorder_vo: one message per loop); producers (the control loop, the link) call
`Recorder.offer`, which never blocks: a full queue drops the item and counts it (``Recorder.drops``).
The same bytes go to the sinks (`add_sink`: the live view), on the writer thread.

Durability against SIGKILL: the python mcap writer keeps a whole chunk (1 MiB by default) in memory
and writes the summary only in ``finish()``, so a SIGKILL would leave nothing readable. Here chunks
are small (``chunk_bytes``, 64 KiB) and the writer calls ``Writer.flush()`` every ``flush_interval_s``
(0.5 s; each flush ends a chunk, and a chunk restarts zstd's history: 0.25 s cost 11 B per demo loop
more): the page cache survives the process, so a killed run's file holds every message up to the
last flush (``tests/daemon/test_recorder.py::test_sigkill_loses_under_one_second``). Such a file has
no footer; `read_mcap` reads it sequentially to the cut (companion.daemon.mcap_read: CRCs checked,
decompression bounded, damage reported).

Files rotate past ``rotate_bytes``; each starts with the configuration as MCAP metadata and, after
the first, with the controller snapshot (W_hat, eps_hat) asked of the producer
(`snapshot_requested`), so a replay can start from any file (files stay under 2 x ``rotate_bytes``
if the producer never answers).

Bounded and recoverable (issue 12; companion.daemon.recorder_limits): the directory's total is
capped (``max_total_bytes``, oldest deleted, ``log_deleted`` events); a failed write, flush or open
abandons the file and a new one is tried every ``retry_s`` (``recording_resumed``, with the records
lost); every record not written is counted (``RecorderStats``); rejection records are rate-limited
(``records_suppressed``); error texts are bounded (`MAX_ERRORS`).
"""

from __future__ import annotations

import json
import os
import pathlib
import threading
import time
from collections import deque
from typing import Any, Callable

from mcap.writer import CompressionType, Writer

from companion.daemon.mcap_bytes import ZSTD_LEVEL, writer_zstd
from companion.daemon.mcap_read import METADATA_CRC_KEY, count_messages_after, metadata_crc
from companion.daemon.recorder_limits import (MAX_ERRORS, FileEvents, LogDirectory, RecorderStats,  # noqa: F401 (re-exported)
                                              RejectionLimiter, Sinks)
from companion.daemon.recorder_topics import (CHANNELS, TOPICS, encode_json, encode_message,  # noqa: F401
                                              loop_records, read_mcap, to_jsonable)
from companion.daemon.recorder_vo import VoBundler

#: queued items that wake the writer thread without a /loop record (producers other than the daemon)
WAKE_AT = 64
_ALL_HELD = ("", 0, None)  # a turn that writes every VO sample still held (at close)

class Recorder(FileEvents):
    """Threaded MCAP writer with a bounded, non-blocking input queue.

    Parameters
    ----------
    directory: where files go, ``{prefix}-{UTC time}-{index:03d}.mcap``.
    metadata: the configuration, written as MCAP metadata ``config`` (values JSON-encoded) in each file.
    rotate_bytes: start a new file once the current one exceeds this size.
    max_total_bytes: the ``{prefix}-*.mcap`` files of ``directory`` (earlier runs included) are kept
        under this total: the oldest (modification time) are deleted, never the current one, each
        deletion a ``log_deleted`` event. At least 2 x ``rotate_bytes`` (a file can reach that);
        default 2 GiB (the daemon's ``recorder.max_total_mb``).
    flush_interval_s: the longest time between two ``Writer.flush()`` calls (bounds SIGKILL loss).
    zstd_level: the chunks' zstd level (`ZSTD_LEVEL`), set on the writer thread.
    queue_size: bounded queue length; when full, `offer` drops and counts.
    rejections_per_s: ``/vo`` records of rejected samples written at most this often (a burst of
        one second's worth); the others are counted and summarised (``records_suppressed``).
    retry_s: after a failed write or open (disk full, directory gone), a new file is tried this often;
        the directory is not re-created (a removed mount point must not fill the root filesystem).
    clock_ns: injected clock for log times when the producer gives none, and for the rate limit
        (default ``time.monotonic_ns``).
    """

    def __init__(
        self,
        directory: str | pathlib.Path,
        metadata: dict[str, Any] | None = None,
        *,
        prefix: str = "companion",
        rotate_bytes: int = 256 * 1024 * 1024,
        max_total_bytes: int | None = None,
        flush_interval_s: float = 0.5,
        chunk_bytes: int = 64 * 1024,
        queue_size: int = 4096,
        compression: str = "zstd",
        zstd_level: int = ZSTD_LEVEL,
        rejections_per_s: float = 50.0,
        retry_s: float = 1.0,
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if rotate_bytes < 64 * 1024:
            raise ValueError(f"recorder.rotate_bytes: {rotate_bytes} is below the minimum 65536")
        if not 0.01 <= flush_interval_s <= 1.0:
            raise ValueError(f"recorder.flush_interval_s: {flush_interval_s} outside [0.01, 1.0] s")
        max_total_bytes = max(2 << 30, 2 * rotate_bytes) if max_total_bytes is None else int(max_total_bytes)
        if max_total_bytes < 2 * rotate_bytes:
            raise ValueError(f"recorder.max_total_bytes: {max_total_bytes} is below 2 x rotate_bytes = {2 * rotate_bytes}")
        self.directory = pathlib.Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.metadata = {k: json.dumps(to_jsonable(v)) for k, v in (metadata or {}).items()}
        if self.metadata:  # metadata is outside the chunks: its own CRC protects it in a crash-cut file
            self.metadata[METADATA_CRC_KEY] = metadata_crc("config", self.metadata)
        self.prefix = prefix
        self.rotate_bytes = rotate_bytes
        self.max_total_bytes = max_total_bytes
        self.flush_interval_s = flush_interval_s
        self.chunk_bytes = chunk_bytes
        if not 1 <= zstd_level <= 22:
            raise ValueError(f"recorder.zstd_level: {zstd_level} outside [1, 22]")
        self.zstd_level = int(zstd_level)
        self.compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self.rejections_per_s = float(rejections_per_s)
        self.retry_s = float(retry_s)
        self.clock_ns = clock_ns
        self.stats = RecorderStats()
        #: Set when a new file begins; the producer answers with `offer_snapshot`.
        self.snapshot_requested = threading.Event()
        # producer -> writer: a deque (append, popleft atomic: no lock on the loop's path) and an event set
        # by the /loop record (it ends a step) or WAKE_AT waiting items: the writer runs while the loop sleeps
        self._queue: deque = deque()
        self._queue_size = int(queue_size)
        self._wake = threading.Event()
        self._sinks = Sinks()  # the live view: every message as written (`add_sink`)
        self._thread: threading.Thread | None = None
        self._stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self._index = 0
        self._writer: Writer | None = None
        self._stream = None
        self._channels: dict[str, int] = {}
        self._seqs: dict[str, int] = {}
        self._rotate_pending = False  # the current file is full: the next one starts with the next snapshot
        self._in_file = self._unflushed = 0  # records in the current file, and since its last flush
        self._unflushed_msgs: list[int] = []  # records in each message since the last flush (a /loop: 1 + its VO)
        self._vo = VoBundler()  # VO samples held for the next /loop record
        self._logs = LogDirectory(self.directory, prefix, max_total_bytes)
        self._limiter = RejectionLimiter(rejections_per_s, clock_ns)
        self._lost_at_failure, self._first_error, self._flushed_offset = 0, "", 0
        self._progress = threading.Condition()  # notified after every turn of the writer thread

    # ----------------------------------------------------------------- producer side
    @property
    def drops(self) -> int:
        return self.stats.drops

    @property
    def pending(self) -> int:  # records offered, not yet taken by the writer thread
        return len(self._queue)

    @property
    def failing(self) -> bool:
        """No file is open: a write or open failed and the retry has not succeeded yet."""
        return self.stats.failing_since_s is not None

    def offer(self, topic: str, obj: Any, log_time_ns: int | None = None) -> bool:
        """Queue one message (a dict, or a record: encoded on the writer thread); never blocks.
        Returns False (and counts a drop) when the queue is full, or when ``obj`` is a rejection
        record over ``rejections_per_s`` (counted as suppressed)."""
        if topic not in TOPICS:
            raise KeyError(f"recorder: unknown topic {topic!r}; known: {sorted(TOPICS)}")
        t = self.clock_ns() if log_time_ns is None else int(log_time_ns)
        if topic == "/vo" and isinstance(obj, dict) and obj.get("accepted") is False \
                and not self._limiter.allow(topic):
            return False
        q = self._queue
        if len(q) >= self._queue_size:
            self.stats.queue_full += 1
            return False
        q.append((topic, t, obj))
        # set only when clear (Event.set locks, ~2-4 us): the writer clears it before taking the queue
        if (topic == "/loop" or len(q) >= WAKE_AT) and not self._wake.is_set():
            self._wake.set()
        return True

    def offer_snapshot(self, seq: int, state: dict, log_time_ns: int | None = None) -> None:
        """Queue the controller snapshot taken after loop ``seq`` (answers `snapshot_requested`)."""
        self.snapshot_requested.clear()
        if not self.offer("/controller/snapshot", {"seq": int(seq), "state": state}, log_time_ns):
            self.snapshot_requested.set()  # retry on the next loop

    def event(self, kind: str, detail: str = "", **extra: Any) -> None:
        self.offer("/events", {"kind": kind, "detail": detail, **extra})

    def status(self) -> dict[str, Any]:
        """The recorder's counters for the daemon's ``status``."""
        st = self.stats
        return {"file": self.current_path, "written": st.written, "drops": st.drops, "queue_full": st.queue_full,
                "lost": st.lost, "suppressed": self.suppressed, "errors": st.error_count,
                "last_error": st.errors[-1] if st.errors else None, "failing": self.failing, "resumed": st.resumed,
                "deleted_files": st.deleted_files, "deleted_bytes": st.deleted_bytes}

    @property
    def suppressed(self) -> dict[str, int]:
        """Rejection records not written (over ``rejections_per_s``), per topic, in all."""
        return dict(self._limiter.suppressed)

    def wait_for(self, predicate: Callable[["Recorder"], bool], timeout_s: float | None = None) -> bool:
        """Block until ``predicate(self)`` holds after a turn of the writer thread (tests, tools)."""
        with self._progress:
            return self._progress.wait_for(lambda: predicate(self), timeout_s)

    # ----------------------------------------------------------------- lifecycle
    def __enter__(self) -> "Recorder":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        self._logs.scan()
        try:
            self._open_next()
        except OSError as exc:  # no file at start (disk full, read-only): retried by the writer thread
            self._fail(exc)
        self.snapshot_requested.set()
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 5.0) -> None:
        """Drain the queue, finish the file (footer and summary) and stop the thread."""
        if self._thread is None:
            return
        self._queue.append(None)
        self._wake.set()
        self._thread.join(timeout_s)
        self._thread = None

    @property
    def current_path(self) -> str | None:
        """The file being written, or the last one (closed, or abandoned while `failing`)."""
        return self.stats.files[-1] if self.stats.files else None

    # ----------------------------------------------------------------- writer thread
    def _open_next(self) -> None:
        if not self.directory.is_dir():
            raise FileNotFoundError(f"{self.directory}: the log directory is missing (not re-created)")
        path = self.directory / f"{self.prefix}-{self._stamp}-{self._index:03d}.mcap"
        self._index += 1
        stream = open(path, "wb")
        try:
            w = Writer(stream, chunk_size=self.chunk_bytes, compression=self.compression, enable_data_crcs=True)
            w.start(profile="", library="companion-recorder")
            self._channels = {}
            for topic, (name, schema_encoding, schema_data, message_encoding) in CHANNELS.items():
                sid = w.register_schema(name=name, encoding=schema_encoding, data=schema_data)
                self._channels[topic] = w.register_channel(topic=topic, message_encoding=message_encoding, schema_id=sid)
            if self.metadata:
                w.add_metadata("config", self.metadata)
            w.flush()
        except BaseException:
            stream.close()
            try:
                path.unlink()  # no empty file per failed attempt
            except OSError:
                pass
            raise
        self._stream, self._writer = stream, w
        self._in_file = self._unflushed = 0
        self._unflushed_msgs = []
        self._vo.state.reset()  # a file starts with the VO clock in full
        self._flushed_offset = stream.tell()
        self.stats.files.append(str(path))

    def _rotate(self) -> None:
        self._finish_current()
        self._open_next()
        self._rotate_pending = False
        self._enforce_cap()  # the finished file counts now: the older files are trimmed at once

    def _finish_current(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._stream.close()
            self._writer = None
            self._logs.add(pathlib.Path(self.stats.files[-1]))

    def add_sink(self, sink: Callable[[str, int, bytes], None]) -> None:
        """``sink(channel_topic, log_time_ns, data)`` gets every message as written, on the writer
        thread, also while no file is open (the live view); one that raises is counted (`sink_errors`)."""
        self._sinks.add(sink)

    @property
    def sink_errors(self) -> int:
        return self._sinks.errors

    def _add(self, topic: str, t_ns: int, data: bytes, records: int = 1) -> None:
        self._sinks(topic, t_ns, data)
        n = self._seqs.get(topic, 0)
        self._seqs[topic] = n + 1
        self.stats.written += records  # counted first: if the write fails, they are among the unflushed, lost
        self._in_file += records
        self._unflushed += records
        self._unflushed_msgs.append(records)
        self._writer.add_message(self._channels[topic], log_time=t_ns, publish_time=t_ns, data=data, sequence=n)

    def _write_event(self, t_ns: int, kind: str, detail: str, **extra: Any) -> None:
        self._add("/events", t_ns, encode_json({"kind": kind, "detail": detail, **extra}))

    def _turn(self, item, last_flush: float, next_retry: float) -> tuple[float, float]:
        now = time.monotonic()
        try:
            if self._writer is None and now >= next_retry:
                next_retry = now + self.retry_s
                self._retry(now)  # a failed retry is counted there: this turn's item is still handled
            if item is _ALL_HELD:
                self._alone(self._vo.take_all())
            elif item:
                topic, t_ns, obj = item
                if topic == "/vo":
                    self._alone(self._vo.hold(t_ns, obj))
                elif topic == "/loop":
                    alone, vo = self._vo.take_for(t_ns)
                    self._alone(alone)
                    if not self._emit(topic, t_ns, obj, vo) and vo:
                        self._alone(vo)  # the record did not encode: its samples still go in
                else:
                    self._alone(self._vo.due(t_ns))  # no record for a while (telemetry still comes)
                    if topic == "/controller/snapshot" and self._rotate_pending and self._writer is not None:
                        self._rotate()  # a new file begins with its snapshot: it replays alone
                    self._emit(topic, t_ns, obj)
            else:
                self._alone(self._vo.due(self.clock_ns()))  # nothing queued: samples no record took in
            if self._writer is not None and now - last_flush >= self.flush_interval_s:
                self._summarise_suppressed()
                self._writer.flush()
                self._vo.state.reset()  # the next chunk starts with the VO clock in full
                last_flush = now
                if self._file_gone():
                    raise FileNotFoundError(f"{self.stats.files[-1]}: deleted while being written")
                self._unflushed = 0
                self._unflushed_msgs = []
                self._flushed_offset = self._stream.tell()
                self.stats.flushes += 1
                self._enforce_cap()
                size = self._stream.tell()
                if size >= self.rotate_bytes and not self._rotate_pending:
                    # full: ask the producer for a snapshot and start the next file with it
                    self._rotate_pending = True
                    self.snapshot_requested.set()
                elif self._rotate_pending and size >= 2 * self.rotate_bytes:
                    self._rotate()  # the producer did not answer: keep files bounded anyway
                    self.snapshot_requested.set()
        except Exception as exc:  # a disk error must never reach the control loop
            self._fail(exc)
            next_retry = now + self.retry_s
        with self._progress:
            self._progress.notify_all()
        return last_flush, next_retry

    def _emit(self, topic: str, t_ns: int, obj: Any, vo=()) -> bool:
        """Encode and write one message (``vo``: the samples a /loop record carries); without a file
        its records are counted lost (the sinks still get it). False: it did not encode (counted)."""
        records, clock = 1 + len(vo), self._vo.state.clock
        try:
            e = encode_message(topic, obj, t_ns, vo=vo, vo_state=self._vo.state)
        except Exception as exc:  # noqa: BLE001 - a record that does not encode: lost, counted, not the file
            self._vo.state.clock = clock  # a VO clock it would have carried was not written
            self.stats.lost += 1
            self._note_error(exc)
            return False
        if self._writer is None:
            self.stats.lost += records  # no file: counted, not silently gone
            self._sinks(e.channel_topic, t_ns, e.data)
        else:
            self._add(e.channel_topic, t_ns, e.data, records)
        return True

    def _alone(self, samples) -> None:
        for t_ns, obj in samples:
            self._emit("/vo", t_ns, obj)

    def _take_batch(self) -> list:
        """Everything queued once woken (`offer`) or after half a flush interval; ``[()]`` when
        nothing is (a turn that only flushes). One turn encodes a batch: the writer thread takes
        the GIL in one burst per loop, after the step, instead of once per message."""
        if not self._queue:
            self._wake.wait(self.flush_interval_s / 2)
        self._wake.clear()
        q, batch = self._queue, []
        pop = q.popleft
        while q and len(batch) < self._queue_size:
            item = pop()
            batch.append(item)
            if item is None:
                break
        return batch or [()]

    def _note_error(self, exc: BaseException) -> str:
        st = self.stats
        text = f"{type(exc).__name__}: {exc}"
        st.error_count += 1
        if not st.errors or st.errors[-1] != text:
            st.errors.append(text)
        return text

    def _fail(self, exc: BaseException) -> None:
        """A write, flush or open failed: the file is abandoned (what it had not flushed is lost)."""
        st = self.stats
        text = self._note_error(exc)
        if st.failing_since_s is None:
            st.failing_since_s = time.monotonic()
            self._lost_at_failure = st.lost
            self._first_error = text
        if self._writer is not None:
            gone = self._file_gone()
            try:
                self._stream.close()
            except OSError:
                pass
            self._writer = None
            lost = self._in_file if gone else self._unflushed - self._readable_tail()
            st.lost += lost
            st.written -= lost  # written counts what is in files

    def _readable_tail(self) -> int:
        """Records of the abandoned file a reader still finds after its last good flush (the messages
        are written in order: the readable ones are the first of those since the flush)."""
        try:
            return sum(self._unflushed_msgs[:count_messages_after(self.stats.files[-1], self._flushed_offset)])
        except (OSError, ValueError):
            return 0

    def _file_gone(self) -> bool:
        try:
            return os.fstat(self._stream.fileno()).st_nlink == 0
        except (OSError, ValueError):
            return True

    def _run(self) -> None:
        writer_zstd().set_level(self.zstd_level)  # this thread's chunks (the file opened in start() has none yet)
        last_flush = next_retry = time.monotonic()
        stop = False
        while not stop:
            batch = self._take_batch()
            if batch[-1] is None:
                stop = True
                batch[-1:] = [_ALL_HELD, ()]  # the samples still held, then the last turn flushes and notifies
            for item in batch:  # each item as one turn (a failure loses only what it loses)
                last_flush, next_retry = self._turn(item, last_flush, next_retry)

        try:
            if self._writer is not None:
                self._summarise_suppressed()
            self._finish_current()
        except Exception as exc:  # noqa: BLE001 - the disk failed at the end: counted like any other time
            self._fail(exc)
        with self._progress:
            self._progress.notify_all()
