"""The control socket: JSON lines over a Unix socket (mode 0600) and/or TCP on 127.0.0.1.

One request object per line, one reply per line (``{"ok": true, ...}`` or ``{"ok": false,
"error": "..."}``; an ``id`` in the request is echoed). Commands (docs/daemon.md): ``status``,
``upload`` (a trajectory spec: started at once when engaged, else pending), ``engage`` (checks,
preflight, take-off when on the ground), ``hold``, ``abort`` / ``land``, ``shadow``,
``preflight``. The commands make the daemon's requested mode transitions
(companion.daemon.modes); what the loop does with them is in companion.daemon.app.

Who may talk to it, and what a connection may send (issue 12; docs/daemon.md "Control socket"):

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

import numpy as np

from companion.daemon import modes
from companion.daemon import preflight as pf
from companion.daemon.modes import CONTROLLING, Mode
from companion.daemon.vo_intake import yaw_enu_of_q_ned_frd
from companion.trajectory import UploadedTrajectory

if TYPE_CHECKING:
    from companion.daemon.app import Daemon


#: The longest request line read (bytes, newline included).
LINE_LIMIT_BYTES = 64 * 1024


class ControlSocket:
    """The daemon's command interface; `open` starts the servers, `handle` answers one request."""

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
                os.chown(path, -1, group)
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

    async def engage(self, req: dict) -> dict:
        """The engage sequence: checks, preflight (parameter reads), then ``engaging``.

        It awaits the vehicle (parameter reads, a VO re-base), and a ``land`` / ``abort`` may arrive
        meanwhile on another connection: that request always wins. Each one bumps
        ``Daemon.abort_gen``; the sequence checks it (and the mode) after every await and stops with
        an ``engage_cancelled`` event instead of going on to request OFFBOARD and arm. One engage
        at a time: a second one while the first awaits is refused."""
        d = self.d
        if d.mode in (Mode.ENGAGING, Mode.ENGAGED):
            return {"ok": True, "detail": f"already {d.mode}"}
        if d.mode == Mode.LANDING:
            return {"ok": False, "error": "landing: wait until the vehicle has landed and disarmed"}
        if d.engage_pending is not None:
            return {"ok": False, "error": f"engage already in progress (awaiting {d.engage_pending})"}
        gate = self._engage_gate(req)
        if gate is not None:
            return {"ok": False, "error": gate}
        d.engage_pending = "its checks"
        try:
            return await self._engage(req, d.abort_gen, d.mode)
        finally:
            d.engage_pending = None

    def _engage_gate(self, req: dict) -> str | None:
        """Why ``req`` may not override a failed preflight, or None."""
        if req.get("override_preflight") is True and not self.d.cfg.preflight.client_override:
            return ("override_preflight refused: the daemon's config does not allow clients to override a failed "
                    "preflight (preflight.client_override: false)")
        return None

    def _cancelled(self, gen: int, mode0: Mode, stage: str) -> dict | None:
        """An abort arrived (or the mode changed) while the engage awaited ``stage``: the reply, else None."""
        d = self.d
        if d.abort_gen == gen and d.mode == mode0:
            return None
        why = d.abort_why if d.abort_gen != gen else f"mode changed to {d.mode}"
        if d.abort_gen == gen:  # a land/abort records its own engage_cancelled event
            d.event("engage_cancelled", f"{why} while engage awaited {stage}")
        return {"ok": False, "error": f"engage cancelled: {why} while engage awaited {stage}"}

    async def _engage(self, req: dict, gen: int, mode0: Mode) -> dict:
        d = self.d
        if not d.vehicle_link_ok():
            return {"ok": False, "error": f"no vehicle HEARTBEAT in the last {d.cfg.failsafe.heartbeat_timeout_s:g} s "
                                          "(failsafe.heartbeat_timeout_s)"}
        est = d.estimate.state(d.clock_ns() // 1000)
        if not est.valid or est.age_s > d.cfg.failsafe.vo_stale_s:
            return {"ok": False, "error": f"no fresh VO (age {est.age_s:.2f} s)"}
        if not d.link.vehicle.armed:  # on the ground: take PX4's heading again (LOCAL_FRD sources)
            text = d.vo.realign(d.vo_last_forwarded, yaw_enu_of_q_ned_frd(d.link.vehicle.q_ned_frd))
            if text:
                d.event("vo_yaw_aligned", text)
                resets = d.estimate.resets
                d.engage_pending = "the VO re-base after the yaw alignment"
                for _ in range(20):  # the next pose comes re-based (a VO reset); hold from there
                    await asyncio.sleep(0.05)
                    if (stop := self._cancelled(gen, mode0, d.engage_pending)) is not None:
                        return stop
                    if d.estimate.resets != resets:
                        break
                est = d.estimate.state(d.clock_ns() // 1000)
        d.engage_pending = "its preflight parameter reads"
        checks = await d.run_preflight()
        if (stop := self._cancelled(gen, mode0, d.engage_pending)) is not None:
            return stop
        failed = [c.name for c in checks if not c.ok]
        if failed and not (d.cfg.preflight.override or req.get("override_preflight") is True):
            d.event("engage_refused", "preflight failed: " + ", ".join(failed))
            return {"ok": False, "error": "preflight failed: " + ", ".join(failed), "preflight": pf.as_json(checks)}
        if failed:
            d.event("preflight_overridden", ", ".join(failed))
        if not d.eps_initialised:
            if "MPC_THR_HOVER" not in d.link.params:
                d.engage_pending = "its MPC_THR_HOVER read"
                try:
                    await d.link.read_param("MPC_THR_HOVER")
                except TimeoutError:
                    pass
                if (stop := self._cancelled(gen, mode0, d.engage_pending)) is not None:
                    return stop
            d.init_eps_hat()
        takeoff = req.get("takeoff")
        if not d.link.vehicle.armed:
            takeoff = dict(takeoff or {})
            alt = float(takeoff.get("altitude_m", d.cfg.takeoff_alt_m))
            ramp = float(takeoff.get("ramp_s", 4.0))
            if not (0.3 <= alt <= 20.0 and 0.5 <= ramp <= 60.0):
                return {"ok": False, "error": f"takeoff altitude_m {alt} (allowed 0.3..20) or ramp_s {ramp} (0.5..60)"}
            d.takeoff = {"altitude_m": alt, "ramp_s": ramp}
        else:
            d.takeoff = None
        d.hold_here(est)
        d.arm_requested_ns = None
        d.set_mode(Mode.ENGAGING, "requested" + (" (take-off)" if d.takeoff else " (in the air)"))
        return {"ok": True}

    def upload(self, req: dict) -> dict:
        d = self.d
        spec = req.get("trajectory")
        if not isinstance(spec, dict):
            return {"ok": False, "error": "upload: 'trajectory' must be a trajectory spec object"}
        try:
            src = UploadedTrajectory(spec, d.estimate.state(d.clock_ns() // 1000).p_enu_m)
            r = src.reference(0.0)
            if not np.all(np.isfinite(r.p_enu_m)):
                raise ValueError("reference at t=0 is not finite")
        except Exception as exc:
            return {"ok": False, "error": f"upload: {exc}"}
        if d.mode == Mode.ENGAGED and d.takeoff is None:
            d.ref_source, d.ref_t0_ns = src, d.clock_ns()
            d.event("mission_start", json.dumps(spec))
            return {"ok": True, "started": True}
        d.pending_mission = spec
        d.event("mission_pending", json.dumps(spec))
        return {"ok": True, "started": False}

    def land(self, why: str) -> dict:
        """``land`` / ``abort``: wins over everything engage does (`engage`). Armed: LAND. Disarmed
        while an engage awaits its checks or streams (``engaging``): the engage is cancelled; if
        it has sent ARM, a disarm follows and, for `modes.ABORT_GUARD_S`, a vehicle that still
        reports armed (the ARM crossed the abort) is landed (companion.daemon.modes)."""
        d = self.d
        d.abort_gen += 1
        d.abort_why = why
        cancelled = []
        if d.engage_pending is not None:
            cancelled.append(f"engage cancelled ({why} while it awaited {d.engage_pending})")
        if d.mode == Mode.ENGAGING:
            stage = "after ARM was sent" if d.arm_requested_ns is not None else "before ARM was sent"
            cancelled.append(f"engage cancelled ({why} while engaging, {stage})")
        for text in cancelled:
            d.event("engage_cancelled", text)
        if not d.link.vehicle.armed:
            detail = "vehicle disarmed: nothing to land"
            if d.mode in CONTROLLING:  # an engage (take-off) not armed yet: it must not go on to arm
                d.pending_mission = None
                if d.mode == Mode.ENGAGING and d.arm_requested_ns is not None:
                    d.link.arm(False)  # an ARM in flight (acknowledged, not reported yet) is undone
                    d.abort_guard_until_ns = d.clock_ns() + int(modes.ABORT_GUARD_S * 1e9)
                    detail = "disarm sent (an ARM was in flight)"
                d.set_mode(Mode.IDLE, f"{why} before the vehicle armed")
            if cancelled:
                detail = "; ".join([*cancelled, *([detail] if detail.startswith("disarm") else [])])
            return {"ok": True, "detail": detail}
        d.command_land(why)
        return {"ok": True, **({"detail": "; ".join(cancelled)} if cancelled else {})}

    def status(self) -> dict:
        d = self.d
        est = d.estimate.state(d.clock_ns() // 1000)
        v = d.link.vehicle if d.link else None
        st = d.scheduler.stats
        ref = d._last_ref
        return {
            "mode": d.mode,
            "failsafe": d.failsafe,
            "vehicle_mode": v.mode if v else "UNKNOWN",
            "armed": bool(v and v.armed),
            "in_offboard": bool(v and v.in_offboard),
            "vo_ok": bool(est.valid and est.age_s <= d.cfg.failsafe.vo_stale_s),
            "vo_age_s": est.age_s if math.isfinite(est.age_s) else None,
            "vo_rate_hz": d.vo_rate_hz(),
            "vo_resets": est.resets,
            "vo_rejected": d.vo_rejects,
            "vo_stale_samples": d.vo_stale_samples,
            "vo_clock": d.vo.stats(d.clock_ns() // 1000),
            "step_errors": d.step_errors,
            "vehicle_link_ok": d.vehicle_link_ok(),
            "p_enu_m": est.p_enu_m.tolist(),
            "v_enu_m_s": est.v_enu_m_s.tolist(),
            "yaw_enu_rad": est.yaw_enu_rad,
            "ref_p_enu_m": None if ref is None else ref.p_enu_m.tolist(),
            "error_m": None if ref is None else float(np.linalg.norm(est.p_enu_m - ref.p_enu_m)),
            "eps_hat": d.cascade.snapshot().eps_hat.tolist(),
            "mission": {"active": isinstance(d.ref_source, UploadedTrajectory),
                        "t_s": (d.clock_ns() - d.ref_t0_ns) * 1e-9, "pending": d.pending_mission is not None},
            "takeoff": d.takeoff,
            "loops": st.loops,
            "overruns": st.overruns,
            "missed_deadlines": st.missed_deadlines,
            "record_drops": d.recorder.drops,
            "setpoints_sent": d.link.stats.setpoints_sent if d.link else 0,
            "odometry_sent": d.link.stats.odometry_sent if d.link else 0,
            "link_errors": d.link.stats.handler_errors if d.link else 0,
            "recording": d.recorder.current_path,
        }

    async def handle(self, req: dict) -> dict:
        d = self.d
        cmd = req.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": self.status()}
        if cmd == "engage":
            return await self.engage(req)
        if cmd == "upload":
            return self.upload(req)
        if cmd == "hold":
            if d.mode != Mode.ENGAGED:
                return {"ok": False, "error": f"hold: not engaged (mode {d.mode})"}
            d.hold_here(d.estimate.state(d.clock_ns() // 1000))
            d.event("hold", "requested")
            return {"ok": True}
        if cmd in ("abort", "land"):
            return self.land(f"{cmd} requested")
        if cmd == "shadow":
            on = req.get("on", True) is True
            if d.mode in CONTROLLING or d.mode == Mode.LANDING:
                return {"ok": False, "error": f"shadow: not while {d.mode}"}
            d.set_mode(Mode.SHADOW if on else Mode.IDLE, "requested")
            return {"ok": True}
        if cmd == "preflight":
            return {"ok": True, "preflight": pf.as_json(await d.run_preflight())}
        return {"ok": False, "error": f"unknown cmd {cmd!r}; known: status, upload, engage, hold, abort, land, shadow, preflight"}

    # ------------------------------------------------------------------ connections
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
