"""A VO capture time ahead of the companion's clock must not blind the stale failsafe."""

from __future__ import annotations

import numpy as np

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.vo_sources import VoPose
from tests.daemon.test_loop_config import SITL


def _pose(t_us: int, x: float = 0.0) -> VoPose:
    return VoPose(0, t_us, np.array([x, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), 0, 100, "udp")


def test_future_capture_time_is_rejected_and_staleness_still_seen():
    t = [10_000_000_000]
    d = Daemon(load_daemon_config(SITL), clock_ns=lambda: t[0])
    d.on_pose(_pose(t[0] // 1000))
    d.on_pose(_pose(t[0] // 1000 + 3_600_000_000, 0.01))  # one bad stamp, an hour ahead
    assert d.vo_rejects == 1
    t[0] += 1_000_000_000  # then VO stops for 1 s
    assert d.estimate.state(t[0] // 1000).age_s > d.cfg.failsafe.vo_stale_s
    d.on_pose(_pose(t[0] // 1000, 0.02))  # a true pose afterwards is fused again
    assert d.vo_rejects == 1 and d.estimate.state(t[0] // 1000).age_s == 0.0
