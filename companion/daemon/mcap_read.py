"""Reading MCAP files back without trusting them: bounded decompression, CRCs checked, damage
reported (file, byte offset, what, what was skipped), files cut short by a crash read up to the cut.

`read_mcap` walks the file record by record (an mmap; one record in memory at a time):

- every record's length is checked against the bytes that exist; a record that runs past the end
  of a file without footer is the cut of a crash (``truncated``: the bytes not read are named);
- a chunk declaring more than ``max_chunk_bytes`` uncompressed (default `MAX_CHUNK_BYTES`, 8 MiB:
  the recorder writes 64 KiB chunks, the mcap writer's default is 1 MiB) is not decompressed, and
  decompression never produces more than the chunk declares (zstd's frame header is not trusted:
  ``zstandard.decompress`` would allocate what the frame claims); the whole file may inflate to at
  most ``maxinflate_ratio`` times its size (plus one chunk);
- the chunk CRC (uncompressed records), the data-section CRC (closed files written with data
  CRCs, as the recorder's) and the summary CRC are checked; the recorder's ``config`` metadata
  carries its own CRC (`metadata_crc`, checked and removed here);
- messages are decoded by their channel's message encoding: ``json``, or ``ros1`` with the
  ``ros1msg`` schema the file itself holds (companion.daemon.ros1_codec; our schemas come back as
  the same JSON-shaped dicts as before, companion.daemon.record_wire), so old JSON logs and new
  binary ones read alike; the per-type ``/telemetry/NAME`` channels are read into ``/telemetry``,
  the VO samples a /loop record carries (wire version 3) into ``/vo`` with their receive times;
- per channel, message ``sequence`` numbers must not jump forward (the recorder numbers each topic
  contiguously), and in a closed file the summary's message count must match what was read.

A damaged chunk is skipped as a whole (its messages are not trusted), its log-time range and the
per-topic message counts of its message index are named; a damaged record outside a chunk in a
closed file is skipped to the next chunk of the chunk index. Every problem is a `Problem` in
``McapContents.problems`` and is logged once (``logging``, logger ``companion.daemon.mcap_read``):
nothing is dropped silently. ``strict=True`` raises `McapDamaged` instead of returning damaged
contents.
"""

from __future__ import annotations

import logging
import mmap
import pathlib
import struct
import zlib
from dataclasses import dataclass, field
from typing import Any, Iterable

from companion.daemon.mcap_bytes import (KNOWN_OUTSIDE, MAGIC, MAX_CHUNK_BYTES, MAX_INFLATE_RATIO,  # noqa: F401
                                         METADATA_CRC_KEY, OP_CHANNEL, OP_CHUNK, OP_CHUNK_INDEX, OP_DATA_END,
                                         OP_FOOTER, OP_HEADER, OP_MESSAGE, OP_MESSAGE_INDEX, OP_METADATA, OP_SCHEMA,
                                         OP_STATISTICS, BadRecord, crc_of, Cursor, implied_length, inflate, metadata_crc,
                                         wire_version as _wire_version)

from companion.daemon.record_wire import (VoReadState, WithSamples, decode_json as _json,  # noqa: E402
                                         decoder_for as _decoder, out_topic as _out_topic)
from companion.daemon.ros1_codec import SchemaError  # noqa: E402

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a file. ``kind``: ``damaged`` (bytes that do not check out),
    ``missing`` (messages known to exist that were not read) or ``truncated`` (a crash's cut)."""

    file: str
    offset: int  # byte offset in the file of the record concerned
    kind: str
    what: str
    skipped: str

    def __str__(self) -> str:
        return f"{self.file}: byte {self.offset}: {self.kind}: {self.what}; {self.skipped}"


class McapReadError(ValueError):
    """The file cannot be read at all (not MCAP)."""


class McapDamaged(McapReadError):
    """``strict=True`` and the file is damaged; ``problems`` lists every `Problem`."""

    def __init__(self, problems: list[Problem]):
        self.problems = problems
        super().__init__("; ".join(map(str, problems)))


@dataclass(frozen=True)
class McapContents:
    """What `read_mcap` found: messages per topic (log_time_ns, decoded JSON), metadata,
    ``complete`` (closed cleanly: footer and summary present), and every `Problem`."""

    messages: dict[str, list[tuple[int, Any]]]
    metadata: dict[str, dict[str, str]]
    complete: bool
    problems: tuple[Problem, ...] = ()
    #: topic -> message encoding of its channel (``json``, ``ros1``) as found in the file
    encodings: dict[str, str] = field(default_factory=dict)
    #: topic -> the ``WIRE_VERSION`` constant of its ros1msg schema (our binary channels; 1: none)
    wire_versions: dict[str, int] = field(default_factory=dict)

    @property
    def damaged(self) -> bool:
        return any(p.kind != "truncated" for p in self.problems)


@dataclass
class _State:
    path: str
    topics: Iterable[str]
    max_chunk_bytes: int
    channels: dict[int, str] = field(default_factory=dict)
    messages: dict[str, list] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    problems: list[Problem] = field(default_factory=list)
    last_seq: dict[int, tuple[int, int]] = field(default_factory=dict)  # channel -> (sequence, offset)
    read_count: int = 0
    inflated: int = 0
    inflate_budget: int = 0
    accounted: set = field(default_factory=set)  # chunk offsets read, damaged or reported skipped
    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)  # id -> (name, encoding, data)
    decoders: dict[int, Any] = field(default_factory=dict)  # channel id -> (out topic, decode(bytes) -> value)
    encodings: dict[str, str] = field(default_factory=dict)
    wire_versions: dict[str, int] = field(default_factory=dict)
    vo_state: VoReadState = field(default_factory=VoReadState)  # the VO clock mapping so far (wire version 3)

    def damage_gap(self) -> None:
        """After damage: sequence gaps are that damage (reported once), the VO clock is not known."""
        self.last_seq.clear()
        self.vo_state.reset()

    def problem(self, offset: int, kind: str, what: str, skipped: str) -> None:
        p = Problem(self.path, offset, kind, what, skipped)
        self.problems.append(p)
        log.warning("%s", p)

    def topic(self, channel_id: int) -> str:
        return self.channels.get(channel_id, f"#{channel_id}")

    def schema(self, c: Cursor) -> None:
        sid = c.u16()
        name, encoding = c.string(), c.string()
        self.schemas.setdefault(sid, (name, encoding, c.take(c.u32())))

    def channel(self, c: Cursor) -> None:
        cid, sid = c.u16(), c.u16()
        topic = self.channels[cid] = c.string()
        encoding = c.string()
        c.string_map()
        self.encodings.setdefault(_out_topic(topic), encoding)
        schema = self.schemas.get(sid)
        if encoding == "ros1" and schema is not None:
            self.wire_versions.setdefault(_out_topic(topic), _wire_version(schema[2]))
        self.decoders[cid] = (_out_topic(topic), _decoder(encoding, self.schemas.get(sid), self.vo_state))

    def message(self, c: Cursor, offset: int) -> None:
        cid, seq, log_time, _pub = c.u16(), c.u32(), c.u64(), c.u64()
        data = bytes(c.d[c.p:c.end])
        topic, decode = self.decoders.get(cid, (self.topic(cid), _json))
        self.read_count += 1
        try:
            value = decode(data, log_time)
        except (ValueError, RecursionError, SchemaError) as exc:
            self.vo_state.reset()  # it may have carried a VO clock mapping: the later samples' is not known
            self.problem(offset, "damaged", f"a message on {topic} (sequence {seq}, log time {log_time}) does not "
                                            f"decode ({type(exc).__name__}: {str(exc)[:80]})", "this message skipped")
            return
        prev = self.last_seq.get(cid)
        if prev is not None and seq > prev[0] + 1:
            self.problem(offset, "missing", f"{topic}: sequence jumps from {prev[0]} to {seq}",
                         f"{seq - prev[0] - 1} messages of {topic} are not in the file (lost before or in writing)")
        self.last_seq[cid] = (seq, offset)
        if isinstance(value, WithSamples):  # wire version 3: a /loop record and the VO samples it carried
            self.messages.setdefault(topic, []).append((log_time, value.value))
            self.messages.setdefault("/vo", []).extend(value.samples)
            return
        self.messages.setdefault(topic, []).append((log_time, value))


def _parse_chunk(st: _State, body, offset: int) -> list[tuple[int, Cursor]]:
    """The chunk's inner records (absolute offset of the chunk, cursor), all checked before any is used."""
    c = Cursor(body)
    c.u64(), c.u64()  # message start/end time
    declared, crc = c.u64(), c.u32()
    compression = c.string()
    n = c.u64()
    data = c.take(n)
    if declared > st.max_chunk_bytes:
        raise BadRecord(f"declares {declared} bytes uncompressed, above the decompression limit {st.max_chunk_bytes} "
                   f"(max_chunk_bytes)")
    if st.inflated + declared > st.inflate_budget:
        raise BadRecord(f"declares {declared} bytes uncompressed: the file would inflate beyond {st.inflate_budget} bytes "
                   f"({MAX_INFLATE_RATIO} x its size)")
    raw = inflate(compression, data, declared, st.max_chunk_bytes)
    st.inflated += declared
    if crc != 0 and zlib.crc32(raw) != crc:
        raise BadRecord(f"chunk CRC mismatch (recorded {crc:08x}, computed {zlib.crc32(raw):08x})")
    inner, p = [], 0
    while p < len(raw):
        if p + 9 > len(raw):
            raise BadRecord(f"a record header cut short at chunk byte {p}")
        op, length = raw[p], struct.unpack_from("<Q", raw, p + 1)[0]
        if p + 9 + length > len(raw):
            raise BadRecord(f"a record at chunk byte {p} (opcode {op}) declares {length} bytes, past the chunk's end")
        if op not in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
            raise BadRecord(f"opcode {op} at chunk byte {p}: a chunk holds only schemas, channels and messages")
        inner.append((op, Cursor(raw, p + 9, p + 9 + length)))
        p += 9 + length
    return inner


def _message_index_counts(mm, pos: int, end: int, st: _State) -> tuple[dict[str, int], int]:
    """Per-topic message counts of the message index records that follow a chunk, and where they end."""
    counts: dict[str, int] = {}
    while pos + 9 <= end and mm[pos] == OP_MESSAGE_INDEX:
        length = struct.unpack_from("<Q", mm, pos + 1)[0]
        if pos + 9 + length > end:
            break
        try:
            c = Cursor(mm, pos + 9, pos + 9 + length)
            topic = st.topic(c.u16())
            counts[topic] = counts.get(topic, 0) + c.u32() // 16
        except BadRecord:
            break
        pos += 9 + length
    return counts, pos


def _summary(mm, size: int, st: _State) -> tuple[int, list[tuple[int, int, int]], int | None] | None:
    """For a closed file (footer + magic at the end): (data section end, chunk index entries
    (start offset, start time, end time), message count from the statistics) or None (not closed).
    A damaged summary is reported and not used."""
    foot = size - 8 - 29
    if size < 8 + 29 + 8 or mm[size - 8:size] != MAGIC or mm[foot] != OP_FOOTER:
        return None
    c = Cursor(mm, foot + 1, size - 8)
    if c.u64() != 20:
        return None
    summary_start, _summary_offsets, crc = c.u64(), c.u64(), c.u32()
    start = summary_start or foot
    if not 8 <= start <= foot:
        st.problem(foot, "damaged", f"the footer's summary offset {summary_start} is outside the file",
                   "the summary (chunk index, statistics) not used; the data section read in order")
        return foot, [], None
    if crc != 0 and crc_of(mm, start, size - 8 - 4) != crc:
        st.problem(start, "damaged", f"summary CRC mismatch (recorded {crc:08x})",
                   "the summary (chunk index, statistics) not used; the data section read in order")
        return start, [], None
    chunks, count, p = [], None, summary_start
    while summary_start and p + 9 <= foot:
        op, length = mm[p], struct.unpack_from("<Q", mm, p + 1)[0]
        c = Cursor(mm, p + 9, min(p + 9 + length, foot))
        try:
            if op == OP_CHUNK_INDEX:
                t0, t1, off = c.u64(), c.u64(), c.u64()
                chunks.append((off, t0, t1))
            elif op == OP_STATISTICS:
                count = c.u64()
            elif op == OP_CHANNEL:
                cid, _ = c.u16(), c.u16()
                st.channels.setdefault(cid, c.string())
        except BadRecord:
            pass
        p += 9 + length
    return start, sorted(chunks), count


def read_mcap(path: str | pathlib.Path, topics: Iterable[str] = (), *, max_chunk_bytes: int = MAX_CHUNK_BYTES,
              strict: bool = False) -> McapContents:
    """Every message of one file (module docstring), complete or cut short by a crash.

    ``topics``: keys present in ``messages`` even when empty. Raises `McapReadError` when the file
    is not MCAP, `McapDamaged` when ``strict`` and anything is damaged or missing.
    """
    path = str(path)
    st = _State(path, topics, max_chunk_bytes)
    st.messages = {t: [] for t in topics}
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        if size == 0:
            st.problem(0, "truncated", "the file is empty (cut before its header)", "nothing to read")
            return McapContents(st.messages, {}, False, tuple(st.problems))
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            complete = _walk(mm, size, st)
    if strict and any(p.kind != "truncated" for p in st.problems):
        raise McapDamaged(st.problems)
    return McapContents(st.messages, st.metadata, complete, tuple(st.problems), st.encodings, st.wire_versions)


def _walk(mm, size: int, st: _State) -> bool:
    head = bytes(mm[:8])
    if head != MAGIC:
        if MAGIC.startswith(head):
            st.problem(0, "truncated", f"the file ends after {size} bytes, inside its magic", "nothing to read")
            return False
        raise McapReadError(f"{st.path}: not an MCAP file (starts with {head!r})")
    st.inflate_budget = MAX_INFLATE_RATIO * size + st.max_chunk_bytes
    summary = _summary(mm, size, st)
    closed = summary is not None
    data_end, index, stat_count = summary if closed else (size, [], None)
    pos, data_end_seen = 8, False
    while pos < data_end:
        op_offset = pos
        if pos + 9 > data_end:
            _cut(st, pos, size, closed, "a record header")
            break
        op, length = mm[pos], struct.unpack_from("<Q", mm, pos + 1)[0]
        implied = implied_length(mm, pos, op, data_end)
        if implied is not None and implied != length and pos + 9 + implied <= data_end:
            st.problem(pos, "damaged", f"the length field of a record (opcode {op}) says {length} bytes, its contents "
                                       f"{implied}", "read by its contents (a chunk's CRC still checks them)")
            length = implied
        end = pos + 9 + length
        if op == 0:  # reserved: never written by an MCAP writer
            zeros = not any(mm[pos:min(data_end, pos + 4096)])
            pos = _resync(st, pos, data_end, index, closed,
                          "zero bytes (never written: a crash or power loss)" if zeros else "an invalid record (opcode 0)",
                          "truncated" if zeros and not closed else "damaged")
            if pos is None:
                break
            continue
        if end > data_end:
            if closed:
                pos = _resync(st, pos, data_end, index, closed,
                              f"a record (opcode {op}) declares {length} bytes, past the data section's end", "damaged")
                if pos is None:
                    break
                continue
            _cut(st, pos, size, closed, f"a record (opcode {op}, {length} bytes declared, {size - pos - 9} present)")
            break
        try:
            if op == OP_CHUNK:
                st.accounted.add(pos)
                try:
                    inner = _parse_chunk(st, mm[pos + 9:end], pos)
                except BadRecord as exc:
                    counts, _ = _message_index_counts(mm, end, data_end, st)
                    t0, t1 = struct.unpack_from("<QQ", mm, pos + 9) if length >= 16 else (0, 0)
                    n = sum(counts.values())
                    detail = (f"{n} messages ({', '.join(f'{t} {k}' for t, k in sorted(counts.items()))})"
                              if counts else "its messages (count unknown: no message index)")
                    st.problem(pos, "damaged", f"chunk of {length} bytes: {exc}",
                               f"chunk skipped: {detail}, log time {t0}..{t1} ns")
                    st.read_count += n
                    st.damage_gap()  # the gap after it is this damage, reported once
                    pos = end
                    continue
                for iop, c in inner:
                    if iop == OP_SCHEMA:
                        st.schema(c)
                    elif iop == OP_CHANNEL:
                        st.channel(c)
                    elif iop == OP_MESSAGE:
                        st.message(c, pos)
            elif op == OP_MESSAGE:
                st.message(Cursor(mm, pos + 9, end), pos)
            elif op == OP_CHANNEL:
                st.channel(Cursor(mm, pos + 9, end))
            elif op == OP_SCHEMA:
                st.schema(Cursor(mm, pos + 9, end))
            elif op == OP_METADATA:
                _metadata(st, Cursor(mm, pos + 9, end), pos)
            elif op == OP_HEADER:
                c = Cursor(mm, pos + 9, end)
                c.string(), c.string()
            elif op == OP_DATA_END:
                data_end_seen = True
                crc = Cursor(mm, pos + 9, end).u32()
                if crc != 0 and crc_of(mm, 0, pos) != crc and not any(p.kind == "damaged" for p in st.problems):
                    st.problem(pos, "damaged", f"data section CRC mismatch (recorded {crc:08x}): bytes between "
                                               f"byte 0 and {pos} changed", "all records read; one outside the chunks (header, "
                               "metadata, message index) or a chunk's framing differs from what was written")
                break
            elif op == OP_FOOTER:
                break
            elif op not in KNOWN_OUTSIDE:
                st.problem(pos, "damaged", f"unknown record opcode {op} ({length} bytes)", "record skipped")
        except BadRecord as exc:
            st.problem(op_offset, "damaged", f"record (opcode {op}, {length} bytes): {exc}", "record skipped")
        pos = end
    missed = [o for o, _, _ in index if o not in st.accounted]
    if missed:
        st.problem(missed[0], "missing", f"{len(missed)} chunks of the chunk index were not read",
                   f"chunks at bytes {missed[:5]}{'...' if len(missed) > 5 else ''} skipped")
    if stat_count is not None and stat_count != st.read_count and not st.problems:
        st.problem(data_end, "missing", f"the statistics count {stat_count} messages, {st.read_count} were read",
                   f"{stat_count - st.read_count} messages not read")
    if closed and not data_end_seen:
        st.problem(data_end, "damaged", "no data-end record before the summary", "nothing more")
    return closed and data_end_seen


def _cut(st: _State, pos: int, size: int, closed: bool, what: str) -> None:
    st.problem(pos, "truncated" if not closed else "damaged", f"the file ends inside {what}",
               f"the last {size - pos} bytes (from byte {pos}) not read: the file was cut short (a crash?)")


def _resync(st: _State, pos: int, data_end: int, index, closed: bool, what: str, kind: str) -> int | None:
    """After a record whose framing cannot be trusted: the next chunk of the chunk index, or None (stop)."""
    st.damage_gap()  # the gap after it is this damage, reported once
    nxt = next((o for o, _, _ in index if o > pos), None)
    if nxt is not None:
        skipped = [(o, t0, t1) for o, t0, t1 in index if pos <= o < nxt]
        st.accounted.update(o for o, _, _ in skipped)
        st.problem(pos, kind, what, f"bytes {pos}..{nxt} skipped to the next chunk of the chunk index"
                   + (f" ({len(skipped)} chunks, log time {skipped[0][1]}..{skipped[-1][2]} ns)" if skipped else ""))
        return nxt
    skipped = [(o, t0, t1) for o, t0, t1 in index if o >= pos]
    st.accounted.update(o for o, _, _ in skipped)
    st.problem(pos, kind, what, f"the last {data_end - pos} bytes of the data section (from byte {pos}) not read"
               + (f" ({len(skipped)} chunks, log time {skipped[0][1]}..{skipped[-1][2]} ns)" if skipped else ""))
    return None


def _metadata(st: _State, c: Cursor, offset: int) -> None:
    name = c.string()
    entries = c.string_map()
    recorded = entries.pop(METADATA_CRC_KEY, None)
    if recorded is not None and recorded != metadata_crc(name, entries):
        st.problem(offset, "damaged", f"metadata {name[:40]!r}: CRC mismatch (recorded {recorded[:8]})",
                   "this metadata record skipped")
        return
    st.metadata[name] = entries


def count_messages_after(path: str | pathlib.Path, offset: int) -> int:
    """The messages `read_mcap` finds in the complete records from ``offset`` on (the recorder
    counts what a failed write left readable, from its last good flush)."""
    st = _State(str(path), (), MAX_CHUNK_BYTES)
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        if size <= offset:
            return 0
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            st.inflate_budget = MAX_INFLATE_RATIO * size + MAX_CHUNK_BYTES
            pos, n = offset, 0
            while pos + 9 <= size:
                op, length = mm[pos], struct.unpack_from("<Q", mm, pos + 1)[0]
                end = pos + 9 + length
                if end > size:
                    break
                if op == OP_CHUNK:
                    try:
                        n += sum(1 for iop, _ in _parse_chunk(st, mm[pos + 9:end], pos) if iop == OP_MESSAGE)
                    except BadRecord:
                        pass
                elif op == OP_MESSAGE:
                    n += 1
                pos = end
    return n

