"""The control socket: JSON lines over a Unix socket (mode 0600) and/or TCP on 127.0.0.1.

One request object per line, one reply per line (``{"ok": true, ...}`` or ``{"ok": false,
"error": "..."}``; an ``id`` in the request is echoed). Commands (docs/daemon.md): ``status``,
``upload`` (a trajectory spec: started at once when engaged, else pending), ``engage`` (checks,
preflight, take-off when on the ground), ``hold``, ``abort`` / ``land``, ``shadow``,
``preflight``. The commands make the daemon's requested mode transitions
(companion.daemon.modes); what the loop does with them is in companion.daemon.app.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import pathlib
import socket
from typing import TYPE_CHECKING

import numpy as np

from companion.daemon import preflight as pf
from companion.daemon.modes import CONTROLLING, Mode
from companion.daemon.vo_intake import yaw_enu_of_q_ned_frd
from companion.trajectory import UploadedTrajectory

if TYPE_CHECKING:
    from companion.daemon.app import Daemon


class ControlSocket:
    """The daemon's command interface; `open` starts the servers, `handle` answers one request."""

    def __init__(self, daemon: Daemon) -> None:
        self.d = daemon
        self.servers: list[asyncio.AbstractServer] = []

    async def open(self, unix_path: str | None, tcp_port: int | None) -> None:
        """Listen on ``unix_path`` (created 0600, parents made) and/or ``127.0.0.1:tcp_port``."""
        if unix_path:
            path = pathlib.Path(unix_path)
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():
                path.unlink()
            old = os.umask(0o177)
            try:
                self.servers.append(await asyncio.start_unix_server(self._client, path=str(path)))
            finally:
                os.umask(old)
            os.chmod(path, 0o600)
        if tcp_port is not None:
            self.servers.append(await asyncio.start_server(self._client, "127.0.0.1", tcp_port))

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
        d = self.d
        if d.mode in (Mode.ENGAGING, Mode.ENGAGED):
            return {"ok": True, "detail": f"already {d.mode}"}
        if d.mode == Mode.LANDING:
            return {"ok": False, "error": "landing: wait until the vehicle has landed and disarmed"}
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
                for _ in range(20):  # the next pose comes re-based (a VO reset); hold from there
                    await asyncio.sleep(0.05)
                    if d.estimate.resets != resets:
                        break
                est = d.estimate.state(d.clock_ns() // 1000)
        checks = await d.run_preflight()
        failed = [c.name for c in checks if not c.ok]
        if failed and not (d.cfg.preflight.override or req.get("override_preflight") is True):
            d.event("engage_refused", "preflight failed: " + ", ".join(failed))
            return {"ok": False, "error": "preflight failed: " + ", ".join(failed), "preflight": pf.as_json(checks)}
        if failed:
            d.event("preflight_overridden", ", ".join(failed))
        if not d.eps_initialised:
            if "MPC_THR_HOVER" not in d.link.params:
                try:
                    await d.link.read_param("MPC_THR_HOVER")
                except TimeoutError:
                    pass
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
        d = self.d
        if not d.link.vehicle.armed:
            if d.mode in CONTROLLING:  # an engage (take-off) not armed yet: it must not go on to arm
                d.pending_mission = None
                d.set_mode(Mode.IDLE, f"{why} before the vehicle armed")
            return {"ok": True, "detail": "vehicle disarmed: nothing to land"}
        d.command_land(why)
        return {"ok": True}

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
            # pymavlink's parser of the vehicle link: bytes read, frames it refused (BAD_DATA: CRC, prefix, flags)
            "link_rx_bytes": d.link.conn.mav.total_bytes_received if d.link else 0,
            "link_rx_errors": d.link.conn.mav.total_receive_errors if d.link else 0,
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

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await _readline(reader, writer):
                try:
                    req = json.loads(line)
                    if not isinstance(req, dict):
                        raise ValueError("a request is a JSON object")
                    resp = await self.handle(req)
                except (ValueError, TypeError, RecursionError) as exc:  # RecursionError: [[[[... nested too deep
                    req, resp = {}, {"ok": False, "error": f"bad request: {exc}"}
                if "id" in req:
                    resp["id"] = req["id"]
                writer.write((json.dumps(resp, default=float) + "\n").encode())
                await writer.drain()
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()


async def _readline(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> bytes:
    """The next line, or b"" (the connection ends) after answering a line longer than the
    reader's limit (64 KiB) with an error: readline's ValueError used to escape with a traceback."""
    try:
        return await reader.readline()
    except ValueError:
        writer.write(b'{"ok": false, "error": "bad request: a line longer than the 64 KiB limit"}\n')
        return b""
