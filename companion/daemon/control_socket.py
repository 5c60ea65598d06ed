"""The control socket: JSON lines over a Unix socket (mode 0600) and/or TCP on 127.0.0.1.

One request object per line, one reply per line (``{"ok": true, ...}`` or ``{"ok": false,
"error": "..."}``; an ``id`` in the request is echoed). Commands (docs/daemon.md): ``status``,
``upload`` (a trajectory spec: started at once when engaged, else pending), ``engage`` (checks,
preflight, take-off when on the ground), ``hold``, ``abort`` / ``land``, ``shadow``,
``preflight``. The commands make the daemon's requested mode transitions
(companion.daemon.modes); what the loop does with them is in companion.daemon.app.

Who may connect and what a connection may send: companion.daemon.control_server.
"""

from __future__ import annotations

import asyncio
import json
import math
from typing import TYPE_CHECKING

import numpy as np

from companion.daemon import modes
from companion.daemon.control_server import LINE_LIMIT_BYTES, ControlServer  # noqa: F401 (re-exported)
from companion.daemon import preflight as pf
from companion.daemon.modes import CONTROLLING, Mode
from companion.daemon.vo_intake import yaw_enu_of_q_ned_frd
from companion.trajectory import UploadedTrajectory
from companion.trajectory_limits import ReferenceCheck, ReferenceLimits

if TYPE_CHECKING:
    from companion.daemon.app import Daemon


#: Reference samples an upload check runs between two yields to the loop (~2 ms of work).
UPLOAD_CHECK_SAMPLES = 200


class ControlSocket(ControlServer):
    """The daemon's command interface; `open` starts the servers (`ControlServer`), `handle` answers one request."""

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

    async def upload(self, req: dict) -> dict:
        """``upload``: a trajectory spec, checked against the geofence (required) and the
        ``upload.*`` limits (companion.trajectory_limits) before it starts (engaged) or is kept
        for after the take-off. The check yields to the loop every few hundred samples; a
        land/abort meanwhile refuses the upload."""
        d = self.d
        spec = req.get("trajectory")
        if not isinstance(spec, dict):
            return {"ok": False, "error": "upload: 'trajectory' must be a trajectory spec object"}
        fs = d.cfg.failsafe
        if fs.geofence_min_m is None:
            return self._upload_refused("no geofence configured (failsafe.geofence: {min_enu_m, max_enu_m}): "
                                        "every uploaded reference is checked against it, so none is flown without one")
        now = d.clock_ns()
        est = d.estimate.state(now // 1000)
        try:
            src = UploadedTrajectory(spec, est.p_enu_m)
            r = src.reference(0.0)
            if not np.all(np.isfinite(r.p_enu_m)):
                raise ValueError("reference at t=0 is not finite")
        except Exception as exc:
            return {"ok": False, "error": f"upload: {exc}"}
        limits = ReferenceLimits(d.cfg.upload_max_speed_m_s, d.cfg.upload_max_accel_m_s2, d.cfg.upload_max_step_m,
                                 fs.geofence_min_m, fs.geofence_max_m, period_s=1.0 / d.cfg.rate_hz)
        check = ReferenceCheck(src.traj, self._reference_now(now, est), limits)
        gen = d.abort_gen
        while not check.done:
            check.run(UPLOAD_CHECK_SAMPLES)
            await asyncio.sleep(0)  # the control loop runs between the chunks
        problems = check.problems()
        if problems:
            return self._upload_refused("; ".join(problems))
        if d.abort_gen != gen:
            return self._upload_refused(f"{d.abort_why} while the upload was checked")
        if d.mode == Mode.ENGAGED and d.takeoff is None:
            d.ref_source, d.ref_t0_ns = src, d.clock_ns()
            d.event("mission_start", json.dumps(spec))
            return {"ok": True, "started": True}
        d.pending_mission = spec
        d.event("mission_pending", json.dumps(spec))
        return {"ok": True, "started": False}

    def _reference_now(self, now_ns: int, est) -> np.ndarray:
        """Where the reference is when an upload would start (its step is measured from there):
        engaged, the reference flown now; taking off, the top of the take-off; on the ground, the
        top of a default take-off (``engage.takeoff_alt_m``); else (in the air) the estimate."""
        d = self.d
        if d.mode == Mode.ENGAGED and d.takeoff is None:
            return d.reference(now_ns, est).p_enu_m
        if d.takeoff is not None and d.mode in (Mode.ENGAGING, Mode.ENGAGED):
            return est.p_enu_m + np.array([0.0, 0.0, d.takeoff["altitude_m"]])
        if not d.link.vehicle.armed:
            return est.p_enu_m + np.array([0.0, 0.0, d.cfg.takeoff_alt_m])
        return est.p_enu_m

    def _upload_refused(self, why: str) -> dict:
        self.d.event("upload_refused", why)
        return {"ok": False, "error": f"upload refused: {why}"}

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
            "px4_has_it": d.px4_has_it,  # taken_over because PX4 took the vehicle (its failsafe): nothing streamed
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
            "engage_pending": d.engage_pending,  # what a pending engage awaits (null: none)
            "loops": st.loops,
            "overruns": st.overruns,
            "missed_deadlines": st.missed_deadlines,
            "deadline_miss_pct": d.deadline_miss_pct if math.isfinite(d.deadline_miss_pct) else None,
            "record_drops": d.recorder.drops,
            "setpoints_sent": d.link.stats.setpoints_sent if d.link else 0,
            "odometry_sent": d.link.stats.odometry_sent if d.link else 0,
            "link_errors": d.link.stats.handler_errors if d.link else 0,
            "link_rx": d.link.rx_stats() if d.link else None,  # pinned vehicle, dropped senders (issue 12)
            "link_rejected": d.link.stats.bad_frames if d.link else 0,  # BAD_DATA: CRC, unsigned, forged, replayed
            "signing": d.link.signing_status() if d.link else None,  # companion.signing counters (None: off)
            # pymavlink's parser of the vehicle link: bytes read, frames it refused (BAD_DATA: CRC, prefix, flags)
            "link_rx_bytes": d.link.conn.mav.total_bytes_received if d.link else 0,
            "link_rx_errors": d.link.conn.mav.total_receive_errors if d.link else 0,
            "recording": d.recorder.current_path,
            "recorder": d.recorder.status(),  # drops, lost, suppressed, errors, failing, deleted (issue 12)
        }

    async def handle(self, req: dict) -> dict:
        d = self.d
        cmd = req.get("cmd")
        if cmd == "status":
            return {"ok": True, "status": self.status()}
        if cmd == "engage":
            return await self.engage(req)
        if cmd == "upload":
            return await self.upload(req)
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
