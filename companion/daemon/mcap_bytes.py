"""Byte-level pieces of reading MCAP without trusting it (companion.daemon.mcap_read): opcodes,
a bounds-checked cursor over one record, decompression that never produces more than a chunk
declares, a record's length from its own fields, CRCs over an mmap, the metadata CRC."""

from __future__ import annotations

import io
import json
import struct
import threading
import zlib

MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK_BYTES = 8 << 20
MAX_INFLATE_RATIO = 64
#: the metadata key under which the recorder stores `metadata_crc` of a metadata record
METADATA_CRC_KEY = "_crc32"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA = 8, 9, 10, 11, 12
OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 13, 14, 15
KNOWN_OUTSIDE = {OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_CHUNK_INDEX,
                  OP_ATTACHMENT, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX,
                  OP_SUMMARY_OFFSET, OP_DATA_END}

def metadata_crc(name: str, entries: dict[str, str]) -> str:
    """CRC32 (hex) of a metadata record's name and entries (without `METADATA_CRC_KEY`): metadata
    sits outside the chunks, so a crash-cut file (no data-section CRC) would not protect it."""
    body = json.dumps([name, sorted((k, v) for k, v in entries.items() if k != METADATA_CRC_KEY)])
    return f"{zlib.crc32(body.encode()):08x}"


def wire_version(schema_text: bytes) -> int:
    """The ``uint8 WIRE_VERSION=N`` constant of a schema (record_wire; 1: none, as before version 2)."""
    for line in schema_text.split(b"\n"):
        if line.startswith(b"uint8 WIRE_VERSION="):
            try:
                return int(line.partition(b"=")[2])
            except ValueError:
                return 1
        if line.startswith(b"====="):
            break
    return 1


class BadRecord(Exception):
    """A record that does not parse (message: what is wrong)."""


class Cursor:
    """Bounded little-endian reads over one record's bytes."""

    def __init__(self, data, start: int = 0, end: int | None = None):
        self.d, self.p, self.end = data, start, len(data) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.p + n > self.end:
            raise BadRecord(f"a field of {n} bytes runs past the record's end")
        b = bytes(self.d[self.p:self.p + n])
        self.p += n
        return b

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise BadRecord(f"a string is not UTF-8 ({exc.reason})") from None

    def string_map(self) -> dict[str, str]:
        n = self.u32()
        sub = Cursor(self.d, self.p, self.p + n)
        if sub.end > self.end:
            raise BadRecord("a map runs past the record's end")
        out = {}
        while sub.p < sub.end:
            k = sub.string()
            out[k] = sub.string()
        self.p = sub.end
        return out


def inflate(compression: str, data: bytes, declared: int, limit: int) -> bytes:
    if declared > limit:
        raise BadRecord(f"declares {declared} bytes uncompressed, above the decompression limit {limit} (max_chunk_bytes)")
    if compression == "":
        out = data
    elif compression == "zstd":
        import zstandard

        try:
            with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data)) as r:
                out = r.read(declared + 1)  # never more than declared (+1 to see that it is more)
        except zstandard.ZstdError as exc:
            raise BadRecord(f"zstd data do not decompress ({exc})") from None
    elif compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise BadRecord("lz4 compression, and the lz4 package is not installed") from None
        try:
            out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=declared + 1)
        except RuntimeError as exc:
            raise BadRecord(f"lz4 data do not decompress ({exc})") from None
    else:
        raise BadRecord(f"unknown compression {compression[:20]!r}")
    if len(out) != declared:
        raise BadRecord(f"decompresses to {'more than ' if len(out) > declared else ''}{min(len(out), declared)} bytes, "
                   f"the chunk declares {declared}")
    return out


def implied_length(mm, pos: int, op: int, limit: int) -> int | None:
    """A chunk's or message index's length from its own fields (None: another record, or not all there)."""
    try:
        if op == OP_CHUNK:
            c = Cursor(mm, pos + 9, limit)
            c.take(28)
            n = c.u32()
            if n > 16:
                return None
            c.take(n)
            return c.p + 8 + c.u64() - (pos + 9)
        if op == OP_MESSAGE_INDEX:
            c = Cursor(mm, pos + 9, limit)
            c.u16()
            return 6 + c.u32()
    except BadRecord:
        return None
    return None


def crc_of(mm, a: int, b: int) -> int:
    with memoryview(mm) as mv, mv[a:b] as part:
        return zlib.crc32(part)


#: zstd level of the recorder's chunks: 15 writes the demo's file 4 % smaller than the mcap writer's 3,
#: at ~5 ms of the writer thread per 0.5 s chunk (zstandard compresses without the GIL); README "Recording"
ZSTD_LEVEL = 15


class _ZstdAtLevel:
    """``mcap.writer`` compresses a chunk with ``zstandard.compress(data)`` (level 3) and has no level
    option: this stands in for its ``zstandard`` module and compresses at the level the calling thread
    set (`set_level`; the recorder's writer thread), other threads at zstandard's default."""

    def __init__(self, module) -> None:
        self._module = module
        self._local = threading.local()

    def __getattr__(self, name):
        return getattr(self._module, name)

    def set_level(self, level: int | None) -> None:
        """This thread's chunks at ``level`` (None: zstandard's default again)."""
        self._local.compressor = None if level is None else self._module.ZstdCompressor(level=level)

    def compress(self, data, *args, **kw):
        c = getattr(self._local, "compressor", None)
        return c.compress(data) if c is not None and not args and not kw else self._module.compress(data, *args, **kw)


def writer_zstd() -> _ZstdAtLevel:
    """The stand-in for ``mcap.writer``'s zstandard module (installed on first use)."""
    import mcap.writer
    import zstandard

    if not isinstance(mcap.writer.zstandard, _ZstdAtLevel):
        mcap.writer.zstandard = _ZstdAtLevel(zstandard)
    return mcap.writer.zstandard
