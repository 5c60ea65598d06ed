"""companion.frames_floats equals companion.frames to rounding; the float paths built on it equal the numpy ones.

Random attitudes, vectors and mounts (seeded); the numpy formulas of companion.frames and
`vo_sources._apply_mount` are the reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion import frames as fr
from companion import frames_floats as ff
from companion import vo
from companion.daemon.estimate import Estimate
from companion.daemon.vo_sources import R_ENU_VIO, CameraMount, _apply_mount, pose_from_datagram

RNG = np.random.default_rng(7)
QUATS = [fr.quat_normalize(RNG.normal(size=4)) for _ in range(200)] + [np.array([1.0, 0, 0, 0]), np.array([0.0, 1, 0, 0]),
                                                                       np.array([0.0, 0, 1, 0]), np.array([0.0, 0, 0, 1])]


@pytest.mark.parametrize("i", range(0, len(QUATS), 7))
def test_quaternion_helpers_equal_frames(i):
    q = QUATS[i]
    v = RNG.normal(size=3)
    R = fr.quat_to_rot(q)
    np.testing.assert_allclose(ff.quat_to_rot(q.tolist()), R.ravel(), atol=1e-15)
    qq = ff.rot_to_quat(R.ravel().tolist())
    assert np.allclose(qq, fr.rot_to_quat(R), atol=1e-15) and qq[0] >= 0
    np.testing.assert_allclose(ff.mat_vec(ff.quat_to_rot(q.tolist()), v.tolist()), R @ v, atol=1e-14)
    np.testing.assert_allclose(ff.mat_mul(R.ravel().tolist(), ff.transpose(R.ravel().tolist())), np.eye(3).ravel(), atol=1e-14)
    np.testing.assert_allclose(ff.cross(v.tolist(), q[:3].tolist()), np.cross(v, q[:3]), atol=1e-15)
    b = QUATS[i - 1]
    np.testing.assert_allclose(ff.quat_mul(q.tolist(), b.tolist()), fr.quat_mul(q, b), atol=1e-15)
    np.testing.assert_allclose(ff.q_ned_frd_from_q_enu_flu(q.tolist()), fr.q_ned_frd_from_q_enu_flu(q), atol=1e-15)
    assert math.isclose(ff.yaw_of_quat(q.tolist()), fr.euler_from_quat(q)[2], abs_tol=1e-15)
    for a in (-7.0, -math.pi, 0.0, 3.0, math.pi, 12.5):
        assert ff.wrap_pi(a) == float(fr.wrap_pi(a))
    with pytest.raises(ValueError):
        ff.quat_normalize((0.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("mount", [CameraMount.identity(), CameraMount.from_rpy_deg([5, -30, 90], [0.1, -0.02, 0.05])])
def test_pose_from_datagram_equals_the_numpy_conversion(mount):
    for i in range(0, 200, 9):
        s = vo.VoSample(seq=i, capture_time_us=1000 + i, p_vio_m=RNG.normal(size=3), q_vio_cam=QUATS[i] * 1.0004,
                        v_vio_m_s=RNG.normal(size=3), omega_cam_rad_s=RNG.normal(size=3), reset_counter=2, quality=80)
        pose = pose_from_datagram(vo.decode(vo.encode(s)), mount)
        p, R, v, w = _apply_mount(s.p_vio_m, fr.quat_to_rot(fr.quat_normalize(s.q_vio_cam)), s.v_vio_m_s,
                                  s.omega_cam_rad_s, mount)
        np.testing.assert_allclose(pose.p_enu_m, R_ENU_VIO @ p, atol=1e-14)
        np.testing.assert_allclose(pose.v_enu_m_s, R_ENU_VIO @ v, atol=1e-14)
        np.testing.assert_allclose(pose.omega_flu_rad_s, w, atol=1e-14)
        np.testing.assert_allclose(pose.q_enu_flu, fr.rot_to_quat(R_ENU_VIO @ R), atol=1e-14)
        assert (pose.seq, pose.reset_counter, pose.quality, pose.source) == (i, 2, 80, "udp")
    nan = vo.VoSample(seq=1, capture_time_us=1, p_vio_m=np.array([np.nan, 0, 0]), q_vio_cam=np.array([1.0, 0, 0, 0]),
                      v_vio_m_s=np.zeros(3), omega_cam_rad_s=np.zeros(3))
    assert not pose_from_datagram(nan, mount).is_finite()


def test_estimate_rebased_state_equals_the_numpy_frames():
    est = Estimate()
    poses = []
    for i in range(3):
        s = vo.VoSample(seq=i, capture_time_us=1_000_000 + 5000 * i, p_vio_m=np.array([1.0 + i, 2.0, 1.0]),
                        q_vio_cam=QUATS[i], v_vio_m_s=np.array([0.3, -0.1, 0.2]), omega_cam_rad_s=np.zeros(3),
                        reset_counter=i // 2)
        poses.append(pose_from_datagram(s, CameraMount.identity()))
    est.update(poses[0], False)
    est.update(poses[1], False)
    last_p, last_yaw = est.state(1_010_000).p_enu_m, est.state(1_010_000).yaw_enu_rad
    est.update(poses[2], True)  # a VO reset: the first new pose continues from the last old one
    st = est.state(1_012_000)
    yaw_off = float(fr.wrap_pi(last_yaw - fr.euler_from_quat(poses[2].q_enu_flu)[2]))
    Rz = fr.quat_to_rot(fr.quat_from_euler(0, 0, yaw_off))
    np.testing.assert_allclose(st.p_enu_m, last_p, atol=1e-14)
    np.testing.assert_allclose(st.v_enu_m_s, Rz @ poses[2].v_enu_m_s, atol=1e-14)
    np.testing.assert_allclose(st.q_enu_flu, fr.quat_mul(fr.quat_from_euler(0, 0, yaw_off), poses[2].q_enu_flu), atol=1e-14)
    assert math.isclose(st.yaw_vo_from_mission_rad, -yaw_off, abs_tol=1e-15) and st.resets == 1
    assert math.isclose(st.age_s, 0.002, abs_tol=1e-12)
