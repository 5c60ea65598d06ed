"""Long runs (only with --soak): TIMESYNC converging as PX4's filter does (500 samples at 10 Hz)."""

from __future__ import annotations

import pytest

from tests.sitl.pymav import Client

pytestmark = [pytest.mark.e2e, pytest.mark.soak]


def test_timesync_converges_after_about_50_s_and_stamps_odometry(start_mock):
    # a camera on the companion's clock (one-way mapping of a camera's own clock would hide its 5 ms latency)
    mp = start_mock("--vision", "--camera-clock", "monotonic")
    c = Client(mp.api_remote, camera_port=mp.camera_port, camera_clock="monotonic")  # answers TIMESYNC with its monotonic clock
    try:
        assert c.wait("HEARTBEAT", 10) is not None
        c.pump(40.0)
        st = mp.control("status")
        assert not st["timesync_converged"]  # < 500 answered requests
        assert abs(st["estimate"]["ev_sample_age_s"]) < 0.005  # stamped on arrival (the update's time)
        assert c.pump(25.0, lambda: mp.control("status")["timesync_converged"])
        c.pump(3.0)
        st = mp.control("status")
        # stamps now come from the camera's capture time (latency 5 ms + 5 ms ticks + forwarding)
        assert 0.004 < st["estimate"]["ev_sample_age_s"] < 0.05, st["estimate"]
        assert st["estimate"]["ev_fusing"] and st["estimate"]["xy_valid"]
        assert max(abs(a - b) for a, b in zip(st["estimate"]["p_enu_m"][:2], [0.0, 0.0])) < 0.05
    finally:
        c.close()
        mp.stop()
