"""Trust at the VO edge (issue 12): the camera sender is pinned, a capture time ahead of the arrival is
rejected, a reset is accepted only with a bounded jump, velocity and rate, and the counters of
foreign senders are bounded. Real UDP sockets into the daemon's real VO wiring
(`Daemon.start(serve=False)`), the real datagram codec and the real pymavlink codec."""

from __future__ import annotations

import asyncio
import socket
import time
from dataclasses import replace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from companion import vo
from companion.config import ConfigError
from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.vo_sources import GateLimits, VoPose
from companion.procs import free_udp_port
from tests.daemon.offline import offline_daemon
from tests.daemon.test_loop_config import SITL
from tests.daemon.test_vo_intake import _odo, _vo_daemon, _wire

HOUR_US = 3_600_000_000


def _datagram(seq: int, stamp_us: int, x_vio_m: float = 0.0, v=(0.0, 0.0, 0.0), reset: int = 0) -> bytes:
    return vo.encode(vo.VoSample(seq=seq, capture_time_us=int(stamp_us), p_vio_m=np.array([x_vio_m, 0.0, 1.0]),
                                 q_vio_cam=np.array([1.0, 0, 0, 0]), v_vio_m_s=np.array(v, float),
                                 omega_cam_rad_s=np.zeros(3), reset_counter=reset))


def _accepted(d) -> int:
    return d.estimate.updates if hasattr(d.estimate, "updates") else len(d.vo_times)


def _sender_rejected(d) -> int:
    pin = getattr(d.vo, "pin", None)  # (absent before the pin existed: then nothing is rejected by address)
    return pin.rejected_total if pin is not None else 0


async def _until(cond) -> None:
    """Wait (no time bound: the suite's own timeout applies) until ``cond()`` holds."""
    while not cond():
        await asyncio.sleep(0.002)


def _events(d) -> list[tuple[str, str]]:
    got: list[tuple[str, str]] = []
    original = d.event
    d.event = lambda kind, detail="": (got.append((kind, detail)), original(kind, detail))
    return got


def _vo_udp_daemon(**overrides) -> Daemon:
    """A daemon on the SITL config with its link and camera on free loopback ports."""
    vo_port = free_udp_port()
    cfg = load_daemon_config(SITL, {"link.url": f"udpin:127.0.0.1:{free_udp_port()}", "vo.udp.port": vo_port,
                                    **overrides})
    return Daemon(cfg)


async def _camera_and_spoofer(sender: str | None):
    """The issue's repro: the camera (its own clock, 3 h off) and a second local sender stamping 190 ms
    ahead and moving 5 cm a sample, 200 datagrams each, interleaved. Returns the daemon and events."""
    cam = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cam.bind(("127.0.0.1", 0))
    spoof.bind(("127.0.0.1", 0))
    overrides = {"vo.udp.sender": f"127.0.0.1:{cam.getsockname()[1]}"} if sender == "camera" else {}
    d = _vo_udp_daemon(**overrides)
    events = _events(d)
    await d.start(serve=False)
    try:
        dst = ("127.0.0.1", d.cfg.vo.udp_port)
        offset_us = -3 * HOUR_US + 7_000_000_000
        if sender == "camera":  # the configured camera need not be first: the spoofer speaks first
            spoof.sendto(_datagram(0, time.monotonic_ns() // 1000 + offset_us + 190_000, 0.0), dst)
        for i in range(200):
            now_cam_us = time.monotonic_ns() // 1000 + offset_us
            cam.sendto(_datagram(i, now_cam_us), dst)
            await _until(lambda: _accepted(d) + d.vo_rejects + _sender_rejected(d) >= 2 * i + 1 + (sender == "camera"))
            spoof.sendto(_datagram(i, now_cam_us + 190_000, 0.05 * (i + 1)), dst)
            await _until(lambda: _accepted(d) + d.vo_rejects + _sender_rejected(d) >= 2 * i + 2 + (sender == "camera"))
        return d, events
    finally:
        await d.close_io()
        cam.close()
        spoof.close()


def test_second_udp_sender_is_pinned_out_first_sender_default():
    d, events = asyncio.run(_camera_and_spoofer(sender=None))
    assert _accepted(d) == 200 and d.vo_rejects == 0, (_accepted(d), d.vo_rejects)  # every camera sample
    assert d.vo.pin.rejected_total == 200  # every spoofed one, before it was decoded
    np.testing.assert_allclose(d.estimate.last_pose.p_enu_m[:2], [0.0, 0.0], atol=1e-9)  # the camera's, not 10 m away
    st = d.status()["vo_clock"]["udp_sender"]
    assert st["pinned"].startswith("127.0.0.1:") and st["rejected_total"] == 200 and len(st["rejected"]) == 1
    kinds = [k for k, _ in events]
    assert kinds.count("vo_sender") == 1  # pinned to the first sender
    assert 1 <= kinds.count("vo_foreign_sender") < 10  # counted, events rate-limited (one per 5 s)
    assert d.link.stats.odometry_sent > 0 and d.vo_last_forwarded.p_enu_m[1] == pytest.approx(0.0)


def test_configured_sender_wins_over_one_that_speaks_first():
    d, events = asyncio.run(_camera_and_spoofer(sender="camera"))
    assert _accepted(d) == 200 and d.vo.pin.rejected_total == 201
    assert d.status()["vo_clock"]["udp_sender"]["configured"] is True
    assert "vo_sender" not in [k for k, _ in events]


def test_first_seen_pin_moves_only_after_silence_on_the_ground():
    from companion.daemon.vo_intake import SenderPin

    pin = SenderPin(None, repin_after_s=2.0)
    a, b = ("127.0.0.1", 5000), ("127.0.0.1", 5001)
    assert pin.check(a, 0)[0] and not pin.check(b, 1_000_000, may_repin=True)[0]  # a spoke 1 s ago
    assert not pin.check(b, 3_500_000, may_repin=False)[0]  # silent 3.5 s, but flying: never moves
    ok, text = pin.check(b, 3_600_000, may_repin=True)  # on the ground, a silent 3.6 s: a restarted driver
    assert ok and "re-pinned" in text and pin.repins == 1
    assert not pin.check(a, 3_700_000, may_repin=True)[0]  # the old port is now the stranger
    fixed = SenderPin("127.0.0.1:5000")
    assert not fixed.check(b, 10**9, may_repin=True)[0]  # a configured sender never moves


def test_foreign_sender_counters_are_bounded():
    from companion.daemon.vo_intake import MAX_COUNTED_SENDERS, SenderPin

    pin = SenderPin(None)
    pin.check(("127.0.0.1", 1), 0)
    for port in range(2, 5002):
        pin.check(("127.0.0.1", port), port)
    assert pin.rejected_total == 5000 and len(pin.rejected) <= MAX_COUNTED_SENDERS + 1
    assert pin.rejected["other"] == 5000 - MAX_COUNTED_SENDERS


def test_foreign_odometry_counters_and_events_are_bounded():
    t = [1_000_000_000_000]
    with _vo_daemon(t, source="mavlink") as (d, events):
        for sysid in range(2, 202):  # 200 strangers, ODOMETRY as compid 197
            t[0] += 1_000_000
            d.on_message(_wire(_odo(t[0] // 1000, x=9.0), src=(sysid, 197)))
        c = d.status()["vo_clock"]
        assert sum(c["foreign_odometry"].values()) == 200 and len(c["foreign_odometry"]) <= 17
        assert events.count("vo_foreign") <= 17  # one per named sender, then one per 5 s
        assert d.estimate.last_pose is None or d.estimate.last_pose.p_enu_m[1] != 9.0


# ------------------------------------------------------------------ capture time ahead of the arrival
def _pose(t_us: int, x: float = 0.0, reset: int = 0, v=(0.0, 0.0, 0.0)) -> VoPose:
    return VoPose(0, t_us, np.array([x, 0.0, 1.0]), np.array([1.0, 0, 0, 0]), np.array(v, float), np.zeros(3), reset,
                  100, "udp")


def test_capture_time_190_ms_ahead_is_rejected_on_our_clock():
    t = [10_000_000_000]
    d = Daemon(load_daemon_config(SITL), clock_ns=lambda: t[0])
    d.on_pose(_pose(t[0] // 1000))
    t[0] += 10_000_000
    d.on_pose(_pose(t[0] // 1000 + 190_000, 0.05))  # the repro's 190 ms
    assert d.vo_rejects == 1 and d.estimate.last_pose.p_enu_m[0] == 0.0
    t[0] += 10_000_000
    d.on_pose(_pose(t[0] // 1000 + 2_000, 0.0))  # 2 ms: inside vo.gate.max_future_s (5 ms)
    assert d.vo_rejects == 1


def test_a_stamp_ahead_of_a_converged_sender_clock_is_rejected_not_clamped():
    """Camera on its own clock (vo.udp.clock: sender): a datagram stamped 190 ms ahead of the mapping
    used to be mapped to its arrival (age 0) and accepted."""
    t = [2_000_000_000_000]
    with _vo_daemon(t, sysid=1, udp_clock="sender") as (d, events):
        from companion.daemon.vo_sources import CameraMount, pose_from_datagram

        t0 = t[0]
        for i in range(200 * 4):  # 4 s at 200 Hz, 3 ms transport
            t[0] = t0 + i * 5_000_000 + 3_000_000
            d.on_datagram(pose_from_datagram(vo.decode(_datagram(i, i * 5_000 + 42)), CameraMount.identity()))
        assert d.status()["vo_clock"]["converged"] and d.vo_rejects == 0
        t[0] += 5_000_000
        stamp = (t[0] - t0 - 3_000_000) // 1000 + 42
        d.on_datagram(pose_from_datagram(vo.decode(_datagram(800, stamp + 190_000, 0.05)), CameraMount.identity()))
        assert d.vo_rejects == 1 and d.vo_future_samples == 1
        t[0] += 5_000_000
        d.on_datagram(pose_from_datagram(vo.decode(_datagram(801, stamp + 5_000)), CameraMount.identity()))
        assert d.vo_rejects == 1  # the true stream goes on


# ------------------------------------------------------------------ resets
def test_reset_far_away_is_rejected_and_never_forwarded():
    t = [10_000_000_000]
    with offline_daemon(t, p_enu_m=(0.0, 0.0, 1.0)) as (d, events):
        forwarded = d.vo_last_forwarded
        t[0] += 10_000_000
        d.on_pose(_pose(t[0] // 1000, x=500.0, reset=1))  # the repro: a new reset_counter 500 m away
        assert d.vo_rejects == 1 and d.vo_last_forwarded is forwarded and "vo_reset_rejected" in events
        assert d.estimate.state(t[0] // 1000).resets == 0
        t[0] += 10_000_000
        d.on_pose(_pose(t[0] // 1000, x=0.01))  # the true world goes on
        assert d.vo_rejects == 1


def test_reset_velocity_and_rate_are_bounded():
    t = [10_000_000_000]
    with offline_daemon(t, p_enu_m=(0.0, 0.0, 1.0)) as (d, events):
        t[0] += 10_000_000
        d.on_pose(_pose(t[0] // 1000, x=2.0, reset=1, v=(40.0, 0.0, 0.0)))  # near, but at 40 m/s
        assert d.vo_rejects == 1
        t[0] += 10_000_000
        d.on_pose(_pose(t[0] // 1000, x=2.0, reset=1))  # a plausible relocalisation
        assert d.vo_rejects == 1 and d.estimate.state(t[0] // 1000).resets == 1
        t[0] += 100_000_000
        d.on_pose(_pose(t[0] // 1000, x=0.0, reset=2))  # another one 0.1 s later: too soon
        assert d.vo_rejects == 2 and d.estimate.state(t[0] // 1000).resets == 1
        t[0] += 1_000_000_000
        d.on_pose(_pose(t[0] // 1000, x=0.0, reset=2))  # the same new world after reset_min_interval_s
        assert d.vo_rejects == 2 and d.estimate.state(t[0] // 1000).resets == 2


def test_reset_over_mavlink_odometry_is_bounded_too():
    t = [1_000_000_000_000]
    with _vo_daemon(t, source="mavlink") as (d, events):
        for i in range(5):
            t[0] += 33_000_000
            d.on_message(_wire(_odo(t[0] // 1000, x=0.0)))
        rej = d.vo_rejects
        t[0] += 33_000_000
        d.on_message(_wire(_odo(t[0] // 1000, x=500.0, reset=1)))  # ODOMETRY from the VIO's own ids
        assert d.vo_rejects == rej + 1 and d.estimate.state(t[0] // 1000).resets == 0


# ------------------------------------------------------------------ config
@pytest.mark.parametrize("key, value, words", [
    ("vo.gate.reset_max_jump_m", 0.0, "[0.1, 1000]"),
    ("vo.gate.reset_min_interval_s", -1, "[0.0, 60.0]"),
    ("vo.gate.max_future_s", 0.5, "[0.0, 0.1]"),
    ("vo.gate.jump_dt_max_s", 0.0, "[0.005, 1.0]"),
    ("vo.gate.reacquire_after_s", 0.0, "[0.1, 60.0]"),
    ("vo.udp.sender", "localhost", "HOST:PORT"),
    ("vo.udp.sender", "127.0.0.1:0", "HOST:PORT"),
    ("vo.udp.repin_after_s", 0.1, "[0.5, 3600]"),
])
def test_vo_trust_keys_are_validated(key, value, words):
    with pytest.raises(ConfigError) as exc:
        load_daemon_config(SITL, {key: value})
    text = str(exc.value)
    assert key in text and words in text and "sitl.yaml" in text, text


def test_vo_trust_defaults():
    cfg = load_daemon_config(SITL).vo
    assert (cfg.udp_sender, cfg.reset_max_jump_m, cfg.reset_min_interval_s, cfg.max_future_s) == (None, 10.0, 1.0, 0.005)
    assert replace(cfg, udp_sender="127.0.0.1:14570").udp_sender == "127.0.0.1:14570"
    lim = GateLimits.of(load_daemon_config(SITL, {"vo.gate.jump_dt_max_s": 0.02, "vo.gate.reacquire_after_s": 3}).vo)
    assert (lim.jump_dt_max_s, lim.reacquire_after_s) == (0.02, 3.0)
