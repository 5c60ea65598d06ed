"""Once PX4 has taken the vehicle (its offboard-loss failsafe, or an AUTO mode), the daemon never takes it
back by itself (fault case link_silence_3s, docs/daemon.md "Failsafes"): PX4's offboard-loss action is a
mode fallback that clears when the offboard signal is fresh again (commander/failsafe/failsafe.cpp,
ClearCondition::WhenConditionClears of framework.h), so a stream that resumes after the link comes back
would put PX4 in OFFBOARD again on its own. The daemon stops streaming before PX4's COM_OF_LOSS_T ends.

Deterministic: the daemon's real step on an injected clock; the vehicle is a real UDP socket sending real
HEARTBEAT frames (pymavlink) into the daemon's link and reading what the daemon sends back."""

from __future__ import annotations

import asyncio
import socket

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.daemon.link import Link
from companion.daemon.modes import SILENCE_SHARE
from companion.daemon.vo_sources import VoPose
from companion.procs import free_udp_port
from companion.trajectory import TakeoffRamp
from tests.daemon.offline import offline_daemon, vehicle

OFFBOARD, POSCTL, AUTO_LAND = 6 << 16, 3 << 16, (4 << 16) | (6 << 24)
STEP_NS = 10_000_000  # 100 Hz


def _fly(phases: list[tuple[float, int | None]]):
    return asyncio.run(_fly_async(phases))  # (the adaptation checkpoint is written from the event loop)


async def _fly_async(phases: list[tuple[float, int | None]]):
    """Engaged in OFFBOARD, then each phase ``(seconds, custom_mode of the vehicle's HEARTBEATs or None:
    the link silent both ways)``. Returns (daemon, events, per phase: (SET_ATTITUDE_TARGET and DO_SET_MODE
    frames the vehicle got, the daemon's mode and px4_has_it at its end, each loop's ``adapt``), the time into the silence at
    which the daemon's mode changed or None)."""
    t = [100_000_000_000]
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    px4 = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    out = []
    try:
        with offline_daemon(t, p_enu_m=(0.0, 0.0, 1.0)) as (d, events):
            d.link.conn.close()
            port = free_udp_port()
            d.link = Link(f"udpin:127.0.0.1:{port}", clock_ns=lambda: t[0],
                          vehicle_address=f"127.0.0.1:{peer.getsockname()[1]}")
            d.link.vehicle = vehicle(t[0], armed=True, in_offboard=True)
            d.mode = "engaged"
            d.ref_source, d.ref_t0_ns = TakeoffRamp(np.array([0.0, 0.0, 1.3]), 0.0, 0.0, 1.0), t[0]  # 0.3 m above
            seq, changed_at, t_quiet, mode0 = 0, None, None, d.mode
            for seconds, custom_mode in phases:
                sent = {"SET_ATTITUDE_TARGET": 0, "DO_SET_MODE": 0}
                if custom_mode is None and t_quiet is None:
                    t_quiet, mode0 = t[0], d.mode  # the silence begins
                elif custom_mode is not None:
                    t_quiet = None
                for _ in range(int(round(seconds * 1e9 / STEP_NS))):
                    t[0] += STEP_NS
                    if custom_mode is not None:  # the vehicle's telemetry reaches the daemon
                        hb = px4.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                  mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
                                                  | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                  custom_mode, mavlink2.MAV_STATE_ACTIVE)
                        peer.sendto(hb.pack(px4), ("127.0.0.1", port))
                        d.link._on_readable()
                    d.on_pose(VoPose(0, t[0] // 1000, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                                     np.zeros(3), np.zeros(3), 0, 100, "udp"))  # the camera keeps streaming
                    d._step(seq, t[0], 0.01)
                    seq += 1
                    if custom_mode is None and changed_at is None and d.mode != mode0:
                        changed_at = (t[0] - t_quiet) * 1e-9
                    while True:  # what reaches the vehicle; while the link is silent, it is dropped
                        try:
                            frames = rx.parse_buffer(peer.recv(65535)) or []
                        except BlockingIOError:
                            break
                        for f in frames if custom_mode is not None else ():
                            if f.get_type() == "SET_ATTITUDE_TARGET":
                                sent["SET_ATTITUDE_TARGET"] += 1
                            elif f.get_type() == "COMMAND_LONG" and f.command == mavlink2.MAV_CMD_DO_SET_MODE:
                                sent["DO_SET_MODE"] += 1
                # the /loop records the step made (the recorder's queue: its writer thread is not running here)
                loops = [rec for topic, _, rec in d.recorder._queue if topic == "/loop"]
                d.recorder._queue.clear()
                out.append((sent, d.mode, d.px4_has_it, [bool(r.control and r.control.adapt) for r in loops]))
            d.link.conn.close()
            return d, events, out, changed_at
    finally:
        peer.close()


def test_link_silent_longer_than_px4s_timeout_leaves_the_vehicle_to_px4():
    # 1 s flying, 3 s silent both ways (PX4 lands after COM_OF_LOSS_T 1 s), then PX4's HEARTBEATs say
    # AUTO.LAND, then OFFBOARD (what PX4 would fly if a setpoint reached it): the daemon sends nothing
    d, events, phases, changed_at = _fly([(1.0, OFFBOARD), (0.2, None), (2.8, None), (1.0, AUTO_LAND), (1.0, OFFBOARD)])
    (flying, _, _, adapt0), (_, _, _, adapt1), (_, mode_s, has_s, adapt2), (land, mode_l, has_l, _), \
        (offb, mode_o, has_o, _) = phases
    assert flying["SET_ATTITUDE_TARGET"] > 90 and all(adapt0[1:])
    assert adapt1.index(False) in (9, 10, 11) and not any(adapt1[11:]) and not any(adapt2), \
        "adaptation paused 0.1 s into the silence (the vehicle may not be getting the commands)"
    assert changed_at == pytest.approx(SILENCE_SHARE * 1.0, abs=0.03), changed_at  # before PX4's 1 s timeout
    assert (mode_s, has_s) == ("taken_over", True) and (mode_l, has_l) == ("taken_over", True)
    assert land == {"SET_ATTITUDE_TARGET": 0, "DO_SET_MODE": 0}, "nothing that would end PX4's failsafe"
    assert offb == {"SET_ATTITUDE_TARGET": 0, "DO_SET_MODE": 0} and (mode_o, has_o) == ("taken_over", True)
    assert events.count("px4_has_vehicle") == 1
    assert d.status()["px4_has_it"] is True and d.failsafe == "none"
    assert not d.flies_our_stream()


def test_a_short_silence_is_flown_through():
    d, events, phases, changed_at = _fly([(1.0, OFFBOARD), (0.5, None), (1.0, OFFBOARD)])
    assert changed_at is None and "px4_has_vehicle" not in events
    sent, mode, has, adapt = phases[-1]
    assert mode == "engaged" and not has and sent["SET_ATTITUDE_TARGET"] > 90
    assert not any(phases[1][3][11:]) and all(adapt), "adaptation paused in the silence, again once the vehicle is heard"


def test_px4_switching_to_land_by_itself_stops_the_stream():
    # the daemon's setpoints lost on the way up only: it sees PX4's failsafe Land in the HEARTBEAT
    d, events, phases, _ = _fly([(1.0, OFFBOARD), (0.5, AUTO_LAND), (1.0, OFFBOARD)])
    (_, mode_l, has_l, _), (offb, mode_o, has_o, _) = phases[1], phases[2]
    assert (mode_l, has_l) == ("taken_over", True) and (mode_o, has_o) == ("taken_over", True)
    assert offb == {"SET_ATTITUDE_TARGET": 0, "DO_SET_MODE": 0}


def test_a_pilot_takeover_keeps_the_bumpless_stream():
    d, events, phases, _ = _fly([(1.0, OFFBOARD), (1.0, POSCTL)])
    sent, mode, has, _ = phases[-1]
    assert mode == "taken_over" and not has and sent["SET_ATTITUDE_TARGET"] > 90 and sent["DO_SET_MODE"] == 0
    assert "px4_has_vehicle" not in events
