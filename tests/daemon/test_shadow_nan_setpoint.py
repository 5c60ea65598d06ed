"""Shadow mode follows PX4's position setpoint; PX4's NaN position (sticks moving, velocity
control) must not become a NaN reference, a false ``failsafe_nan``."""

from __future__ import annotations

import asyncio
import math

import numpy as np

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link, VehicleState
from companion.daemon.vo_sources import VoPose
from tests.daemon.test_loop_config import SITL
from tests.daemon.harness import free_udp_port


def _shadow(sp_enu_m) -> Daemon:
    async def run() -> Daemon:
        t = [10_000_000_000]
        d = Daemon(load_daemon_config(SITL, {"mode.kind": "shadow"}), clock_ns=lambda: t[0])
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
        try:
            d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=True, custom_mode=3 << 16, mode="POSCTL")
            for seq in range(50):
                t[0] += 10_000_000
                d.on_pose(VoPose(seq, t[0] // 1000, np.array([0, 0, 1.0]), np.array([1.0, 0, 0, 0]), np.zeros(3),
                                 np.zeros(3), 0, 100, "udp"))
                d.px4_setpoint = (t[0], np.array(sp_enu_m, float))
                d._step(seq, t[0], 0.01)
        finally:
            d.link.conn.close()
        return d

    return asyncio.run(run())


def test_shadow_follows_px4s_position_setpoint():
    d = _shadow([1.0, 2.0, 1.5])
    assert d.mode == "shadow" and d.failsafe == "none"
    np.testing.assert_allclose(d._last_ref.p_enu_m, [1.0, 2.0, 1.5])


def test_shadow_ignores_a_nan_px4_setpoint():
    d = _shadow([math.nan, math.nan, 1.0])
    assert d.mode == "shadow" and d.failsafe == "none"
    np.testing.assert_allclose(d._last_ref.p_enu_m, [0.0, 0.0, 1.0])  # held where the vehicle is
