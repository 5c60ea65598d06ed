"""Soak in simulated time: sitl_mock's VIO camera code (its drifting, jittered clock 3 h off, its
LOCAL_FRD ODOMETRY) feeding the daemon's intake through the real pymavlink codec, on one simulated
clock, for 10 minutes (``--soak``; 60 s in the normal suite), with transport jitter, drops and a
VIO reboot halfway. The daemon runs on the wall clock, so sitl_mock's ``--speed`` cannot speed up
a daemon flight; here the daemon's clock is injected and simulated time runs as fast as the CPU.
Checked every simulated second: VO fresh, no stale sample; mapped capture times against the
truth; the drift estimate at the end."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion.frames import quat_from_euler
from sitl_mock.camera import CameraFaults, VioCamera, odometry_fields
from sitl_mock.config import CameraConfig
from tests.daemon.test_vo_intake import _mavlink_daemon


def _soak(seconds: float, reboot_at_s: float):
    cfg = CameraConfig(rate_hz=50.0, latency_s=0.0, clock_offset_s=10800.0, clock_drift_ppm=100.0,
                       clock_jitter_us=100.0, frame_yaw_deg=30.0)
    cam = VioCamera(cfg, CameraFaults(), np.random.default_rng(1))
    rng = np.random.default_rng(2)
    tx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=197)
    rx = mavlink2.MAVLink(None)
    t = [3_000_000_000_000]  # our CLOCK_MONOTONIC: 3000 s
    mono0_us = t[0] // 1000
    errors_ms, checks, stale_seen, rebooted = [], 0, 0, False
    with _mavlink_daemon(t) as (d, events):
        q_px4 = quat_from_euler(0.0, 0.0, 0.0)
        n = int(seconds * cfg.rate_hz)
        for i in range(n):
            t_s = i / cfg.rate_hz
            mono_cap_us = mono0_us + int(t_s * 1e6)
            if not rebooted and t_s >= reboot_at_s:
                rebooted = True
                cam.reboot(t_s, mono_cap_us, np.array([math.cos(t_s / 5), math.sin(t_s / 5), 1.0]), np.zeros(3),
                           quat_from_euler(0, 0, t_s / 5 + math.pi / 2), np.zeros(3))
            p = np.array([math.cos(t_s / 5), math.sin(t_s / 5), 1.0])  # a slow circle, r 1 m
            v = np.array([-math.sin(t_s / 5), math.cos(t_s / 5), 0.0]) / 5
            q = quat_from_euler(0.0, 0.0, t_s / 5 + math.pi / 2)
            cam.capture(t_s, mono_cap_us, p, v, q, np.array([0.0, 0.0, 0.2]))
            for s in cam.poll(t_s):
                if rng.random() < 0.02:  # 2 % lost on the way
                    continue
                arrival_us = mono_cap_us + 2000 + int(rng.exponential(1000))  # 2 ms floor + jitter
                t[0] = arrival_us * 1000
                # PX4's attitude (what yaw alignment reads), fresh
                d.link.vehicle = replace(d.link.vehicle, q_ned_frd=tuple(q_px4), attitude_t_s=t[0] * 1e-9)
                (msg,) = rx.parse_buffer(tx.odometry_encode(**odometry_fields(s)).pack(tx))
                before = d.vo_last_forwarded
                d.on_message(msg)
                if d.vo_last_forwarded is not before and d.vo.clock.converged:
                    errors_ms.append((d.vo_last_forwarded.capture_time_us - mono_cap_us) * 1e-3)
            if i % int(cfg.rate_hz) == 0 and t_s > 5.0:  # every simulated second
                checks += 1
                st = d.status()
                assert st["vo_ok"], (t_s, st)
                stale_seen = st["vo_stale_samples"]
        st = d.status()
        return st, np.array(errors_ms), checks, stale_seen, events


def _check(seconds):
    st, err_ms, checks, stale, events = _soak(seconds, reboot_at_s=seconds / 3)
    c = st["vo_clock"]
    print(f"soak {seconds:.0f} s simulated: {checks} checks, mapped-capture error ms: min {err_ms.min():.3f} "
          f"p50 {np.median(err_ms):.3f} max {err_ms.max():.3f}; clock {c}")
    assert checks >= seconds - 6 and stale == 0
    assert c["reacquisitions"] == 1 and events.count("vo_clock") == 1
    assert err_ms.min() > -0.5 and err_ms.max() < 6.0  # late by the 2 ms floor (one way), never early beyond jitter
    assert abs(c["drift_ppm"] - 100.0) < 10.0, c
    assert st["vo_resets"] == 1  # the reboot's new VIO world re-based the estimate


def test_vo_clock_one_minute_simulated():
    _check(60.0)


@pytest.mark.soak
def test_vo_clock_soak_ten_minutes_simulated():
    _check(600.0)
