"""MAVLink 2 message signing (issue 12): the key file, persisted timestamps, a safe signature check.

Used by the daemon's link (`companion.daemon.link.Link`), the router (`FrameVerifier`) and
sitl_mock (as PX4). The frame format and rules are the MAVLink signing spec's
(mavlink.io/en/guide/message_signing.html): a signed MAVLink 2 frame sets incompat flag 0x01 and
carries 13 more bytes, ``link_id`` (1), ``timestamp`` (6, little-endian, 10 us units since
2015-01-01 00:00 UTC) and ``signature`` (6) = the first 48 bits of
``sha256(secret_key + frame[:-6])``. A frame is accepted when its signature matches and its
timestamp is newer than the last one accepted on its stream ``(link_id, sysid, compid)``; a new
stream's first frame may be at most one minute older than our own timestamp.

What this module adds to pymavlink's ``MAVLink.signing``:

- **The key file** (`read_key`): 32 bytes as 64 hex digits (what `companion signing keygen`
  writes) or 32 raw bytes; it must be mode 0600 or stricter: a key readable by group or others
  is refused with an error naming the file and its mode.
- **Persisted timestamps** (`TimestampStore`): our timestamp and every stream's last accepted
  timestamp, written atomically (fsync + rename, mode 0600) every ``SAVE_INTERVAL_S`` and at
  close. On start our timestamp is the larger of the clock and the stored one + 1, and the
  streams are restored: a signed frame recorded before a restart is a replay after it, rejected
  (pymavlink keeps stream timestamps in memory only, so after a restart it accepts any frame of
  the last minute as a "new stream").
- **The signature checked before the timestamp is believed** (`install_safe_check`): pymavlink's
  ``MAVLink.check_signature`` stores a frame's timestamp as its stream's before the signature is
  compared, so one forged frame with a timestamp far in the future makes every genuine frame of
  that stream "old" from then on. Here a frame's timestamp counts only once its signature is good.
- **Counters**: signed frames accepted, bad signatures (forged or wrong key), replays (good
  signature, old timestamp), unsigned frames rejected and unsigned frames accepted (the allow
  list: HEARTBEAT and RADIO_STATUS by default, what PX4 accepts unsigned).
"""

from __future__ import annotations

import binascii
import hashlib
import hmac
import json
import os
import pathlib
import stat
import threading
import time
from dataclasses import asdict, dataclass

KEY_LEN = 32
#: 2015-01-01 00:00:00 UTC in Unix seconds: the epoch of signing timestamps
EPOCH_2015_S = 1420070400
#: a new stream's first timestamp may lag ours by this much (10 us units: one minute)
NEW_STREAM_WINDOW = 6000 * 1000
SAVE_INTERVAL_S = 10.0
#: streams remembered (only frames with a good signature create one; the oldest is dropped)
MAX_STREAMS = 256
#: what PX4 (mavlink_sign_control.cpp, main) accepts unsigned on every link
PX4_UNSIGNED = ("HEARTBEAT", "RADIO_STATUS")
SIGNED_FLAG = 0x01


class SigningError(ValueError):
    """A bad key file or timestamp file; the message names the file, what is wrong and the fix."""


def now_timestamp(time_s: float | None = None) -> int:
    """The signing clock: 10 us units since 2015-01-01 UTC (``time.time()`` by default)."""
    t = time.time() if time_s is None else time_s
    return int(max(0.0, t - EPOCH_2015_S) * 100_000)


def check_private(path: pathlib.Path, what: str = "signing key file") -> None:
    """Refuse a file readable or writable by group or others (the key is a shared secret)."""
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise SigningError(f"{what} {path}: mode {mode:04o} lets group/others read or write it; "
                           f"allowed 0600 or stricter (chmod 600 {path})")


def read_key(path: str | os.PathLike) -> bytes:
    """The 32-byte secret from ``path`` (64 hex digits, or 32 raw bytes), after the mode check."""
    p = pathlib.Path(path)
    try:
        check_private(p)
        data = p.read_bytes()
    except FileNotFoundError:
        raise SigningError(f"signing key file {p}: no such file (make one: companion signing keygen {p})") from None
    except PermissionError as exc:
        raise SigningError(f"signing key file {p}: cannot read it: {exc.strerror}") from None
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            key = binascii.unhexlify(text)
        except binascii.Error:
            key = b""
        if len(key) == KEY_LEN:
            return _nonblank(key, p)
    if len(data) == KEY_LEN:
        return _nonblank(data, p)
    raise SigningError(f"signing key file {p}: {len(data)} bytes; allowed 64 hex digits (32 bytes, "
                       f"as `companion signing keygen` writes) or exactly 32 raw bytes")


def _nonblank(key: bytes, p: pathlib.Path) -> bytes:
    if not any(key):
        raise SigningError(f"signing key file {p}: the key is all zeros, which MAVLink uses to mean "
                           "'signing off'; allowed a random key (companion signing keygen)")
    return key


def write_new_key(path: str | os.PathLike) -> bytes:
    """Create ``path`` (mode 0600, never overwriting) holding a random key as 64 hex digits."""
    p = pathlib.Path(path)
    key = os.urandom(KEY_LEN)
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise SigningError(f"signing key file {p}: exists; refusing to overwrite a key (remove it first)") from None
    with os.fdopen(fd, "w") as fh:
        fh.write(key.hex() + "\n")
        fh.flush()
        os.fsync(fh.fileno())
    os.chmod(p, 0o600)  # whatever the umask
    return key


def signature(key: bytes, frame_without_sig: bytes) -> bytes:
    """The 6-byte signature of a frame (everything up to and including link id and timestamp)."""
    return hashlib.sha256(key + frame_without_sig).digest()[:6]


@dataclass
class SigningCounters:
    signed_ok: int = 0  # frames with a good signature and a new timestamp
    bad_signature: int = 0  # signed, but not with our key (forged, or another key)
    replayed: int = 0  # good signature, but a timestamp not newer than its stream's last
    unsigned_rejected: int = 0
    unsigned_accepted: int = 0  # in the allow list (HEARTBEAT, RADIO_STATUS by default)


class StreamTimestamps:
    """The signature and timestamp rules for incoming frames, shared by every checker here.

    ``timestamp`` is our own (what we sign with next, raised to any accepted frame's, as the spec
    asks); ``streams`` maps ``(link_id, sysid, compid)`` to the last accepted timestamp.
    """

    def __init__(self, key: bytes, timestamp: int = 0, streams: dict | None = None,
                 max_streams: int = MAX_STREAMS) -> None:
        self.key = key
        self.timestamp = timestamp
        self.streams: dict[tuple[int, int, int], int] = dict(streams or {})
        self.max_streams = max_streams
        self.counters = SigningCounters()

    def verify(self, frame: bytes | bytearray, sysid: int, compid: int) -> bool:
        """A signed frame (its last 13 bytes the signature block): good signature, new timestamp.

        The signature is compared first; only then is the timestamp believed."""
        if not hmac.compare_digest(signature(self.key, bytes(frame[:-6])), bytes(frame[-6:])):
            self.counters.bad_signature += 1
            return False
        link_id = frame[-13]
        ts = int.from_bytes(frame[-12:-6], "little")
        stream = (link_id, sysid, compid)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                self.counters.replayed += 1
                return False
        elif ts + NEW_STREAM_WINDOW < self.timestamp:
            self.counters.replayed += 1  # a "new" stream over a minute old: a replay
            return False
        if last is None and len(self.streams) >= self.max_streams:
            del self.streams[next(iter(self.streams))]
        self.streams[stream] = ts
        self.timestamp = max(self.timestamp, ts)
        self.counters.signed_ok += 1
        return True


class TimestampStore:
    """Our signing timestamp and the streams' last timestamps, in a JSON file (mode 0600).

    Written atomically (tmp file, fsync, rename, fsync of the directory). A damaged file is an
    error naming it (delete it to start over: replay protection then has only the clock and the
    one-minute new-stream window until the streams are seen again)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = pathlib.Path(path)

    def load(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        if not self.path.exists():
            return 0, {}
        check_private(self.path, "signing timestamp file")
        try:
            d = json.loads(self.path.read_text())
            ts = int(d["timestamp"])
            streams = {(int(a), int(b), int(c)): int(t) for a, b, c, t in d["streams"]}
        except (ValueError, KeyError, TypeError) as exc:
            raise SigningError(f"signing timestamp file {self.path}: unreadable ({type(exc).__name__}: {exc}); "
                               f"allowed the JSON this program writes; delete the file to start over") from None
        if ts < 0 or any(not (0 <= k[0] <= 255 and 0 <= t < 2**48) for k, t in streams.items()):
            raise SigningError(f"signing timestamp file {self.path}: a timestamp or link id out of range")
        return ts, streams

    def save(self, timestamp: int, streams: dict[tuple[int, int, int], int]) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        body = json.dumps({"timestamp": int(timestamp),
                           "streams": [[*k, int(t)] for k, t in streams.items()]})
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(body)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)
        try:
            dfd = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        except OSError:
            pass


def message_ids(names) -> frozenset[int]:
    """Message names (``"HEARTBEAT"``) -> ids in pymavlink's common dialect; ValueError naming one it lacks."""
    from pymavlink.dialects.v20 import common

    out = set()
    for n in names:
        mid = getattr(common, f"MAVLINK_MSG_ID_{str(n).upper()}", None)
        if mid is None:
            raise ValueError(f"{n!r} is not a MAVLink common message name")
        out.add(mid)
    return frozenset(out)


class Signing:
    """Signing on one pymavlink ``MAVLink`` object (a link): sign outgoing, check incoming.

    ``store``: where the timestamps persist (None: memory only). ``allow_unsigned``: message ids
    accepted unsigned. ``clock_s``: monotonic seconds, for the periodic save.
    """

    def __init__(self, key: bytes, store: TimestampStore | None = None, link_id: int = 0,
                 allow_unsigned: frozenset[int] = frozenset(), clock_s=time.monotonic) -> None:
        self.key = key
        self.store = store
        self.link_id = link_id
        self.allow_unsigned = frozenset(allow_unsigned)
        self.clock_s = clock_s
        ts, streams = store.load() if store is not None else (0, {})
        self.state = StreamTimestamps(key, max(now_timestamp(), ts + 1), streams)
        self.mavs: list = []
        self._saved_s = clock_s()

    @classmethod
    def from_files(cls, key_file, timestamp_file=None, **kw) -> Signing:
        return cls(read_key(key_file), TimestampStore(timestamp_file) if timestamp_file else None, **kw)

    @property
    def counters(self) -> SigningCounters:
        return self.state.counters

    def attach(self, mav, link_id: int | None = None) -> None:
        """Sign what ``mav`` (a pymavlink ``MAVLink``) sends and check what it parses.

        Several links may share one `Signing` (as PX4's instances share their streams, so a
        frame accepted on one link cannot be replayed on another); ``link_id`` is each one's."""
        s = mav.signing
        s.secret_key = self.key
        s.sign_outgoing = True
        s.link_id = self.link_id if link_id is None else link_id
        s.timestamp = max(s.timestamp, self.state.timestamp)
        s.stream_timestamps = self.state.streams
        s.allow_unsigned_callback = self._allow_unsigned
        install_safe_check(mav, self)
        self.mavs.append(mav)

    def _allow_unsigned(self, mav, msg_id: int) -> bool:
        if msg_id in self.allow_unsigned:
            self.counters.unsigned_accepted += 1
            return True
        self.counters.unsigned_rejected += 1
        return False

    def detach(self) -> None:
        """Signing off on every attached link (unsigned out, everything accepted)."""
        for m in self.mavs:
            m.signing.secret_key = None
            m.signing.sign_outgoing = False
            m.signing.allow_unsigned_callback = None
            m.__dict__.pop("check_signature", None)
        self.mavs.clear()

    def timestamp(self) -> int:
        return max([self.state.timestamp] + [m.signing.timestamp for m in self.mavs])

    def checkpoint(self) -> tuple[int, dict[tuple[int, int, int], int]]:
        """What to persist, taken now (cheap: no I/O), for `TimestampStore.save` elsewhere."""
        self.state.timestamp = self.timestamp()
        for m in self.mavs:
            m.signing.timestamp = self.state.timestamp
        self._saved_s = self.clock_s()
        return self.state.timestamp, dict(self.state.streams)

    def save(self) -> None:
        """Persist the timestamps now (at close; `due` + `checkpoint` periodically)."""
        ts, streams = self.checkpoint()
        if self.store is not None:
            self.store.save(ts, streams)

    def due(self) -> bool:
        """A periodic save is due (every ``SAVE_INTERVAL_S``) and there is a store."""
        return self.store is not None and self.clock_s() - self._saved_s >= SAVE_INTERVAL_S

    def tick(self) -> None:
        if self.due():
            self.save()

    def snapshot(self) -> dict:
        return asdict(self.counters)


def install_safe_check(mav, signing: Signing) -> None:
    """Replace ``mav.check_signature`` (pymavlink's believes a timestamp before the signature)."""

    def check_signature(msgbuf, src_system, src_component) -> bool:
        ok = signing.state.verify(msgbuf, src_system, src_component)
        if ok:
            mav.signing.timestamp = max(mav.signing.timestamp, signing.state.timestamp)
        return ok

    mav.check_signature = check_signature


class FrameVerifier:
    """The router's check of raw frames (bytes as received; nothing is re-encoded).

    `check` returns ``"ok"`` (signed with the key, new timestamp; or unsigned but allowed),
    ``"unsigned"`` or ``"bad"`` (wrong signature or a replay). A frame signed badly but of an
    allowed message counts as unsigned-and-allowed, as in pymavlink and PX4."""

    def __init__(self, key: bytes, store: TimestampStore | None = None,
                 allow_unsigned: frozenset[int] = frozenset(), clock_s=time.monotonic) -> None:
        self.store = store
        ts, streams = store.load() if store is not None else (0, {})
        self.state = StreamTimestamps(key, max(now_timestamp(), ts + 1), streams)
        self.allow_unsigned = frozenset(allow_unsigned)
        self.clock_s = clock_s
        self._saved_s = clock_s()
        self._saver: threading.Thread | None = None
        self.save_errors = 0
        self.last_save_error = ""

    def check(self, raw: bytes, msgid: int, sysid: int, compid: int) -> str:
        c = self.state.counters
        signed = raw[0] == 0xFD and raw[2] & SIGNED_FLAG
        if signed and self.state.verify(raw, sysid, compid):
            verdict = "ok"
        elif msgid in self.allow_unsigned:
            c.unsigned_accepted += 1
            verdict = "ok"
        elif signed:
            verdict = "bad"
        else:
            c.unsigned_rejected += 1
            verdict = "unsigned"
        if self.store is not None and self.clock_s() - self._saved_s >= SAVE_INTERVAL_S:
            self._save_in_background()
        return verdict

    def _save_in_background(self) -> None:
        """The periodic save on a thread: an fsync on a slow card must not stall the routing loop."""
        self._saved_s = self.clock_s()
        if self._saver is not None and self._saver.is_alive():
            return  # the previous one is still writing; the next tick tries again
        self.state.timestamp = max(self.state.timestamp, now_timestamp())
        args = (self.state.timestamp, dict(self.state.streams))

        def write() -> None:
            try:
                self.store.save(*args)
            except OSError as exc:
                self.save_errors += 1
                self.last_save_error = str(exc)

        self._saver = threading.Thread(target=write, name="signing-timestamps", daemon=True)
        self._saver.start()

    def save(self) -> None:
        """Persist now, on this thread (at close)."""
        if self._saver is not None:
            self._saver.join()
        if self.store is not None:
            self.state.timestamp = max(self.state.timestamp, now_timestamp())
            self.store.save(self.state.timestamp, self.state.streams)
        self._saved_s = self.clock_s()

    def snapshot(self) -> dict:
        return {**asdict(self.state.counters), "save_errors": self.save_errors}
