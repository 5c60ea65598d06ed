"""The control socket's transport: listeners, who may connect, how lines are read (issue 12).

`ControlServer` is the base of `companion.daemon.control_socket.ControlSocket` (which answers the
requests: ``handle``). Who may talk to it, and what a connection may send (docs/daemon.md,
"Control socket protocol"):

- Unix socket: file mode 0600 (0660 in ``socket.group`` when set), and every connection's peer
  credentials (SO_PEERCRED) are checked: the daemon's own uid, or a member of ``socket.group``
  (primary or supplementary group); anyone else gets one error line, a ``control_peer_refused``
  event, and the connection is closed.
- TCP (``socket.tcp_port``, only with ``socket.tcp_allow: true``): bound to 127.0.0.1, peers
  off loopback refused; it has *no* peer credentials: any local user can connect.
- A line is at most `LINE_LIMIT_BYTES`; the first bad line (longer, not JSON, nested too deep,
  not an object) gets one error line (``control_bad_request`` event) and the connection is
  closed, so a cross-protocol request (an HTTP POST from a browser) can do nothing.
- One request per event-loop turn: the connection yields after each reply, so a pipelined batch
  cannot hold the control loop.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import math
import os
import pathlib
import socket
import struct
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from companion.daemon.app import Daemon

#: The longest request line read (bytes, newline included).
LINE_LIMIT_BYTES = 64 * 1024


class ControlServer:
    """Listeners and connections; a subclass answers each request with ``await self.handle(req)``."""

    def __init__(self, daemon: Daemon) -> None:
        self.d = daemon
        self.servers: list[asyncio.AbstractServer] = []
        self.refused = 0  # connections refused (peer credentials, non-loopback peers)
        self.bad_requests = 0  # connections closed on a bad line
        self._event_t: dict[str, float] = {}  # kind -> monotonic s of its last event (rate limit)
        self._quiet: dict[str, int] = {}  # kind -> events not recorded since (rate limit)

    async def open(self, unix_path: str | None, tcp_port: int | None) -> None:
        """Listen on ``unix_path`` (created 0600, or 0660 in ``socket.group``; parents made) and/or
        ``127.0.0.1:tcp_port`` (config requires ``socket.tcp_allow``)."""
        group = self.d.cfg.socket_group
        if unix_path:
            path = pathlib.Path(unix_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                path.unlink()
            old = os.umask(0o177)
            try:
                self.servers.append(await asyncio.start_unix_server(self._client, path=str(path), limit=LINE_LIMIT_BYTES))
            finally:
                os.umask(old)
            if group is not None:
                try:
                    os.chown(path, -1, group)
                except PermissionError:
                    raise PermissionError(f"socket.group = {group}: cannot give {path} to that group (the daemon's "
                                          "user must be a member of it)") from None
            os.chmod(path, 0o600 if group is None else 0o660)
        if tcp_port is not None:
            self.servers.append(await asyncio.start_server(self._client, "127.0.0.1", tcp_port, limit=LINE_LIMIT_BYTES))

    @property
    def tcp_port(self) -> int | None:
        for s in self.servers:
            for sock in s.sockets:
                if sock.family == socket.AF_INET:
                    return sock.getsockname()[1]
        return None

    def close(self, unix_path: str | None) -> None:
        for s in self.servers:
            s.close()
        if unix_path and os.path.exists(unix_path):
            os.unlink(unix_path)

    def _event(self, kind: str, detail: str) -> None:
        """An event, at most one per kind and second (a flood of bad connections must not flood
        the journal and the recording); how many were left out is said in the next one."""
        now = time.monotonic()
        if now - self._event_t.get(kind, -math.inf) < 1.0:
            self._quiet[kind] = self._quiet.get(kind, 0) + 1
            return
        quiet = self._quiet.pop(kind, 0)
        self._event_t[kind] = now
        self.d.event(kind, detail + (f" (and {quiet} more in the last second)" if quiet else ""))

    def _peer_refusal(self, writer: asyncio.StreamWriter) -> str | None:
        """Why this connection's peer may not use the socket, or None (module docstring)."""
        sock = writer.get_extra_info("socket")
        if sock is None:
            return "control socket: peer unknown"
        if sock.family == socket.AF_UNIX:
            pid, uid, gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                                struct.calcsize("3i")))
            group = self.d.cfg.socket_group
            if uid == os.geteuid() or (group is not None and (gid == group or group in _groups_of(pid))):
                return None
            allowed = f"uid {os.geteuid()}" + (f" or members of socket.group (gid {group})" if group is not None
                                                else " (socket.group not set)")
            return f"control socket: peer uid {uid} gid {gid} (pid {pid}) is not allowed: only {allowed}"
        host = writer.get_extra_info("peername")[0]
        if not ipaddress.ip_address(host).is_loopback:
            return f"control socket: TCP peer {host} is not on loopback"
        return None  # TCP on loopback: no peer credentials (socket.tcp_allow accepted that)

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One connection: requests one per line, each answered, one per event-loop turn; the
        first bad line is answered with an error and ends the connection."""
        try:
            refusal = self._peer_refusal(writer)
            if refusal is not None:
                self.refused += 1
                self._event("control_peer_refused", refusal)
                await self._reply(writer, {"ok": False, "error": refusal})
                return
            while True:
                line = await self._line(reader)
                if line is None:
                    return
                req, bad = _parse(line)
                if bad is not None:
                    self.bad_requests += 1
                    self._event("control_bad_request", f"{bad}; connection closed")
                    await self._reply(writer, {"ok": False, "error": f"bad request: {bad}; connection closed"})
                    return
                try:
                    resp = await self.handle(req)
                except (ValueError, TypeError) as exc:  # a field of the wrong type (e.g. takeoff: "x")
                    resp = {"ok": False, "error": f"bad request: {exc}"}
                if "id" in req:
                    resp["id"] = req["id"]
                await self._reply(writer, resp)
                await asyncio.sleep(0)  # one request per loop turn: the control loop runs between requests
        except (ConnectionError, OSError):
            pass
        finally:
            writer.close()

    @staticmethod
    async def _line(reader: asyncio.StreamReader) -> bytes | None:
        """The next line; None at the end; a line longer than the limit is returned as b"" + a marker."""
        try:
            return await reader.readuntil(b"\n")
        except asyncio.IncompleteReadError as exc:  # the end: a last line without its newline still counts
            return exc.partial if exc.partial.strip() else None
        except asyncio.LimitOverrunError:
            return _TOO_LONG

    @staticmethod
    async def _reply(writer: asyncio.StreamWriter, resp: dict) -> None:
        writer.write((json.dumps(resp, default=float) + "\n").encode())
        await writer.drain()


#: `ControlSocket._line`'s marker for a line over `LINE_LIMIT_BYTES` (never valid JSON itself).
_TOO_LONG = b"\x00too long"


def _parse(line: bytes) -> tuple[dict, str | None]:
    """``(request, None)`` or ``({}, what is wrong)``."""
    if line is _TOO_LONG:
        return {}, f"request line longer than {LINE_LIMIT_BYTES} bytes"
    try:
        req = json.loads(line)
    except RecursionError:
        return {}, "JSON nested too deep"
    except (ValueError, UnicodeDecodeError) as exc:
        return {}, f"not JSON ({exc})"
    if not isinstance(req, dict):
        return {}, f"a request is a JSON object, not {type(req).__name__}"
    return req, None


def _groups_of(pid: int) -> set[int]:
    """The supplementary groups of process ``pid`` (/proc/PID/status), empty if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for row in f:
                if row.startswith("Groups:"):
                    return {int(g) for g in row.split()[1:]}
    except OSError:
        pass
    return set()
