"""Stopping the daemon (SIGTERM, systemctl stop) lands a vehicle it flies, never one the pilot flies."""

from __future__ import annotations

import asyncio

import pytest

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import VehicleState
from tests.daemon.test_loop_config import SITL
from tests.daemon.harness import free_udp_port


async def _stop_in(mode: str, custom_mode: int, tmp_path) -> str:
    cfg = load_daemon_config(SITL, {
        "link.url": f"udpin:127.0.0.1:{free_udp_port()}", "vo.udp.port": free_udp_port(),
        "recorder.dir": str(tmp_path), "socket.unix": None, "socket.tcp_port": 0, "socket.tcp_allow": True,
        "checkpoint.path": None})
    d = Daemon(cfg)
    task = asyncio.create_task(d.run())
    while d.link is None or not d.scheduler.stats.loops:
        await asyncio.sleep(0.01)
    d.link.vehicle = VehicleState(heartbeat_t_s=d.link.now_s(), armed=True, custom_mode=custom_mode, mode="x")
    d.mode = mode
    d.stop_event.set()
    await asyncio.wait_for(task, 5.0)
    return d.mode


@pytest.mark.parametrize("mode, custom_mode, after", [
    ("taken_over", 3 << 16, "taken_over"),  # the pilot flies POSCTL: no LAND
    ("taken_over", 6 << 16, "landing"),  # the pilot switched back to OFFBOARD: the daemon's stream flies it
    ("engaged", 6 << 16, "landing"),
])
def test_stop_lands_only_what_the_daemon_flies(mode, custom_mode, after, tmp_path):
    assert asyncio.run(_stop_in(mode, custom_mode, tmp_path)) == after
