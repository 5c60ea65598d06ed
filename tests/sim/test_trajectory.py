"""Trajectories: velocity/acceleration consistent with position; spec validation."""

import numpy as np
import pytest

from companion.trajectory import Clelia, from_spec

SPECS = [
    {"type": "circle", "center_enu_m": [0, 0, 1], "radius_m": 0.9, "period_s": 10},
    {"type": "helix", "center_enu_m": [0, 0, 1], "radius_m": 1.2, "period_s": 12, "climb_m": 2, "climb_s": 36},
    {"type": "clelia"},
    {"type": "setpoint", "p_enu_m": [1, 2, 3], "takeoff_s": 4},
]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s["type"])
def test_derivatives_match_finite_differences(spec):
    traj = from_spec(spec)
    h = 1e-5
    for t in (0.5, 1.7, 3.3, 9.1):
        r, rp, rm = traj.reference(t), traj.reference(t + h), traj.reference(t - h)
        np.testing.assert_allclose(r.v_enu_m_s, (rp.p_enu_m - rm.p_enu_m) / (2 * h), atol=1e-5)
        np.testing.assert_allclose(r.a_enu_m_s2, (rp.v_enu_m_s - rm.v_enu_m_s) / (2 * h), atol=1e-4)


def test_takeoff_ramp_starts_at_rest_on_the_ground_and_reaches_the_first_point():
    traj = from_spec({"type": "clelia", "origin_enu_m": [0, 0, 1], "takeoff_s": 3}, start_enu_m=(0, 0, 0))
    r0 = traj.reference(0.0)
    np.testing.assert_allclose(r0.p_enu_m, 0)
    np.testing.assert_allclose(r0.v_enu_m_s, 0)
    np.testing.assert_allclose(traj.reference(3.0).p_enu_m, [0, 0, 1])


def test_clelia_goes_from_south_to_north_pole():
    c = Clelia()
    np.testing.assert_allclose(c.reference(0).p_enu_m, 0, atol=1e-12)
    np.testing.assert_allclose(c.reference(c.duration_s).p_enu_m, [0, 0, 4], atol=1e-9)
    r = [np.linalg.norm(c.reference(t).p_enu_m - [0, 0, 2]) for t in np.linspace(0, 40, 50)]
    np.testing.assert_allclose(r, 2.0)


def test_jumps_step_every_hold():
    j = from_spec({"type": "jumps", "points_enu_m": [[0, 0, 1], [1, 0, 1]], "hold_s": 7})
    assert j.reference(6.9).p_enu_m[0] == 0 and j.reference(7.0).p_enu_m[0] == 1 and j.reference(99).p_enu_m[0] == 1


@pytest.mark.parametrize("spec, match", [
    ({"type": "spiral"}, "trajectory.type = 'spiral'"),
    ({"type": "circle", "radius_m": -1}, "trajectory.radius_m = -1"),
    ({"type": "setpoint", "p_enu_m": [0, 0]}, "trajectory.p_enu_m"),
    ({"type": "setpoint", "speed": 3}, "unknown key 'speed'"),
])
def test_bad_specs_name_key_and_value(spec, match):
    with pytest.raises(ValueError, match=match):
        from_spec(spec)
