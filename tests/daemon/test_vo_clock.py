"""companion.daemon.vo_clock on synthetic clocks: a sender hours off and 100 ppm fast, jitter, reboots,
steps; PX4's TIMESYNC filter (RTT gating, convergence, reset on deviation)."""

from __future__ import annotations

import math

import numpy as np

from companion.daemon.vo_clock import CONVERGENCE_WINDOW, OneWayClock, TimesyncFilter, VoClock

HOUR_US = 3_600_000_000


class Sender:
    """A sender clock: ``remote = r0 + (t - t_boot) * (1 + ppm)`` for local time t (us)."""

    def __init__(self, r0_us: int, ppm: float, t_boot_us: int = 0) -> None:
        self.r0, self.k, self.t_boot = r0_us, ppm * 1e-6, t_boot_us

    def stamp(self, t_us: float) -> int:
        return int(self.r0 + (t_us - self.t_boot) * (1 + self.k))


def _stream(clock, sender, t0_us, seconds, rate_hz=30.0, floor_us=300, jitter_us=1500, seed=0):
    """Feed samples captured at t (local) arriving at t + floor + exp(jitter); yields (t_cap, arrival, mapped, event)."""
    rng = np.random.default_rng(seed)
    out = []
    n = int(seconds * rate_hz)
    for i in range(n):
        t_cap = t0_us + i * 1e6 / rate_hz
        arrival = int(t_cap + floor_us + rng.exponential(jitter_us))
        res = clock.map(sender.stamp(t_cap), arrival) if isinstance(clock, VoClock) else clock.observe(
            sender.stamp(t_cap), arrival)
        out.append((t_cap, arrival, *res))
    return out


def _converged(s: Sender, t0_us: int, seconds: float) -> tuple[OneWayClock, int]:
    """A one-way clock fed ``seconds`` of ``s``'s samples from ``t0_us``; returns it and the time after."""
    c = OneWayClock()
    _stream(c, s, t0_us, seconds)
    return c, t0_us + int(seconds * 1_000_000)


def test_one_way_maps_an_offset_of_hours_and_tracks_100_ppm():
    c = OneWayClock()
    s = Sender(r0_us=3 * HOUR_US + 123_456, ppm=100.0)
    t0 = 5_000_000_000  # our CLOCK_MONOTONIC 5000 s after boot
    rows = _stream(c, s, t0, 120.0)
    assert c.converged and c.reacquisitions == 0
    err_ms = np.array([(m - t) * 1e-3 for t, _, m, _ in rows[30 * 5:]])  # after 5 s
    # late by at most the floor (300 us) plus the fastest sample's jitter in a window; never early
    assert err_ms.min() > -0.05 and err_ms.max() < 1.0, (err_ms.min(), err_ms.max())
    assert abs(c.drift_ppm - 100.0) < 5.0, c.drift_ppm
    assert 1.0 < c.latency_above_floor_us * 1e-3 < 2.0  # exponential jitter of mean 1.5 ms
    # every mapped capture time is at or before its arrival
    assert all(m <= a for _, a, m, _ in rows)


def test_one_way_reacquires_a_rebooted_sender_at_once():
    c = OneWayClock()
    t0 = 1_000_000_000
    before = _stream(c, Sender(2 * HOUR_US, 100.0), t0, 20.0)
    t_reboot = t0 + 20_000_000
    after = _stream(c, Sender(0, 100.0, t_boot_us=t_reboot - 4_000_000), t_reboot, 10.0, seed=1)  # booted 4 s ago
    assert before[-1][3] == ""
    assert "reboot" in after[0][3] and c.reacquisitions == 1
    err_ms = np.array([(m - t) * 1e-3 for t, _, m, _ in after])
    # from the very first sample on the new clock: no sample mapped old (no stale gap)
    assert err_ms.min() > -0.05 and err_ms.max() < 10.0, (err_ms.min(), err_ms.max())
    assert np.all(err_ms[30:] < 1.0)


def test_one_way_clock_step_forward_is_shown_ahead_until_reacquired():
    """Stamps jumping ahead are mapped ahead of their arrival (the daemon rejects them: never hidden
    at the arrival, where they would read as fresh) until `jump_samples` of them re-acquire."""
    c = OneWayClock()
    t0 = 1_000_000_000
    _stream(c, Sender(HOUR_US, 0.0), t0, 10.0)
    t1 = t0 + 10_000_000
    rows = _stream(c, Sender(2 * HOUR_US, 0.0, t_boot_us=0), t1, 5.0, seed=2)  # stamps jump 1 h ahead
    n = c.limits.jump_samples
    assert all(m > a + c.limits.future_s * 1e6 for _, a, m, _ in rows[:n - 1])
    assert all(m <= a for _, a, m, _ in rows[n - 1:])
    events = [e for *_, e in rows if e]
    assert len(events) == 1 and "stepped" in events[0] and rows[n - 1][3] == events[0]
    assert all(abs(m - t) < 2000 for t, _, m, _ in rows[10:])


def test_one_way_single_stamp_ahead_is_shown_ahead_and_ignored():
    s = Sender(HOUR_US, 0.0)
    c, t = _converged(s, 1_000_000_000, 5.0)
    mapped, ev = c.observe(s.stamp(t) + 3_000_000, t + 500)  # one sample stamped 3 s ahead
    assert mapped > t + 500 + c.limits.future_s * 1e6 and ev == ""  # the caller rejects it
    mapped, ev = c.observe(s.stamp(t + 33_000), t + 33_500)
    assert ev == "" and abs(mapped - (t + 33_000)) < 1000 and c.reacquisitions == 0


def test_late_arrival_keeps_its_true_capture_time():
    """A sample delayed in transit is mapped to when it was captured, so its age shows the delay."""
    s = Sender(HOUR_US, 50.0)
    c, t_cap = _converged(s, 2_000_000_000, 10.0)
    mapped, _ = c.observe(s.stamp(t_cap), t_cap + 400_000)  # 0.4 s in a queue
    assert abs(mapped - t_cap) < 2000


def _timesync_run(f: TimesyncFilter, sender: Sender, t0_us: int, n: int, rtt_us=1000, hz=10.0, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        ts1 = t0_us + i * 1e6 / hz
        up = rtt_us / 2 + rng.exponential(100)
        tc1 = sender.stamp(ts1 + up)
        now = int(ts1 + up + rtt_us / 2 + rng.exponential(100))
        f.update(now, tc1 * 1000, int(ts1) * 1000)


def test_timesync_filter_converges_as_px4s_and_tracks_drift():
    f = TimesyncFilter()
    s = Sender(3 * HOUR_US, 100.0)
    t0 = 1_000_000_000
    _timesync_run(f, s, t0, CONVERGENCE_WINDOW - 1)
    assert not f.converged
    _timesync_run(f, s, t0 + (CONVERGENCE_WINDOW - 1) * 100_000, 1500, seed=1)
    assert f.converged
    t_end = t0 + (CONVERGENCE_WINDOW + 1499) * 100_000
    true_offset = t_end - s.stamp(t_end)
    assert abs(f.offset_us - true_offset) < 200, f.offset_us - true_offset
    assert abs(f.drift_ppm - 100.0) < 15.0, f.drift_ppm


def test_timesync_filter_rtt_gate_and_reset_on_time_jump():
    f = TimesyncFilter()
    s = Sender(HOUR_US, 0.0)
    _timesync_run(f, s, 0, 600)
    seq = f.sequence
    assert not f.update(70_000_000, s.stamp(70_000_000) * 1000, (70_000_000 - 12_000) * 1000)  # RTT 12 ms
    assert f.rejected_rtt == 1 and f.sequence == seq
    jumped = Sender(0, 0.0)  # the sender rebooted: 10 samples off are ignored, the 11th resets
    _timesync_run(f, jumped, 80_000_000, 11)
    assert f.resets == 1 and not f.converged


def test_vo_clock_uses_timesync_once_converged_else_one_way():
    c = VoClock("sender")
    s = Sender(3 * HOUR_US, 100.0)
    t0 = 10_000_000_000
    rows = _stream(c, s, t0, 5.0)
    assert c.method == "one-way" and c.converged
    rng = np.random.default_rng(3)
    for i in range(CONVERGENCE_WINDOW + 10):
        ts1 = t0 + 5_000_000 + i * 20_000
        tc1 = s.stamp(ts1 + 500 + rng.exponential(50))
        c.timesync_answer(int(ts1 + 1000 + rng.exponential(50)), tc1 * 1000, int(ts1) * 1000)
    assert c.method == "timesync"
    t = t0 + 5_000_000 + (CONVERGENCE_WINDOW + 10) * 20_000
    mapped, _ = c.map(s.stamp(t), t + 3000)
    assert abs(mapped - t) < 300  # TIMESYNC removes the floor latency too
    st = c.stats(t)
    assert st["method"] == "timesync" and st["converged"]
    assert math.isclose(st["offset_s"], (t - s.stamp(t)) * 1e-6, abs_tol=1e-3)
    assert rows and all(m <= a for _, a, m, _ in rows)
    # answers stop: after TIMESYNC_FRESH_S the one-way estimate takes over again (drift builds up otherwise)
    t2 = t + 6_000_000
    c.map(s.stamp(t2), t2 + 500)
    assert c.method == "one-way"


def test_identity_clock_passes_stamps_through():
    c = VoClock("identity")
    assert c.map(1234, 2234) == (1234, "")
    st = c.stats(3000)
    assert st["method"] == "identity" and st["converged"] and st["offset_s"] == 0.0 and st["latency_ms"] == 1.0
