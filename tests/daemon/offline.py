"""A Daemon stepped by hand on an injected clock, with a real Link on a free loopback port and its
events captured: for failsafe tests that need no vehicle process."""

from __future__ import annotations

import contextlib

import numpy as np

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link, VehicleState
from companion.daemon.vo_sources import VoPose
from tests.daemon.harness import free_udp_port
from tests.daemon.test_loop_config import SITL


def vehicle(t_ns: int, armed: bool, in_offboard: bool) -> VehicleState:
    """A vehicle that sent its HEARTBEAT at ``t_ns``, in OFFBOARD or POSCTL."""
    return VehicleState(heartbeat_t_s=t_ns * 1e-9, armed=armed, custom_mode=(6 if in_offboard else 3) << 16,
                        mode="OFFBOARD" if in_offboard else "POSCTL")


@contextlib.contextmanager
def offline_daemon(t: list[int], p_enu_m=(0.0, 0.0, 0.0)):
    """Yields ``(daemon, events)``; ``t[0]`` is the clock in ns. One VO pose at ``p_enu_m`` is fed."""
    d = Daemon(load_daemon_config(SITL), clock_ns=lambda: t[0])
    d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
    events: list[str] = []
    original = d.event
    d.event = lambda kind, detail="": (events.append(kind), original(kind, detail))
    try:
        d.on_pose(VoPose(0, t[0] // 1000, np.array(p_enu_m, dtype=float), np.array([1.0, 0, 0, 0]), np.zeros(3),
                         np.zeros(3), 0, 100, "udp"))
        yield d, events
    finally:
        d.link.conn.close()
