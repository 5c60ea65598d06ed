"""The batch axis of the control math: a batch equals the single controller row by row.

``NeuralFxSMC.batch``, ``PositionCascade.batch`` and ``thrust_to_attitude`` with ``ARRAY`` run the
same equations as the single path (companion/control/elementwise.py); each row must equal the
single controller fed that row's inputs, to rounding (numpy's and libm's last bits)."""

import numpy as np

from companion.config import load_controller_config
from companion.control.cascade import PositionCascade, Reference, quat_zyx_components, thrust_to_attitude
from companion.control.cascade_batch import quat_zyx_batch, thrust_to_attitude_batch
from companion.control.elementwise import ARRAY
from companion.control.neural_fxsmc import NeuralFxSMC

from .conftest import SIM_YAML

VEHICLE_YAML = SIM_YAML.parent / "vehicle.yaml"
TOL = 1e-9


def _inputs(rng, n_steps, n):
    e = rng.normal(0.0, 0.6, (n_steps, n, 3))
    e_dot = rng.normal(0.0, 0.8, (n_steps, n, 3))
    e_dot[:, :, 1] *= rng.random((n_steps, n)) > 0.2  # some exact zeros (sign(0), 0**0)
    ref = rng.normal(0.0, 2.0, (n_steps, n, 3))
    hold = rng.random((n_steps, n, 3)) < 0.2
    return e, e_dot, ref, hold


def test_neural_fxsmc_batch_rows_equal_single_subsystems():
    cfg = load_controller_config(VEHICLE_YAML)  # gain_unit acceleration: m_hat per row
    n, steps = 4, 300
    single = [NeuralFxSMC(cfg.position) for _ in range(n)]
    batch = NeuralFxSMC(cfg.position).batch(n)
    e, e_dot, ref, hold = _inputs(np.random.default_rng(3), steps, n)
    for k in range(steps):
        h = None if k % 3 == 0 else hold[k]
        out = batch.step(e[k], e_dot[k], ref[k], 0.01, hold=h)
        for i, sub in enumerate(single):
            o = sub.step(e[k, i], e_dot[k, i], ref[k, i], 0.01, hold=None if h is None else h[i])
            for f in ("u", "S", "chi", "k4", "xi", "phi", "eps_hat", "w_norm"):
                assert np.max(np.abs(getattr(out, f)[i] - getattr(o, f))) < TOL, (k, i, f)
            assert out.finite[i] == o.finite and abs(out.m_hat[i] - o.m_hat) < TOL
    for i, sub in enumerate(single):
        assert np.max(np.abs(batch.w_hat[i] - sub.w_hat)) < TOL
        assert np.max(np.abs(batch.eps_hat[i] - sub.eps_hat)) < TOL
    assert np.max(np.abs(batch.w_hat[0] - batch.w_hat[1])) > 1e-6  # the rows learned different things


def test_position_cascade_batch_equals_single_with_saturation_and_feedback():
    cfg = load_controller_config(VEHICLE_YAML)  # feed-forward, acceleration feedback, normalised thrust
    n, steps, dt = 3, 400, 0.01
    singles = [PositionCascade(cfg) for _ in range(n)]
    batch = PositionCascade(cfg).batch(n)
    rng = np.random.default_rng(7)
    t = np.arange(steps) * dt
    amp = np.array([0.05, 0.6, 4.0])  # hover wander, a step, a far setpoint (tilt and thrust limits)
    p = amp[None, :, None] * np.stack([np.sin(0.7 * t), np.cos(0.4 * t), 0.5 * np.sin(t)], -1)[:, None, :]
    p = p + rng.normal(0, 1e-3, p.shape)
    v = np.gradient(p, dt, axis=0)
    ref_p = np.array([0.0, 0.0, 1.0])
    sat = np.zeros(n, dtype=bool)
    for k in range(steps):
        refs = [Reference(ref_p, np.zeros(3), np.array([0.1, 0.0, 0.0]) * np.sin(t[k]), 0.3 * i) for i in range(n)]
        tb = batch.step(p[k], v[k], np.tile(ref_p, (n, 1)), np.zeros((n, 3)), np.stack([r.a_enu_m_s2 for r in refs]),
                        np.array([r.yaw_enu_rad for r in refs]), dt)
        for i, c in enumerate(singles):
            ts = c.step(p[k, i], v[k, i], refs[i], dt)
            assert abs(tb.thrust[i] - ts.thrust) < TOL and abs(tb.roll_d_rad[i] - ts.roll_d_rad) < TOL
            assert abs(tb.pitch_d_rad[i] - ts.pitch_d_rad) < TOL and tb.saturated[i] == ts.saturated
            assert np.max(np.abs(np.array([q[i] for q in tb.q_enu_flu_d]) - ts.q_enu_flu_d)) < TOL
            assert np.max(np.abs(tb.u_p[i] - ts.u_p)) < TOL and abs(tb.hover_thrust[i] - ts.hover_thrust) < TOL
            sat[i] |= ts.saturated
    assert sat[2] and not sat[0]  # the far setpoint hit a limit (anti-windup per row), the hover did not


def test_thrust_to_attitude_array_equals_scalar_including_edge_cases():
    u = np.array([[0.1, -0.2, 0.5], [3.0, 1.0, 0.4], [0.0, 0.0, 0.0], [0.2, 0.1, -0.3], [0.0, 0.0, 2.0]])
    yaw = np.array([0.0, 1.0, -2.0, 0.5, 3.0])
    arr = thrust_to_attitude(u, yaw, 0.05, 0.9, np.tan(np.radians(35)), ARRAY)
    for i in range(len(u)):
        one = thrust_to_attitude(u[i], float(yaw[i]), 0.05, 0.9, np.tan(np.radians(35)))
        for a, b in zip(arr, one):
            assert np.max(np.abs(np.asarray(a, float)[i] - np.asarray(b, float))) < TOL
    bat = thrust_to_attitude_batch(u[:, 0].copy(), u[:, 1].copy(), u[:, 2].copy(), yaw, 0.05, 0.9, np.tan(np.radians(35)))
    for a, b in zip(bat, [arr[j] for j in (0, 1, 2, 4, 6, 7)]):  # roll, pitch, thrust, thrust_cmd, sats
        assert np.array_equal(np.asarray(a), np.asarray(b))
    up = u[[0, 1, 3, 4]]  # u1 > 0 everywhere: the branch without where()
    bat = thrust_to_attitude_batch(up[:, 0].copy(), up[:, 1].copy(), up[:, 2].copy(), yaw[[0, 1, 3, 4]], 0.05, 0.9, 0.7)
    arr = thrust_to_attitude(up, yaw[[0, 1, 3, 4]], 0.05, 0.9, 0.7, ARRAY)
    for a, b in zip(bat, [arr[j] for j in (0, 1, 2, 4, 6, 7)]):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_batch_state_round_trips_and_a_non_finite_row_keeps_its_state():
    cfg = load_controller_config(VEHICLE_YAML)
    n = 37  # long enough for numpy's vector loops over the batch axis (and a remainder)
    batch = NeuralFxSMC(cfg.position).batch(n)
    rng = np.random.default_rng(11)
    w = rng.normal(0.0, 0.1, batch.w_hat.shape)
    eps = rng.normal(0.0, 0.1, (n, 3))
    batch._set_state(w, eps)  # what the simulator does with network=False (internal layout: axis-major)
    assert np.array_equal(batch.w_hat, w) and np.array_equal(batch.eps_hat, eps)
    assert np.max(np.abs(batch._w_norm - np.sqrt((w * w).sum(axis=1)))) < TOL
    singles = [NeuralFxSMC(cfg.position) for _ in range(n)]
    for i, s in enumerate(singles):
        s._set_state(w[i].copy(), eps[i].copy())
    e, e_dot, ref, hold = _inputs(rng, 20, n)
    e[5, 3, 0] = np.nan  # vehicle 3 at step 5: no adaptation for it, the others adapt
    for k in range(20):
        w_before = batch.w_hat.copy()
        out = batch.step(e[k], e_dot[k], ref[k], 0.01, hold=hold[k])
        for i in (0, 3, 17, 36):
            o = singles[i].step(e[k, i], e_dot[k, i], ref[k, i], 0.01, hold=hold[k, i])
            assert out.finite[i] == o.finite
            assert np.max(np.abs(batch.w_hat[i] - singles[i].w_hat)) < TOL
            assert np.max(np.abs(batch.eps_hat[i] - singles[i].eps_hat)) < TOL
            assert np.max(np.abs(out.u[i] - o.u), initial=0.0) < TOL or not o.finite
        if k == 5:
            assert not out.finite[3] and np.array_equal(batch.w_hat[3], w_before[3])
            assert not np.array_equal(batch.w_hat[0], w_before[0])


def test_quat_zyx_batch_equals_the_array_components():
    rng = np.random.default_rng(5)
    roll, pitch, yaw = rng.uniform(-1.2, 1.2, 41), rng.uniform(-1.2, 1.2, 41), rng.uniform(-3.5, 3.5, 41)
    yaw[3] = 2 * np.pi - 0.1  # w < 0 before the sign flip
    want = quat_zyx_components(roll, pitch, yaw, ARRAY)
    got = quat_zyx_batch(roll, pitch, yaw)
    for a, b in zip(got, want):
        assert np.max(np.abs(a - b)) < 1e-15
    assert min(got[0]) >= 0.0
