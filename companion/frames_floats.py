"""The quaternion and rotation helpers of `companion.frames` on Python floats (the flight path's per-sample work).

Same conventions as `companion.frames` (Hamilton, scalar first ``(w, x, y, z)``, ``v_world = R @
v_body``, intrinsic Z-Y-X Euler angles), the same formulas term by term, on tuples of floats:
numpy's per-call cost is most of the time on 3- and 4-vectors, and a VO sample or a control step
converts a handful of them. Rotation matrices are 9-tuples, row-major. Equal to
`companion.frames` to rounding (tests/daemon/test_frames_floats.py).
"""

from __future__ import annotations

import math

#: sqrt(1/2): the scalar of a 90 deg rotation's quaternion
S_HALF = math.sqrt(0.5)


def quat_normalize(q) -> tuple[float, float, float, float]:
    """Unit quaternion with a non-negative scalar part (`companion.frames.quat_normalize`).
    Raises ``ValueError`` on a zero or non-finite norm."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n < 1e-12:
        raise ValueError(f"quaternion {[w, x, y, z]} has no usable norm")
    w, x, y, z = w / n, x / n, y / n, z / n
    return (-w, -x, -y, -z) if w < 0 else (w, x, y, z)


def quat_to_rot(q) -> tuple:
    """Rotation matrix (9-tuple, row-major) with ``v_world = R @ v_body`` (`companion.frames.quat_to_rot`)."""
    w, x, y, z = q
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def rot_to_quat(r) -> tuple[float, float, float, float]:
    """Unit quaternion (w >= 0) of a rotation matrix (9-tuple): Shepperd's method, as
    `companion.frames.rot_to_quat`."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    tr = r00 + r11 + r22
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s)
    elif r00 > r11 and r00 > r22:
        s = 2.0 * math.sqrt(1.0 + r00 - r11 - r22)
        q = ((r21 - r12) / s, 0.25 * s, (r01 + r10) / s, (r02 + r20) / s)
    elif r11 > r22:
        s = 2.0 * math.sqrt(1.0 + r11 - r00 - r22)
        q = ((r02 - r20) / s, (r01 + r10) / s, 0.25 * s, (r12 + r21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r22 - r00 - r11)
        q = ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, 0.25 * s)
    return quat_normalize(q)


def mat_mul(a, b) -> tuple:
    """``a @ b`` of two 9-tuple matrices."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = b
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


def transpose(a) -> tuple:
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    return a00, a10, a20, a01, a11, a21, a02, a12, a22


def mat_vec(a, v) -> tuple[float, float, float]:
    """``a @ v`` of a 9-tuple matrix and a 3-vector."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    x, y, z = v
    return a00 * x + a01 * y + a02 * z, a10 * x + a11 * y + a12 * z, a20 * x + a21 * y + a22 * z


def cross(a, b) -> tuple[float, float, float]:
    ax, ay, az = a
    bx, by, bz = b
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def quat_mul(a, b) -> tuple[float, float, float, float]:
    """Hamilton product ``a * b`` (`companion.frames.quat_mul`)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def yaw_of_quat(q) -> float:
    """The Z-Y-X yaw (rad) of a unit quaternion (`companion.frames.euler_from_quat`'s third angle)."""
    w, x, y, z = q
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap_pi(angle_rad: float) -> float:
    """An angle wrapped to [-pi, pi) (`companion.frames.wrap_pi`; Python's float ``%`` rounds as numpy's)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def q_ned_frd_from_q_enu_flu(q) -> tuple[float, float, float, float]:
    """Attitude of the FRD body in NED from that of the FLU body in ENU (and back), in closed
    form: NED = ENU rotated 180 deg about (1, 1, 0)/sqrt(2), FRD = FLU rotated 180 deg about x;
    scalar part non-negative (`companion.frames.q_ned_frd_from_q_enu_flu`, equal to rounding)."""
    w, x, y, z = q
    out = (S_HALF * (w + z), S_HALF * (x + y), S_HALF * (x - y), S_HALF * (w - z))
    return (-out[0], -out[1], -out[2], -out[3]) if out[0] < 0.0 else out


def all_finite(values) -> bool:
    """True when every float in ``values`` is finite."""
    return all(map(math.isfinite, values))
