"""`companion camera realsense` without the device: synthetic T265 pose frames through the same
conversion and clock code (companion.realsense), then the project's datagram codec and the
daemon's converter, as the daemon would read them."""

from __future__ import annotations

import math
import sys
from types import SimpleNamespace as NS

import numpy as np

from companion import vo
from companion.frames import euler_from_quat
from companion.realsense import T265Converter, vio_from_t265
from companion.daemon.vo_sources import CameraMount, pose_from_datagram


def _pose(t=(0, 0, 0), q_xyzw=(0, 0, 0, 1), v=(0, 0, 0), w=(0, 0, 0), conf=3):
    x, y, z, qw = q_xyzw
    return NS(translation=NS(x=t[0], y=t[1], z=t[2]), rotation=NS(x=x, y=y, z=z, w=qw),
              velocity=NS(x=v[0], y=v[1], z=v[2]), angular_velocity=NS(x=w[0], y=w[1], z=w[2]),
              tracker_confidence=conf)


def _through_daemon(sample):
    return pose_from_datagram(vo.decode(vo.encode(sample)), CameraMount.identity())


def test_t265_axes_to_vio_world_and_enu():
    # 1 m forward (T265 -z), 0.5 m right (+x), 0.2 m up (+y), not rotated
    p, q, v, w = vio_from_t265(_pose(t=(0.5, 0.2, -1.0), v=(1.0, 0.0, 0.0)))
    np.testing.assert_allclose(p, [1.0, -0.5, 0.2], atol=1e-12)  # forward, left, up
    np.testing.assert_allclose(v, [0.0, -1.0, 0.0], atol=1e-12)  # moving right = -left
    np.testing.assert_allclose(q, [1, 0, 0, 0], atol=1e-12)
    s = vo.VoSample(seq=0, capture_time_us=1, p_vio_m=p, q_vio_cam=q, v_vio_m_s=v, omega_cam_rad_s=w)
    pose = _through_daemon(s)
    np.testing.assert_allclose(pose.p_enu_m, [0.5, 1.0, 0.2], atol=1e-12)  # read north-west-up: east 0.5, north 1


def test_t265_yaw_left_and_its_rate():
    a = math.radians(90.0)  # turned left: a rotation about T265 +y (up) by +90 deg
    q_xyzw = (0.0, math.sin(a / 2), 0.0, math.cos(a / 2))
    p, q, v, w = vio_from_t265(_pose(q_xyzw=q_xyzw, w=(0.0, 0.5, 0.0)))
    assert math.isclose(euler_from_quat(q)[2], math.pi / 2, abs_tol=1e-9)  # VIO yaw +90 (CCW, to the left)
    np.testing.assert_allclose(w, [0.0, 0.0, 0.5], atol=1e-12)  # yaw rate about the camera's up axis
    # pitched up 30 deg (nose up: about T265 +x, right): the camera's FLU pitch is -30 deg (z-y-x, FLU)
    b = math.radians(30.0)
    _, q2, _, _ = vio_from_t265(_pose(q_xyzw=(math.sin(b / 2), 0.0, 0.0, math.cos(b / 2))))
    assert math.isclose(euler_from_quat(q2)[1], -b, abs_tol=1e-9)


def test_t265_device_clock_mapped_to_monotonic_and_confidence():
    conv = T265Converter()
    rng = np.random.default_rng(0)
    mono0_ns = 9_000_000_000_000
    errs = []
    for i in range(200 * 6):  # 6 s at 200 Hz, device clock (ms since its boot) 50 ppm fast
        t_cap_ns = mono0_ns + i * 5_000_000
        dev_ms = 123_456.0 + (t_cap_ns - mono0_ns) * 1e-6 * (1 + 50e-6)
        s, ev = conv.convert(_pose(conf=3), dev_ms, t_cap_ns + 800_000 + int(rng.exponential(300_000)))
        assert ev == "" and s.quality == 100 and s.reset_counter == 0
        if i > 200 * 3:
            errs.append((s.capture_time_us - t_cap_ns // 1000) * 1e-3)
    errs = np.array(errs)
    assert errs.min() > -0.05 and errs.max() < 1.5, (errs.min(), errs.max())  # late by the ~0.8 ms USB floor
    assert conv.clock.converged
    # tracking lost, then back: quality 0, then a new reset_counter (the pose re-initialised)
    t = mono0_ns + 6_000_000_000
    s, _ = conv.convert(_pose(conf=0), 123_456.0 + 6000.3, t + 800_000)
    assert s.quality == 0
    s, _ = conv.convert(_pose(conf=2), 123_456.0 + 6005.3, t + 5_800_000)
    assert s.quality == 66 and s.reset_counter == 1
    assert vo.decode(vo.encode(s)).reset_counter == 1


def test_cli_without_pyrealsense2_says_what_to_install(monkeypatch, capsys):
    from companion.cli import main

    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as on a machine without it
    assert main(["camera", "realsense", "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert "pyrealsense2 is not installed" in err and "2.53.1" in err
    assert main(["camera", "realsense", "--port", "0"]) == 2
    assert "--port 0" in capsys.readouterr().err
