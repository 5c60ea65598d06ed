"""companion.control.margins: the margins agree with time simulations of the same linear loop.

- phase margin: an extra delay of PM / w_c puts the loop on the edge (the oscillation neither
  grows nor decays); 0.8 of it decays, 1.2 grows;
- gain margin: the loop gain times 10^(GM/20) likewise;
- both with the acceleration feedback (K_a > 0: the margin's model includes the term and its
  low-pass, the simulation computes it from the measured velocity as the controller does);
- Routh-Hurwitz agrees with the roots of the characteristic polynomial;
- the PX4 attitude model agrees with px4_like's attitude P + rate PID flown on a rigid body.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.control import margins as M
from sitl_mock.world.px4_like import AttitudeLoop

LOOPS = {
    "px4-inner": M.Loop(M.Linearised(c1=1.0, k2=0.8, lam=3.0, ki=0.3), 1.0, M.PX4AttitudeModel(), 0.05, 0.01),
    "lag-inner": M.Loop(M.Linearised(c1=1.05, k2=1.2, lam=1.5, ki=0.2), 1.0, M.LagModel(0.15), 0.05, 0.01),
    "z-output-unit": M.Loop(M.Linearised(c1=1.1, k2=0.45, lam=0.6, ki=0.9), 0.4 / M.G_M_S2, M.LagModel(0.05), 0.03, 0.01),
    # the acceleration feedback (deviation from eq 18): K_a on the measured velocity's difference, low-passed
    "accel-feedback-lag": M.Loop(M.Linearised(c1=1.0, k2=1.2, lam=1.8, ki=0.4), 1.0, M.LagModel(0.15), 0.05, 0.01,
                                 accel_gain=0.3, accel_lpf_hz=5.0),
    "accel-feedback-px4": M.Loop(M.Linearised(c1=1.0, k2=0.8, lam=3.0, ki=0.3), 1.0, M.PX4AttitudeModel(), 0.05, 0.01,
                                 accel_gain=0.5, accel_lpf_hz=8.0),
}


def _amplitude(t: np.ndarray, e: np.ndarray, w: float) -> float:
    """Amplitude of the component at ``w`` of ``e`` (least squares: sin, cos, and a linear trend that
    takes the slow step tail out, which otherwise hides a fast oscillation at the phase crossover)."""
    a = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), t - t.mean()])
    c = np.linalg.lstsq(a, e, rcond=None)[0]
    return float(math.hypot(c[0], c[1]))


def _growth(loop: M.Loop, w: float, t_end_s: float = 40.0) -> float:
    """Amplitude of the oscillation at ``w`` over the last 3 of its periods, over the 3 before."""
    t, p = M.simulate_step(loop, t_end_s=t_end_s)
    if t[-1] < t_end_s - 0.1:  # the simulation stopped: it grew past 1e6 times the step
        return math.inf
    e = p - 1.0
    period = 2 * math.pi / w
    late, before = t > t_end_s - 3 * period, (t > t_end_s - 6 * period) & (t <= t_end_s - 3 * period)
    a_before = _amplitude(t[before], e[before], w)
    if a_before < 1e-9:  # decayed to rounding already
        return 0.0
    return _amplitude(t[late], e[late], w) / a_before


@pytest.mark.parametrize("name", list(LOOPS))
def test_phase_margin_is_the_delay_that_makes_the_loop_oscillate(name):
    loop = LOOPS[name]
    r = M.margins(loop, step=False)
    assert r.stable and 10 < r.phase_margin_deg < 80
    edge = math.radians(r.phase_margin_deg) / r.crossover_rad_s
    g = {f: _growth(dataclasses.replace(loop, extra_delay_s=f * edge), r.crossover_rad_s) for f in (0.8, 1.0, 1.2)}
    assert 0.9 < g[1.0] < 1.1, g
    assert g[0.8] < 0.8 and g[1.2] > 1.25, g
    assert M.margins(dataclasses.replace(loop, extra_delay_s=0.8 * edge), step=False).stable
    assert not M.margins(dataclasses.replace(loop, extra_delay_s=1.2 * edge), step=False).stable


@pytest.mark.parametrize("name", list(LOOPS))
def test_gain_margin_is_the_gain_that_makes_the_loop_oscillate(name):
    loop = LOOPS[name]
    r = M.margins(loop, step=False)
    assert 1.0 < r.gain_margin_db < 40
    g = {f: _growth(dataclasses.replace(loop, gain=10 ** (f * r.gain_margin_db / 20)), r.phase_crossover_rad_s)
         for f in (0.8, 1.0, 1.2)}
    assert 0.9 < g[1.0] < 1.1, g
    assert g[0.8] < 0.9 and g[1.2] > 1.1, g


def test_step_metrics_from_the_simulation():
    r = M.margins(LOOPS["px4-inner"])
    t, p = M.simulate_step(LOOPS["px4-inner"])
    assert r.step_overshoot_pct == pytest.approx((p.max() - 1.0) * 100)
    after = t >= r.step_settling_s
    assert np.all(np.abs(p[after] - 1.0) <= 0.1) and np.abs(p[t < r.step_settling_s][-1] - 1.0) > 0.1


def test_routh_hurwitz_agrees_with_the_roots():
    rng = np.random.default_rng(7)
    seen = {True: 0, False: 0}
    for _ in range(400):
        lin = M.Linearised(c1=rng.uniform(1, 1.5), k2=rng.uniform(0.05, 3), lam=10 ** rng.uniform(-2, 1.5),
                           ki=10 ** rng.uniform(-3, 2))
        m = 10 ** rng.uniform(-2, 1)
        ok, _ = M.routh_hurwitz(m, lin)
        roots = np.roots(M.characteristic(m, lin))
        assert ok == bool(np.all(roots.real < 0))
        seen[ok] += 1
    assert min(seen.values()) > 40, seen


def test_px4_attitude_model_matches_px4_like_on_a_rigid_body():
    """theta_d = A sin(w t) into sitl_mock.world.px4_like.AttitudeLoop (250 Hz) on a rigid body
    (J theta_ddot = torque, 1 kHz): gain and phase of theta at w agree with PX4AttitudeModel."""
    J = (0.01676, 0.01676, 0.02314)
    loop = AttitudeLoop(J, torque_limit_nm=100.0)
    model = M.PX4AttitudeModel()  # px4_like's RateGains in SI units
    num, den = model.tf()
    for w in (3.0, 8.0):
        dt, amp, theta, omega, torque = 1e-3, 0.02, 0.0, 0.0, 0.0
        n = int(round(12 * 2 * math.pi / w / dt))
        ts, th = [], []
        loop.reset()
        for k in range(n):
            t = k * dt
            if k % 4 == 0:
                qd = np.array([math.cos(amp * math.sin(w * t) / 2), 0.0, math.sin(amp * math.sin(w * t) / 2), 0.0])
                q = np.array([math.cos(theta / 2), 0.0, math.sin(theta / 2), 0.0])
                torque = loop.step(q, np.array([0.0, omega, 0.0]), qd, 4 * dt).torque_flu_nm[1]
            omega += torque / J[1] * dt
            theta += omega * dt
            ts.append(t)
            th.append(theta)
        ts, th = np.array(ts), np.array(th)
        last = ts > ts[-1] - 6 * 2 * math.pi / w
        c = np.linalg.lstsq(np.column_stack([np.sin(w * ts[last]), np.cos(w * ts[last])]), th[last], rcond=None)[0]
        h_sim = complex(c[0], c[1]) / amp
        h_model = np.polyval(num, 1j * w) / np.polyval(den, 1j * w)
        assert abs(h_sim) == pytest.approx(abs(h_model), rel=0.05)
        # the sampled inner loop (250 Hz, hold) adds ~ w * 6 ms of phase lag the model leaves out
        assert math.degrees(np.angle(h_sim / h_model)) == pytest.approx(0.0, abs=3.0 + math.degrees(w * 0.006))


def test_accel_feedback_buys_phase_margin():
    """K_a > 0 raises the phase margin of the same loop at the floors (150 ms lag + 50 ms VO):
    the reason the term exists (docs/paper.md "Acceleration feedback")."""
    base = M.Loop(M.Linearised(c1=1.0, k2=1.2, lam=1.8, ki=0.4), 1.0, M.LagModel(0.15), 0.05, 0.01)
    pm = {ka: M.margins(dataclasses.replace(base, accel_gain=ka), step=False).phase_margin_deg for ka in (0.0, 0.2)}
    assert pm[0.2] > pm[0.0] + 5.0, pm
