"""The top-level records of an MCAP file's bytes, for tests that damage a chunk on purpose."""

from __future__ import annotations

import struct

OP_CHUNK, OP_DATA_END = 0x06, 0x0F


def chunk_spans(blob: bytes) -> list[tuple[int, int]]:
    """``(offset, body length)`` of each Chunk record before the Data End record (after the
    8-byte magic: a record is an opcode, a uint64 length and its body)."""
    chunks, pos = [], 8
    while blob[pos] != OP_DATA_END:
        length = struct.unpack_from("<Q", blob, pos + 1)[0]
        if blob[pos] == OP_CHUNK:
            chunks.append((pos, length))
        pos += 9 + length
    return chunks
