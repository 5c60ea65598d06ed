"""The router's endpoints: what each has learnt and counted, and its I/O (UDP or a UART).

`Endpoint` holds the routing state of one endpoint (the sources it has seen, mavlink-router's
rules 1-4 in `Endpoint.learn` / `Endpoint.accepts`, the counters); `UdpEndpoint` and
`SerialEndpoint` add non-blocking I/O; `open_endpoint` makes one from its URL (see
`companion.router`). Every operation is non-blocking: what cannot be sent is dropped and counted.
"""

from __future__ import annotations

import errno
import os
import re
import socket
import termios
from collections import OrderedDict
from dataclasses import asdict, dataclass, field

from companion.router.frames import Frame, FrameParser

#: Output buffer of a UART endpoint (bytes): about 0.35 s of a 921600-baud link.
SERIAL_TX_BUFFER = 32 * 1024
#: A source silent for longer than this many of its mean inter-frame intervals (and at least
#: RESYNC_MIN_S) has its sequence re-synchronised rather than charged as loss: it restarted.
#: A 1 Hz sender that loses one frame is silent for 2 intervals: still counted.
RESYNC_INTERVALS = 4.0
RESYNC_MIN_S = 0.5
#: A learned source silent for this long is forgotten (a 1 Hz HEARTBEAT keeps it; issue 12).
LEARN_TTL_S = 10.0
#: Sources one endpoint may have learned at once; a new one beyond this is not learned (counted
#: in ``learn_refused``), so a flood of invented ids cannot grow the table or slow each frame.
MAX_SOURCES = 256


class RouterError(RuntimeError):
    """A bad endpoint URL or an endpoint that cannot be opened; the message names which."""


@dataclass
class EndpointStats:
    """Counters of one endpoint. ``rx_*`` is what it received, ``tx_*`` what the router sent it."""

    rx_msgs: int = 0  # frames received (whole, CRC checked)
    rx_bytes: int = 0  # bytes received, frames or not
    tx_msgs: int = 0  # frames sent (a UART: queued in its output buffer)
    tx_bytes: int = 0
    tx_drops: int = 0  # frames for it not sent: no peer yet, a full buffer, a refused send
    crc_errors: int = 0  # frames whose CRC failed (skipped)
    skipped_bytes: int = 0  # bytes outside any frame (noise, a partial datagram)
    seq_lost: int = 0  # frames missing from the sources' sequence numbers
    seq_repeats: int = 0  # frames repeating their source's previous sequence number
    seq_resyncs: int = 0  # sources whose sequence restarted after a silence (not loss)
    errors: int = 0  # I/O errors (a refused send, a closed pty)
    # issue 12: what the router refused from this endpoint (dropped, never routed)
    foreign_drops: int = 0  # datagrams not from a client endpoint's configured peer address
    spoof_drops: int = 0  # frames from a (sysid, compid) another endpoint owns (a stranger's HEARTBEAT 1/1)
    unknown_msgid_drops: int = 0  # frames of a message id the dialect lacks, not sent to the vehicle
    rate_drops: int = 0  # frames for the vehicle over this endpoint's rate limit
    unsigned_drops: int = 0  # signing on: frames without a signature (and not in the unsigned allow list)
    badsig_drops: int = 0  # signing on: frames with a wrong signature, or a replayed / old timestamp
    learn_refused: int = 0  # new sources not learned: the table was full (MAX_SOURCES)
    expired: int = 0  # learned sources forgotten after LEARN_TTL_S of silence


@dataclass
class Endpoint:
    """Routing state of one endpoint; the I/O is in the subclasses."""

    name: str
    url: str
    #: learned sources -> when last heard (monotonic s), oldest first (moved to the end on each frame)
    known: OrderedDict[tuple[int, int], float] = field(default_factory=OrderedDict)
    stats: EndpointStats = field(default_factory=EndpointStats)
    ttl_s: float = LEARN_TTL_S
    max_sources: int = MAX_SOURCES
    #: bytes per second this endpoint may send to the vehicle (None: unlimited); see `TokenBucket`
    rate_limit: TokenBucket | None = None
    _systems: dict[int, int] = field(default_factory=dict)  # sysid -> learned components (has_system in O(1))
    _next_seq: dict[tuple[int, int], int] = field(default_factory=dict)
    _last_rx_s: dict[tuple[int, int], float] = field(default_factory=dict)
    _interval_s: dict[tuple[int, int], float] = field(default_factory=dict)

    def knows(self, src: tuple[int, int], now_s: float) -> bool:
        """``src`` was heard here within ``ttl_s``."""
        t = self.known.get(src)
        return t is not None and now_s - t <= self.ttl_s

    def forget(self, src: tuple[int, int]) -> None:
        if self.known.pop(src, None) is not None:
            n = self._systems[src[0]] - 1
            if n:
                self._systems[src[0]] = n
            else:
                del self._systems[src[0]]
        for d in (self._next_seq, self._last_rx_s, self._interval_s):
            d.pop(src, None)

    def expire(self, now_s: float) -> list[tuple[int, int]]:
        """Forget the sources silent for longer than ``ttl_s`` (oldest first: amortised O(1))."""
        gone = []
        while self.known:
            src, t = next(iter(self.known.items()))
            if now_s - t <= self.ttl_s:
                break
            self.forget(src)
            gone.append(src)
        self.stats.expired += len(gone)
        return gone

    def learn(self, frame: Frame, now_s: float) -> bool:
        """Rule 1 (``_add_sys_comp_id``), and the sequence-gap loss estimate per source.

        The table is bounded (``max_sources``; a new source beyond it is not learned and False is
        returned) and a source expires after ``ttl_s`` of silence (`expire`).

        A source silent for longer than ``RESYNC_INTERVALS`` of its usual intervals (and at
        least ``RESYNC_MIN_S``) is re-synchronised, not charged with a gap: it restarted (the
        daemon under systemd starts its sequence again) or was switched off meanwhile.
        """
        src = (frame.sysid, frame.compid)
        if src in self.known:
            self.known.move_to_end(src)
        elif len(self.known) >= self.max_sources:
            self.stats.learn_refused += 1
            return False
        else:
            self._systems[src[0]] = self._systems.get(src[0], 0) + 1
        self.known[src] = now_s
        expected = self._next_seq.get(src)
        last = self._last_rx_s.get(src)
        if last is not None:
            silent_s = now_s - last
            interval = self._interval_s.get(src, silent_s)
            if expected is not None and silent_s > max(RESYNC_MIN_S, RESYNC_INTERVALS * interval):
                self.stats.seq_resyncs += 1
                expected = None
            else:
                self._interval_s[src] = 0.9 * interval + 0.1 * silent_s
        self._last_rx_s[src] = now_s
        if expected is not None:
            gap = (frame.seq - expected) & 0xFF
            if gap == 0xFF:  # the same seq as the previous frame: a repeat (or a sender that never counts)
                self.stats.seq_repeats += 1
            else:
                self.stats.seq_lost += gap
        self._next_seq[src] = (frame.seq + 1) & 0xFF
        return True

    def has_system(self, sysid: int) -> bool:
        return sysid in self._systems

    def accepts(self, frame: Frame) -> bool:
        """Rules 2-4: mavlink-router's ``Endpoint::accept_msg`` without its optional filters."""
        if (frame.sysid, frame.compid) in self.known:
            return False
        if frame.target_system <= 0:
            return True
        if frame.target_component > 0:
            return (frame.target_system, frame.target_component) in self.known
        return self.has_system(frame.target_system)

    # I/O interface ------------------------------------------------------------------------
    def fileno(self) -> int:
        raise NotImplementedError

    def read_frames(self) -> list[Frame]:
        raise NotImplementedError

    def send(self, raw: bytes) -> None:
        raise NotImplementedError

    def wants_write(self) -> bool:
        return False

    def flush(self) -> None:
        """Write pending output (UART only)."""

    def close(self) -> None:
        raise NotImplementedError

    def snapshot(self) -> dict:
        d = asdict(self.stats)
        d["url"] = self.url
        d["known"] = sorted(f"{s}/{c}" for s, c in self.known)
        return d


class TokenBucket:
    """A byte-rate limit: ``rate_bytes_s`` on average, bursts up to ``burst_bytes``."""

    def __init__(self, rate_bytes_s: float, burst_bytes: float | None = None) -> None:
        if not rate_bytes_s > 0:
            raise RouterError(f"rate limit {rate_bytes_s!r} bytes/s: allowed > 0")
        self.rate = float(rate_bytes_s)
        # a tenth of a second of traffic, and at least two of the largest frames (280 bytes)
        self.burst = float(burst_bytes) if burst_bytes is not None else max(560.0, 0.1 * self.rate)
        self.tokens = self.burst
        self.t_s: float | None = None

    def take(self, n: int, now_s: float) -> bool:
        if self.t_s is not None:
            self.tokens = min(self.burst, self.tokens + (now_s - self.t_s) * self.rate)
        self.t_s = now_s
        if self.tokens < n:
            return False
        self.tokens -= n
        return True


class UdpEndpoint(Endpoint):
    """``udp://HOST:PORT`` (client, sends there) or ``udpin://HOST:PORT`` (server, binds there).

    A client endpoint takes datagrams only from HOST:PORT (its peer); anything else is counted in
    ``foreign_drops`` and dropped (issue 12: any local process could inject through it)."""

    def __init__(self, name: str, url: str, host: str, port: int, server: bool) -> None:
        super().__init__(name, url)
        self.server = server
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        if server:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                self.sock.bind((host, port))
            except OSError as exc:
                self.sock.close()
                raise RouterError(f"endpoint {name} ({url}): cannot bind {host}:{port}: {exc.strerror}") from exc
            self.peer: tuple[str, int] | None = None
        else:
            try:
                addr = socket.gethostbyname(host)
            except OSError as exc:
                self.sock.close()
                raise RouterError(f"endpoint {name} ({url}): cannot resolve {host!r}: {exc}") from exc
            self.sock.bind(("127.0.0.1" if addr.startswith("127.") else "0.0.0.0", 0))
            self.peer = (addr, port)
        self.sock.setblocking(False)
        self._parser = FrameParser()

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    def fileno(self) -> int:
        return self.sock.fileno()

    def read_frames(self) -> list[Frame]:
        frames: list[Frame] = []
        for _ in range(256):  # bounded, so one busy endpoint cannot starve the others
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                # ICMP port unreachable from an earlier send: the peer is not running (yet).
                self.stats.errors += 1
                continue
            if self.server:
                self.peer = addr
            elif addr != self.peer:
                self.stats.foreign_drops += 1
                continue
            self.stats.rx_bytes += len(data)
            frames.extend(self._parser.feed(data))
            self._parser.reset()
        self.stats.crc_errors = self._parser.crc_errors
        self.stats.skipped_bytes = self._parser.skipped_bytes
        return frames

    def send(self, raw: bytes) -> None:
        if self.peer is None:
            self.stats.tx_drops += 1
            return
        try:
            self.sock.sendto(raw, self.peer)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError, OSError) as exc:
            # A peer that is down (ECONNREFUSED) or a full socket buffer: drop, never block.
            self.stats.tx_drops += 1
            if not isinstance(exc, BlockingIOError):
                self.stats.errors += 1
            return
        self.stats.tx_msgs += 1
        self.stats.tx_bytes += len(raw)

    def close(self) -> None:
        self.sock.close()


def _baud_constant(baud: int, url: str) -> int:
    const = getattr(termios, f"B{baud}", None)
    if const is None:
        raise RouterError(f"serial endpoint {url}: baud rate {baud} is not supported by termios")
    return const


def configure_raw_serial(fd: int, baud: int, url: str = "serial") -> None:
    """Put a tty in raw 8N1 mode at ``baud`` (cfmakeraw, no flow control, VMIN=VTIME=0)."""
    speed = _baud_constant(baud, url)
    attrs = termios.tcgetattr(fd)
    iflag, oflag, cflag, lflag, _ispeed, _ospeed, cc = attrs
    iflag &= ~(termios.IGNBRK | termios.BRKINT | termios.PARMRK | termios.ISTRIP | termios.INLCR
               | termios.IGNCR | termios.ICRNL | termios.IXON | termios.IXOFF | termios.INPCK)
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | getattr(termios, "CRTSCTS", 0))
    cflag |= termios.CS8 | termios.CLOCAL | termios.CREAD
    cc[termios.VMIN] = 0
    cc[termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, speed, speed, cc])


class SerialEndpoint(Endpoint):
    """A UART (``serial:PATH:BAUD``), raw, non-blocking, with a bounded output buffer."""

    def __init__(self, name: str, url: str, path: str, baud: int) -> None:
        super().__init__(name, url)
        try:
            self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise RouterError(f"endpoint {name}: cannot open serial port {path}: {exc.strerror}") from exc
        try:
            configure_raw_serial(self.fd, baud, url)
        except (termios.error, RouterError) as exc:
            os.close(self.fd)
            raise RouterError(f"endpoint {name}: cannot configure {path} at {baud} baud: {exc}") from exc
        self.baud = baud
        self._out = bytearray()
        self._parser = FrameParser()

    def fileno(self) -> int:
        return self.fd

    def read_frames(self) -> list[Frame]:
        frames: list[Frame] = []
        for _ in range(64):
            try:
                data = os.read(self.fd, 65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno == errno.EIO:  # the other side of a pty closed
                    self.stats.errors += 1
                    break
                raise
            if not data:
                break
            self.stats.rx_bytes += len(data)
            frames.extend(self._parser.feed(data))
        self.stats.crc_errors = self._parser.crc_errors
        self.stats.skipped_bytes = self._parser.skipped_bytes
        return frames

    def send(self, raw: bytes) -> None:
        if len(self._out) + len(raw) > SERIAL_TX_BUFFER:
            self.stats.tx_drops += 1
            return
        self._out += raw
        self.stats.tx_msgs += 1
        self.stats.tx_bytes += len(raw)
        self.flush()

    def wants_write(self) -> bool:
        return bool(self._out)

    def flush(self) -> None:
        while self._out:
            try:
                n = os.write(self.fd, self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.stats.errors += 1
                return
            del self._out[:n]

    def close(self) -> None:
        os.close(self.fd)


_SERIAL_RE = re.compile(r"^(?:serial:)?(/[^:]+):(\d+)$")
_UDP_RE = re.compile(r"^(udp|udpin)://([^:/]*):(\d+)$")


def open_endpoint(name: str, url: str) -> Endpoint:
    """Open the endpoint named ``name`` from its URL (see the module docstring)."""
    m = _SERIAL_RE.match(url)
    if m:
        return SerialEndpoint(name, url, m.group(1), int(m.group(2)))
    m = _UDP_RE.match(url)
    if m:
        port = int(m.group(3))
        if not 0 <= port <= 65535:
            raise RouterError(f"endpoint {name}: port {port} in {url!r} is outside 0..65535")
        host = m.group(2) or "0.0.0.0"
        return UdpEndpoint(name, url, host, port, server=m.group(1) == "udpin")
    raise RouterError(
        f"endpoint {name}: cannot read URL {url!r}; expected serial:/dev/PATH:BAUD, "
        "udp://HOST:PORT (send to) or udpin://HOST:PORT (listen on)"
    )
