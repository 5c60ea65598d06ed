"""MCAP recorder: every control loop, VO sample, telemetry item and event, as JSON with jsonschema.

One writer thread owns the file; producers (the control loop, the link) call `Recorder.offer`,
which never blocks: a full queue drops the item and counts it (``Recorder.drops``).

Durability against SIGKILL
--------------------------
The python mcap writer keeps a whole chunk (1 MiB by default) in memory and writes the summary
only in ``finish()``, so a process killed with SIGKILL leaves nothing readable. Here chunks are
small (``chunk_bytes``, default 64 KiB) *and* the writer thread calls ``Writer.flush()`` (which
closes the chunk in progress and writes it to the OS) every ``flush_interval_s`` (default
0.25 s). The page cache survives the death of the process, so after a SIGKILL the file holds
every message up to the last flush: at most ``flush_interval_s`` plus the queue's latency of
loops are lost (measured by ``tests/daemon/test_recorder.py::test_sigkill_loses_under_one_second``).
Such a file has no footer; `read_mcap` reads it sequentially and stops at the truncation
(companion.daemon.mcap_read: CRCs checked, decompression bounded, damage reported).

Files rotate when they exceed ``rotate_bytes``. Each file starts with the configuration as MCAP
metadata; when a file is full the controller snapshot (W_hat, eps_hat) is requested from the
producer (`Recorder.snapshot_requested`) and the next file begins with it, so a replay can start
from any file (a producer that never answers still gets files bounded at 2 x ``rotate_bytes``).
"""

from __future__ import annotations

import json
import math
import pathlib
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from mcap.writer import CompressionType, Writer

from companion.daemon.mcap_read import MAX_CHUNK_BYTES, METADATA_CRC_KEY, McapContents, metadata_crc
from companion.daemon.mcap_read import read_mcap as _read_mcap
from companion.daemon.records import EventRecord, LoopRecord, SnapshotRecord, schema

_NUM = {"type": "number"}
_VEC3 = {"type": "array", "items": _NUM, "minItems": 3, "maxItems": 3}
_QUAT = {"type": "array", "items": _NUM, "minItems": 4, "maxItems": 4}

#: topic -> (schema name, jsonschema). Foxglove opens ``jsonschema`` JSON channels directly. The
#: /loop, /events and /controller/snapshot schemas are generated from their record types
#: (companion.daemon.records).
TOPICS: dict[str, tuple[str, dict]] = {
    "/loop": ("companion.LoopRecord", schema(LoopRecord, "One control loop. ENU/FLU unless a name says ned; "
                                                         "thrust_norm is 0..1.")),
    "/vo": (
        "companion.VoSample",
        {
            "type": "object",
            "description": "A VO sample after conversion to the vehicle frame (ENU/FLU), with its raw fields.",
            "properties": {
                "seq": {"type": "integer"},
                "capture_time_us": {"type": "integer"},
                "source": {"type": "string"},
                "reset_counter": {"type": "integer"},
                "quality": {"type": "integer"},
                "p_enu_m": _VEC3,
                "q_enu_flu": _QUAT,
                "v_enu_m_s": _VEC3,
                "accepted": {"type": "boolean"},
                "reason": {"type": "string"},
                "stamp_us": {"type": "integer", "description": "the sender's own stamp, before mapping"},
                "frame": {"type": "string"},
                "clock": {"type": "object", "description": "the source's clock mapping (companion.daemon.vo_clock)"},
            },
        },
    ),
    "/telemetry": ("companion.Telemetry", {"type": "object", "description": "Vehicle telemetry (MAVLink fields as received)."}),
    "/events": ("companion.Event", schema(EventRecord)),
    "/controller/snapshot": ("companion.ControllerSnapshot", schema(SnapshotRecord)),
}


def to_jsonable(obj: Any) -> Any:
    """numpy arrays and scalars -> lists and floats; non-finite floats -> None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "tolist"):
        return to_jsonable(obj.tolist())
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    return obj


def _np_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def encode_json(obj: Any) -> bytes:
    """Compact JSON of a dict or a record (``to_dict``, companion.daemon.records); numpy arrays as
    lists; NaN/inf as null (the slow path only when there are any)."""
    if hasattr(obj, "to_dict"):
        obj = obj.to_dict()
    text = json.dumps(obj, separators=(",", ":"), default=_np_default)
    if "NaN" in text or "Infinity" in text:
        text = json.dumps(to_jsonable(obj), separators=(",", ":"))
    return text.encode()


@dataclass
class RecorderStats:
    """Counters read by the daemon's status and the tests."""

    written: int = 0
    drops: int = 0
    files: list[str] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)


class Recorder:
    """Threaded MCAP writer with a bounded, non-blocking input queue.

    Parameters
    ----------
    directory: where files go, ``{prefix}-{UTC time}-{index:03d}.mcap``.
    metadata: the configuration, written as MCAP metadata ``config`` (values JSON-encoded) in each file.
    rotate_bytes: start a new file once the current one exceeds this size.
    flush_interval_s: the longest time between two ``Writer.flush()`` calls (bounds SIGKILL loss).
    queue_size: bounded queue length; when full, `offer` drops and counts.
    clock_ns: injected clock for log times when the producer gives none (default ``time.monotonic_ns``).
    """

    def __init__(
        self,
        directory: str | pathlib.Path,
        metadata: dict[str, Any] | None = None,
        *,
        prefix: str = "companion",
        rotate_bytes: int = 256 * 1024 * 1024,
        flush_interval_s: float = 0.25,
        chunk_bytes: int = 64 * 1024,
        queue_size: int = 4096,
        compression: str = "zstd",
        clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        if rotate_bytes < 64 * 1024:
            raise ValueError(f"recorder.rotate_bytes: {rotate_bytes} is below the minimum 65536")
        if not 0.01 <= flush_interval_s <= 1.0:
            raise ValueError(f"recorder.flush_interval_s: {flush_interval_s} outside [0.01, 1.0] s")
        self.directory = pathlib.Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.metadata = {k: json.dumps(to_jsonable(v)) for k, v in (metadata or {}).items()}
        if self.metadata:  # metadata is outside the chunks: its own CRC protects it in a crash-cut file
            self.metadata[METADATA_CRC_KEY] = metadata_crc("config", self.metadata)
        self.prefix = prefix
        self.rotate_bytes = rotate_bytes
        self.flush_interval_s = flush_interval_s
        self.chunk_bytes = chunk_bytes
        self.compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self.clock_ns = clock_ns
        self.stats = RecorderStats()
        #: Set when a new file begins; the producer answers with `offer_snapshot`.
        self.snapshot_requested = threading.Event()
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._thread: threading.Thread | None = None
        self._stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        self._index = 0
        self._writer: Writer | None = None
        self._stream = None
        self._channels: dict[str, int] = {}
        self._rotate_pending = False  # the current file is full: the next one starts with the next snapshot

    # ----------------------------------------------------------------- producer side
    @property
    def drops(self) -> int:
        return self.stats.drops

    def offer(self, topic: str, obj: Any, log_time_ns: int | None = None) -> bool:
        """Queue one message (a dict, or a record: encoded on the writer thread); never blocks.
        Returns False (and counts a drop) when the queue is full."""
        if topic not in TOPICS:
            raise KeyError(f"recorder: unknown topic {topic!r}; known: {sorted(TOPICS)}")
        t = self.clock_ns() if log_time_ns is None else int(log_time_ns)
        try:
            self._queue.put_nowait((topic, t, obj))
            return True
        except queue.Full:
            self.stats.drops += 1
            return False

    def offer_snapshot(self, seq: int, state: dict, log_time_ns: int | None = None) -> None:
        """Queue the controller snapshot taken after loop ``seq`` (answers `snapshot_requested`)."""
        self.snapshot_requested.clear()
        if not self.offer("/controller/snapshot", {"seq": int(seq), "state": state}, log_time_ns):
            self.snapshot_requested.set()  # retry on the next loop

    def event(self, kind: str, detail: str = "", **extra: Any) -> None:
        self.offer("/events", {"kind": kind, "detail": detail, **extra})

    # ----------------------------------------------------------------- lifecycle
    def __enter__(self) -> "Recorder":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def start(self) -> None:
        self._open_next()
        self.snapshot_requested.set()
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 5.0) -> None:
        """Drain the queue, finish the file (footer and summary) and stop the thread."""
        if self._thread is None:
            return
        self._queue.put(None)
        self._thread.join(timeout_s)
        self._thread = None

    @property
    def current_path(self) -> str | None:
        return self.stats.files[-1] if self.stats.files else None

    # ----------------------------------------------------------------- writer thread
    def _open_next(self) -> None:
        path = self.directory / f"{self.prefix}-{self._stamp}-{self._index:03d}.mcap"
        self._index += 1
        self._stream = open(path, "wb")
        w = Writer(self._stream, chunk_size=self.chunk_bytes, compression=self.compression, enable_data_crcs=True)
        w.start(profile="", library="companion-recorder")
        self._channels = {}
        for topic, (name, schema) in TOPICS.items():
            sid = w.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            self._channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        if self.metadata:
            w.add_metadata("config", self.metadata)
        w.flush()
        self._writer = w
        self.stats.files.append(str(path))

    def _rotate(self) -> None:
        self._finish_current()
        self._open_next()
        self._rotate_pending = False

    def _finish_current(self) -> None:
        if self._writer is not None:
            self._writer.finish()
            self._stream.close()
            self._writer = None

    def _run(self) -> None:
        last_flush = time.monotonic()
        seqs: dict[str, int] = {}
        while True:
            try:
                item = self._queue.get(timeout=self.flush_interval_s / 2)
            except queue.Empty:
                item = ()
            if item is None:
                break
            try:
                if item:
                    topic, t_ns, obj = item
                    if topic == "/controller/snapshot" and self._rotate_pending:
                        self._rotate()  # a new file begins with its snapshot: it replays alone
                    data = encode_json(obj)
                    n = seqs.get(topic, 0)
                    seqs[topic] = n + 1
                    self._writer.add_message(self._channels[topic], log_time=t_ns, publish_time=t_ns, data=data, sequence=n)
                    self.stats.written += 1
                now = time.monotonic()
                if now - last_flush >= self.flush_interval_s:
                    self._writer.flush()
                    last_flush = now
                    size = self._stream.tell()
                    if size >= self.rotate_bytes and not self._rotate_pending:
                        # full: ask the producer for a snapshot and start the next file with it
                        self._rotate_pending = True
                        self.snapshot_requested.set()
                    elif self._rotate_pending and size >= 2 * self.rotate_bytes:
                        self._rotate()  # the producer did not answer: keep files bounded anyway
                        self.snapshot_requested.set()
            except Exception as exc:  # a disk error must never reach the control loop
                self.stats.errors.append(f"{type(exc).__name__}: {exc}")
                self.stats.drops += 1
        self._finish_current()


# --------------------------------------------------------------------- reading back
def read_mcap(path: str | pathlib.Path, *, strict: bool = False, max_chunk_bytes: int = MAX_CHUNK_BYTES) -> McapContents:
    """Every message of one file, complete or cut short by a crash, checked (CRCs, bounded
    decompression; companion.daemon.mcap_read): ``problems`` names anything damaged or skipped.

    ``complete`` is True when the file ends with its footer (closed cleanly).
    """
    return _read_mcap(path, TOPICS, strict=strict, max_chunk_bytes=max_chunk_bytes)


def loop_records(contents: McapContents) -> list[tuple[int, LoopRecord]]:
    """The ``/loop`` messages of a file as `LoopRecord` (log time ns, record), older records included."""
    return [(t, LoopRecord.from_dict(m)) for t, m in contents.messages.get("/loop", [])]
