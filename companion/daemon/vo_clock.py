"""Mapping a VO sender's clock onto the companion's CLOCK_MONOTONIC. Pure: no I/O, no clock read.

A VIO board, a T265 or a ROS bridge stamps each sample on *its* clock (microseconds since its
boot, or UNIX time). Everything here works on integers in microseconds; ``offset`` is always
``local - remote`` (PX4's sign convention, ``src/lib/timesync/Timesync.cpp``), so
``mapped_local_us = remote_us + offset``.

Two estimators, both fed by the caller with the local arrival time it measured:

- `TimesyncFilter`: PX4's TIMESYNC filter (``Timesync.cpp``), for a sender that answers
  TIMESYNC requests: a two-way exchange measures ``offset = (ts1 + now - 2 tc1) / 2`` (half the
  round trip removed), samples with a round trip of 10 ms or more are not used, a double
  exponential filter smooths offset and skew with gains scheduled from 0.05 to 0.003 over 500
  samples (converged after 500), and 10 consecutive samples more than 100 ms off a converged
  estimate reset it (a time jump or reboot of the sender).
- `OneWayClock`: for a sender that only streams (camera datagrams, ODOMETRY from a board that
  does not answer TIMESYNC). Each sample gives ``d = arrival - stamp = offset + latency`` with
  latency >= 0, so the *running minimum* of ``d`` over a window (``window_s``, 1 s) is the
  offset plus the fastest sample's latency. A least-squares line through the last
  ``history_windows`` window minima tracks the drift (reported in ppm of the sender's rate). A
  mapped capture time is never later than the arrival. Re-acquired (estimate restarted from the
  current sample) when the stamps go backwards by more than ``reorder_tolerance_s`` (a sender
  reboot: its clock restarts) or when ``jump_samples`` consecutive samples are more than
  ``jump_s`` off the estimate (a clock step). Once converged, a sample stamped more than
  ``future_s`` ahead of the estimate is not allowed to lower the floor (one forged or faulty
  stamp would otherwise shift every later mapping): it counts as an outlier and its mapped time
  is returned ahead of its arrival, for the caller to reject. Known limit: the fastest sample's latency is inside
  the offset and cannot be observed one way, so mapped capture times are late by it (VO ages
  read young by that much; on loopback or USB it is well below a millisecond).

`VoClock` combines them per source: TIMESYNC once converged, the one-way estimate otherwise,
and ``identity`` for a source configured to stamp on this machine's CLOCK_MONOTONIC.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

# PX4 src/lib/timesync/Timesync.hpp
ALPHA_GAIN_INITIAL = 0.05
BETA_GAIN_INITIAL = 0.05
ALPHA_GAIN_FINAL = 0.003
BETA_GAIN_FINAL = 0.003
CONVERGENCE_WINDOW = 500
MAX_RTT_SAMPLE_US = 10_000
MAX_DEVIATION_SAMPLE_US = 100_000
MAX_CONSECUTIVE_HIGH_DEVIATION = 10
#: A converged TIMESYNC estimate is used while answers keep coming (else the one-way estimate).
TIMESYNC_FRESH_S = 5.0


class TimesyncFilter:
    """PX4's TIMESYNC offset filter (``Timesync::update`` / ``add_sample``); offset = local - remote, us."""

    def __init__(self) -> None:
        self.resets = 0
        self.rejected_rtt = 0
        self.rtt_us = math.nan
        self._reset()

    def _reset(self) -> None:
        self.sequence = 0
        self.offset_us = 0.0
        self.skew_us = 0.0  # offset change per accepted sample
        self._alpha, self._beta = ALPHA_GAIN_INITIAL, BETA_GAIN_INITIAL
        self._high_deviation = 0
        self._samples: deque[tuple[int, float]] = deque(maxlen=3000)  # (now_us, measured offset): the drift line
        self._drift_cache: tuple[int, float] = (-(10**18), math.nan)

    @property
    def converged(self) -> bool:
        return self.sequence >= CONVERGENCE_WINDOW

    def update(self, now_us: int, tc1_ns: int, ts1_ns: int) -> bool:
        """The answer to one of our requests: ``tc1_ns`` the sender's clock, ``ts1_ns`` our send time
        (echoed), ``now_us`` our arrival time. Returns True if the sample was used."""
        if tc1_ns <= 0:
            return False
        rtt_us = now_us - ts1_ns // 1000
        self.rtt_us = float(rtt_us)
        if not 0 <= rtt_us < MAX_RTT_SAMPLE_US:
            self.rejected_rtt += 1
            return False
        offset_us = (ts1_ns // 1000 + now_us - (tc1_ns // 1000) * 2) / 2
        deviation = abs(self.offset_us - offset_us)
        if self.converged and deviation > MAX_DEVIATION_SAMPLE_US:
            self._high_deviation += 1
            if self._high_deviation > MAX_CONSECUTIVE_HIGH_DEVIATION:  # a time jump on the sender
                self._reset()
                self.resets += 1
            return False
        if not self.converged:  # gain scheduling: sigmoid from the initial to the final gains
            progress = self.sequence / CONVERGENCE_WINDOW
            p = 1.0 - math.exp(0.5 * (1.0 - 1.0 / (1.0 - progress)))
            self._alpha = p * ALPHA_GAIN_FINAL + (1.0 - p) * ALPHA_GAIN_INITIAL
            self._beta = p * BETA_GAIN_FINAL + (1.0 - p) * BETA_GAIN_INITIAL
        else:
            self._alpha, self._beta = ALPHA_GAIN_FINAL, BETA_GAIN_FINAL
        prev = self.offset_us
        if self.sequence == 0:
            self.offset_us = offset_us
        else:  # double exponential smoothing: offset and its rate (skew)
            self.offset_us = self._alpha * offset_us + (1.0 - self._alpha) * (self.offset_us + self.skew_us)
            self.skew_us = self._beta * (self.offset_us - prev) + (1.0 - self._beta) * self.skew_us
        self._samples.append((now_us, offset_us))
        self.sequence += 1
        self._high_deviation = 0
        return True

    @property
    def drift_ppm(self) -> float:
        """The sender's clock rate minus ours, in ppm (offset falls when the sender runs fast): the slope
        of a line through the accepted offset samples once they span 20 s (the filter's own skew, a
        few us per sample, is too coarse for ppm); refitted at most once a second."""
        if not self._samples:
            return math.nan
        t_last = self._samples[-1][0]
        if t_last - self._drift_cache[0] < 1_000_000:
            return self._drift_cache[1]
        t = np.array([p[0] for p in self._samples], dtype=float)
        drift = math.nan
        if t[-1] - t[0] >= 20e6:
            d = np.array([p[1] for p in self._samples], dtype=float)
            drift = -float(np.polyfit(t - t[-1], d, 1)[0]) * 1e6
        self._drift_cache = (t_last, drift)
        return drift


@dataclass(frozen=True)
class OneWayLimits:
    window_s: float = 1.0
    history_windows: int = 60
    min_windows: int = 3
    drift_windows: int = 30  # the drift (ppm) is reported once the line spans this many windows
    reorder_tolerance_s: float = 0.2
    jump_s: float = 0.1
    jump_samples: int = 10
    #: once converged, a sample stamped more than this ahead of the estimate (``vo.gate.max_future_s``)
    #: is an outlier and is returned unclamped (ahead of its arrival), so the caller rejects it
    future_s: float = 0.005


class OneWayClock:
    """Offset (local - remote, us) from arrivals alone: windowed running minimum + drift line."""

    def __init__(self, limits: OneWayLimits = OneWayLimits()) -> None:
        self.limits = limits
        self.reacquisitions = 0
        self.samples = 0
        self._restart()

    def _restart(self) -> None:
        self._minima: deque[tuple[int, float]] = deque(maxlen=self.limits.history_windows)
        self._win_start: int | None = None
        self._win_min = math.inf
        self._fit: tuple[int, float, float] | None = None  # (t_ref_us, offset_at_ref_us, slope)
        self._last_stamp: int | None = None
        self._outliers = 0
        self._excess: deque[float] = deque(maxlen=64)  # d - predicted offset: latency above the floor
        self.windows = 0

    @property
    def converged(self) -> bool:
        return self.windows >= self.limits.min_windows

    def predicted_offset_us(self, local_us: int) -> float:
        """Offset at local time ``local_us`` (NaN before the first sample)."""
        pred = math.inf
        if self._fit is not None:
            t_ref, a, b = self._fit
            pred = a + b * (local_us - t_ref)
        if self._win_min < pred:  # a faster sample in the current window lowers the floor at once
            pred = self._win_min
        return pred if math.isfinite(pred) else math.nan

    def _refit(self) -> None:
        pts = self._minima
        if len(pts) == 1:
            self._fit = (pts[0][0], pts[0][1], 0.0)
            return
        t = np.array([p[0] for p in pts], dtype=float)
        d = np.array([p[1] for p in pts], dtype=float)
        t_ref = int(t[-1])
        slope, intercept = np.polyfit(t - t_ref, d, 1) if t[-1] - t[0] > 0 else (0.0, float(d[-1]))
        self._fit = (t_ref, float(intercept), float(slope))

    def observe(self, stamp_us: int, arrival_us: int) -> tuple[int, str]:
        """Take one sample; returns ``(mapped capture time on the local clock, event)`` where event is
        "" or a sentence saying why the estimate was re-acquired."""
        lim = self.limits
        self.samples += 1
        event = ""
        d = float(arrival_us - stamp_us)
        if self._last_stamp is not None and stamp_us < self._last_stamp - lim.reorder_tolerance_s * 1e6:
            event = (f"sender clock went back {(self._last_stamp - stamp_us) * 1e-6:.3f} s "
                     "(reboot): re-acquired")
            self._restart()
        else:
            pred = self.predicted_offset_us(arrival_us)
            # before convergence a faster sample only lowers the floor (the first may have come late)
            faster_early = not self.converged and d < pred
            ahead = self.converged and math.isfinite(pred) and d < pred - lim.future_s * 1e6
            if math.isfinite(pred) and (abs(d - pred) > lim.jump_s * 1e6 or ahead) and not faster_early:
                self._outliers += 1
                if self._outliers >= lim.jump_samples:
                    event = (f"sender clock stepped {(pred - d) * 1e-6:+.3f} s for {self._outliers} samples: "
                             "re-acquired")
                    self._restart()
            else:
                self._outliers = 0
        if event:
            self.reacquisitions += 1
        if self._outliers == 0 or event:
            if self._win_start is None:
                self._win_start = arrival_us
            elif arrival_us - self._win_start >= lim.window_s * 1e6:
                self._minima.append(((self._win_start + arrival_us) // 2, self._win_min))
                self.windows += 1
                self._refit()
                self._win_start, self._win_min = arrival_us, math.inf
            self._win_min = min(self._win_min, d)
        if self._outliers == 0 or event:  # an outlier's stamp is not trusted as "the latest"
            self._last_stamp = stamp_us if self._last_stamp is None else max(self._last_stamp, stamp_us)
        pred = self.predicted_offset_us(arrival_us)
        if self._outliers == 0:
            self._excess.append(d - pred)
        mapped = stamp_us + pred
        if self._outliers and not event and mapped > arrival_us + lim.future_s * 1e6:
            return int(mapped), event  # stamped ahead of the estimate: shown as such, not hidden at the arrival
        return int(min(mapped, arrival_us)), event

    @property
    def drift_ppm(self) -> float:
        """The sender's clock rate minus ours, in ppm (NaN until ``drift_windows`` windows are in: over
        10 s, 0.3 ms of jitter in the minima reads as 60 ppm; over 30 s it is a few ppm)."""
        if self._fit is None or len(self._minima) < max(2, self.limits.drift_windows):
            return math.nan
        return -self._fit[2] * 1e6

    @property
    def latency_above_floor_us(self) -> float:
        """Mean arrival latency above the fastest sample's (the floor is inside the offset)."""
        return float(np.mean(self._excess)) if self._excess else math.nan


class VoClock:
    """One VO source's clock mapping: ``identity`` (stamps already on our CLOCK_MONOTONIC),
    or ``sender`` (TIMESYNC when converged, else one-way). Feed `map` every sample and
    `timesync_answer` every TIMESYNC answer from that sender; `stats` is what status/records show."""

    def __init__(self, kind: str, limits: OneWayLimits = OneWayLimits()) -> None:
        if kind not in ("identity", "sender"):
            raise ValueError(f"VoClock kind {kind!r}: allowed 'identity' or 'sender'")
        self.kind = kind
        self.one_way = OneWayClock(limits)
        self.timesync = TimesyncFilter()
        self._latency: deque[float] = deque(maxlen=64)
        self.last_event = ""
        self._now_us = 0
        self._timesync_t_us = -(10**18)

    def _timesync_ok(self) -> bool:
        """Converged and answered within `TIMESYNC_FRESH_S` (PX4 holds the offset; drift would then build up)."""
        return self.timesync.converged and self._now_us - self._timesync_t_us < TIMESYNC_FRESH_S * 1e6

    @property
    def method(self) -> str:
        if self.kind == "identity":
            return "identity"
        return "timesync" if self._timesync_ok() else "one-way"

    @property
    def converged(self) -> bool:
        return self.kind == "identity" or self._timesync_ok() or self.one_way.converged

    def timesync_answer(self, now_us: int, tc1_ns: int, ts1_ns: int) -> bool:
        self._now_us = max(self._now_us, now_us)
        used = self.timesync.update(now_us, tc1_ns, ts1_ns)
        if used:
            self._timesync_t_us = now_us
        return used

    def map(self, stamp_us: int, arrival_us: int) -> tuple[int, str]:
        """Sender stamp -> local capture time; also returns a re-acquisition event ("" if none)."""
        if self.kind == "identity":
            self._latency.append(arrival_us - stamp_us)
            return int(stamp_us), ""
        self._now_us = max(self._now_us, arrival_us)
        mapped, event = self.one_way.observe(stamp_us, arrival_us)  # always run: the fallback
        if event:
            self.last_event = event
        if self._timesync_ok():
            mapped = int(stamp_us + self.timesync.offset_us)
            if mapped <= arrival_us + self.one_way.limits.future_s * 1e6:  # ahead: left so, the caller rejects it
                mapped = min(mapped, arrival_us)
        self._latency.append(arrival_us - mapped)
        return mapped, event

    def offset_us(self, now_us: int) -> float:
        if self.kind == "identity":
            return 0.0
        if self._timesync_ok():
            return self.timesync.offset_us
        return self.one_way.predicted_offset_us(now_us)

    def stats(self, now_us: int) -> dict:
        """Per-source numbers for ``status``, /vo records and preflight (offset s, drift ppm, latency ms)."""
        off = self.offset_us(now_us)
        drift = math.nan if self.kind == "identity" else (
            self.timesync.drift_ppm if self._timesync_ok() else self.one_way.drift_ppm)
        lat = sum(self._latency) / len(self._latency) if self._latency else math.nan  # (int us: an exact sum)
        fin = lambda x, k=1.0: round(x * k, 6) if math.isfinite(x) else None  # noqa: E731
        return {
            "clock": self.kind,
            "method": self.method,
            "converged": self.converged,
            "offset_s": fin(off, 1e-6),
            "drift_ppm": fin(drift),
            "latency_ms": fin(lat, 1e-3),
            "reacquisitions": self.one_way.reacquisitions,
            "timesync_samples": self.timesync.sequence,
            "timesync_resets": self.timesync.resets,
            "timesync_rtt_ms": fin(self.timesync.rtt_us, 1e-3),
        }
