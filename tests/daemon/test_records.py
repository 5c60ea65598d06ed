"""The /loop record type: the schema the recorder registers is generated from it, it survives a
real MCAP round trip, and records written before it existed (main's dicts) read the same."""

from __future__ import annotations

import json
import math

import numpy as np

from companion.daemon.modes import Failsafe, Mode
from companion.daemon.recorder import TOPICS, Recorder, loop_records, read_mcap
from companion.daemon.records import LoopControl, LoopRecord

V = np.array([0.1, -0.2, 1.0])


def _record(control: bool, hold: bool = False) -> LoopRecord:
    c = LoopControl(adapt=True, ref_p_enu_m=V, ref_v_enu_m_s=V, ref_a_enu_m_s2=V, ref_yaw_enu_rad=0.3, e_p_enu_m=V,
                    S=V, chi=V, max_phi=0.5, w_hat_norm=V, eps_hat=V, m_hat=0.05, u_p=V, thrust_norm=0.45,
                    q_d_ned_frd=np.array([1.0, 0, 0, 0]), rpy_d_rad=V, saturated=False, tilt_clamped=False)
    return LoopRecord(seq=7, t_mono_ns=123, deadline_ns=120, period_s=0.01, mode=Mode.ENGAGED, vehicle_mode="OFFBOARD",
                      failsafe=Failsafe.NONE, vo_age_s=None, p_enu_m=V, v_enu_m_s=np.zeros(3), yaw_enu_rad=0.1,
                      yaw_vo_from_mission_rad=0.0, sent=True, compute_us=80.0, overruns=1, record_drops=0,
                      vo_hold=hold, control=c if control else None)


def test_schema_is_generated_from_the_record():
    props = TOPICS["/loop"][1]["properties"]
    written = set(_record(True, hold=True).to_dict())
    assert written == set(props), written ^ set(props)
    assert props["p_enu_m"]["maxItems"] == 3 and props["q_d_ned_frd"]["maxItems"] == 4
    assert props["seq"]["type"] == "integer" and props["sent"]["type"] == "boolean" and props["mode"]["type"] == "string"
    assert {"seq", "t_mono_ns", "period_s", "compute_us", "mode", "failsafe", "sent"} <= set(TOPICS["/loop"][1]["required"])
    assert TOPICS["/events"][1]["required"] == ["kind"]


def test_fields_written_only_when_they_apply():
    d = _record(False).to_dict()
    assert "u_p" not in d and "vo_hold" not in d and d["vo_age_s"] is None
    assert "vo_hold" not in _record(True).to_dict() and _record(True, hold=True).to_dict()["vo_hold"] is True
    assert json.dumps(Mode.TAKEN_OVER) == '"taken_over"' and f"{Mode.TAKEN_OVER}" == "taken_over"
    assert Mode.SHADOW == "shadow" and str(Failsafe.NAN) == "nan"


def test_mcap_round_trip(tmp_path):
    with Recorder(tmp_path) as rec:
        rec.offer("/loop", _record(True), 123)
        rec.offer("/loop", _record(False), 124)
        path = rec.current_path
    c = read_mcap(path)
    raw = [m for _, m in c.messages["/loop"]]
    assert raw[0]["mode"] == "engaged" and raw[0]["failsafe"] == "none" and raw[0]["vo_age_s"] is None
    (_, a), (_, b) = loop_records(c)
    assert a.control is not None and b.control is None
    np.testing.assert_array_equal(a.control.u_p, np.float32(V))  # float32 on the wire (version 3)
    assert a.seq == 7 and a.mode == "engaged" and math.isnan(a.vo_age_s)
    assert a.control.thrust_norm == float(np.float32(0.45)) and a.period_s == float(np.float32(0.01))


def test_records_from_before_the_type_read_the_same():
    """A /loop object as main's daemon wrote it (a hand-built dict): nulls for NaN, no vo_hold,
    an older one without yaw_vo_from_mission_rad or deadline_ns."""
    old = {"seq": 3, "t_mono_ns": 5, "period_s": 0.01, "mode": "shadow", "vehicle_mode": "POSCTL", "failsafe": "nan",
           "vo_age_s": 0.01, "p_enu_m": [0.0, None, 1.0], "v_enu_m_s": [0, 0, 0], "yaw_enu_rad": 0.0,
           "adapt": False, "ref_p_enu_m": [0, 0, 1], "ref_v_enu_m_s": [0, 0, 0], "ref_a_enu_m_s2": [0, 0, 0],
           "ref_yaw_enu_rad": 0.0, "e_p_enu_m": [0, 0, 0], "S": [0, 0, 0], "chi": [0, 0, 0], "max_phi": 0.4,
           "w_hat_norm": [0, 0, 0], "eps_hat": [0, 0, -0.5], "m_hat": 0.05, "u_p": [None, None, None],
           "thrust_norm": None, "q_d_ned_frd": [None, None, None, None], "rpy_d_rad": [0, 0, 0], "saturated": False,
           "tilt_clamped": False, "sent": False, "compute_us": 50.0, "overruns": 0, "record_drops": 0}
    r = LoopRecord.from_dict(old)
    assert r.mode == "shadow" and r.failsafe == "nan" and not r.sent and not r.vo_hold
    assert math.isnan(r.p_enu_m[1]) and math.isnan(r.yaw_vo_from_mission_rad) and r.deadline_ns == 0
    assert math.isnan(r.control.thrust_norm) and np.isnan(r.control.q_d_ned_frd).all()
    np.testing.assert_array_equal(r.control.eps_hat, [0, 0, -0.5])
    assert LoopRecord.from_dict({"seq": 1, "sent": True}).control is None
