"""companion.daemon.app.built: the loop's LoopRecord / LoopControl filled without the frozen
dataclass's per-field __setattr__ are the constructor's records; a missing field falls back to it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from companion.daemon import app
from companion.daemon.records import LoopControl, LoopRecord

V = np.array([0.1, -0.2, 1.0])
CONTROL = dict(adapt=True, ref_p_enu_m=V, ref_v_enu_m_s=V, ref_a_enu_m_s2=V, ref_yaw_enu_rad=0.3, e_p_enu_m=V, S=V,
               chi=V, max_phi=0.9, w_hat_norm=V, eps_hat=V, m_hat=0.05, u_p=V, thrust_norm=0.5,
               q_d_ned_frd=np.array([1.0, 0, 0, 0]), rpy_d_rad=V, saturated=False, tilt_clamped=False)


def test_fast_build_equals_the_constructor_and_stays_frozen():
    assert app._CONTROL_FIELDS == {f.name for f in dataclasses.fields(LoopControl)}
    c = app.built(LoopControl, app._CONTROL_FIELDS, CONTROL)
    assert type(c) is LoopControl and c == LoopControl(**CONTROL)
    loop = dict(seq=7, t_mono_ns=1, deadline_ns=2, period_s=0.004, mode="engaged", vehicle_mode="OFFBOARD",
                failsafe="none", vo_age_s=None, p_enu_m=V, v_enu_m_s=V, yaw_enu_rad=0.1, yaw_vo_from_mission_rad=0.0,
                vo_hold=False, vo_resets=0, control=c, sent=True, compute_us=12.5, overruns=0, record_drops=0)
    r = app.built(LoopRecord, app._LOOP_FIELDS, loop)
    ref = LoopRecord(**loop)
    assert type(r) is LoopRecord and r == ref and vars(r) == vars(ref)
    assert r.to_dict().keys() == ref.to_dict().keys()
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.seq = 8
    short = {k: x for k, x in loop.items() if k != "overruns"}  # a field with a default, not given
    r2 = app.built(LoopRecord, app._LOOP_FIELDS, short)
    assert r2.overruns == 0 and r2 == LoopRecord(**short)
    with pytest.raises(TypeError):  # an unknown field is the constructor's error, as before
        app.built(LoopRecord, app._LOOP_FIELDS, {**loop, "nope": 1})
