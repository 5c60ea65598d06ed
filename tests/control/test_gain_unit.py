"""gain_unit: acceleration: gains in physical units, converted by m_hat = hover_hat / g.

- one step equals the output-unit law with Lambda m_hat, rho / m_hat, the same leak rate;
- m_hat follows eps_hat[z], clamped to hover_thrust_range;
- closed loop: two airframes whose hover thrusts differ (0.40 and 0.63 normalized) respond to a
  step alike in acceleration units, and differently with the same gains in the output unit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.control.cascade import PositionCascade, Reference
from companion.control.neural_fxsmc import G_M_S2, NeuralFxSMC

from ._helpers import G, MASS_KG, fly_point_mass, hovering


def _accel(cfg, lam=(2.0, 2.0, 4.0), rho1=0.5, rho2=(1.0, 1.0, 0.05), varsigma=0.05, rng=(0.15, 0.85), w0=0.0):
    p = dataclasses.replace(cfg.position, gain_unit="acceleration", hover_thrust_range=rng, lam=lam,
                            k2=(0.6, 0.6, 0.6), rho1=np.array([rho1] * 3), rho2=np.array(rho2, float), varsigma=varsigma,
                            xi_floor=0.2, accel_feedforward=False, accel_feedback=(0.0, 0.0, 0.0),
                            rbf=dataclasses.replace(cfg.position.rbf, weight_init=w0))
    return dataclasses.replace(cfg, position=p)


def test_one_step_equals_the_output_law_scaled_by_m_hat(vehicle_cfg):
    acc = _accel(vehicle_cfg, w0=0.01)  # a non-zero W_hat: the switching term and its update are compared too
    hover = 0.55
    m_hat = hover / G_M_S2
    pa = acc.position
    out_params = dataclasses.replace(pa, gain_unit="output", lam=tuple(m_hat * x for x in pa.lam),
                                     rho1=pa.rho1 / m_hat, rho2=pa.rho2 / m_hat, varsigma=pa.varsigma / m_hat)
    a, o = NeuralFxSMC(pa), NeuralFxSMC(out_params)
    for ctl in (a, o):
        s = ctl.snapshot()
        ctl.restore(type(s)(s.w_hat, np.array([0.01, -0.02, -hover]), s.centres))
    e, e_dot, ref = np.array([0.3, -0.2, 0.1]), np.array([-0.4, 0.2, 0.3]), np.array([0.0, 0.0, 1.0])
    for _ in range(5):
        for ctl in (a, o):  # eps_hat[z] back at the hover: the output-unit law is stated for that m_hat
            s = ctl.snapshot()
            ctl.restore(type(s)(s.w_hat, np.array([s.eps_hat[0], s.eps_hat[1], -hover]), s.centres))
        oa, oo = a.step(e, e_dot, ref, 0.01), o.step(e, e_dot, ref, 0.01)
        assert oa.m_hat == pytest.approx(m_hat) and oo.m_hat == 1.0
        np.testing.assert_allclose(oa.u, oo.u, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(a.w_hat, o.w_hat, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(a.eps_hat, o.eps_hat, rtol=1e-12, atol=1e-15)
        e, e_dot = 0.9 * e, 0.9 * e_dot
    # the leak is a rate: with S = 0 (e = e_dot = 0) W_hat decays by (1 - dt varsigma / rho1) in both units
    w0 = a.w_hat.copy()
    a.step(np.zeros(3), np.zeros(3), ref, 0.01)
    assert np.abs(w0).max() > 1e-3
    np.testing.assert_allclose(a.w_hat, w0 * (1 - 0.01 * pa.varsigma / pa.rho1[0]), rtol=1e-12)


def test_m_hat_follows_eps_hat_and_is_clamped(vehicle_cfg):
    ctl = NeuralFxSMC(_accel(vehicle_cfg).position)
    for eps_z, hover in ((0.0, 0.15), (-0.4, 0.4), (-3.0, 0.85), (float("nan"), None)):
        s = ctl.snapshot()
        if hover is None:  # a NaN state cannot be restored: restore refuses it
            with pytest.raises(ValueError):
                ctl.restore(type(s)(s.w_hat, np.array([0.0, 0.0, eps_z]), s.centres))
            continue
        ctl.restore(type(s)(s.w_hat, np.array([0.0, 0.0, eps_z]), s.centres))
        assert ctl.gain_scale() == pytest.approx(hover / G_M_S2)


def _step_response(cfg, hover):
    newtons_per_unit = MASS_KG * G / hover  # the airframe: same mass, motors that hover at `hover`
    cas = hovering(PositionCascade(cfg), hover)
    p0 = (0.0, 0.0, 1.0)
    t, p, _ = fly_point_mass(cas, Reference.hold([0.5, 0.0, 1.0]), 6.0, newtons_per_unit=newtons_per_unit,
                             p0=p0, ground=False)
    return t, p[:, 0]


def test_two_airframes_respond_alike_in_acceleration_units_not_in_output_units(vehicle_cfg):
    acc = _accel(vehicle_cfg, varsigma=5.0)
    _, x40 = _step_response(acc, 0.40)
    _, x63 = _step_response(acc, 0.63)
    assert np.max(np.abs(x40 - x63)) < 0.01, np.max(np.abs(x40 - x63))
    assert abs(x40[-1] - 0.5) < 0.02
    # the same Lambda in the output unit: the loop's bandwidth differs by 0.63 / 0.40
    m = 0.4 / G_M_S2
    out = dataclasses.replace(acc, position=dataclasses.replace(
        acc.position, gain_unit="output", lam=tuple(m * x for x in acc.position.lam), rho1=acc.position.rho1 / m,
        rho2=acc.position.rho2 / m, varsigma=acc.position.varsigma / m))
    _, y40 = _step_response(out, 0.40)
    _, y63 = _step_response(out, 0.63)
    np.testing.assert_allclose(y40, x40, atol=2e-3)  # at the hover it is stated for, the same law
    assert np.max(np.abs(y40 - y63)) > 0.05, np.max(np.abs(y40 - y63))
