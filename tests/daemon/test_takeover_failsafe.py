"""Taken over, then the pilot switches back to OFFBOARD: PX4 flies the daemon's stream, so the
VO-stale failsafe must apply (a frozen estimate with a frozen velocity would hold a tilt)."""

from __future__ import annotations

import asyncio

import numpy as np

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link, VehicleState
from companion.daemon.vo_sources import VoPose
from tests.daemon.harness import free_udp_port
from tests.daemon.test_loop_config import SITL


async def _fly(in_offboard: bool) -> Daemon:
    t = [10_000_000_000]
    d = Daemon(load_daemon_config(SITL), clock_ns=lambda: t[0])
    d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
    try:
        d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=True, custom_mode=(6 if in_offboard else 3) << 16,
                                      mode="OFFBOARD" if in_offboard else "POSCTL")
        d.on_pose(VoPose(0, t[0] // 1000, np.array([0, 0, 1.0]), np.array([1.0, 0, 0, 0]), np.array([1.0, 0, 0]),
                         np.zeros(3), 0, 100, "udp"))
        d.mode = "taken_over"
        for seq in range(200):  # 2 s at 100 Hz, no VO after the first pose
            t[0] += 10_000_000
            d._step(seq, t[0], 0.01)
    finally:
        d.link.conn.close()
    return d


def test_vo_stale_lands_when_the_pilot_returns_to_offboard_while_taken_over():
    d = asyncio.run(_fly(in_offboard=True))
    assert d.failsafe == "vo_stale" and d.mode == "landing"


def test_taken_over_in_position_mode_is_left_to_the_pilot():
    d = asyncio.run(_fly(in_offboard=False))
    assert d.mode == "taken_over" and d.failsafe == "none"


def _land_requests(modes: list[tuple[int, str]]) -> list[int]:
    """LAND commanded while engaged, then the vehicle reports each (custom_mode, name) for 3 s:
    the number of LAND re-requests (command messages) in each phase."""

    async def run() -> list[int]:
        t = [10_000_000_000]
        d = Daemon(load_daemon_config(SITL), clock_ns=lambda: t[0])
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
        try:
            d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=True, custom_mode=6 << 16, mode="OFFBOARD")
            d.mode = "engaged"
            d.command_land("geofence")
            out, seq = [], 0
            for custom_mode, name in modes:
                d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=True, custom_mode=custom_mode, mode=name)
                n0 = d.link.stats.tx_msgs
                for _ in range(300):
                    t[0] += 10_000_000
                    d._step(seq, t[0], 0.01)
                    seq += 1
                out.append(d.link.stats.tx_msgs - n0)
            assert d.mode == "landing"
            return out
        finally:
            d.link.conn.close()

    return asyncio.run(run())


def test_land_is_re_requested_until_px4_lands_but_a_pilot_taking_over_the_landing_is_not_fought():
    offboard, land, posctl = (6 << 16, "OFFBOARD"), ((4 << 16) | (6 << 24), "AUTO.LAND"), (3 << 16, "POSCTL")
    assert _land_requests([offboard])[0] >= 2  # a lost NAV_LAND is sent again
    assert _land_requests([land, posctl]) == [0, 0]  # the pilot switched away from AUTO.LAND: respected


def test_abort_while_engaging_a_take_off_stops_before_arming():
    async def run() -> tuple[Daemon, int]:
        t = [10_000_000_000]
        d = Daemon(load_daemon_config(SITL), clock_ns=lambda: t[0])
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
        try:
            d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=False, custom_mode=3 << 16, mode="POSCTL")
            pose = lambda: VoPose(0, t[0] // 1000, np.array([0, 0, 0.1]), np.array([1.0, 0, 0, 0]), np.zeros(3),
                                  np.zeros(3), 0, 100, "udp")
            d.on_pose(pose())
            d.takeoff = {"altitude_m": 1.0, "ramp_s": 4.0}  # what cmd_engage sets for a disarmed vehicle
            d.hold_here(d.estimate.state(t[0] // 1000))
            d.set_mode("engaging", "requested (take-off)")
            assert (await d.handle_request({"cmd": "abort"}))["ok"]
            st = d.link.stats
            n0 = st.tx_msgs - st.odometry_sent
            for seq in range(300):  # 3 s: longer than engage.stream_s, when OFFBOARD would be requested
                t[0] += 10_000_000
                d.on_pose(pose())
                d._step(seq, t[0], 0.01)
            return d, st.tx_msgs - st.odometry_sent - n0  # all but the forwarded VO
        finally:
            d.link.conn.close()

    d, sent = asyncio.run(run())
    assert d.mode == "idle" and sent == 0  # no setpoint, no OFFBOARD request, no arming
