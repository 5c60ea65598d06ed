"""Sec III conversion, limits, frames and signs (closed loop on a point mass), attitude law."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.cascade import (
    AttitudeNeuralFxSMC, PositionCascade, Reference, euler_rates_from_body_rates, quat_zyx, thrust_to_attitude,
)
from companion.frames import euler_from_quat, quat_from_euler, quat_to_rot

from ._helpers import MASS_KG, G, fly_point_mass, hovering, with_position

NO_LIMIT = (0.0, 1e9, math.tan(math.radians(89)))


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
@pytest.mark.parametrize("u", [(1.0, 0.0, 10.0), (0.0, 1.0, 10.0), (-2.0, 1.5, 20.0)])
def test_sec3_conversion_by_hand_and_thrust_direction(u, yaw):
    u = np.array(u)
    roll, pitch, thrust, u_lim, *_ = thrust_to_attitude(u, yaw, *NO_LIMIT)
    u1 = np.linalg.norm(u)
    assert thrust == pytest.approx(u1)
    assert roll == pytest.approx(math.asin((u[0] * math.sin(yaw) - u[1] * math.cos(yaw)) / u1))
    assert pitch == pytest.approx(math.atan((u[0] * math.cos(yaw) + u[1] * math.sin(yaw)) / u[2]))
    # the body z axis of the resulting attitude points along u_p (eq 13's u_x, u_y, u_z)
    z_body = quat_to_rot(quat_from_euler(roll, pitch, yaw))[:, 2]
    assert z_body * thrust == pytest.approx(u)


def test_quat_zyx_matches_frames():
    for r, p, y in [(0.1, -0.2, 0.3), (-0.5, 0.4, 3.0), (0.0, 0.0, -3.1)]:
        assert quat_zyx(r, p, y) == pytest.approx(quat_from_euler(r, p, y))


def test_tilt_and_thrust_limits():
    tan30 = math.tan(math.radians(30))
    roll, pitch, thrust, u_lim, t_cmd, tilt_cmd, t_sat, tilt_sat = thrust_to_attitude(np.array([10.0, 0, 10.0]), 0.0, 0.0, 56.35, tan30)
    assert tilt_sat and not t_sat and tilt_cmd == pytest.approx(math.pi / 4)
    assert pitch == pytest.approx(math.radians(30)) and roll == pytest.approx(0.0)
    assert u_lim == pytest.approx([10 * tan30, 0, 10])
    *_, t_sat, tilt_sat = thrust_to_attitude(np.array([0.0, 0, 100.0]), 0.0, 0.0, 56.35, tan30)
    assert t_sat and not tilt_sat
    roll, pitch, thrust, u_lim, *_ = thrust_to_attitude(np.array([3.0, 0, -5.0]), 0.0, 0.0, 56.35, tan30)
    assert thrust == 0.0 and pitch == 0.0  # cannot push down: level, zero thrust


@pytest.mark.parametrize("target, axis, sign", [((2.0, 0, 1.0), 0, +1), ((-2.0, 0, 1.0), 0, -1),
                                                ((0, 2.0, 1.0), 1, +1), ((0, -2.0, 1.0), 1, -1)])
def test_lateral_step_tilts_the_right_way_and_arrives(sim_cfg, target, axis, sign):
    """ENU: a target east (+x) needs pitch > 0 (nose down towards east, thrust leans east);
    a target north (+y) needs roll < 0 (right-hand rotation about x tilts z towards -y)."""
    cascade = hovering(PositionCascade(sim_cfg), MASS_KG * G)
    ref = Reference.hold(target)
    t, p, tg = fly_point_mass(cascade, ref, 25.0, p0=(0, 0, 1.0), ground=False)
    assert np.all(np.abs(p[:, 2] - 1.0) < 0.1)
    early = [g for g, tt in zip(tg, t) if tt < 0.3]  # before the sliding phase (chattering) starts
    if axis == 0:
        assert np.mean([g.pitch_d_rad for g in early]) * sign > 0.05
        assert max(abs(g.roll_d_rad) for g in early) < 1e-9
    else:
        assert np.mean([g.roll_d_rad for g in early]) * -sign > 0.05
        assert max(abs(g.pitch_d_rad) for g in early) < 1e-9
    assert np.linalg.norm(p[-1] - np.array(target)) < 0.05


def test_take_off_from_rest_learns_hover_thrust_newtons(sim_cfg):
    """From rest on the ground, eps_hat = 0, no m or g: climbs to 1 m and eps_hat[z] converges to
    minus the hover thrust (2.3 kg * 9.81 = 22.56 N); hover_thrust reports it positive."""
    cascade = PositionCascade(sim_cfg)
    t, p, tg = fly_point_mass(cascade, Reference.hold([0, 0, 1.0]), 40.0)
    assert abs(p[-1][2] - 1.0) < 0.02
    assert tg[-1].position.eps_hat[2] == pytest.approx(-2.3 * 9.81, rel=0.03)
    assert tg[-1].hover_thrust == pytest.approx(2.3 * 9.81, rel=0.03)
    assert tg[-1].thrust_unit == "N"


def test_paper_law_stalls_on_the_ground_without_the_floor(sim_cfg):
    """The deviation's effect: with xi_floor = 0 (eq 19 exactly) a 0.3 m climb from rest never
    leaves the ground (Xi = 0, nothing learns); with the configured floor it takes off."""
    ref = Reference.hold([0, 0, 0.3])
    paper = PositionCascade(with_position(sim_cfg, xi_floor=0.0))
    _, p_paper, tg_paper = fly_point_mass(paper, ref, 10.0)
    assert np.all(p_paper[:, 2] == 0.0) and np.all(tg_paper[-1].position.eps_hat == 0.0)
    floored = PositionCascade(sim_cfg)
    _, p_floor, _ = fly_point_mass(floored, ref, 10.0)
    assert p_floor[-1, 2] == pytest.approx(0.3, abs=0.05)


def test_normalized_output_learns_hover_fraction(vehicle_cfg):
    """vehicle.yaml: normalized thrust; the plant maps 1.0 -> 56.35 N, so hover = 0.40. From
    eps_hat = 0 (the daemon starts at MPC_THR_HOVER instead): take off and hold 1 m up (20 s), then move.
    (vehicle.yaml's x/y integrator is slow for its phase margin, issue 9: a diagonal step straight
    from the ground winds it up while the vehicle sits, and it takes ~15 s to unwind.)"""
    cascade = PositionCascade(vehicle_cfg)
    _, p, _ = fly_point_mass(cascade, Reference.hold([0.0, 0.0, 1.0]), 20.0, newtons_per_unit=56.35)
    assert np.linalg.norm(p[-1] - [0.0, 0.0, 1.0]) < 0.03
    _, p, tg = fly_point_mass(cascade, Reference.hold([1.0, -1.0, 1.0]), 15.0, newtons_per_unit=56.35, p0=p[-1])
    assert np.linalg.norm(p[-1] - [1.0, -1.0, 1.0]) < 0.03
    assert tg[-1].hover_thrust == pytest.approx(2.3 * 9.81 / 56.35, rel=0.05)
    assert tg[-1].thrust_unit == "normalized" and 0.0 <= min(g.thrust for g in tg) and max(g.thrust for g in tg) <= 0.9


def test_anti_windup_no_adaptation_while_thrust_saturates(sim_cfg):
    """Climbing 25 m from the ground saturates the thrust at 56.35 N: on every saturated step
    neither eps_hat nor W_hat moves; on unsaturated steps they do."""
    cascade = PositionCascade(sim_cfg)
    _, _, tg = fly_point_mass(cascade, Reference.hold([0, 0, 25.0]), 6.0)
    pairs = list(zip(tg[:-1], tg[1:]))
    sat = [(a, b) for a, b in pairs if a.thrust_saturated]
    free = [(a, b) for a, b in pairs if not a.saturated]
    assert len(sat) > 50 and len(free) > 50
    assert all(a.thrust == 56.35 and a.thrust_cmd > 56.35 for a, _ in sat if a.u_p[2] > 0)
    assert all(np.array_equal(a.position.eps_hat, b.position.eps_hat) for a, b in sat)
    assert all(np.array_equal(a.position.w_norm, b.position.w_norm) for a, b in sat)
    assert sum(not np.array_equal(a.position.eps_hat, b.position.eps_hat) for a, b in free) > 0.9 * len(free)


def test_cascade_snapshot_restore(sim_cfg):
    a = PositionCascade(sim_cfg)
    fly_point_mass(a, Reference.hold([0, 0, 1.0]), 2.0)
    b = PositionCascade(sim_cfg)
    b.restore(a.snapshot())
    ta = a.step(np.array([0.1, 0, 0.9]), np.zeros(3), Reference.hold([0, 0, 1.0]), 0.01)
    tb = b.step(np.array([0.1, 0, 0.9]), np.zeros(3), Reference.hold([0, 0, 1.0]), 0.01)
    assert np.array_equal(ta.q_enu_flu_d, tb.q_enu_flu_d) and ta.thrust == tb.thrust


def test_euler_rates_from_body_rates():
    assert euler_rates_from_body_rates(np.zeros(3), np.array([0.1, 0.2, 0.3])) == pytest.approx([0.1, 0.2, 0.3])
    # finite-difference check at a tilted attitude
    eul, w, dt = np.array([0.3, -0.2, 1.0]), np.array([0.4, -0.1, 0.25]), 1e-6
    q = quat_from_euler(*eul)
    dq = np.array([1.0, *(0.5 * w * dt)])
    from companion.frames import quat_mul, quat_normalize
    eul2 = euler_from_quat(quat_normalize(quat_mul(q, dq)))
    assert euler_rates_from_body_rates(eul, w) == pytest.approx((eul2 - eul) / dt, rel=1e-4)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_attitude_law_signs_limits_and_closed_loop(sim_cfg, axis):
    """A positive angle error gives a negative torque on that axis; the torque stays in [-1, 1]
    N m; on a rigid body with the Sec IV inertia the attitude converges to the target."""
    att = AttitudeNeuralFxSMC(sim_cfg)
    eul = np.zeros(3)
    eul[axis] = 0.2
    cmd = att.step(quat_from_euler(*eul), np.zeros(3), np.zeros(3), 0.002, adapt=False)
    assert cmd.torque_flu_nm[axis] < 0 and np.all(np.delete(cmd.torque_flu_nm, axis) == 0)
    big = att.step(quat_from_euler(*(eul * 6)), np.zeros(3), np.zeros(3), 0.002, adapt=False)
    assert np.all(np.abs(big.torque_flu_nm) <= 1.0) and big.saturated[axis] and abs(big.torque_cmd_nm[axis]) > 1.0
    # closed loop: J w_dot = tau - w x J w, q_dot = q * (0, w) / 2
    from companion.frames import quat_mul, quat_normalize
    J = np.diag([0.01676, 0.01676, 0.02314])
    target = np.array([0.2, -0.15, 0.5])
    q, w, dt = np.array([1.0, 0, 0, 0]), np.zeros(3), 0.002
    for _ in range(int(6.0 / dt)):
        tau = att.step(q, w, target, dt).torque_flu_nm
        w = w + np.linalg.solve(J, tau - np.cross(w, J @ w)) * dt
        q = quat_normalize(quat_mul(q, np.array([1.0, *(0.5 * w * dt)])))
    assert euler_from_quat(q) == pytest.approx(target, abs=0.01)


@pytest.mark.parametrize("z_target, sign", [(2.0, +1), (0.4, -1)])
def test_vertical_step_thrust_direction_and_arrival(sim_cfg, z_target, sign):
    """Up: thrust above hover at first, down: below; attitude stays level; arrives within 2 cm."""
    cascade = hovering(PositionCascade(sim_cfg), MASS_KG * G)
    t, p, tg = fly_point_mass(cascade, Reference.hold([0, 0, z_target]), 20.0, p0=(0, 0, 1.0), ground=False)
    assert (tg[0].thrust - MASS_KG * G) * sign > 0.1
    assert max(abs(g.roll_d_rad) + abs(g.pitch_d_rad) for g in tg) < 1e-9
    assert abs(p[-1, 2] - z_target) < 0.02


def test_attitude_yaw_error_is_wrapped(sim_cfg):
    """Heading -pi + 0.1 towards target pi - 0.1: the error is +0.2 rad (not -2 pi + 0.2), so the
    yaw torque is negative (turn clockwise the short way)."""
    att = AttitudeNeuralFxSMC(sim_cfg)
    cmd = att.step(quat_from_euler(0, 0, -math.pi + 0.1), np.zeros(3), np.array([0, 0, math.pi - 0.1]), 0.002, adapt=False)
    assert cmd.torque_flu_nm[2] < 0 and abs(cmd.torque_flu_nm[2]) < 1.0
    assert cmd.attitude.S[2] == pytest.approx(0.2 + 0.2 * 0.2**1.4)


_vec = st.lists(st.floats(-1e6, 1e6), min_size=3, max_size=3)


@settings(max_examples=150, deadline=None)
@given(p=_vec, v=_vec, pd=_vec, yaw=st.floats(-10, 10))
def test_property_target_always_within_limits(sim_cfg, p, v, pd, yaw):
    """Any finite state and reference, however large: finite unit quaternion, thrust within
    [min, max], tilt within the limit, |torque| <= 1 N m."""
    cascade, att = PositionCascade(sim_cfg), AttitudeNeuralFxSMC(sim_cfg)
    for _ in range(3):
        tg = cascade.step(np.array(p), np.array(v), Reference.hold(pd, yaw), 0.01)
        q = tg.q_enu_flu_d
        assert tg.finite and abs(np.linalg.norm(q) - 1) < 1e-9
        assert 0.0 <= tg.thrust <= 56.35
        tilt = math.acos(max(-1.0, min(1.0, quat_to_rot(q)[2, 2])))
        assert tilt <= math.radians(35.0) + 1e-9
        cmd = att.step(q, np.array(v) * 1e-3, np.array([0.1, -0.1, yaw]), 0.002)
        assert np.all(np.isfinite(cmd.torque_flu_nm)) and np.all(np.abs(cmd.torque_flu_nm) <= 1.0)


def test_non_finite_state_gives_a_target_flagged_not_finite(sim_cfg):
    cascade = PositionCascade(sim_cfg)
    snap = cascade.snapshot()
    tg = cascade.step(np.array([0.0, math.nan, 1.0]), np.zeros(3), Reference.hold([0, 0, 1.0]), 0.01)
    assert not tg.finite and not tg.position.finite
    assert np.array_equal(cascade.snapshot().w_hat, snap.w_hat) and np.array_equal(cascade.snapshot().eps_hat, snap.eps_hat)
