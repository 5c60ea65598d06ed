"""Physics checks of sitl_mock.world.plant: free fall, hover, torque-free spin, ground, payloads."""

import math

import numpy as np
import pytest

from companion.frames import quat_from_euler, quat_to_rot
from sitl_mock.world.plant import Eq13Plant, PlantParams, RigidBodyPlant, make_plant

NO_DRAG = dict(drag_xyz_n_s_m=(0.0, 0.0, 0.0), drag_pqr_nm_s_rad=(0.0, 0.0, 0.0))


@pytest.mark.parametrize("model", ["rigid", "eq13"])
def test_free_fall_matches_closed_form(model):
    plant = make_plant(model, PlantParams(**NO_DRAG), p_enu_m=(1.0, 2.0, 50.0))
    plant.set_state((1.0, 2.0, 50.0), (0.5, 0.0, 1.0), quat_from_euler(0, 0, 0.3), (0, 0, 0))
    for _ in range(2000):
        plant.step(0.0, (0.0, 0.0, 0.0))
    t, g = 2.0, plant.params.gravity_m_s2
    s = plant.state
    np.testing.assert_allclose(s.p_enu_m, [1.0 + 0.5 * t, 2.0, 50.0 + 1.0 * t - 0.5 * g * t * t], atol=1e-9)
    np.testing.assert_allclose(s.v_enu_m_s, [0.5, 0.0, 1.0 - g * t], atol=1e-9)


@pytest.mark.parametrize("model", ["rigid", "eq13"])
def test_hover_at_exactly_hover_thrust(model):
    params = PlantParams()
    assert params.hover_thrust_n == pytest.approx(22.54)
    assert params.thrust_norm_from_n(22.54) == pytest.approx(0.4)
    assert params.thrust_n_from_norm(0.4) == pytest.approx(22.54)
    plant = make_plant(model, params, p_enu_m=(0.0, 0.0, 5.0))
    for _ in range(5000):
        plant.step(params.hover_thrust_n, (0.0, 0.0, 0.0))
    np.testing.assert_allclose(plant.state.p_enu_m, [0, 0, 5.0], atol=1e-9)
    # 1% more thrust climbs with a = 0.01 g
    for _ in range(1000):
        plant.step(params.hover_thrust_n * 1.01, (0.0, 0.0, 0.0))
    assert plant.state.p_enu_m[2] - 5.0 == pytest.approx(0.5 * 0.098 * 1.0, rel=0.02)


def test_thrust_curve_quadratic_inverse():
    params = PlantParams(thrust_model_factor=0.3)
    for u in (0.0, 0.1, 0.4, 0.77, 1.0):
        assert params.thrust_norm_from_n(params.thrust_n_from_norm(u)) == pytest.approx(u, abs=1e-12)
    with pytest.raises(ValueError, match="thrust_model_factor"):
        PlantParams(thrust_model_factor=1.5)


@pytest.mark.parametrize("model", ["rigid", "eq13"])
def test_motor_lag_is_a_first_order_step_response(model):
    tau = 0.05
    params = PlantParams(motor_tau_s=tau, **NO_DRAG)
    plant = make_plant(model, params, p_enu_m=(0.0, 0.0, 100.0))
    plant.set_state((0, 0, 100.0), (0, 0, 0), quat_from_euler(0, 0, 0), (0, 0, 0))
    cmd = 2.0 * params.hover_thrust_n
    applied = []
    for _ in range(round(3 * tau / plant.dt_s)):
        plant.step(cmd, (0.0, 0.0, 0.2))
        applied.append((plant.last_thrust_n, plant.last_torque_flu_nm[2]))
    k = round(tau / plant.dt_s) - 1  # after tau: 1 - 1/e of the step
    assert applied[k][0] == pytest.approx(cmd * (1 - math.exp(-1)), rel=1e-9)
    assert applied[k][1] == pytest.approx(0.2 * (1 - math.exp(-1)), rel=1e-9)
    assert applied[-1][0] == pytest.approx(cmd * (1 - math.exp(-3)), rel=1e-9)
    # the vertical speed integrates the lagged thrust, not the command
    lagged = make_plant(model, PlantParams(**NO_DRAG), p_enu_m=(0.0, 0.0, 100.0))
    for th, _ in applied:
        lagged.step(th, (0.0, 0.0, 0.0))
    assert plant.state.v_enu_m_s[2] == pytest.approx(lagged.state.v_enu_m_s[2], rel=1e-6)
    with pytest.raises(ValueError, match="motor_tau_s"):
        PlantParams(motor_tau_s=-0.01)


def test_torque_free_spin_non_principal_axis_conserves_energy_and_momentum():
    params = PlantParams(inertia_kg_m2=(0.01676, 0.02, 0.02314), **NO_DRAG)  # asymmetric: real tumbling
    plant = RigidBodyPlant(params, p_enu_m=(0, 0, 1000.0))
    w0 = np.array([3.0, 0.2, 2.0])  # mostly about the intermediate-free x/z mix: not a principal axis
    plant.set_state((0, 0, 1000.0), (0, 0, 0), quat_from_euler(0.2, -0.1, 0.5), w0)
    J = np.diag(params.inertia_kg_m2)

    def invariants():
        s = plant.state
        w = s.omega_flu_rad_s
        return 0.5 * w @ J @ w, quat_to_rot(s.q_enu_flu) @ (J @ w)

    e0, h0 = invariants()
    for _ in range(5000):  # 5 s of free fall, no thrust: rotors stopped, no torque
        plant.step(0.0, (0.0, 0.0, 0.0))
    e1, h1 = invariants()
    assert abs(e1 - e0) / e0 < 1e-6
    assert np.linalg.norm(h1 - h0) / np.linalg.norm(h0) < 1e-6
    assert np.linalg.norm(plant.state.omega_flu_rad_s - w0) > 0.1  # the body really tumbled


def test_rotor_gyroscopic_term_does_no_work():
    """With spinning rotors (yaw torque -> Omega_r != 0) the gyroscopic torque is a rotation."""
    params = PlantParams(**NO_DRAG)
    plant = RigidBodyPlant(params, p_enu_m=(0, 0, 1000.0))
    plant.set_state((0, 0, 1000.0), (0, 0, 0), quat_from_euler(0, 0, 0), (1.0, -0.5, 0.0))
    assert params.residual_rotor_speed_rad_s(20.0, (0, 0, 0.05)) != 0.0
    J = np.diag(params.inertia_kg_m2)
    w = plant.state.omega_flu_rad_s
    e_xy0 = 0.5 * (J[0, 0] * w[0] ** 2 + J[1, 1] * w[1] ** 2)
    for _ in range(200):
        plant.step(20.0, (0.0, 0.0, 0.0))
    # with zero yaw torque Omega_r = 0: rates unchanged apart from Euler coupling (symmetric J: none)
    np.testing.assert_allclose(plant.state.omega_flu_rad_s, [1.0, -0.5, 0.0], atol=1e-9)
    plant.set_state((0, 0, 1000.0), (0, 0, 0), quat_from_euler(0, 0, 0), (1.0, -0.5, 0.0))
    for _ in range(200):
        plant.step(20.0, (0.0, 0.0, 1e-12))  # tiny yaw torque: rotors differ, Omega_r ~ 0
    w = plant.state.omega_flu_rad_s
    assert 0.5 * (J[0, 0] * w[0] ** 2 + J[1, 1] * w[1] ** 2) == pytest.approx(e_xy0, rel=1e-6)


def test_mixer_round_trip():
    params = PlantParams()
    w = params.rotor_speeds_rad_s(22.54, (0.1, -0.05, 0.02))
    f = [params.k_f * x * x for x in w]
    L = params.arm_length_m / math.sqrt(2)
    assert sum(f) == pytest.approx(22.54)
    assert L * (-f[0] + f[1] + f[2] - f[3]) == pytest.approx(0.1)
    assert L * (-f[0] + f[1] - f[2] + f[3]) == pytest.approx(-0.05)
    assert params.drag_to_thrust_m * (f[0] + f[1] - f[2] - f[3]) == pytest.approx(0.02)
    assert params.residual_rotor_speed_rad_s(22.54, (0, 0, 0)) == pytest.approx(0.0, abs=1e-9)
    assert params.thrust_n_from_norm(1.0) == pytest.approx(sum(params.k_f * params.rotor_speed_max_rad_s**2 for _ in range(4)))


@pytest.mark.parametrize("model", ["rigid", "eq13"])
def test_ground_contact_sits_lifts_off_and_lands(model):
    plant = make_plant(model)
    assert plant.on_ground
    for _ in range(1000):
        plant.step(10.0, (0.5, 0.5, 0.5))  # below weight: sits, ignores torques
    s = plant.state
    assert plant.on_ground and s.p_enu_m[2] == 0.0 and np.allclose(s.omega_flu_rad_s, 0)
    for _ in range(1000):
        plant.step(30.0, (0.0, 0.0, 0.0))
    assert not plant.on_ground and plant.state.p_enu_m[2] > 0.5
    z_min = 1e9
    for _ in range(4000):
        plant.step(15.0, (0.0, 0.0, 0.0))
        z_min = min(z_min, plant.state.p_enu_m[2])
    assert z_min >= 0.0 and plant.on_ground
    assert plant.last_touchdown_speed_m_s > 0.5
    assert np.allclose(plant.state.v_enu_m_s, 0)


def test_non_finite_input_rejected_and_limits_clamp():
    plant = RigidBodyPlant()
    with pytest.raises(ValueError, match="non-finite"):
        plant.step(float("nan"), (0, 0, 0))
    plant.step(1e6, (5.0, -5.0, 0.2))
    assert plant.last_thrust_n == 56.35
    np.testing.assert_allclose(plant.last_torque_flu_nm, [1.0, -1.0, 0.2])


def test_off_centre_payload_weight_torque_sign_and_mass_step():
    plant = RigidBodyPlant(PlantParams(**NO_DRAG), p_enu_m=(0, 0, 10.0))
    plant.attach_payload(0.368, (0.1, 0.0, 0.0), "battery")
    assert plant.mass_kg == pytest.approx(2.668)
    plant.step(plant.mass_kg * plant.params.gravity_m_s2, (0, 0, 0))
    # weight ahead of the centre of mass: nose-down pitch, +y body rate in FLU
    w = plant.state.omega_flu_rad_s
    assert w[1] > 0 and abs(w[0]) < 1e-12
    jy = 0.01676 + 0.368 * 0.01
    assert w[1] == pytest.approx(0.368 * 9.8 * 0.1 / jy * 1e-3, rel=1e-3)
    assert plant.release_payload("battery") and plant.mass_kg == pytest.approx(2.3)
    assert not plant.release_payload("battery")


def test_eq13_matches_rigid_body_at_small_angles():
    """Same input sequence, small attitude: the two models agree (Omega_r = 0: no yaw torque)."""
    params = PlantParams()
    a, b = RigidBodyPlant(params, p_enu_m=(0, 0, 5)), Eq13Plant(params, p_enu_m=(0, 0, 5))
    for k in range(3000):
        t = k * 1e-3
        tq = (0.002 * math.sin(3 * t), 0.002 * math.cos(2 * t), 0.0)
        a.step(22.6, tq)
        b.step(22.6, tq)
    sa, sb = a.state, b.state
    assert np.max(np.abs(sa.euler_rad)) > 0.02  # it really moved
    # second-order kinematic coupling (Euler rates vs body rates) is what separates them
    np.testing.assert_allclose(sa.euler_rad, sb.euler_rad, atol=5e-3)
    np.testing.assert_allclose(sa.p_enu_m, sb.p_enu_m, atol=5e-3)


def test_eq13_printed_theta_row_sign_diverges_and_consistent_sign_conserves():
    """Eq (13) as printed couples roll/pitch rates through [[0, -a], [-a, 0]] (a = J_r Omega_r / J):
    unstable. With the consistent sign the coupling is a rotation: the rate norm is kept."""
    norms = {}
    for sign in (-1.0, 1.0):
        params = PlantParams(eq13_theta_rotor_sign=sign, **NO_DRAG)
        plant = Eq13Plant(params, p_enu_m=(0, 0, 100.0))
        plant.set_state((0, 0, 100.0), (0, 0, 0), quat_from_euler(0, 0, 0), (0.01, 0.0, 0.0))
        for _ in range(50):
            plant.step(params.hover_thrust_n, (0.0, 0.0, 0.05))  # yaw torque -> Omega_r ~ 2e2 rad/s
        e_dot = plant._x[9:11]
        norms[sign] = math.hypot(*e_dot)
    assert norms[-1.0] > 100 * 0.01  # grew by > 100x in 50 ms
    assert norms[1.0] == pytest.approx(0.01, rel=0.05)
