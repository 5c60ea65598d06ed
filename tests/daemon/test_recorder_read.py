"""Reading MCAP back without trusting it (companion.daemon.mcap_read): real files written by the
recorder or by the mcap library's own record writer, then damaged byte by byte, inflated, cut.

Before issue 12 chunk sizes were trusted (a 625-byte file inflated to 16 MiB) and CRCs were not
checked (10 of 30 single-byte flips silently returned fewer records, none raised)."""

from __future__ import annotations

import random
import struct
import tracemalloc

import pytest
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Chunk, Header, Message, Schema

from companion.daemon.mcap_read import MAGIC, McapReadError
from companion.daemon.recorder import Recorder, read_mcap
from tests.daemon.mcap_blob import chunk_spans


def _recorded(tmp_path, n=300, compression="zstd", name="rec"):
    """A closed recorder file: config metadata, n /loop and n/10 /events over several chunks."""
    d = tmp_path / name
    rec = Recorder(d, {"daemon": {"rate_hz": 100}, "controller_yaml": "k: 1"}, chunk_bytes=4096, compression=compression)
    with rec:
        for i in range(n):
            rec.offer("/loop", {"seq": i, "t_mono_ns": i, "p_enu_m": [i * 0.01, 0.0, 1.0], "mode": "engaged"},
                      log_time_ns=1000 + i)
            if i % 10 == 0:
                rec.event("tick", f"{i}")
    assert rec.drops == 0
    (path,) = sorted(d.glob("*.mcap"))
    return path


def _data_end_offset(blob: bytes) -> int:
    pos = 8
    while blob[pos] != 0x0F:
        pos += 9 + struct.unpack_from("<Q", blob, pos + 1)[0]
    return pos


def _same(a, b) -> bool:
    return a.messages == b.messages and a.metadata == b.metadata


def _sweep(path, blob: bytes, flips: int, seed: int) -> dict[str, int]:
    """Flip single bytes of ``blob``; each read must be identical, report damage, or raise a clear error."""
    path.write_bytes(blob)
    good = read_mcap(path)
    assert not getattr(good, "problems", ()) or all(p.kind == "truncated" for p in good.problems)
    rng = random.Random(seed)
    offsets = sorted(rng.sample(range(len(blob)), min(flips, len(blob))))
    outcome = {"identical": 0, "reported": 0, "raised": 0}
    silent = []
    for off in offsets:
        bad = bytearray(blob)
        bad[off] ^= rng.randrange(1, 256)
        path.write_bytes(bad)
        try:
            c = read_mcap(path)
        except McapReadError as exc:
            assert str(path) in str(exc)
            outcome["raised"] += 1
            continue
        if any(p.kind in ("damaged", "missing") for p in getattr(c, "problems", ())):
            outcome["reported"] += 1
        elif _same(c, good):
            outcome["identical"] += 1
        else:
            n_good = sum(map(len, good.messages.values()))
            silent.append(f"byte {off}: {sum(map(len, c.messages.values()))} of {n_good} messages, nothing reported")
    assert silent == [], f"{len(silent)} silent changes: {silent[:5]}"
    return outcome


def test_single_byte_flips_never_change_a_closed_file_silently(tmp_path):
    blob = _recorded(tmp_path).read_bytes()
    out = _sweep(tmp_path / "flipped.mcap", blob, 400, seed=1)
    print(f"closed file, {len(blob)} bytes, 400 flips: {out}")
    assert out["reported"] > 300  # chunk, data-section and summary CRCs cover nearly every byte


def test_single_byte_flips_never_change_a_crash_cut_file_silently(tmp_path):
    """The bytes a SIGKILL leaves (everything flushed, no data end, no summary)."""
    blob = _recorded(tmp_path).read_bytes()
    blob = blob[:_data_end_offset(blob)]
    out = _sweep(tmp_path / "cut.mcap", blob, 400, seed=2)
    print(f"crash-cut file, {len(blob)} bytes, 400 flips: {out}")
    assert out["reported"] > 200


def test_uncompressed_files_are_checked_too(tmp_path):
    blob = _recorded(tmp_path, n=120, compression="none").read_bytes()
    _sweep(tmp_path / "plain.mcap", blob[:_data_end_offset(blob)], 200, seed=3)


def test_a_damaged_chunk_is_named_and_the_rest_is_read(tmp_path):
    path = _recorded(tmp_path)
    blob = bytearray(path.read_bytes())
    good = read_mcap(path)
    # the second chunk: flip a byte in the middle of its compressed data
    chunks = chunk_spans(blob)
    assert len(chunks) >= 4
    off, length = chunks[1]
    blob[off + 9 + length // 2] ^= 0x40
    path.write_bytes(blob)
    c = read_mcap(path)
    damaged = [p for p in c.problems if p.kind == "damaged"]
    assert damaged and damaged[0].offset == off and damaged[0].file == str(path)
    first = damaged[0]
    assert "chunk" in first.what and "skipped" in first.skipped and "/loop" in first.skipped, first
    lost = len(good.messages["/loop"]) - len(c.messages["/loop"])
    assert f"/loop {lost}" in first.skipped  # the message index says what the chunk held
    assert 0 < lost < len(good.messages["/loop"]) - 50  # the chunks after it are read
    with pytest.raises(McapReadError) as e:
        read_mcap(path, strict=True)
    assert f"byte {off}" in str(e.value)


def _handmade(path, compression: str, payload: bytes, declared: int) -> None:
    """An MCAP file written with the mcap library's records: header, one chunk, no footer."""
    b = RecordBuilder()
    Header(profile="", library="test").write(b)
    Chunk(compression=compression, data=payload, message_start_time=0, message_end_time=0,
          uncompressed_crc=0, uncompressed_size=declared).write(b)
    path.write_bytes(MAGIC + b.end())


def _zeros_zstd(n: int) -> bytes:
    cobj = zstandard.ZstdCompressor().compressobj(size=n)
    mib = bytes(1 << 20)
    out = [cobj.compress(mib) for _ in range(n >> 20)]
    return b"".join(out) + cobj.flush()


def _read_traced(path):
    """`read_mcap` of ``path`` and the peak bytes Python allocated while reading it."""
    tracemalloc.start()
    try:
        c = read_mcap(path)
        return c, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_chunk_declaring_512_mib_is_not_decompressed(tmp_path):
    path = tmp_path / "bomb.mcap"
    _handmade(path, "zstd", _zeros_zstd(512 << 20), 512 << 20)
    assert path.stat().st_size < 64 * 1024
    c, peak = _read_traced(path)
    assert peak < 4 << 20, f"{peak} bytes allocated"
    (p,) = c.problems
    assert p.kind == "damaged" and "decompression limit" in p.what and "skipped" in p.skipped


def test_a_chunk_lying_about_its_size_inflates_no_further(tmp_path):
    """625 bytes of zstd that inflate to 16 MiB, declared as 1 KiB: never more than declared is produced."""
    path = tmp_path / "liar.mcap"
    _handmade(path, "zstd", _zeros_zstd(16 << 20), 1024)
    assert path.stat().st_size < 2048
    c, peak = _read_traced(path)
    assert peak < 4 << 20, f"{peak} bytes allocated"
    assert [p.kind for p in c.problems] == ["damaged"] and "declares 1024" in c.problems[0].what


def test_a_zero_record_flood_inside_a_chunk_is_refused(tmp_path):
    """Zeros inside a chunk read as opcode-0, length-0 records: 16 MiB of them ran for minutes."""
    path = tmp_path / "zeros.mcap"
    _handmade(path, "zstd", _zeros_zstd(4 << 20), 4 << 20)
    c = read_mcap(path)
    assert [p.kind for p in c.problems] == ["damaged"] and "opcode 0" in c.problems[0].what


def test_a_chunk_within_limits_written_by_the_library_reads(tmp_path):
    """The checks do not refuse a well-formed file of another writer (mcap records, zstd, CRC)."""
    import zlib

    inner = RecordBuilder()
    Schema(id=1, name="s", encoding="jsonschema", data=b"{}").write(inner)
    Channel(id=1, topic="/loop", message_encoding="json", schema_id=1, metadata={}).write(inner)
    for i in range(5):
        Message(channel_id=1, log_time=i, publish_time=i, sequence=i, data=b'{"seq": %d}' % i).write(inner)
    raw = inner.end()
    b = RecordBuilder()
    Header(profile="", library="test").write(b)
    Chunk(compression="zstd", data=zstandard.compress(raw), message_start_time=0, message_end_time=4,
          uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)).write(b)
    path = tmp_path / "other.mcap"
    path.write_bytes(MAGIC + b.end())
    c = read_mcap(path)
    assert [m["seq"] for _, m in c.messages["/loop"]] == [0, 1, 2, 3, 4] and c.problems == ()


def test_a_file_cut_inside_a_chunk_reads_up_to_the_cut_and_says_so(tmp_path):
    path = _recorded(tmp_path)
    blob = path.read_bytes()
    good = read_mcap(path)
    cut = blob[:_data_end_offset(blob) - 300]  # inside the last chunk or its message index
    path.write_bytes(cut)
    c = read_mcap(path)
    assert not c.complete and not c.damaged
    (p,) = c.problems
    assert p.kind == "truncated" and "not read" in p.skipped and str(len(cut) - p.offset) in p.skipped
    seqs = [m["seq"] for _, m in c.messages["/loop"]]
    assert seqs == list(range(len(seqs))) and len(seqs) > len(good.messages["/loop"]) - 100


def test_zero_filled_tail_after_power_loss_is_a_cut(tmp_path):
    path = _recorded(tmp_path)
    blob = path.read_bytes()
    cut = blob[:_data_end_offset(blob)]
    path.write_bytes(cut + bytes(8192))
    c = read_mcap(path)
    assert not c.damaged and [p.kind for p in c.problems] == ["truncated"]
    assert len(c.messages["/loop"]) == 300


def test_not_mcap_is_a_clear_error(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"hello world, not an mcap file")
    with pytest.raises(McapReadError, match="x.mcap: not an MCAP file"):
        read_mcap(path)


def test_after_a_damaged_chunk_the_vo_clock_is_unknown_never_wrong(tmp_path):
    """Wire version 3 writes a VO sample's clock mapping only when it changed (in full after each
    flush, not at a chunk cut by size): after a damaged chunk, the samples before the next clock
    written have none rather than one from before the damage."""
    d = tmp_path / "vo"
    offered = []
    with Recorder(d, chunk_bytes=2048, flush_interval_s=1.0, clock_ns=lambda: 0) as rec:
        for i in range(400):
            t = 10**9 + i * 10_000_000
            clock = {"clock": "sender", "method": "one-way", "converged": True, "offset_s": 100.0 + (i // 40) * 0.5,
                     "drift_ppm": None, "latency_ms": 0.8, "reacquisitions": 0, "timesync_samples": 0,
                     "timesync_resets": 0, "timesync_rtt_ms": None}
            s = {"seq": i, "capture_time_us": t // 1000 - 900, "stamp_us": -1, "frame": "vio", "source": "udp",
                 "reset_counter": 0, "quality": 100, "p_enu_m": [0.0, 0.0, 1.0], "q_enu_flu": [1.0, 0.0, 0.0, 0.0],
                 "accepted": True, "reason": "ok", "clock": clock}
            offered.append(s)
            rec.offer("/vo", s, t - 3_000_000)
            rec.offer("/loop", {"seq": i, "t_mono_ns": t, "mode": "engaged"}, t)
    (path,) = sorted(d.glob("*.mcap"))
    blob = bytearray(path.read_bytes())
    good = read_mcap(path, strict=True)
    assert [m["clock"]["offset_s"] for _, m in good.messages["/vo"]] == [s["clock"]["offset_s"] for s in offered]
    chunks = chunk_spans(blob)
    assert len(chunks) >= 6
    off, length = chunks[2]
    blob[off + 9 + length // 2] ^= 0x40
    path.write_bytes(blob)
    c = read_mcap(path)
    assert any(p.kind == "damaged" and p.offset == off for p in c.problems)
    by_seq = {s["seq"]: s for s in offered}
    got = [m for _, m in c.messages["/vo"]]
    assert 0 < len(got) < len(offered)
    unknown = [m["seq"] for m in got if "clock" not in m]
    assert unknown, "the samples right after the damaged chunk have no clock written"
    for m in got:
        if "clock" in m:
            assert m["clock"]["offset_s"] == by_seq[m["seq"]]["clock"]["offset_s"]  # never a stale one


def test_nested_schemas_and_arrays_from_a_file_are_not_trusted():
    """The ros1 codec (wire version 3's nested ``companion/VoSample[] vo``) on schemas and data it
    cannot trust: a type that contains itself, an undefined type, an element count beyond the bytes
    there are, a cut element: each a clear error, never a hang or a huge allocation."""
    from companion.daemon.ros1_codec import SEPARATOR, Layout, SchemaError, decoder_from_schema

    inner = Layout("pkg/In", [("int32", 0, "a")], ("s",))
    outer = Layout("pkg/Out", [("uint8", 0, "k")], (), arrays=[(inner, "items")])
    dec = decoder_from_schema(outer.schema_text, outer.name)
    one = inner.encode([7], ["x"])
    assert dec(outer.encode([1], (), [[one, one]])) == {"k": 1, "items": [{"a": 7, "s": "x"}] * 2}
    with pytest.raises(SchemaError, match="contains itself"):
        decoder_from_schema(f"pkg/A[] a\n{SEPARATOR}\nMSG: pkg/A\nA[] again\n", "pkg/Top")
    with pytest.raises(SchemaError, match="neither a ROS1 primitive nor defined"):
        decoder_from_schema("pkg/Missing[] m\n", "pkg/Top")
    for bad in (b"\x01" + (2**31).to_bytes(4, "little") + one,  # a count far beyond the data
                outer.encode([1], (), [[one, one]])[:-1],  # the last element cut
                outer.encode([1], (), [[one]]) + b"\x00"):  # a byte after the last field
        with pytest.raises(ValueError):
            dec(bad)
