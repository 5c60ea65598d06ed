"""The acceleration feedback (position.accel_feedback, on in configs/vehicle.yaml) differentiates the
velocity the daemon feeds the controller. A velocity that jumps without the vehicle accelerating
(a VO reset re-basing the estimate, the VO hold's zero velocity, the loop resuming) must restart its
filter (companion.daemon.loop.VelocityContinuity), not reach the vehicle as an acceleration spike.

Offline daemon (shadow mode, stepped by hand on an injected clock, real Link on loopback): VO poses
at rest, then one pose whose velocity is 1 m/s. With a new reset_counter (a VO reset) the filter
restarts and the command carries no acceleration; with the same counter (a real motion) it does,
so the test can fail.
"""

from __future__ import annotations

import asyncio

import numpy as np

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link, VehicleState
from companion.daemon.loop import VelocityContinuity
from companion.daemon.vo_sources import VoPose
from tests.daemon.harness import free_udp_port
from tests.daemon.test_loop_config import SITL


def _fly(jump_reset_counter: int) -> Daemon:
    async def run() -> Daemon:
        t = [10_000_000_000]
        d = Daemon(load_daemon_config(SITL, {"mode.kind": "shadow"}), clock_ns=lambda: t[0])
        d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
        try:
            assert d.cascade.accel is not None, "configs/vehicle.yaml turns the acceleration feedback on"
            d.link.vehicle = VehicleState(heartbeat_t_s=0.0, armed=True, custom_mode=3 << 16, mode="POSCTL")
            for seq in range(40):
                t[0] += 10_000_000
                moving = seq == 39
                d.on_pose(VoPose(seq, t[0] // 1000, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0, 0, 0]),
                                 np.array([1.0, 0.0, 0.0]) if moving else np.zeros(3), np.zeros(3),
                                 jump_reset_counter if moving else 0, 100, "udp"))
                d._step(seq, t[0], 0.01)
        finally:
            d.link.conn.close()
        return d

    return asyncio.run(run())


def test_a_vo_reset_does_not_become_an_acceleration_spike():
    d = _fly(jump_reset_counter=1)
    assert d.estimate.resets == 1 and d.mode == "shadow"
    np.testing.assert_array_equal(d.cascade.accel.a_enu_m_s2, np.zeros(3))


def test_the_same_velocity_step_without_a_reset_is_fed_back():
    d = _fly(jump_reset_counter=0)
    assert d.estimate.resets == 0
    assert d.cascade.accel.a_enu_m_s2[0] > 10.0  # 1 m/s in one 10 ms step through the 5 Hz filter: ~24 m/s^2


def test_velocity_continuity_rules():
    c = VelocityContinuity()
    assert not c.check(0, 0, False)  # the first control step
    assert c.check(1, 0, False)
    assert not c.check(3, 0, False)  # a loop without control in between
    assert c.check(4, 0, False)
    assert not c.check(5, 1, False)  # an estimator reset
    assert not c.check(6, 1, True)  # VO hold entered
    assert c.check(7, 1, True)
    assert not c.check(8, 1, False)  # VO hold left
    assert c.check(9, 1, False)
