"""companion.trajectory.TakeoffRamp: the cached constant reference (after the ramp, and in a hold)
is bit for bit what the ramp's formula gives, and read-only (the loop shares it with its records)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.trajectory import TakeoffRamp


def _formula(p0, alt, ramp_s, yaw, t_s):  # the ramp's formula, as written before the cache
    f = min(max(t_s / ramp_s, 0.0), 1.0)
    vz = alt / ramp_s if 0.0 <= t_s < ramp_s else 0.0
    return np.asarray(p0, float) + np.array([0.0, 0.0, alt * f]), np.array([0.0, 0.0, vz]), np.zeros(3), yaw


@pytest.mark.parametrize("alt", [0.0, -0.0, 1.0, 2.5, -1.0])
def test_every_instant_equals_the_formula_bit_for_bit(alt):
    p0 = np.array([0.3, -0.0, 1.2])
    ramp = TakeoffRamp(p0, 0.7, alt, 2.0)
    for t in (-1.0, 0.0, 1e-9, 0.5, 1.999999, 2.0, 2.0000001, 10.0, 1e9):
        r = ramp.reference(t)
        p, v, a, yaw = _formula(p0, alt, 2.0, 0.7, t)
        for got, want in ((r.p_enu_m, p), (r.v_enu_m_s, v), (r.a_enu_m_s2, a)):
            assert got.tobytes() == want.tobytes(), (alt, t)
        assert r.yaw_enu_rad == yaw


def test_the_constant_reference_is_shared_and_read_only():
    hold = TakeoffRamp(np.array([1.0, 2.0, 3.0]), 0.0, 0.0, 1.0)
    assert hold.reference(0.1) is hold.reference(5.0)
    with pytest.raises(ValueError):
        hold.reference(0.1).p_enu_m[2] = 0.0
    climb = TakeoffRamp(np.zeros(3), 0.0, 1.0, 1.0)
    assert climb.reference(0.5) is not climb.reference(0.6)  # on the ramp: computed
    assert climb.reference(0.5).p_enu_m.flags.writeable
    assert climb.reference(1.0) is climb.reference(3.0)
