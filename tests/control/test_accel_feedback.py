"""position.accel_feedback: u_p -= m_hat K_a a_f, a deviation from eq (18) (docs/paper.md
"Acceleration feedback"), a_f the low-passed derivative of the estimated velocity.

- the filter: a velocity ramp gives its slope, a restart gives zeros, a NaN leaves it finite;
- the cascade: K_a = 0 is eq (18) exactly (configs/sim.yaml: no filter at all); K_a > 0 changes
  u_p by exactly -m_hat K_a a_f; a velocity step declared not continuous feeds nothing back,
  the same step declared continuous does (the test can fail);
- the config: out-of-range values and K_a with ``gain_unit: output`` are refused naming the key;
- a closed loop on a point mass with a lagging thrust: the term damps a 0.5 m jump.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from companion.config import ConfigError, parse_controller_config
from companion.control.accel_feedback import VelocityDerivative
from companion.control.cascade import PositionCascade, Reference
from companion.validate import load_yaml

from ._helpers import with_position
from .conftest import SIM_YAML, VEHICLE_YAML


def test_filter_follows_a_ramp_restarts_and_stays_finite():
    f = VelocityDerivative(5.0)
    dt, a_true = 0.01, np.array([0.5, -1.0, 0.2])
    out = [f.update(a_true * k * dt, dt) for k in range(200)]
    assert np.all(out[0] == 0.0)  # the first velocity has no predecessor
    np.testing.assert_allclose(out[-1], a_true, rtol=1e-6)
    # restart: a velocity that jumps (not continuous) gives zeros, then it differentiates again
    assert np.all(f.update(np.array([5.0, 5.0, 5.0]), dt, continuous=False) == 0.0)
    assert np.all(f.update(np.array([5.0, 5.0, 5.0]), dt) == 0.0)
    # a NaN velocity: zeros out, the state finite, the next finite velocity starts anew
    assert np.all(f.update(np.array([math.nan, 0.0, 0.0]), dt) == 0.0)
    assert np.all(np.isfinite(f.a_enu_m_s2))
    assert np.all(f.update(np.array([9.0, 9.0, 9.0]), dt) == 0.0)
    assert np.all(f.update(np.array([9.0, 9.0, 9.0]), math.nan) == 0.0)  # a bad dt restarts too


def test_the_paper_configs_have_no_acceleration_feedback(sim_cfg):
    assert sim_cfg.position.accel_feedback == (0.0, 0.0, 0.0)
    cas = PositionCascade(sim_cfg)
    assert cas.accel is None
    tgt = cas.step(np.zeros(3), np.array([1.0, 0.0, 0.0]), Reference.hold([0.0, 0.0, 1.0]), 0.01)
    assert tgt.accel_fb_enu_m_s2 is None


def test_vehicle_config_turns_it_on(vehicle_cfg):
    ka = vehicle_cfg.position.accel_feedback
    assert ka[0] > 0 and ka[0] == ka[1]
    assert vehicle_cfg.position.accel_lpf_hz == 5.0


def _pair(vehicle_cfg, ka=(0.4, 0.4, 0.3)):
    on = PositionCascade(with_position(vehicle_cfg, accel_feedback=ka))
    off = PositionCascade(with_position(vehicle_cfg, accel_feedback=(0.0, 0.0, 0.0)))
    for c in (on, off):  # start at the same learned hover
        s = c.snapshot()
        c.restore(type(s)(s.w_hat, np.array([0.0, 0.0, -0.45]), s.centres))
    return on, off


def test_the_term_is_minus_m_hat_k_a_a_f(vehicle_cfg):
    ka = np.array([0.4, 0.4, 0.3])
    on, off = _pair(vehicle_cfg, tuple(ka))
    ref, p, dt = Reference.hold([0.0, 0.0, 1.0]), np.array([0.05, -0.02, 0.98]), 0.01
    for k in range(30):
        v = np.array([0.02, -0.01, 0.03]) * k  # a steady acceleration of (2, -1, 3) m/s^2
        a, b = on.step(p, v, ref, dt, adapt=False), off.step(p, v, ref, dt, adapt=False)
        np.testing.assert_allclose(a.u_p, b.u_p - a.position.m_hat * ka * a.accel_fb_enu_m_s2, rtol=1e-12, atol=1e-15)
    assert np.abs(a.accel_fb_enu_m_s2).min() > 0.9  # it was working on a real acceleration
    assert a.position.m_hat == pytest.approx(0.45 / 9.80665)


@pytest.mark.parametrize("continuous", [False, True])
def test_a_velocity_step_that_is_not_a_motion_feeds_nothing_back(vehicle_cfg, continuous):
    """An estimator reset (or a VO dropout's held velocity) makes the velocity jump by 1 m/s in one
    step: declared not continuous, u_p equals the law without the term; declared continuous (what
    the daemon must avoid), the jump reaches u_p as a 100 m/s^2 spike through the filter."""
    on, off = _pair(vehicle_cfg)
    ref, p, dt = Reference.hold([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 0.01
    for _ in range(20):
        on.step(p, np.zeros(3), ref, dt, adapt=False), off.step(p, np.zeros(3), ref, dt, adapt=False)
    v = np.array([1.0, 0.0, 0.0])
    a = on.step(p, v, ref, dt, adapt=False, v_continuous=continuous)
    b = off.step(p, v, ref, dt, adapt=False)
    diff = float(np.abs(a.u_p - b.u_p).max())
    if continuous:
        assert diff > 0.5 * a.position.m_hat  # > 0.5 m/s^2 of command from a jump that is no motion
    else:
        assert diff == 0.0 and np.all(a.accel_fb_enu_m_s2 == 0.0)


def test_a_nan_velocity_does_not_poison_the_filter(vehicle_cfg):
    on, _ = _pair(vehicle_cfg)
    ref, p, dt = Reference.hold([0.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), 0.01
    on.step(p, np.zeros(3), ref, dt)
    bad = on.step(p, np.array([math.nan, 0.0, 0.0]), ref, dt)
    assert not bad.finite
    good = on.step(p, np.zeros(3), ref, dt)
    assert good.finite and np.all(np.isfinite(on.accel.a_enu_m_s2)) and np.all(good.accel_fb_enu_m_s2 == 0.0)


def _raw(path=VEHICLE_YAML):
    return copy.deepcopy(load_yaml(path))


@pytest.mark.parametrize("key, value, words", [
    ("accel_feedback", [0.2, 0.2, 3.0], "position.accel_feedback[2] = 3.0: allowed range [0.0, 2.0]"),
    ("accel_feedback", -0.1, "position.accel_feedback[0] = -0.1: allowed range [0.0, 2.0]"),
    ("accel_feedback", [0.2, 0.2], "position.accel_feedback = [0.2, 0.2]: allowed a number or a list of 3 numbers"),
    ("accel_feedback", "big", "position.accel_feedback = 'big'"),
    ("accel_lpf_hz", 0.0, "position.accel_lpf_hz = 0.0: allowed range [0.5, 50.0]"),
    ("accel_lpf_hz", math.nan, "position.accel_lpf_hz = nan: allowed a finite number"),
])
def test_bad_values_are_refused_naming_file_key_and_range(key, value, words):
    raw = _raw()
    raw["position"][key] = value
    with pytest.raises(ConfigError) as e:
        parse_controller_config(raw, source="configs/vehicle.yaml")
    assert str(e.value).startswith("configs/vehicle.yaml: ") and words in str(e.value), str(e.value)


def test_output_gain_unit_refuses_a_nonzero_gain_and_attitude_refuses_the_key():
    raw = _raw(SIM_YAML)
    raw["position"]["accel_feedback"] = 0.2
    with pytest.raises(ConfigError, match=r"position.accel_feedback = \[0.2, 0.2, 0.2\]: allowed 0 with gain_unit: output"):
        parse_controller_config(raw, source="configs/sim.yaml")
    raw = _raw(SIM_YAML)
    raw["position"]["accel_feedback"] = 0.0  # explicit zeros are the paper
    assert parse_controller_config(raw).position.accel_feedback == (0.0, 0.0, 0.0)
    raw["attitude"]["accel_feedback"] = 0.0
    with pytest.raises(ConfigError, match="attitude.accel_feedback.*only in the position subsystem"):
        parse_controller_config(raw)


def test_the_term_buys_the_phase_the_margins_predict(vehicle_cfg):
    """The nonlinear controller on a point mass whose acceleration follows the command through a
    150 ms lag, with the stiff x/y gains of docs/paper.md "Acceleration feedback" (Lambda 1.8, K2 1.2,
    rho2 3: `companion margins` gives ~37 deg at the floors without the term, ~47 with K_a 0.2, so
    the loop is on its stability edge at an extra delay of PM / w_c ~0.29 s without it, ~0.39 s with
    it). Measured 50 ms + 0.34 s late: a 0.2 m jump rings up without the term and dies out with it."""
    def growth(ka):
        p = vehicle_cfg.position
        cfg = with_position(vehicle_cfg, accel_feedback=(ka, ka, 0.0), accel_feedforward=False,
                            lam=(1.8, 1.8, p.lam[2]), k2=(1.2, 1.2, p.k2[2]), rho2=np.array([3.0, 3.0, p.rho2[2]]))
        cas = PositionCascade(cfg)
        s = cas.snapshot()
        cas.restore(type(s)(s.w_hat, np.array([0.0, 0.0, -0.45]), s.centres))
        dt, lag_s, delay = 0.01, 0.15, 39
        p_, v, a = np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3)
        hist = [(p_.copy(), v.copy())] * (delay + 1)
        ref = Reference.hold([0.2, 0.0, 1.0])
        xs = []
        for _ in range(3000):
            pm, vm = hist[-delay - 1]
            tgt = cas.step(pm, vm, ref, dt)
            a_cmd = tgt.u_p_limited * (9.80665 / 0.45) - np.array([0.0, 0.0, 9.80665])
            a = a + dt / lag_s * (a_cmd - a)
            v = v + a * dt
            p_ = p_ + v * dt
            hist.append((p_.copy(), v.copy()))
            xs.append(p_[0] - 0.2)
        xs = np.abs(np.array(xs))
        return float(xs[-500:].max() / xs[-1500:-1000].max())
    g_off, g_on = growth(0.0), growth(0.2)
    assert g_off > 1.0 and g_on < 0.5, (g_off, g_on)
