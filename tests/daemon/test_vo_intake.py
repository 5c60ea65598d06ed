"""The daemon's VO intake on an injected clock, with ODOMETRY through the real pymavlink codec: a VIO
stamping on its own clock (hours off, 100 ppm), stale samples judged by mapped capture time,
foreign senders, LOCAL_FRD yaw alignment, velocity frames, covariance, camera datagrams on
another clock, preflight's clock row."""

from __future__ import annotations

import contextlib
import math
from dataclasses import replace

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion import vo
from companion.frames import euler_from_quat, quat_from_euler
from companion.daemon.vo_sources import MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_FRD, MAV_FRAME_LOCAL_NED, CameraMount
from tests.daemon.offline import offline_daemon

HOUR_US = 3_600_000_000


def _wire(msg_fields: dict, src=(1, 197)):
    """Encode with pymavlink as sender ``src`` and decode again: what the daemon's link hands over."""
    tx = mavlink2.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    buf = tx.odometry_encode(**msg_fields).pack(tx)
    rx = mavlink2.MAVLink(None)
    msgs = rx.parse_buffer(buf)
    assert msgs and len(msgs) == 1
    return msgs[0]


def _odo(t_usec: int, x=0.0, yaw_frd=0.0, frame=MAV_FRAME_LOCAL_NED, child=MAV_FRAME_BODY_FRD, v=(0.0, 0.0, 0.0),
         var=math.nan, quality=100, reset=0):
    q = quat_from_euler(0.0, 0.0, yaw_frd)
    cov = [var, 0, 0, 0, 0, 0, var, 0, 0, 0, 0, var] + [0.0] * 9
    return dict(time_usec=int(t_usec), frame_id=frame, child_frame_id=child, x=x, y=0.0, z=-1.0,
                q=[float(a) for a in q], vx=v[0], vy=v[1], vz=v[2], rollspeed=0.0, pitchspeed=0.0, yawspeed=0.0,
                pose_covariance=cov, velocity_covariance=[math.nan] + [0.0] * 20, reset_counter=reset,
                estimator_type=4, quality=quality)


@contextlib.contextmanager
def _vo_daemon(t, sysid=None, **vo_settings):
    """The offline daemon (clock ``t``) with its VO intake rebuilt for ``vo_settings``."""
    with offline_daemon(t) as (d, events):
        d.cfg = replace(d.cfg, vo=replace(d.cfg.vo, **vo_settings))
        from companion.daemon.vo_intake import VoIntake

        d.vo = VoIntake(d.cfg.vo, d.cfg.link.target_sysid if sysid is None else sysid)
        d.estimate = type(d.estimate)()
        d.gate = type(d.gate)(d.gate.limits)
        yield d, events


def _mavlink_daemon(t):
    """VO as ODOMETRY from the vehicle link."""
    return _vo_daemon(t, source="mavlink")


def _clock_row(d):
    """The preflight row "VO clock" as the daemon would evaluate it now."""
    from companion.daemon import preflight as pf

    return next(ch for ch in pf.evaluate(d.preflight_inputs(), d.cfg.preflight) if ch.name == "VO clock")


def _stream(d, t, sender_t0_us, seconds, rate_hz=30.0, ppm=100.0, latency_us=2000, **kw):
    """ODOMETRY captured now on the sender's clock, arriving ``latency_us`` later (the clock ``t`` advances)."""
    n = int(seconds * rate_hz)
    t_start = t[0]
    for i in range(n):
        t_cap_ns = t_start + int(i * 1e9 / rate_hz)
        stamp = sender_t0_us + int((t_cap_ns - t_start) / 1000 * (1 + ppm * 1e-6))
        t[0] = t_cap_ns + latency_us * 1000
        d.on_message(_wire(_odo(stamp, **kw)))


def test_odometry_on_the_senders_clock_is_mapped_and_fresh():
    t = [5_000_000_000_000]  # our clock at 5000 s
    with _mavlink_daemon(t) as (d, events):
        _stream(d, t, sender_t0_us=3 * HOUR_US, seconds=35.0)  # a VIO booted 3 h ago, 100 ppm fast
        st = d.status()
        c = st["vo_clock"]
        assert st["vo_ok"] and st["vo_rate_hz"] >= 29, st
        assert c["converged"] and c["method"] == "one-way" and c["sender"] == "1/197"
        # offset = our clock - the sender's (which gained 100 ppm of 35 s), plus the 2 ms latency floor in it
        assert abs(c["offset_s"] - (5000.0 - 3 * 3600.0 + 0.002 - 35.0 * 100e-6)) < 2e-4, c
        assert st["vo_age_s"] < 0.003 and st["vo_stale_samples"] == 0
        assert abs(c["drift_ppm"] - 100.0) < 20.0, c
        row = _clock_row(d)
        assert row.ok and "one-way" in row.value and "ppm" in row.value


def test_preflight_clock_row_fails_before_convergence_and_a_late_sample_counts_stale():
    t = [1_000_000_000_000]
    with _mavlink_daemon(t) as (d, events):
        _stream(d, t, sender_t0_us=7 * HOUR_US, seconds=1.0)  # 1 s: fewer than 3 windows
        row = _clock_row(d)
        assert not row.ok
        _stream(d, t, sender_t0_us=7 * HOUR_US + 1_000_000, seconds=3.0)
        stale0 = d.vo_stale_samples
        # a sample captured now on the sender's clock but delivered 0.5 s late (a queue): its mapped
        # capture time is 0.5 s old, older than vo_stale_s, so it is counted stale and not used
        t_cap_us = t[0] // 1000 + 20_000
        stamp = 7 * HOUR_US + 4_000_000 + 20_000
        t[0] = (t_cap_us + 500_000) * 1000
        d.on_message(_wire(_odo(stamp)))
        assert d.vo_stale_samples == stale0 + 1
        assert d.status()["vo_stale_samples"] == stale0 + 1


def test_sender_reboot_is_reacquired_without_a_stale_sample():
    t = [1_000_000_000_000]
    with _mavlink_daemon(t) as (d, events):
        _stream(d, t, sender_t0_us=2 * HOUR_US, seconds=5.0)
        _stream(d, t, sender_t0_us=3_000_000, seconds=2.0, reset=1)  # rebooted: clock from 3 s, new VIO world
        st = d.status()
        assert st["vo_stale_samples"] == 0 and st["vo_ok"], st
        assert st["vo_clock"]["reacquisitions"] == 1 and "vo_clock" in events


def test_foreign_odometry_is_counted_and_ignored():
    t = [1_000_000_000_000]
    with _mavlink_daemon(t) as (d, events):
        for i in range(5):
            t[0] += 33_000_000
            d.on_message(_wire(_odo(t[0] // 1000, x=5.0), src=(1, 1)))  # the autopilot's own ODOMETRY
            d.on_message(_wire(_odo(t[0] // 1000, x=9.0), src=(7, 197)))  # another vehicle's VIO
        st = d.status()
        assert st["vo_clock"]["foreign_odometry"] == {"1/1": 5, "7/197": 5}
        assert d.estimate.last_pose is None and d.vo_rejects == 0  # nothing used, nothing judged
        assert events.count("vo_foreign") == 2


def test_local_frd_heading_is_aligned_to_px4s_and_local_velocity_read():
    t = [1_000_000_000_000]
    with _mavlink_daemon(t) as (d, events):
        # VIO world heading arbitrary: the vehicle faces VIO x (FRD yaw 0) while PX4 says heading 30 deg (NED)
        msg = _wire(_odo(1_000, x=1.0, frame=MAV_FRAME_LOCAL_FRD, child=MAV_FRAME_LOCAL_FRD, v=(1.0, 0.0, 0.0)))
        d.on_message(msg)
        assert d.vo_rejects == 1  # no PX4 attitude yet: not used
        q_px4 = quat_from_euler(0.0, 0.0, math.radians(30.0))
        d.link.vehicle = replace(d.link.vehicle, q_ned_frd=tuple(q_px4), attitude_t_s=t[0] * 1e-9)
        for i in range(1, 4):
            t[0] += 33_000_000
            d.on_message(_wire(_odo(1_000 + i * 33_000, x=1.0, frame=MAV_FRAME_LOCAL_FRD, child=MAV_FRAME_LOCAL_FRD,
                                    v=(1.0, 0.0, 0.0), var=0.0004)))
        pose = d.vo_last_forwarded
        assert "vo_yaw_aligned" in events and math.isclose(d.status()["vo_clock"]["yaw_align_deg"], -30.0, abs_tol=0.01)
        # heading: NED 30 deg = ENU 60 deg; the 1 m forward (VIO x) is now 30 deg east of north
        assert math.isclose(math.degrees(euler_from_quat(pose.q_enu_flu)[2]), 60.0, abs_tol=1e-3)
        np.testing.assert_allclose(pose.p_enu_m[:2], [math.sin(math.radians(30)), math.cos(math.radians(30))], atol=1e-6)
        np.testing.assert_allclose(pose.v_enu_m_s[:2], pose.p_enu_m[:2], atol=1e-6)  # local-frame velocity, same axes
        assert math.isclose(pose.pose_var_m2, 0.0004, rel_tol=1e-5)
        assert pose.frame == "frd"


def test_local_ned_is_not_rotated_and_bad_frames_are_rejected():
    t = [1_000_000_000_000]
    with _mavlink_daemon(t) as (d, events):
        d.link.vehicle = replace(d.link.vehicle, q_ned_frd=tuple(quat_from_euler(0, 0, 1.0)), attitude_t_s=t[0] * 1e-9)
        t[0] += 33_000_000
        d.on_message(_wire(_odo(1_000, x=1.0)))  # LOCAL_NED: north-referenced, used as it is
        np.testing.assert_allclose(d.vo_last_forwarded.p_enu_m, [0.0, 1.0, 1.0], atol=1e-6)
        rej = d.vo_rejects
        t[0] += 33_000_000
        d.on_message(_wire(_odo(34_000, frame=8)))  # MAV_FRAME_BODY_NED as a pose frame: not read
        assert d.vo_rejects == rej + 1


def test_camera_datagrams_on_another_clock_are_mapped():
    t = [2_000_000_000_000]
    with _vo_daemon(t, sysid=1, udp_clock="sender") as (d, events):
        from companion.daemon.vo_sources import pose_from_datagram

        t0 = t[0]
        for i in range(200 * 4):
            t_cap = t0 + i * 5_000_000
            t[0] = t_cap + 3_000_000
            s = vo.VoSample(seq=i, capture_time_us=(t_cap - t0) // 1000 + 42, p_vio_m=np.zeros(3),
                            q_vio_cam=np.array([1.0, 0, 0, 0]), v_vio_m_s=np.zeros(3), omega_cam_rad_s=np.zeros(3))
            d.on_datagram(pose_from_datagram(vo.decode(vo.encode(s)), CameraMount.identity()))
        st = d.status()
        assert st["vo_ok"] and st["vo_clock"]["method"] == "one-way" and st["vo_clock"]["converged"]
        assert abs(st["vo_clock"]["offset_s"] - ((t0 / 1000 - 42) * 1e-6 + 0.003)) < 1e-4
        assert st["vo_clock"]["sender"] == "udp"


def test_realign_at_engage_when_px4s_heading_moved_and_config_errors():
    import pytest

    from companion.config import ConfigError
    from companion.daemon.config import load_daemon_config
    from companion.daemon.vo_intake import VoIntake
    from tests.daemon.test_loop_config import SITL

    cfg = replace(load_daemon_config(SITL).vo, source="mavlink")
    vi = VoIntake(cfg, 1)
    msg = _wire(_odo(1000, frame=MAV_FRAME_LOCAL_FRD))
    pose, _ = vi.odometry(msg, CameraMount.identity(), 2000)
    aligned, text = vi.align(pose, math.radians(10.0))
    assert "aligned" in text and math.isclose(math.degrees(euler_from_quat(aligned.q_enu_flu)[2]), 10.0, abs_tol=1e-6)
    assert vi.realign(aligned, math.radians(10.5)) == ""  # within 1 deg: kept
    text = vi.realign(aligned, math.radians(14.0))
    assert "re-aligned" in text and vi.align_resets == 1
    again, _ = vi.align(pose, math.radians(14.0))
    assert math.isclose(math.degrees(euler_from_quat(again.q_enu_flu)[2]), 14.0, abs_tol=1e-6)
    assert again.reset_counter == pose.reset_counter + 1  # a new VO frame for PX4 and the estimate
    with pytest.raises(ConfigError, match=r"vo\.udp\.clock"):
        load_daemon_config(SITL, {"vo.udp.clock": "gps"})
    with pytest.raises(ConfigError, match=r"vo\.mavlink\.compid"):
        load_daemon_config(SITL, {"vo.mavlink.compid": 0})
    with pytest.raises(ConfigError, match=r"vo\.mavlink\.timesync_hz"):
        load_daemon_config(SITL, {"vo.mavlink.timesync_hz": 500})
