"""The daemon checks every uploaded reference itself (issue 12), not only the mission client:
against the geofence (required: no upload without one) and the ``upload.*`` speed, acceleration
and step limits, with a refusal that says which limit and by how much.

The daemon is stepped by hand on an injected clock with a real Link (tests/daemon/offline.py's
set-up) and answers through its real request handler; no vehicle is needed to judge an upload.
"""

from __future__ import annotations

import asyncio
import contextlib
import math

import numpy as np
import pytest

from companion.daemon.app import Daemon
from companion.daemon.config import load_daemon_config
from companion.daemon.link import Link
from companion.daemon.vo_sources import VoPose
from companion.missions import load_mission
from companion.trajectory import from_spec
from companion.validate import ConfigError
from tests.daemon.harness import ROOT, free_udp_port
from tests.daemon.offline import vehicle
from tests.daemon.test_loop_config import SITL


@contextlib.contextmanager
def _daemon(p_enu_m=(0.0, 0.0, 1.0), mode: str = "engaged", **overrides):
    """An engaged daemon (vehicle armed in OFFBOARD) holding at ``p_enu_m``; ``events`` captured."""
    t = [10_000_000_000]
    d = Daemon(load_daemon_config(SITL, overrides), clock_ns=lambda: t[0])
    d.link = Link(f"udpin:127.0.0.1:{free_udp_port()}", clock_ns=lambda: t[0])
    events: list[tuple[str, str]] = []
    original = d.event
    d.event = lambda kind, detail="": (events.append((kind, detail)), original(kind, detail))
    try:
        d.link.vehicle = vehicle(t[0], armed=mode == "engaged", in_offboard=mode == "engaged")
        d.on_pose(VoPose(0, t[0] // 1000, np.array(p_enu_m, float), np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3),
                         0, 100, "udp"))
        if mode == "engaged":
            d.hold_here(d.estimate.state(t[0] // 1000))
            d.mode = mode
        yield d, events
    finally:
        d.link.conn.close()


def _upload(spec: dict, **kw) -> tuple[dict, list, Daemon]:
    async def run():
        with _daemon(**kw) as (d, events):
            held = d.ref_source
            reply = await d.handle_request({"cmd": "upload", "trajectory": spec})
            if not reply["ok"]:  # a refused upload changes nothing
                assert d.ref_source is held and d.pending_mission is None
            return reply, events, d

    return asyncio.run(run())


def test_setpoint_far_outside_the_geofence_is_refused_saying_by_how_much():
    reply, events, _ = _upload({"type": "setpoint", "p_enu_m": [9000, 0, 500]})
    assert reply["ok"] is False, reply
    err = reply["error"]
    # sitl.yaml's fence: min_enu_m [-5, -5, -1], max_enu_m [5, 5, 4]
    assert "geofence" in err and "x by 8995.00 m" in err and "z by 496.00 m" in err, err
    assert "upload.max_step_m" in err, err  # 9 km from where the vehicle holds
    assert [k for k, _ in events].count("upload_refused") == 1


def test_circle_of_100_m_with_a_1_ms_period_is_refused_for_speed_acceleration_and_fence():
    reply, _, _ = _upload({"type": "circle", "center_enu_m": [0, 0, 1], "radius_m": 100, "period_s": 0.001})
    err = reply["error"]
    speed = 100 * 2 * math.pi / 0.001
    assert reply["ok"] is False
    assert f"speed {speed:.2f} m/s" in err and f"upload.max_speed_m_s = 3 by {speed - 3:.2f} m/s" in err, err
    # the lap is shorter than the loop period (sampling aliases to one point): its extremes are checked too
    assert "upload.max_accel_m_s2 = 5 by" in err and "x by 95.00 m, y by 95.00 m" in err, err


def test_jump_larger_than_the_step_limit_is_refused_at_its_time():
    reply, _, _ = _upload({"type": "jumps", "points_enu_m": [[0, 0, 1], [2, 0, 1]], "hold_s": 7})
    err = reply["error"]
    assert reply["ok"] is False and "step 2.00 m at t = 7.00 s" in err and "upload.max_step_m = 1 by 1.00 m" in err, err


def test_no_upload_without_a_geofence():
    reply, events, _ = _upload({"type": "setpoint", "p_enu_m": [0, 0, 1]}, **{"failsafe.geofence": None})
    assert reply["ok"] is False and "failsafe.geofence" in reply["error"], reply
    assert [k for k, _ in events] == ["upload_refused"]


def test_limits_are_config_keys():
    reply, _, _ = _upload({"type": "setpoint", "p_enu_m": [0, 0, 2.5]}, **{"upload.max_step_m": 2.0})
    assert reply["ok"] and reply["started"], reply  # a 1.5 m step with the limit raised to 2 m
    reply, _, _ = _upload({"type": "circle", "center_enu_m": [0, 0, 1], "radius_m": 1.0, "period_s": 2},
                          **{"upload.max_speed_m_s": 2.0})  # r w = 3.14 m/s
    assert "speed 3.14 m/s" in reply["error"] and "upload.max_speed_m_s = 2 by 1.14 m/s" in reply["error"], reply


@pytest.mark.parametrize("key, value, fragment", [
    ("upload.max_speed_m_s", 0, "range [0.1, 20.0]"), ("upload.max_speed_m_s", 100, "range [0.1, 20.0]"),
    ("upload.max_accel_m_s2", -1, "range [0.1, 30.0]"), ("upload.max_step_m", "far", "a finite number in [0.01, 10.0]"),
    ("upload.max_jerk", 1, "unknown key 'upload.max_jerk'")])
def test_limit_keys_are_validated_naming_key_and_range(key, value, fragment):
    with pytest.raises(ConfigError) as e:
        load_daemon_config(SITL, {key: value})
    msg = str(e.value)
    assert "sitl.yaml" in msg and key in msg and fragment in msg, msg


@pytest.mark.parametrize("name", ["circle", "clelia", "demo", "helix", "hover", "jumps"])
def test_every_shipped_mission_passes_the_daemons_default_limits(name):
    """What `companion fly` uploads (the take-off spec from the ground, then each leg from where
    the previous one left the vehicle) is accepted with the shipped daemon config."""
    mission = load_mission(ROOT / f"configs/missions/{name}.yaml")
    specs = [(mission.takeoff_spec(), (0.0, 0.0, 0.0))]
    for leg in mission.legs:
        specs.append((dict(leg.trajectory), tuple(from_spec(dict(leg.trajectory)).reference(0.0).p_enu_m)))
    for spec, p in specs:
        reply, _, _ = _upload(spec, p_enu_m=p)
        assert reply["ok"] and reply["started"], (spec, reply)


def test_pending_upload_is_checked_too():
    """Not engaged yet: the upload is kept for after the take-off, and checked before it is kept."""
    reply, _, d = _upload({"type": "setpoint", "p_enu_m": [0, 0, 9]}, mode="idle")
    assert reply["ok"] is False and "z by 5.00 m" in reply["error"], reply
    reply, _, d = _upload({"type": "setpoint", "p_enu_m": [0.5, 0, 1]}, mode="idle", p_enu_m=(0.0, 0.0, 0.0))
    assert reply["ok"] and not reply["started"], reply  # 0.5 m from the top of the default take-off (1 m)
    reply, _, d = _upload({"type": "setpoint", "p_enu_m": [0, 0, 3]}, mode="idle", p_enu_m=(0.0, 0.0, 0.0))
    assert "step 2.00 m at t = 0.00 s" in reply["error"], reply


def test_the_check_yields_to_the_loop_and_a_land_meanwhile_refuses_the_upload():
    """A long reference (a helix over an hour: 6000 samples) is checked in chunks, the event loop
    turning between them; a land arriving meanwhile wins: the upload is refused, not started."""
    async def run():
        with _daemon() as (d, events):
            turns = [0]

            async def count() -> None:
                while True:
                    turns[0] += 1
                    await asyncio.sleep(0)

            counter = asyncio.create_task(count())
            spec = {"type": "helix", "center_enu_m": [0, 0, 1], "radius_m": 0.5, "period_s": 600, "climb_m": 1,
                    "climb_s": 3600}
            upload = asyncio.create_task(d.handle_request({"cmd": "upload", "trajectory": spec}))
            await asyncio.sleep(0)  # the upload starts its check and yields after the first chunk
            d.link.vehicle = vehicle(d.clock_ns(), armed=True, in_offboard=True)
            land = await d.handle_request({"cmd": "land"})
            reply = await upload
            counter.cancel()
            return land, reply, turns[0], d

    land, reply, turns, d = asyncio.run(run())
    assert land["ok"] and d.mode == "landing"
    assert reply["ok"] is False and "land requested while the upload was checked" in reply["error"], reply
    assert d.pending_mission is None and turns >= 6000 // 200 - 1, turns
