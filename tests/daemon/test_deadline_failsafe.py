"""The deadline-miss failsafe (issue 12): under CPU starvation (a flight climbed to 33 m with 2225
of ~5700 deadlines missed before the geofence landed it) the daemon lands once more than
``failsafe.deadline_miss_max_pct`` of the deadlines of ``failsafe.deadline_window_s`` are missed.

Deterministic: the daemon's real `FixedRateScheduler` and step on an injected clock; starvation is
the scheduler's injected sleep returning late (the process not scheduled), as on a starved machine.
The vehicle is a real UDP socket: the LAND goes out through the real link and pymavlink codec."""

from __future__ import annotations

import asyncio
import socket
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.config import ConfigError
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link
from companion.daemon.modes import FAILSAFES, Failsafe
from companion.daemon.vo_sources import VoPose
from tests.daemon.offline import offline_daemon, vehicle
from tests.daemon.test_loop_config import SITL
from companion.procs import free_udp_port


def _run(starve_ms, loops: int, **failsafe):
    """Fly ``loops`` periods engaged in OFFBOARD; ``starve_ms(k)`` = how late the k-th wake-up is (ms).
    Returns (daemon, events, the loop index at which it switched to landing or None, frames the vehicle got)."""
    t = [100_000_000_000]
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.setblocking(False)
    try:
        with offline_daemon(t, p_enu_m=(0.0, 0.0, 1.0)) as (d, events):
            if failsafe:
                d.cfg = replace(d.cfg, failsafe=replace(d.cfg.failsafe, **failsafe))
            d.link.conn.close()
            d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0],
                          vehicle_address=f"127.0.0.1:{peer.getsockname()[1]}")
            d.link.vehicle = vehicle(t[0], armed=True, in_offboard=True)
            d.mode = "engaged"
            wakes = [0]
            landed_at = [None]
            frames = []
            rx = mavlink2.MAVLink(None)

            def drain() -> None:  # what the vehicle got (read as it comes: its socket buffer is small)
                while True:
                    try:
                        frames.extend(rx.parse_buffer(peer.recv(65535)) or [])
                    except BlockingIOError:
                        return

            async def starved_sleep(s: float) -> None:
                t[0] += int(s * 1e9) + (int(starve_ms(wakes[0]) * 1e6) if s > 0 else 0)
                wakes[0] += 1
                d.link.vehicle = replace(d.link.vehicle, heartbeat_t_s=t[0] * 1e-9)  # the vehicle is alive
                d.on_pose(VoPose(0, t[0] // 1000, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), np.zeros(3),
                                 np.zeros(3), 0, 100, "udp"))  # the camera keeps streaming
                if landed_at[0] is None and d.mode == "landing":
                    landed_at[0] = d.scheduler.stats.loops
                drain()
                await asyncio.sleep(0)

            d.scheduler.sleep = starved_sleep
            asyncio.run(d.scheduler.run(max_loops=loops))
            drain()
            d.link.conn.close()
            return d, events, landed_at[0], frames
    finally:
        peer.close()


def test_starvation_lands_within_the_window():
    # 2 s flown normally (100 Hz), then every wake-up 25 ms late: 1 loop in 3 deadlines runs
    d, events, landed_at, frames = _run(lambda k: 0 if k < 200 else 25, loops=400)
    st = d.scheduler.stats
    assert landed_at is not None, (st, d.mode, d.failsafe)
    assert "failsafe_deadline" in events and d.failsafe == Failsafe.DEADLINE and d.mode == "landing"
    # within the 1 s window from the start of the starvation (1 loop per 30 ms: at most ~34 loops)
    assert 200 < landed_at <= 200 + 34, landed_at
    lands = [m for m in frames if m.get_type() == "COMMAND_LONG" and m.command == mavlink2.MAV_CMD_NAV_LAND]
    assert lands, [m.get_type() for m in frames]
    assert d.status()["deadline_miss_pct"] > 25


def test_a_few_missed_deadlines_do_not_land():
    # every 10th wake-up 15 ms late: ~9 % of the deadlines missed, under the 50 % default
    d, events, landed_at, _ = _run(lambda k: 15 if k % 10 == 9 else 0, loops=400)
    assert d.scheduler.stats.missed_deadlines > 20
    assert landed_at is None and "failsafe_deadline" not in events and d.mode == "engaged"
    assert 5 < d.status()["deadline_miss_pct"] < 25


def test_deadline_action_none_reports_only():
    d, events, landed_at, _ = _run(lambda k: 25, loops=200, deadline_action="none")
    assert "failsafe_deadline" in events and events.count("failsafe_deadline") == 1  # one per episode
    assert landed_at is None and d.mode == "engaged" and d.failsafe == Failsafe.DEADLINE


def test_deadline_failsafe_is_a_table_row_with_validated_keys():
    row = next(r for r in FAILSAFES if r.name == Failsafe.DEADLINE)
    assert row.action_key == "deadline_action" and row.check is not None
    cfg = load_daemon_config(SITL).failsafe
    assert (cfg.deadline_miss_max_pct, cfg.deadline_window_s, cfg.deadline_action) == (50.0, 1.0, "land")
    for key, value, words in [("failsafe.deadline_miss_max_pct", 0, "[1.0, 100.0]"),
                              ("failsafe.deadline_window_s", 60, "[0.1, 10.0]"),
                              ("failsafe.deadline_action", "rtl", "land, none")]:
        with pytest.raises(ConfigError) as exc:
            load_daemon_config(SITL, {key: value})
        assert key in str(exc.value) and words in str(exc.value), str(exc.value)
