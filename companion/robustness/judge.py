"""Verdict of one simulated case: crash, divergence, sustained oscillation; hold and circle RMSE.

Sustained amplitude (:func:`sustained_amplitude`) of a signal over a window (10 s): the
window's least-squares quadratic is removed (the steady tilt into the wind, a payload's trim and
slow drift or settling go; a 0.5 Hz sine over 10 s keeps its amplitude to a few per cent, a
straight line fitted per short piece would inflate it by up to 12 %), the rest is cut into
``segments`` consecutive equal pieces (4 of 2.5 s), and each piece's amplitude is half its
peak-to-peak. The sustained amplitude is the *smallest* of the pieces' amplitudes: an oscillation
counts only if it is present in every piece, so a gust's transient or ringing that dies out
within the window does not, a limit cycle does.

A case fails for a controller (``reason``) when the run stopped early (``diverged``: position
error above :data:`DIVERGENCE_M`; ``crash: tilt`` above 60 deg; ``crash: ground``: back on the
ground after the take-off ramp + 1 s; ``no take-off``: still on the ground then; ``crash: nan``: a
non-finite command), or with ``oscillation``:
the roll or pitch sustained amplitude over the last 10 s of the long hold (the last hold, 12 s,
after the third jump) above
:data:`OSCILLATION_DEG`. Hold RMSE: |p - p_ref| over the last 2 s of every hold after the
first (the payload arrives in the first: its lurch is in ``max_err_m``), pooled;
circle RMSE: over the circle after its first 2 s (the reference starts moving at 0.57 m/s from a
hold, a step every controller lags). Both from the plant's true position.
"""

from __future__ import annotations

import math

import numpy as np

from companion.robustness.family import WINDOWS, Window

OSCILLATION_DEG = 5.0
OSC_WINDOW_S = 10.0
OSC_SEGMENTS = 4
HOLD_TAIL_S = 2.0
CIRCLE_SKIP_S = 2.0
DIVERGENCE_M = 3.0


def sustained_amplitude(x: np.ndarray, segments: int = OSC_SEGMENTS) -> float:
    """Sustained amplitude (module docstring) of the samples ``x`` (evenly spaced), in x's unit."""
    x = np.asarray(x, float)
    n = len(x) // segments
    if n < 3:
        raise ValueError(f"sustained_amplitude: {len(x)} samples for {segments} segments (need >= 3 each)")
    k = np.linspace(-1.0, 1.0, len(x))
    r = x - np.polyval(np.polyfit(k, x, 2), k)
    return min(0.5 * float(np.ptp(r[i * n:(i + 1) * n])) for i in range(segments))


def _mask(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    return (t >= t0 - 1e-9) & (t < t1 - 1e-9)


def judge(t_s: np.ndarray, p_enu_m: np.ndarray, p_ref_enu_m: np.ndarray, euler_rad: np.ndarray, stopped: str,
          windows: tuple[Window, ...] = WINDOWS) -> dict:
    """Verdict of one run from its trace (true state). Returns ``reason`` (None: success),
    ``hold_rmse_m``, ``circle_rmse_m`` (None if the run stopped early), ``osc_deg`` (roll/pitch
    sustained amplitude over the last 10 s of the last hold, deg; None if stopped early) and
    ``max_err_m`` (after the take-off)."""
    t_end = windows[-1].t1_s
    err = np.linalg.norm(p_enu_m - p_ref_enu_m, axis=1)
    after = t_s >= windows[0].t0_s - 1e-9
    out = {"reason": stopped or None, "hold_rmse_m": None, "circle_rmse_m": None, "osc_deg": None,
           "max_err_m": round(float(err[after].max()), 4) if after.any() else None}
    if stopped or len(t_s) == 0 or t_s[-1] < t_end - 0.5:
        out["reason"] = stopped or "stopped early"
        return out
    holds = np.zeros(len(t_s), bool)
    circle = np.zeros(len(t_s), bool)
    for w in windows:
        if w.kind == "hold":
            holds |= _mask(t_s, w.t1_s - HOLD_TAIL_S, w.t1_s)
        elif w.kind == "circle":
            circle |= _mask(t_s, w.t0_s + CIRCLE_SKIP_S, w.t1_s)
    final = [w for w in windows if w.kind == "hold"][-1]
    m = _mask(t_s, final.t1_s - OSC_WINDOW_S, final.t1_s)
    osc = max(sustained_amplitude(euler_rad[m, 0]), sustained_amplitude(euler_rad[m, 1]))
    out["hold_rmse_m"] = round(float(math.sqrt(np.mean(err[holds] ** 2))), 5)
    out["circle_rmse_m"] = round(float(math.sqrt(np.mean(err[circle] ** 2))), 5)
    out["osc_deg"] = round(math.degrees(osc), 3)
    if out["osc_deg"] > OSCILLATION_DEG:
        out["reason"] = "oscillation"
    return out
