"""The daemon's modes, their transitions and its failsafes, each in one table.

Modes (`Mode`, a str-Enum: the strings are what status, records and events carry):

============  ==========================================================================
idle          not controlling
passive       found the vehicle armed at start: never takes over until told
shadow        computes and records, sends nothing
engaging      streams setpoints, requests OFFBOARD, arms for a take-off
engaged       flying
taken_over    the vehicle left the daemon's hands, adaptation frozen, re-engage only on request.
              ``px4_has_it`` False: the pilot left OFFBOARD for a manual mode, bumpless
              setpoints keep streaming. True: PX4 took the vehicle (it switched to an AUTO mode,
              e.g. its offboard-loss Land, or the link was silent longer than PX4's offboard
              timeout): nothing is streamed, since a fresh stream would end PX4's failsafe
              and PX4 would fly OFFBOARD again by itself (see `px4_took_it`)
landing       LAND commanded, nothing streamed
============  ==========================================================================

`TRANSITIONS` maps a mode to what the loop checks in it every period (vehicle state, timers);
the socket commands (companion.daemon.control_socket) make the requested transitions.

`FAILSAFES` lists the failsafes the loop checks before it computes, in order, while PX4 flies
the daemon's stream (`flies_our_stream`); the NaN failsafe (`nan_failsafe`) judges the command
after it is computed. Each one sets the ``failsafe`` field, records one ``failsafe_*`` event per
episode, and acts as configured in ``failsafe:`` (docs/daemon.md).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from enum import Enum
from typing import TYPE_CHECKING, Callable

import numpy as np

from companion.trajectory import TakeoffRamp, UploadedTrajectory

if TYPE_CHECKING:
    from companion.daemon.app import Daemon
    from companion.daemon.estimate import EstimateState

#: How long `engaging` may wait for OFFBOARD and arming after the initial stream.
ENGAGE_TIMEOUT_S = 10.0
#: After an abort that cancelled an engage which had sent ARM: how long a vehicle that reports
#: armed in ``idle`` (the ARM crossed the abort's disarm, or PX4 refused that disarm) is landed.
ABORT_GUARD_S = 5.0


class Mode(str, Enum):
    """A daemon mode; equal to (and formatted, JSON-encoded as) its string."""

    IDLE = "idle"
    PASSIVE = "passive"
    SHADOW = "shadow"
    ENGAGING = "engaging"
    ENGAGED = "engaged"
    TAKEN_OVER = "taken_over"
    LANDING = "landing"

    __str__ = str.__str__
    __format__ = str.__format__


class Failsafe(str, Enum):
    """The daemon's ``failsafe`` field: which failsafe is active."""

    NONE = "none"
    VO_STALE = "vo_stale"
    GEOFENCE = "geofence"
    DEADLINE = "deadline"
    NAN = "nan"

    __str__ = str.__str__
    __format__ = str.__format__


#: Modes in which the daemon streams setpoints (taken_over: only while not ``px4_has_it``).
CONTROLLING = frozenset({Mode.ENGAGING, Mode.ENGAGED, Mode.TAKEN_OVER})

#: PX4's COM_OF_LOSS_T default (s), used until the parameter is read (preflight requires <= 1 s).
COM_OF_LOSS_T_DEFAULT_S = 1.0
#: No MAVLink frame from the vehicle for longer than this share of PX4's COM_OF_LOSS_T while PX4 flies
#: (or may fly) the daemon's stream: the daemon cannot see PX4's mode and assumes its setpoints were lost
#: too, so PX4 has switched (or is about to switch) to its offboard-loss action. The share is below 1 so
#: that the daemon has stopped streaming before PX4's own timeout ends: when the link comes back, no
#: setpoint of the daemon ends PX4's failsafe (commander/failsafe/failsafe.cpp, the mode fallback is
#: added with framework.h's default ClearCondition::WhenConditionClears: a fresh stream clears it and PX4
#: flies OFFBOARD again by itself, its user intended mode never having changed).
SILENCE_SHARE = 0.8
#: No frame from the vehicle for longer than this (s): adaptation pauses (the vehicle may not be getting the
#: commands the controller would learn from; in the CI run of 2026-12-17 ~05:25 UTC on main, after a 3 s
#: silence under PX4's Land the vehicle, back in OFFBOARD on the bumpless stream, climbed to the geofence
#: top: adaptation wound up during the silence is the likely cause, not checked in the records).
ADAPT_SILENCE_S = 0.1


def flies_our_stream(mode: Mode, in_offboard: bool, px4_has_it: bool = False) -> bool:
    """Is PX4 flying the daemon's setpoint stream? Engaging/engaged, or taken over while the pilot
    has switched back to OFFBOARD (then PX4 flies the bumpless stream). While the pilot flies
    (taken over, not in OFFBOARD) PX4's own failsafes apply and the daemon's do not; nor once PX4
    took the vehicle (``px4_has_it``: the daemon streams nothing)."""
    if px4_has_it:
        return False
    return mode in (Mode.ENGAGING, Mode.ENGAGED) or (mode == Mode.TAKEN_OVER and in_offboard)


def silence_limit_s(d: Daemon) -> float:
    """How long the vehicle may be silent while PX4 flies the daemon's stream (`SILENCE_SHARE`), s."""
    return SILENCE_SHARE * float(d.link.params.get("COM_OF_LOSS_T", COM_OF_LOSS_T_DEFAULT_S))


def vehicle_silent_s(d: Daemon) -> float:
    """Seconds since the last MAVLink frame of the vehicle's ids (0 before the first one)."""
    rx_t_s = d.link.vehicle_rx_t_s
    return d.link.now_s() - rx_t_s if math.isfinite(rx_t_s) else 0.0


def px4_took_it(d: Daemon, auto_modes: bool = True) -> str | None:
    """Has PX4 taken the vehicle from the daemon (why), or None? Judged while PX4 flies (or may fly)
    the daemon's stream:

    - the vehicle's link silent longer than `silence_limit_s`: PX4's offboard loss (COM_OF_LOSS_T ->
      COM_OBL_RC_ACT) has fired or will before the daemon could see it;
    - PX4 reports an AUTO mode (Land, Hold, RTL; Descend is AUTO.LAND on the wire): its failsafe (the
      preflight allows only Land or Hold as COM_OBL_RC_ACT) or a ground station's command. A pilot's
      takeover goes to a manual mode (sticks: Position) and is not this. Not while engaging
      (``auto_modes`` False: the vehicle waits in Hold until it switches to OFFBOARD).
    """
    silent_s = vehicle_silent_s(d)
    if silent_s > silence_limit_s(d):
        return (f"no MAVLink from the vehicle for {silent_s:.2f} s (> {SILENCE_SHARE:g} x COM_OF_LOSS_T): PX4's "
                f"offboard-loss failsafe has the vehicle")
    v = d.link.vehicle
    if auto_modes and v.mode.startswith("AUTO."):
        return f"PX4 switched to {v.mode} by itself (a failsafe) or by a ground station"
    return None


def _px4_takes_it(d: Daemon, why: str) -> None:
    """PX4 has the vehicle: taken_over with ``px4_has_it`` (nothing streamed) until disarmed or ``engage``."""
    d.set_mode(Mode.TAKEN_OVER, why)
    d.px4_has_it = True  # (after set_mode, which clears it)
    d.pending_mission, d.takeoff = None, None
    d.event("px4_has_vehicle", f"{why}; streaming stopped (a fresh stream would end PX4's failsafe), "
                               f"adaptation frozen, re-engage only on engage")


# --------------------------------------------------------------------- transitions
def _engaging(d: Daemon, now_ns: int, est: EstimateState) -> None:
    v = d.link.vehicle
    in_mode_s = (now_ns - d.mode_t0_ns) * 1e-9
    since_req_s = (now_ns - d.last_request_ns) * 1e-9
    why = px4_took_it(d, auto_modes=False) if v.armed else None
    if why is not None:
        _px4_takes_it(d, why)
    elif in_mode_s > d.cfg.engage_stream_s + ENGAGE_TIMEOUT_S:
        d.set_mode(Mode.IDLE if not v.armed else Mode.TAKEN_OVER,
                   f"engage failed: vehicle still {v.mode}, {'armed' if v.armed else 'disarmed'} after "
                   f"{in_mode_s:.0f} s (its STATUSTEXT says why)")
    elif not v.in_offboard:
        if in_mode_s >= d.cfg.engage_stream_s and since_req_s > 0.5:
            d.link.request_offboard()  # streaming has run for engage_stream_s, as PX4 requires
            d.last_request_ns = now_ns
    elif not v.armed:
        if since_req_s > 1.0:
            d.link.arm(True)
            d.arm_requested_ns = d.last_request_ns = now_ns
    else:
        if d.takeoff is not None:
            d.ref_source = TakeoffRamp(est.p_enu_m, est.yaw_enu_rad, d.takeoff["altitude_m"], d.takeoff["ramp_s"])
            d.ref_t0_ns = now_ns
        d.set_mode(Mode.ENGAGED, f"vehicle in {v.mode}, armed")


def _engaged(d: Daemon, now_ns: int, est: EstimateState) -> None:
    v = d.link.vehicle
    why = px4_took_it(d)
    if not v.armed:
        d.set_mode(Mode.IDLE, "vehicle disarmed")
    elif why is not None:
        _px4_takes_it(d, why)
    elif not v.in_offboard:
        d.set_mode(Mode.TAKEN_OVER, f"vehicle left OFFBOARD for {v.mode}: bumpless setpoints, adaptation frozen")
    elif d.takeoff is not None:
        if (now_ns - d.ref_t0_ns) * 1e-9 >= d.takeoff["ramp_s"]:
            d.event("takeoff_done", f"at {est.p_enu_m[2]:.2f} m")
            d.takeoff = None
    elif d.pending_mission is not None:
        spec, d.pending_mission = d.pending_mission, None
        d.ref_source, d.ref_t0_ns = UploadedTrajectory(spec, est.p_enu_m), now_ns
        d.event("mission_start", json.dumps(spec))


def _idle(d: Daemon, now_ns: int, est: EstimateState) -> None:
    if now_ns < d.abort_guard_until_ns and d.link.vehicle.armed:
        d.abort_guard_until_ns = 0
        d.command_land(f"the vehicle reports armed {ABORT_GUARD_S:g} s or less after an abort: an ARM crossed it")


def _until_disarmed(d: Daemon, now_ns: int, est: EstimateState) -> None:
    if not d.link.vehicle.armed:
        d.set_mode(Mode.IDLE, "vehicle disarmed")


def _taken_over(d: Daemon, now_ns: int, est: EstimateState) -> None:
    v = d.link.vehicle
    if not v.armed:
        d.set_mode(Mode.IDLE, "vehicle disarmed")
    elif not d.px4_has_it and v.in_offboard:  # the pilot handed back to OFFBOARD: PX4 flies the bumpless stream
        why = px4_took_it(d)
        if why is not None:
            _px4_takes_it(d, why)


def _landing(d: Daemon, now_ns: int, est: EstimateState) -> None:
    v = d.link.vehicle
    if not v.armed:
        d.failsafe = Failsafe.NONE
        d.set_mode(Mode.IDLE, "landed and disarmed")
    elif v.mode == "AUTO.LAND":
        d.land_seen = True
    elif not d.land_seen and (now_ns - d.last_request_ns) * 1e-9 > 1.0:  # once PX4 has landed-moded, a new mode is the pilot's
        d.link.request_land()
        d.last_request_ns = now_ns


#: mode -> what the loop checks in it each period (shadow: nothing; idle: the abort guard).
TRANSITIONS: dict[Mode, Callable[[Daemon, int, EstimateState], None]] = {
    Mode.IDLE: _idle,
    Mode.ENGAGING: _engaging,
    Mode.ENGAGED: _engaged,
    Mode.TAKEN_OVER: _taken_over,
    Mode.PASSIVE: _until_disarmed,
    Mode.LANDING: _landing,
}


def transitions(d: Daemon, now_ns: int, est: EstimateState) -> None:
    """One period's mode transitions (`TRANSITIONS`)."""
    step = TRANSITIONS.get(d.mode)
    if step is not None:
        step(d, now_ns, est)


# --------------------------------------------------------------------- failsafes
def _vo_stale(d: Daemon, est: EstimateState, now_ns: int) -> bool:
    fs = d.cfg.failsafe
    if est.age_s > fs.vo_stale_s:
        if d.vo_stale_since_ns is None:
            d.vo_stale_since_ns = now_ns
            d.failsafe = Failsafe.VO_STALE
            d.event("failsafe_vo_stale", f"VO age {est.age_s:.2f} s > {fs.vo_stale_s} s: holding last estimate "
                                         f"for {fs.vo_grace_s} s")
        if (now_ns - d.vo_stale_since_ns) * 1e-9 > fs.vo_grace_s and fs.vo_action == "land":
            d.command_land(f"VO stale beyond the {fs.vo_grace_s} s grace (age {est.age_s:.2f} s)")
            return True
    elif d.vo_stale_since_ns is not None:
        d.vo_stale_since_ns = None
        d.failsafe = Failsafe.NONE
        d.event("vo_recovered", f"VO age {est.age_s:.3f} s")
    return False


def _geofence(d: Daemon, est: EstimateState, now_ns: int) -> bool:
    fs = d.cfg.failsafe
    if fs.geofence_min_m is None:
        return False
    p = est.p_enu_m
    (x, y, z), (x0, y0, z0), (x1, y1, z1) = p.tolist(), fs.geofence_min_m, fs.geofence_max_m  # floats: per-step cost
    if x < x0 or y < y0 or z < z0 or x > x1 or y > y1 or z > z1:  # (NaN: inside, as before)
        if d.failsafe != Failsafe.GEOFENCE:  # one event per excursion
            d.failsafe = Failsafe.GEOFENCE
            d.event("failsafe_geofence", f"p_enu_m {np.round(p, 2).tolist()} outside "
                                         f"{list(fs.geofence_min_m)}..{list(fs.geofence_max_m)}")
        if fs.geofence_action == "land":
            d.command_land("geofence")
            return True
    elif d.failsafe == Failsafe.GEOFENCE:
        d.failsafe = Failsafe.NONE
        d.event("geofence_inside", f"p_enu_m {np.round(p, 2).tolist()}")
    return False


def deadline_miss_pct(d: Daemon, now_ns: int) -> float:
    """Sample the scheduler's counters (every step, `Daemon._step`) and return the share (%) of the
    control deadlines of the last ``failsafe.deadline_window_s`` that were missed: of the loops run
    and the deadlines skipped (``FixedRateScheduler``: a step that ends after the next deadline skips
    the ones it overran). NaN until the window is covered (a start-up stall is not judged on a part
    of it)."""
    st = d.scheduler.stats
    hist = d.deadline_history
    hist.append((now_ns, st.loops, st.missed_deadlines))
    window_ns = int(d.cfg.failsafe.deadline_window_s * 1e9)
    while len(hist) > 2 and now_ns - hist[1][0] >= window_ns:  # keep one sample at or before the window start
        hist.popleft()
    t0, loops0, missed0 = hist[0]
    if now_ns - t0 < window_ns:
        return float("nan")
    loops, missed = st.loops - loops0, st.missed_deadlines - missed0
    return 100.0 * missed / max(1, loops + missed)


def _deadline(d: Daemon, est: EstimateState, now_ns: int) -> bool:
    fs = d.cfg.failsafe
    pct = d.deadline_miss_pct  # sampled this step (`deadline_miss_pct`)
    if pct > fs.deadline_miss_max_pct:  # (NaN: not yet judged)
        if d.failsafe != Failsafe.DEADLINE:
            d.failsafe = Failsafe.DEADLINE
            st = d.scheduler.stats
            d.event("failsafe_deadline", f"{pct:.0f} % of the control deadlines of the last {fs.deadline_window_s:g} s "
                                         f"missed (> deadline_miss_max_pct {fs.deadline_miss_max_pct:g}); "
                                         f"loops {st.loops}, overruns {st.overruns}, missed {st.missed_deadlines}")
        if fs.deadline_action == "land":
            d.command_land(f"control deadlines missed: {pct:.0f} % over {fs.deadline_window_s:g} s (CPU starvation)")
            return True
    elif d.failsafe == Failsafe.DEADLINE and pct <= fs.deadline_miss_max_pct:
        d.failsafe = Failsafe.NONE
        d.event("deadline_recovered", f"{pct:.0f} % of the deadlines missed over {fs.deadline_window_s:g} s")
    return False


@dataclass(frozen=True)
class FailsafeRule:
    """One failsafe: what triggers it, which ``failsafe:`` key chooses its action, and its check
    (``check(daemon, est, now_ns)`` returns True when nothing may be sent this period)."""

    name: Failsafe
    trigger: str
    action_key: str
    check: Callable[[Daemon, EstimateState, int], bool] | None


#: Every failsafe of the daemon, in the order the loop checks them.
FAILSAFES = (
    FailsafeRule(Failsafe.VO_STALE, "VO older than vo_stale_s: the last estimate is held (levelled) for vo_grace_s",
                 "vo_action", _vo_stale),
    FailsafeRule(Failsafe.GEOFENCE, "the estimate outside geofence_min_m..geofence_max_m", "geofence_action", _geofence),
    FailsafeRule(Failsafe.DEADLINE, "more than deadline_miss_max_pct of the control deadlines of the last "
                 "deadline_window_s missed (CPU starvation: the loop cannot hold its rate)", "deadline_action", _deadline),
    FailsafeRule(Failsafe.NAN, "the controller's command not finite: nothing is sent", "nan_action", None),
)


def failsafes(d: Daemon, est: EstimateState, now_ns: int) -> bool:
    """The pre-compute failsafes of `FAILSAFES`, in order; True when the loop must not send this period
    (a failsafe switched to landing)."""
    return any(rule.check(d, est, now_ns) for rule in FAILSAFES if rule.check is not None)


def nan_failsafe(d: Daemon, finite: bool, controlling: bool, seq: int) -> None:
    """The NaN failsafe, after the command is computed: a non-finite one is never sent (one event
    per episode; LAND if ``failsafe.nan_action`` says so); a finite one ends the episode."""
    if not finite:
        if d.failsafe != Failsafe.NAN:
            d.failsafe = Failsafe.NAN
            d.event("failsafe_nan", f"controller output not finite at seq {seq}: nothing sent")
        if controlling and d.cfg.failsafe.nan_action == "land":
            d.command_land("NaN in the controller")
    elif d.failsafe == Failsafe.NAN and d.mode != Mode.LANDING:
        d.failsafe = Failsafe.NONE
