"""The attitude command q_d as the daemon sends it, from the angles its /loop record keeps.

One function for the control step (companion.daemon.loop.control_step) and the record's readers
(companion.daemon.record_wire): ``q_d_ned_frd = f32(yawed(quat_zyx(f32(roll_d, pitch_d, yaw_d)),
f32(yaw_vo_from_mission)))``. The control step builds the command from the float32 angles the
record writes (``rpy_d_rad``, ``yaw_vo_from_mission_rad``: float32 on the wire), so a reader derives
q_d bit for bit from them and wire version 3 writes q_d only when it is not this function of the
record (never, as the daemon records; a hand-made record keeps its own).

Frames: the angles are intrinsic Z-Y-X Euler angles of the FLU body in the mission's ENU frame
(Sec III); ``yaw_vo_from_mission_rad`` turns the mission frame into the current VO frame (about
ENU's z); q_d is FRD in NED, ``[w, x, y, z]``, w >= 0 (what SET_ATTITUDE_TARGET carries).
"""

from __future__ import annotations

import math
import struct

from companion.control.cascade import quat_zyx_floats

_S = math.sqrt(0.5)
_F3, _F4 = struct.Struct("<3f"), struct.Struct("<4f")


def q_ned_frd_yawed(q_enu_flu, yaw_rad: float) -> list:
    """``q_ned_frd_from_q_enu_flu(quat_mul(quat_from_euler(0, 0, yaw_rad), q_enu_flu))`` in closed
    form (companion.frames; equal to rounding, tested), as 4 floats ``[w, x, y, z]``: the heading
    rotation about ENU's z, then NED = ENU rotated 180 deg about (1, 1, 0)/sqrt(2) and FRD = FLU
    rotated 180 deg about x; scalar part made non-negative, as companion.frames does."""
    w0, x0, y0, z0 = q_enu_flu.tolist() if hasattr(q_enu_flu, "tolist") else q_enu_flu
    cy, sy = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
    w, x, y, z = cy * w0 - sy * z0, cy * x0 - sy * y0, cy * y0 + sy * x0, cy * z0 + sy * w0
    out = [_S * (w + z), _S * (x + y), _S * (x - y), _S * (w - z)]
    if out[0] < 0.0:
        out = [-out[0], -out[1], -out[2], -out[3]]
    return out


def f32_angles(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple:
    """The three angles rounded to float32 (as the record writes them), as floats; raises
    OverflowError beyond float32's range (the caller's angles are finite and bounded)."""
    return _F3.unpack(_F3.pack(roll_rad, pitch_rad, yaw_rad))


def q_d_of_angles(rpy32, yaw_vo32: float) -> tuple:
    """q_d ``(w, x, y, z)`` (NED/FRD, float32 values as floats) of float32 angles ``rpy32`` =
    ``(roll_d, pitch_d, yaw_d)`` (rad, ENU/FLU Z-Y-X, mission frame) and the float32 heading offset
    ``yaw_vo32`` (rad, mission -> VO frame). Non-finite inputs give non-finite components."""
    q = q_ned_frd_yawed(quat_zyx_floats(*rpy32), yaw_vo32)
    try:
        return _F4.unpack(_F4.pack(*q))
    except OverflowError:  # |q| components are <= 1 for finite angles: only NaN/inf inputs get here
        return (math.nan,) * 4
