"""The link's receive side: the read drain with its budget, and trust in who sent what (issue 12).

A mixin of `companion.daemon.link.Link` (it uses the link's ``conn``, ``stats``, ``clock_ns``,
``target_sysid/compid`` and ``_handle``):

- *Who*: on a UDP endpoint the vehicle is pinned to one address: ``link.vehicle_address`` or, by
  default, the first address a frame of ``target_sysid/target_compid`` arrives from (udpout: the
  address sent to). Until then datagrams without such a frame are dropped; afterwards a datagram
  from any other address is counted (per address, bounded: `companion.daemon.counters`) and dropped
  before it is parsed, with a ``link_foreign_sender`` event at most every 5 s. pymavlink's
  udpin sends every message to every address it has heard from: the link reads the socket itself,
  so the only address pymavlink knows, and sends to, is the pinned one. Serial and TCP have one
  peer and are read with pymavlink's ``recv_msg``.
- *How much*: at most ``link.rx_budget`` reads/frames or ``link.rx_budget_ms`` per event-loop turn;
  the rest (still in the socket, or parsed from a datagram of many frames) is read on the next
  turn, after the timers that are due, so a flood of valid frames cannot hold a control deadline.
- *Loss*: from the vehicle's sequence numbers only, over a recent window, duplicates and reordered
  frames told apart from loss (`companion.daemon.link_health.SeqLoss`; pymavlink's count is per
  sender, unbounded, and reads a step back as ~255 lost).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from collections import deque

from pymavlink import mavutil

from companion.daemon.config import parse_host_port
from companion.mavlink_datagram import parse_datagram
from companion.daemon.counters import BoundedCounts, EventLimiter
from companion.daemon.link_health import SeqLoss

#: The largest UDP datagram read.
UDP_MAX_DATAGRAM = 65535


class RxGuard:
    """The receive side of `companion.daemon.link.Link` (module docstring)."""

    def _init_rx(self, vehicle_address: str | None, rx_budget: int, rx_budget_ms: float) -> None:
        self.rx_budget, self.rx_budget_ns = int(rx_budget), int(rx_budget_ms * 1e6)
        self._udp = isinstance(self.conn, mavutil.mavudp)
        self.vehicle_addr: tuple[str, int] | None = None
        self.vehicle_addr_configured = vehicle_address is not None
        if self._udp and not self.conn.udp_server:  # udpout: the vehicle is where we send
            host, port = self.conn.destination_addr
            self._pin((socket.gethostbyname(host), int(port)))
        elif self._udp and vehicle_address is not None:
            self._pin(parse_host_port(vehicle_address))
        self.foreign = BoundedCounts()  # "HOST:PORT" -> datagrams dropped
        self.on_event = None  # (kind, detail) -> None: the daemon's event log
        self._foreign_events = EventLimiter()
        self.seq_loss = SeqLoss()  # the vehicle's frames: recent loss (link_quality)
        self.vehicle_rx_t_s = -math.inf  # when the last frame of the vehicle's ids arrived (monotonic s; modes: silence)
        self._pending: deque = deque()  # parsed, not yet handled (a datagram of many frames)
        self._resume_scheduled = False

    def _pin(self, addr: tuple[str, int]) -> None:
        """The vehicle is at ``addr``: the only address read from and sent to from now on."""
        self.vehicle_addr = (str(addr[0]), int(addr[1]))
        if self._udp and self.conn.udp_server:
            self.conn.clients = {self.vehicle_addr}  # pymavlink's udpin sends to every client in this set
            self.conn.clients_last_alive = {self.vehicle_addr: time.time()}

    def _event(self, kind: str, detail: str) -> None:
        if self.on_event is not None:
            self.on_event(kind, detail)

    def _from_vehicle_ids(self, msg) -> bool:
        return msg.get_srcSystem() == self.target_sysid and msg.get_srcComponent() == self.target_compid

    def _datagram(self, data: bytes, addr) -> list:
        """The frames of one datagram from ``addr``, or none when it is not the vehicle's address."""
        self.stats.rx_datagrams += 1
        addr = (str(addr[0]), int(addr[1]))
        if self.vehicle_addr is not None and addr != self.vehicle_addr:
            self.stats.foreign_datagrams += 1
            self.foreign.add(f"{addr[0]}:{addr[1]}")
            if self._foreign_events.due(self.clock_ns() // 1000):
                self._event("link_foreign_sender",
                            f"MAVLink from {addr[0]}:{addr[1]} dropped: the vehicle is {self.vehicle_addr[0]}:"
                            f"{self.vehicle_addr[1]} ({self.stats.foreign_datagrams} dropped so far)")
            return []
        try:
            msgs, cut = parse_datagram(self.conn.mav, data)
        except mavutil.mavlink.MAVError:
            self.stats.bad_frames += 1
            return []
        if cut:  # a frame cut short by the datagram's end: dropped, so it cannot swallow the next datagram
            self.stats.bad_frames += 1
        if self.vehicle_addr is None:
            if not any(m.get_type() != "BAD_DATA" and self._from_vehicle_ids(m) for m in msgs):
                self.stats.unpinned_dropped += 1  # nobody's frames count until the vehicle has spoken
                return []
            self._pin(addr)
            self._event("link_vehicle_pinned", f"vehicle {self.target_sysid}/{self.target_compid} at {addr[0]}:{addr[1]} "
                                               "(the first address it spoke from; link.vehicle_address)")
        return msgs

    def _read_some(self) -> list | None:
        """One read: the frames of one datagram (UDP) or one message; None when nothing is waiting."""
        if self._udp:
            try:
                data, addr = self.conn.port.recvfrom(UDP_MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError:  # ICMP port unreachable (udpout, nobody listening yet) and the like
                return None
            return self._datagram(data, addr)
        try:
            msg = self.conn.recv_msg()
        except (OSError, mavutil.mavlink.MAVError):
            return None
        return None if msg is None else [msg]

    def _on_readable(self) -> None:
        """The read drain: at most ``rx_budget`` reads/frames or ``rx_budget_ms`` per call; what is left
        is read on the next event-loop turn, after the timers that are due (the control loop)."""
        self._resume_scheduled = False
        t_end = self.clock_ns() + self.rx_budget_ns
        n = 0
        while n < self.rx_budget and self.clock_ns() < t_end:
            if not self._pending:
                frames = self._read_some()
                n += 1  # a read costs even if it yields nothing (a foreign datagram)
                if frames is None:
                    return
                self._pending.extend(frames)
                continue
            self._dispatch(self._pending.popleft())
            n += 1
        self.stats.rx_yields += 1
        if self._pending and not self._resume_scheduled:  # frames parsed but not handled: go on next turn
            self._resume_scheduled = True
            asyncio.get_running_loop().call_soon(self._on_readable)

    def _dispatch(self, msg) -> None:
        if msg.get_type() == "BAD_DATA":
            self.stats.bad_frames += 1
            return
        self.stats.rx_msgs += 1
        if self._from_vehicle_ids(msg):
            self._count_vehicle_seq(msg.get_seq())
        try:
            self._handle(msg)
            for cb in self.on_message:
                cb(msg)
        except Exception as exc:  # a malformed message must never stop the link (or the loop)
            self.stats.handler_errors += 1
            self.stats.last_error = f"{msg.get_type()}: {type(exc).__name__}: {exc}"[:300]

    def _count_vehicle_seq(self, seq: int) -> None:
        """Loss from the vehicle's sequence numbers (`SeqLoss`: windowed, duplicates and reordering apart)."""
        now_s = self.clock_ns() * 1e-9
        self.vehicle_rx_t_s = now_s
        kind = self.seq_loss.frame(seq, now_s)
        if kind != "duplicate":
            self.stats.vehicle_msgs += 1
        if kind == "duplicate":
            self.stats.vehicle_duplicates += 1

    def rx_stats(self) -> dict:
        """What ``status.link_rx`` shows: the pinned vehicle, what was dropped and why, the drain's yields."""
        st = self.stats
        return {"vehicle_address": None if self.vehicle_addr is None else f"{self.vehicle_addr[0]}:{self.vehicle_addr[1]}",
                "configured": self.vehicle_addr_configured, "datagrams": st.rx_datagrams, "frames": st.rx_msgs,
                "foreign_datagrams": st.foreign_datagrams, "foreign": dict(self.foreign),
                "unpinned_dropped": st.unpinned_dropped, "bad_frames": st.bad_frames,
                "params_ignored": st.params_ignored, "rx_yields": st.rx_yields,
                "vehicle_duplicates": st.vehicle_duplicates, "vehicle_reboots": st.vehicle_reboots,
                "recent": self.seq_loss.figures(self.clock_ns() * 1e-9)}

