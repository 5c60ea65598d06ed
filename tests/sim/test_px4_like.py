"""PX4-like loops: signs, limits, and a closed loop on the rigid-body plant."""

import math

import numpy as np
import pytest

from sitl_mock.world.px4_like import AttitudeControl, AttitudeGains, AttitudeLoop, RateControl, RateGains
from sitl_mock.world.px4_position import HoverThrustParams, PositionControl, body_z_to_attitude
from companion.frames import euler_from_quat, quat_from_euler
from sitl_mock.world.plant import PlantParams, RigidBodyPlant


def test_attitude_error_signs_and_rate_limit():
    att = AttitudeControl()
    level = quat_from_euler(0, 0, 0)
    r = att.update(level, quat_from_euler(0.1, 0, 0))
    assert r[0] > 0 and abs(r[1]) < 1e-9
    r = att.update(level, quat_from_euler(0, -0.1, 0))
    assert r[1] < 0
    r = att.update(level, quat_from_euler(0, 0, 0.2))
    assert r[2] > 0
    r = att.update(level, quat_from_euler(3.0, 0, 0))
    assert r[0] == pytest.approx(math.radians(220))


def test_body_z_to_attitude_keeps_heading():
    q = body_z_to_attitude(np.array([0.1, 0.0, 1.0]), 0.0)
    roll, pitch, yaw = euler_from_quat(q)
    assert pitch > 0 and abs(roll) < 1e-9 and abs(yaw) < 1e-9  # thrust toward +x east: nose down
    q = body_z_to_attitude(np.array([0.0, 0.1, 1.0]), math.pi / 2)
    roll, pitch, yaw = euler_from_quat(q)
    assert pitch > 0 and yaw == pytest.approx(math.pi / 2)


def test_position_loop_tilt_limit_and_thrust_saturation():
    pc = PositionControl(max_thrust=1.0, hover=HoverThrustParams(initial=0.4))
    out = pc.update([0, 0, 0], [0, 0, 0], [0, 0, 0], 0.0, [100.0, 0, 0], dt_s=0.01)
    tilt = math.acos(out.thrust_vec_enu[2] / out.thrust)
    assert tilt <= math.radians(45) + 1e-9 and out.thrust <= 1.0 + 1e-12
    assert out.euler_d_rad[1] > 0.5  # pitch forward toward +x


@pytest.mark.parametrize("rotor_inertia", [1.2e-5, 0.016])
def test_px4_cascade_takes_off_hovers_and_moves(rotor_inertia):
    params = PlantParams(rotor_inertia_kg_m2=rotor_inertia)
    plant = RigidBodyPlant(params)
    pc = PositionControl(max_thrust=params.max_thrust_n,
                         hover=HoverThrustParams(initial=28.0, min_value=5.0, max_value=50.0))
    al = AttitudeLoop(params.inertia_kg_m2)
    v_prev = np.zeros(3)
    for k in range(12000):
        s = plant.state
        if k % 10 == 0:
            sp = [0, 0, 1] if k < 6000 else [2, -1, 1.5]
            tgt = pc.update(s.p_enu_m, s.v_enu_m_s, (s.v_enu_m_s - v_prev) / 0.01, s.euler_rad[2], sp,
                            yaw_sp_enu_rad=0.5 if k >= 6000 else 0.0, dt_s=0.01, landed=plant.on_ground)
            v_prev = s.v_enu_m_s
        if k == 5999:
            np.testing.assert_allclose(s.p_enu_m, [0, 0, 1], atol=0.02)
            assert pc.hover_thrust == pytest.approx(params.hover_thrust_n, rel=0.01)
        out = al.step(s.q_enu_flu, s.omega_flu_rad_s, tgt.q_d_enu_flu, 1e-3, landed=plant.on_ground)
        plant.step(tgt.thrust, out.torque_flu_nm)
    np.testing.assert_allclose(plant.state.p_enu_m, [2, -1, 1.5], atol=0.1)
    assert plant.state.euler_rad[2] == pytest.approx(0.5, abs=0.01)


def test_horizontal_integrator_does_not_wind_up_at_the_tilt_limit():
    """PX4's tracking anti-reset windup compares the acceleration setpoint with the acceleration
    the limited thrust produces (PositionControl.cpp, _velocityControl: acc_sp_xy vs
    acc_sp_xy_produced), so it also acts while the *tilt* limit holds the output. Held at 45 deg
    towards a far setpoint for 5 s, the integral must stay small (unprotected: 0.4 * 12 * 5 = 24)."""
    pc = PositionControl(max_thrust=1.0, estimate_hover=False)
    for _ in range(500):
        t = pc.update(np.zeros(3), np.zeros(3), np.zeros(3), 0.0, np.array([50.0, 0.0, 0.0]), dt_s=0.01)
    assert math.degrees(math.atan2(math.hypot(*t.thrust_vec_enu[:2]), t.thrust_vec_enu[2])) == pytest.approx(45.0)
    # it settles where the velocity error and the ARW term balance (here about -1 m/s^2)
    assert abs(pc._int[0]) < 2.0
    assert abs(pc._int[1]) < 1e-12


# --- the scalar attitude P and rate PID against the vector form they replaced ---------------
def _reference_attitude(att: AttitudeControl, q, q_d, yawspeed_ff=0.0):
    """AttitudeControl.update as it was written with numpy vectors (commit 1afeec9)."""
    from sitl_mock.world.px4_like import _canonical, _quat_between
    from companion.frames import quat_conj, quat_mul, quat_normalize, quat_to_rot

    qd = quat_normalize(q_d)
    e_z, e_z_d = quat_to_rot(q)[:, 2], quat_to_rot(qd)[:, 2]
    qd_red = _quat_between(e_z, e_z_d)
    qd_red = qd if abs(qd_red[1]) > 1 - 1e-5 or abs(qd_red[2]) > 1 - 1e-5 else quat_mul(qd_red, q)
    qd_dyaw = _canonical(quat_mul(quat_conj(qd_red), qd))
    w, z = min(1.0, max(-1.0, qd_dyaw[0])), min(1.0, max(-1.0, qd_dyaw[3]))
    yw = att._yaw_w
    qd = quat_mul(qd_red, np.array([math.cos(yw * math.acos(w)), 0.0, 0.0, math.sin(yw * math.asin(z))]))
    qe = _canonical(quat_mul(quat_conj(q), qd))
    rate_sp = 2.0 * qe[1:] * att._p + quat_to_rot(q)[2, :] * yawspeed_ff
    return np.clip(rate_sp, -att._lim, att._lim)


class _ReferenceRate:
    """RateControl.update as it was written with numpy vectors (commit 1afeec9)."""

    def __init__(self, rc: RateControl):
        self.rc, self.int, self.prev, self.acc = rc, np.zeros(3), None, np.zeros(3)

    def update(self, rate, sp, dt, landed):
        rc = self.rc
        if self.prev is not None:
            a = dt / (dt + 1.0 / (2 * math.pi * rc.gains.dterm_cutoff_hz))
            self.acc = self.acc + a * ((rate - self.prev) / dt - self.acc)
        self.prev = rate
        err = sp - rate
        torque = rc._J * (rc._p * err + self.int - rc._d * self.acc + rc._ff * sp)
        lim = rc.torque_limit_nm
        if not landed:
            e = np.where(torque >= lim, np.minimum(err, 0.0), err)
            e = np.where(torque <= -lim, np.maximum(e, 0.0), e)
            new = self.int + np.maximum(0.0, 1.0 - (e / math.radians(400.0)) ** 2) * rc._i * e * dt
            if np.all(np.isfinite(new)):
                self.int = np.clip(new, -rc._ilim, rc._ilim)
        return np.clip(torque, -lim, lim)


def test_scalar_inner_loop_equals_the_vector_form():
    """The float-by-float attitude P and rate PID (7x cheaper) compute what the numpy form did, on
    random attitudes (tilted up to 86 deg, unnormalised and sign-flipped targets, opposite tilts),
    yaw feed-forward, saturated torques and landed steps."""
    rng = np.random.default_rng(0)
    att = AttitudeControl(AttitudeGains(p_rad_s_per_rad=(5.0, 7.0, 2.5)))
    rc = RateControl((0.01, 0.012, 0.02), RateGains(p=(20.0, 15.0, 9.0), ff=(0.1, 0.0, 0.2)), torque_limit_nm=0.3)
    ref = _ReferenceRate(rc)
    worst = 0.0
    for k in range(3000):
        q = quat_from_euler(*rng.uniform(-1.5, 1.5, 3)) * (1 if k % 2 else -1)
        q_d = quat_from_euler(*rng.uniform(-1.5, 1.5, 3)) * rng.uniform(0.5, 2.0) * (-1 if k % 5 == 0 else 1)
        if k % 7 == 0:
            q_d = quat_from_euler(math.pi - 0.01, 0.0, 0.3) if k % 2 else q_d
        ff = float(rng.uniform(-1, 1)) if k % 3 == 0 else 0.0
        sp = att.update(q, q_d, ff)
        worst = max(worst, float(np.abs(sp - _reference_attitude(att, q, q_d, ff)).max()))
        w = rng.normal(0.0, 3.0, 3)
        landed = k % 11 == 0
        tq = rc.update(w, sp, 0.004, landed)
        worst = max(worst, float(np.abs(tq - ref.update(w, sp, 0.004, landed)).max()),
                    float(np.abs(rc._int - ref.int).max()))
    assert worst < 1e-9, worst
