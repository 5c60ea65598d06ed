"""The single vehicle's fast path (issue 14): the law on floats bit for bit `axis_law`, the
network in its ``[W_hat^T; Phi]`` buffer equal to the plain numpy formulas to rounding over
thousands of steps, and the lazily made output views and state buffers behaving as plain arrays."""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

from companion.control.cascade import PositionCascade, Reference, quat_zyx_components, quat_zyx_floats
from companion.control.elementwise import SCALAR
from companion.control.neural_fxsmc import NeuralFxSMC, axis_law

RNG = np.random.default_rng(14)
SPECIAL = [0.0, -0.0, 1e-300, -1e-300, 1e-9, -3.0, 12.0, 1.0, -1.0]


def _same(a: float, b: float) -> bool:
    return (a == b and math.copysign(1.0, a) == math.copysign(1.0, b)) or (math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("which", ["sim", "vehicle"])
def test_evaluate9_law_is_axis_law_bit_for_bit(sim_cfg, vehicle_cfg, which):
    """u, S, chi, Xi of the written-out law equal `axis_law` with the SCALAR namespace exactly,
    for random and special inputs (zeros of both signs, tiny, large, |S| = 1), both output units."""
    cfg = sim_cfg if which == "sim" else vehicle_cfg
    ctl = NeuralFxSMC(cfg.position)
    ctl.restore(dataclasses.replace(ctl.snapshot(), w_hat=RNG.normal(0, 0.05, ctl.w_hat.shape),
                                    eps_hat=np.array([0.01, -0.02, -0.45])))
    cases = [RNG.normal(0, s, 9) for s in (0.01, 0.3, 3.0) for _ in range(40)]
    cases += [np.array([RNG.choice(SPECIAL) for _ in range(6)] + [0.0, 0.0, 1.0]) for _ in range(60)]
    for x in cases:
        out = ctl.evaluate9(*x.tolist())
        for i in range(3):
            want = axis_law(float(x[i]), float(x[3 + i]), float(out.k4[i]), float(ctl.eps_hat[i]), out.m_hat,
                            ctl._axis[i], SCALAR)
            got = (out.u[i].item(), out.S[i].item(), out.chi[i].item(), out.xi[i].item())
            assert all(_same(g, w) for g, w in zip(got, want)), (x, i, got, want)
        assert out.finite == bool(np.all(np.isfinite(out.u)))


def test_quat_zyx_floats_is_the_components_bit_for_bit():
    for r, p, y in [RNG.uniform(-1.5, 1.5, 3) for _ in range(300)] + [(0.0, 0.0, math.pi), (0.1, -0.2, -3.1)]:
        want = quat_zyx_components(float(r), float(p), float(y), SCALAR)
        got = quat_zyx_floats(float(r), float(p), float(y))
        assert all(_same(g, w) for g, w in zip(got, want)) and got[0] >= 0.0


class _Reference:
    """Eq (11), (18), (19) in plain numpy, as the single subsystem computed them before the
    buffer: ``Phi . W_hat``, column norms, ``W_hat decay + Phi (gains S^T Xi)``."""

    def __init__(self, ctl: NeuralFxSMC):
        self.ctl, self.w, self.eps = ctl, ctl.w_hat.copy(), ctl.eps_hat.copy()
        p = ctl.params
        self.w_gain, self.eps_gain = 1.0 / np.broadcast_to(p.rho1, (3,)), 1.0 / np.broadcast_to(p.rho2, (3,))
        self.leak = p.varsigma / np.broadcast_to(p.rho1, (3,))

    def step(self, x, dt, hold):
        c = self.ctl
        phi = c.rbf.features_raw(np.asarray(x))  # eq (11)
        k4 = np.abs(phi @ self.w)
        m_hat = c._gain_scale_of(float(self.eps[2]))
        law = [axis_law(x[i], x[3 + i], float(k4[i]), float(self.eps[i]), m_hat, c._axis[i], SCALAR) for i in range(3)]
        u, s, _, xi = (np.array(v) for v in zip(*law))
        w_norm = np.linalg.norm(self.w, axis=0)
        gd = dt * ~hold
        sx = s * xi * m_hat
        self.w = self.w * (1.0 - gd * self.leak) + np.outer(phi, gd * self.w_gain * sx)  # eq (19)
        self.eps = self.eps + gd * self.eps_gain * sx
        return u, k4, w_norm


@pytest.mark.parametrize("which", ["sim", "vehicle"])
def test_network_buffer_equals_the_plain_formulas_to_rounding(sim_cfg, vehicle_cfg, which):
    """4000 open-loop steps (wander, large errors, held axes): u, k4, |W_hat|, W_hat and eps_hat
    of the subsystem within 1e-12 of the plain numpy formulas, relative to each one's scale."""
    cfg = sim_cfg if which == "sim" else vehicle_cfg
    ctl = NeuralFxSMC(cfg.position)
    ctl.restore(dataclasses.replace(ctl.snapshot(), eps_hat=np.array([0.0, 0.0, -0.4 * cfg.output.thrust_max])))
    ref = _Reference(ctl)
    worst = {k: 0.0 for k in ("u", "k4", "w_norm", "w", "eps")}
    scale = {k: 0.0 for k in worst}
    e = np.zeros(6)
    for k in range(4000):
        e = 0.98 * e + RNG.normal(0, 0.05 if k < 2000 else 0.6, 6)
        x = [*e.tolist(), 0.5, -1.0, 2.0]
        hold = np.array([k % 97 < 5, k % 97 < 5, k % 331 < 3])
        want_u, want_k4, want_wn = ref.step(x, 0.01, hold)
        out = ctl.evaluate9(*x)
        ctl.adapt(out, 0.01, hold if hold.any() else None)
        for name, got, want in (("u", out.u, want_u), ("k4", out.k4, want_k4), ("w_norm", out.w_norm, want_wn),
                                ("w", ctl.w_hat, ref.w), ("eps", ctl.eps_hat, ref.eps)):
            worst[name] = max(worst[name], float(np.max(np.abs(got - want))))
            scale[name] = max(scale[name], float(np.max(np.abs(want))))
    assert all(scale[k] > 0 for k in scale), scale  # every term was active
    rel = {k: worst[k] / scale[k] for k in worst}
    assert max(rel.values()) <= 1e-12, rel


def test_outputs_and_state_stay_plain_arrays(sim_cfg, vehicle_cfg):
    """The lazily made views (u, k4, xi; q_d, u_p_limited) read, copy and compare as fields; an
    output's Phi and a W_hat kept by a caller never change afterwards; W_hat and eps_hat set from
    outside are the ones the next step uses."""
    ctl = NeuralFxSMC(sim_cfg.position)
    e, ed, r = [0.3, -0.2, 0.1], [0.1, 0.0, -0.3], [1.0, 2.0, 3.0]
    first = ctl.evaluate_floats(e, ed, r)
    phi0, w0 = first.phi.copy(), ctl.w_hat
    w0_copy = w0.copy()
    again = ctl.evaluate_floats([0.0, 0.0, 0.0], ed, r)  # evaluated twice before adapting
    assert np.array_equal(first.phi, phi0) and not np.array_equal(again.phi, phi0)
    ctl.adapt(first, 0.01)  # adapting with the older output uses its Phi
    twin = NeuralFxSMC(sim_cfg.position)
    twin.adapt(twin.evaluate_floats(e, ed, r), 0.01)
    assert np.array_equal(ctl.w_hat, twin.w_hat) and np.array_equal(ctl.eps_hat, twin.eps_hat)
    for _ in range(3):
        ctl.adapt(ctl.evaluate_floats(e, ed, r), 0.01)
    assert np.array_equal(w0, w0_copy) and not np.array_equal(ctl.w_hat, w0)  # replaced, never mutated
    assert np.array_equal(first.phi, phi0)
    for o in (again, copy.deepcopy(again), dataclasses.replace(again, m_hat=2.0)):
        assert o.u.shape == o.k4.shape == o.xi.shape == (3,) and np.array_equal(o.u, again.u)
    assert np.array_equal(again.k4, np.abs(again.k4)) and np.all(again.xi >= 0)
    with pytest.raises(AttributeError):
        again.not_a_field
    ctl.w_hat, ctl.eps_hat = np.zeros_like(ctl.w_hat), np.array([0.0, 0.0, -5.0])
    out = ctl.evaluate_floats(e, ed, r)
    assert np.all(out.k4 == 0.0) and np.all(out.w_norm == 0.0) and out.eps_hat[2] == -5.0

    cas = PositionCascade(vehicle_cfg)
    t = cas.step(np.array([0.4, -0.3, 0.9]), np.array([0.2, 0.1, 0.0]), Reference.hold([0.0, 0.0, 1.0], 0.3), 0.01)
    t = cas.step(np.array([0.4, -0.3, 0.9]), np.array([0.3, 0.1, 0.0]), Reference.hold([0.0, 0.0, 1.0], 0.3), 0.01)
    assert np.array_equal(t.q_enu_flu_d, quat_zyx_components(t.roll_d_rad, t.pitch_d_rad, t.yaw_d_rad, SCALAR))
    assert t.u_p_limited.shape == (3,) and t.finite and np.array_equal(copy.deepcopy(t).q_enu_flu_d, t.q_enu_flu_d)
    assert np.array_equal(t.accel_fb_enu_m_s2, cas.accel.a_enu_m_s2) and t.accel_fb_enu_m_s2[0] > 1.0
