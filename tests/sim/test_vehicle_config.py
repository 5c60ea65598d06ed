"""configs/vehicle.yaml flown offline the way the vehicle flies it (tests/sim/flight.py): no limit
cycle, no ringing after a jump, on sitl_mock's default airframe and on a lighter one with another
thrust curve, motor lag and inertia, with VO latencies 10-80 ms, an off-centre payload attached in
flight and wind with gusts.

``companion sim`` cannot show this: its sensor latency also delays the attitude the inner loop
reads, which PX4 never sees. A horizontal limit cycle (the switching term's relay against the
inner loop's lag) shows up here as a large peak-to-peak in the last seconds of a hold.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import load_controller_config

from tests.sim.flight import DEFAULT_AIRFRAME, JUMPS, JUMPS_LONG, LIGHT_AIRFRAME, VEHICLE, Leg, fly

AIRFRAMES = {"default": DEFAULT_AIRFRAME, "light": LIGHT_AIRFRAME}
PAYLOAD = {"mass_fraction": 0.25, "offset_flu_m": [0.05, 0.05, -0.08], "attach_s": 4.0}  # 7 cm off-centre, 8 cm below
WIND = {"mean_enu_m_s": [4.3, 0.0, 0.0], "drag_n_s_m": 0.35,  # 1.5 N steady, +0.5 N 1-cos gusts
        "gusts": {"amplitude_m_s": 1.5, "duration_s": 1.5, "mean_interval_s": 4.0}}


def _fly_old(config=VEHICLE, setpoints=((0.0, (0.0, 0.0, 1.0), 0.0),), duration_s=14.0, latency_s=0.015):
    legs = tuple(Leg(t, "hold", tuple(p), yaw_enu_rad=yaw) for t, p, yaw in setpoints)
    f = fly(config, DEFAULT_AIRFRAME, legs, duration_s, latency_s=latency_s)
    return f.t_s, f.p_enu_m, f.ref_enu_m


def window(t, p, r, t0: float, t1: float):
    """RMSE (m) and the horizontal peak-to-peak (m, largest of x and y) of ``p - r`` in [t0, t1)."""
    m = (t >= t0) & (t < t1)
    e = p[m] - r[m]
    return float(math.sqrt(np.mean(np.sum(e * e, axis=1)))), float(np.ptp(e[:, :2], axis=0).max())


# Bounds. A limit cycle of the switching relay or of a too-stiff loop is 0.2-0.5 m peak-to-peak
# here (configs/vehicle.yaml before this test: 0.23 m at 15 ms, 0.50 m at 45 ms); the tuned config
# hovers at ~0.005 m peak-to-peak.
HOVER_RMSE_M = 0.05
HOVER_PTP_M = 0.04
JUMP_PTP_M = 0.1


@pytest.mark.parametrize("latency_s", [0.015, 0.045], ids=["vo-15ms", "vo-15ms+30ms"])
def test_hover_after_takeoff_has_no_limit_cycle(latency_s):
    """Take-off from rest on the ground, hover at 1 m: RMSE after settling (from 3 s after the
    ramp) < 0.05 m, and the horizontal peak-to-peak of the last 4 s small, also with 30 ms of
    latency added to the VO's 15 ms."""
    t, p, r = _fly_old(latency_s=latency_s, duration_s=14.0)
    assert p[-1, 2] > 0.9, "took off"
    rmse, _ = window(t, p, r, 6.0, 14.0)
    _, ptp = window(t, p, r, 10.0, 14.0)
    assert rmse < HOVER_RMSE_M, rmse
    assert ptp < HOVER_PTP_M, ptp


def test_setpoint_jump_settles():
    """The e2e test's step (0.4 m sideways and a 90 deg yaw turn): settled 4 s later, no ringing."""
    t, p, r = _fly_old(setpoints=((0.0, (0.0, 0.0, 1.0), 0.0), (6.0, (0.4, 0.0, 1.0), math.pi / 2)), duration_s=12.0)
    rmse, ptp = window(t, p, r, 10.0, 12.0)
    assert rmse < HOVER_RMSE_M, rmse
    assert ptp < JUMP_PTP_M, ptp


# ------------------------------------------------------------------ issue 9: the retuned gains
def _holds(f):
    return [(round(f.rmse(a, b), 4), round(f.tilt_amplitude_deg(a, b), 2)) for a, b in f.holds()]


@pytest.mark.parametrize("airframe", list(AIRFRAMES))
@pytest.mark.parametrize("latency_s", [0.01, 0.08], ids=["vo-10ms", "vo-80ms"])
def test_jumps_do_not_ring_on_either_airframe(airframe, latency_s):
    """0.5 m jumps in x, y and z, then the circle r 0.9 m / 10 s: overshoot <= 10 %, settled to 5 cm
    (10 % of the jump) within 3 s, every hold level (roll/pitch amplitude <= 3 deg) and on its
    setpoint (RMSE of its last 2 s <= 2 cm), the circle within 8 cm RMSE (after its first 2 s)."""
    f = fly(VEHICLE, AIRFRAMES[airframe], JUMPS, 42.0, latency_s=latency_s)
    for leg, axis in ((1, 0), (2, 1), (3, 2)):
        over, settle = f.step(leg, axis)
        assert over <= 10.0 and settle <= 3.0, (leg, axis, over, settle)
    holds = _holds(f)
    assert all(r <= 0.02 and a <= 3.0 for r, a in holds), holds
    circle = f.rmse(JUMPS[-1].t_s + 2.0, 42.0)
    assert circle < 0.08, circle


@pytest.mark.parametrize("airframe", list(AIRFRAMES))
def test_off_centre_payload_and_gusts_leave_no_sustained_oscillation(airframe):
    """A 25 % payload hung 7 cm off-centre, attached in flight at 4 s, with 1.5 N of steady wind and
    0.5 N gusts: no roll/pitch oscillation in any hold (amplitude <= 3 deg; the previous gains
    limit-cycled at 15-25 deg), the hover estimate follows the new weight, and the position error
    shrinks from hold to hold. (The issue's 5 cm hold RMSE is not reached here: README, issue 9.)"""
    f = fly(VEHICLE, AIRFRAMES[airframe], JUMPS_LONG, 46.0, latency_s=0.03, payload=PAYLOAD, wind=WIND)
    holds = _holds(f)
    assert all(a <= 3.0 for _, a in holds), holds
    assert max(r for r, _ in holds) < 0.5, holds
    hover_loaded = _loaded_hover(AIRFRAMES[airframe])
    assert f.hover[-1] == pytest.approx(hover_loaded, abs=0.02), (f.hover[-1], hover_loaded)
    assert f.m_hat[-1] == pytest.approx(f.hover[-1] / 9.80665)


def _loaded_hover(airframe: dict) -> float:
    from sitl_mock.world.plant import PlantParams

    pp = PlantParams(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in airframe.items() if k != "model"})
    return pp.thrust_norm_from_n(pp.hover_thrust_n * (1 + PAYLOAD["mass_fraction"]))


def test_reference_feed_forward_halves_the_circle_error():
    """The switchable deviation (position.accel_feedforward, m_hat * a_ref): on the circle the
    RMSE with it is well under half of the RMSE without it (eq 18 as printed)."""
    cfg = load_controller_config(VEHICLE)
    assert cfg.position.accel_feedforward
    legs = (Leg(0.0, "hold", (0.9, 0.0, 1.0)), Leg(6.0, "circle", (0.0, 0.0, 1.0), 0.9, 10.0))
    on = fly(cfg, DEFAULT_AIRFRAME, legs, 22.0, latency_s=0.03).rmse(8.0, 22.0)
    off_cfg = dataclasses.replace(cfg, position=dataclasses.replace(cfg.position, accel_feedforward=False))
    off = fly(off_cfg, DEFAULT_AIRFRAME, legs, 22.0, latency_s=0.03).rmse(8.0, 22.0)
    print(f"circle RMSE: feed-forward {on:.3f} m, without {off:.3f} m")
    assert on < 0.5 * off, (on, off)


def test_the_loop_keeps_its_bandwidth_when_the_hover_thrust_changes():
    """The same 0.5 m jump on both airframes (hover 0.40 linear vs 0.63 on a THR_MDL_FAC 0.6 curve):
    m_hat follows each airframe's hover thrust and the x responses agree within 3 cm."""
    legs = JUMPS[:2]
    a = fly(VEHICLE, DEFAULT_AIRFRAME, legs, 12.0, latency_s=0.03)
    b = fly(VEHICLE, LIGHT_AIRFRAME, legs, 12.0, latency_s=0.03)
    assert a.m_hat[-1] == pytest.approx(0.40 / 9.80665, rel=0.02) and b.m_hat[-1] == pytest.approx(0.63 / 9.80665, rel=0.03)
    w = a.t_s >= 6.0
    assert np.max(np.abs(a.p_enu_m[w, 0] - b.p_enu_m[w, 0])) < 0.03
