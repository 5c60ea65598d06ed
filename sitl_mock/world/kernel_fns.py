"""Scalar pieces of the compiled simulator kernel (``sitl_mock.world.kernel``), one vehicle each.

Plain Python in numba's nopython style (floats, tuples, ``math``), compiled with
``numba.njit(cache=True)`` at the bottom of this module. Each is the compiled counterpart of the
reference (Python) code named in its docstring, with the same operations in the same order, so a
compiled flight equals ``offline.run(..., backend="python")`` to rounding (tests/plant/test_kernel.py,
tests/plant/test_batch_sim.py). The rigid body's equations of motion are not repeated here: the
kernel compiles ``sitl_mock.world.plant.rigid_deriv`` itself (:data:`rigid_deriv`). These
functions replace the former numpy batch-axis versions (``batch_plant.BatchRigidPlant``), so the
plant still has one reference and one fast implementation. Frames and units: world ENU, body FLU,
quaternions [w, x, y, z], SI (``sitl_mock.world.plant``).
"""

from __future__ import annotations

import math

from sitl_mock.world import plant as _plant, px4_like as _px4
from sitl_mock.world.kernel_jit import njit, njit_inline

_SQRT1_2 = math.sqrt(0.5)
_I_FACTOR_RAD_S = math.radians(400.0)  # px4_like._I_FACTOR_RAD_S (rate_control.cpp)

#: ``plant.rigid_deriv`` compiled: the rigid body of :class:`RigidBodyPlant` (Newton in ENU with
#: thrust along body z and linear drag, quaternion kinematics, Euler's equations with the rotor
#: gyroscopic term and the payload's weight torque), the same source.
rigid_deriv = njit_inline(_plant.rigid_deriv)
#: ``px4_like.attitude_p`` compiled (PX4 AttitudeControl::update: reduced attitude, yaw weighted by
#: MC_YAW_WEIGHT, error ``2 imag(q^-1 q_d)`` canonical, rate setpoint ``P .* e`` (+ the yaw-rate
#: feed-forward, 0 here) clamped to the rate limits), the same source; the caller checks that
#: ``q_d`` has a usable norm.
attitude_p = njit_inline(_px4.attitude_p)


def rk4_rigid(x, ctx, dt, consts):
    """``body.rk4(rigid_deriv, x, ctx, dt, consts)`` then ``plant.rigid_normalize``: classic RK4 with
    the inputs held, the quaternion re-normalised; ``x`` a 13-tuple."""
    k1 = rigid_deriv(x, ctx, consts)
    h = 0.5 * dt
    k2 = rigid_deriv(_axpy(x, h, k1), ctx, consts)
    k3 = rigid_deriv(_axpy(x, h, k2), ctx, consts)
    k4 = rigid_deriv(_axpy(x, dt, k3), ctx, consts)
    s = dt / 6.0
    y = (x[0] + s * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]), x[1] + s * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
         x[2] + s * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]), x[3] + s * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
         x[4] + s * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]), x[5] + s * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5]),
         x[6] + s * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]), x[7] + s * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
         x[8] + s * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]), x[9] + s * (k1[9] + 2.0 * k2[9] + 2.0 * k3[9] + k4[9]),
         x[10] + s * (k1[10] + 2.0 * k2[10] + 2.0 * k3[10] + k4[10]),
         x[11] + s * (k1[11] + 2.0 * k2[11] + 2.0 * k3[11] + k4[11]),
         x[12] + s * (k1[12] + 2.0 * k2[12] + 2.0 * k3[12] + k4[12]))
    n = 1.0 / math.sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9])  # rigid_normalize
    return (y[0], y[1], y[2], y[3], y[4], y[5], y[6] * n, y[7] * n, y[8] * n, y[9] * n, y[10], y[11], y[12])


def _axpy(x, h, k):
    return (x[0] + h * k[0], x[1] + h * k[1], x[2] + h * k[2], x[3] + h * k[3], x[4] + h * k[4], x[5] + h * k[5],
            x[6] + h * k[6], x[7] + h * k[7], x[8] + h * k[8], x[9] + h * k[9], x[10] + h * k[10],
            x[11] + h * k[11], x[12] + h * k[12])


def rigid_level(x, ground_z_m):
    """``RigidBodyPlant._level``: at rest on the floor, roll and pitch levelled, yaw kept."""
    yaw = math.atan2(2 * (x[6] * x[9] + x[7] * x[8]), 1 - 2 * (x[8] * x[8] + x[9] * x[9]))
    return (x[0], x[1], max(x[2], ground_z_m), 0.0, 0.0, 0.0, math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw),
            0.0, 0.0, 0.0)


def residual_rotor_speed(th, t0, t1, t2, arm, c_drag, k_f):
    """``airframe.residual_rotor_speed``: eq (13)'s ``Omega_r = w4 + w3 - w2 - w1`` of the X mixer."""
    a = 0.25 * th
    b = 0.25 * t0 / (arm * _SQRT1_2)
    c = 0.25 * t1 / (arm * _SQRT1_2)
    d = 0.25 * t2 / c_drag
    w1, w2 = math.sqrt(max(0.0, a - b - c + d) / k_f), math.sqrt(max(0.0, a + b + c + d) / k_f)
    w3, w4 = math.sqrt(max(0.0, a + b - c - d) / k_f), math.sqrt(max(0.0, a - b + c - d) / k_f)
    return w4 + w3 - w2 - w1


def wind_accel(t_s, vx, vy, vz, m, w, gusts):
    """``disturbances.WindDisturbance`` (steady + 1-cos gusts along the mean direction, force
    ``k (v_wind - v)``, N, world) divided by the mass: the ``0.0 + f / m`` the plant adds.
    ``w`` = (has, k, start, stop, mean x3, dir x3, gust amplitude, gust duration); ``gusts`` the
    sorted gust start times (inf-padded)."""
    if w[0] == 0.0:
        return 0.0, 0.0, 0.0
    k = w[1]
    wx = wy = wz = 0.0
    if w[2] <= t_s < w[3]:
        g = 0.0
        amp, dur = w[10], w[11]
        for j in range(gusts.shape[0]):
            t0 = gusts[j]
            if t0 > t_s:
                break
            if t0 > t_s - dur and t0 <= t_s < t0 + dur:  # bisect range + the hook's own test
                g += 0.5 * amp * (1.0 - math.cos(2 * math.pi * (t_s - t0) / dur))
        wx, wy, wz = w[4] + g * w[7], w[5] + g * w[8], w[6] + g * w[9]
    return 0.0 + k * (wx - vx) / m, 0.0 + k * (wy - vy) / m, 0.0 + k * (wz - vz) / m


def rate_axis(err, sp, integ, acc, P, I, D, FF, J, lim, dt, landed):
    """One axis of ``px4_like.RateControl.update_components`` (PX4 RateControl::update: torque
    ``J (P e + I_state - D accel + FF sp)``, the integral not pushed further into a saturated
    direction, PX4's i_factor): (torque clamped to +-lim, the new unclamped integral)."""
    torque = J * (P * err + integ - D * acc + FF * sp)
    new = integ
    if not landed:
        e = min(err, 0.0) if torque >= lim else err
        e = max(e, 0.0) if torque <= -lim else e
        i_factor = max(0.0, 1.0 - (e / _I_FACTOR_RAD_S) ** 2)
        new = integ + i_factor * I * e * dt
    return min(lim, max(-lim, torque)), new


def noisy_quat(qw, qx, qy, qz, n0, n1, n2):
    """``sensors.SensorModel``'s attitude noise: ``quat_mul(q, quat_from_euler(n0, n1, n2))``
    (``quat_from_euler`` normalised, scalar part made non-negative)."""
    cr, sr = math.cos(n0 / 2), math.sin(n0 / 2)
    cp, sp = math.cos(n1 / 2), math.sin(n1 / 2)
    cy, sy = math.cos(n2 / 2), math.sin(n2 / 2)
    bw, bx = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
    by, bz = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy
    nd = math.sqrt(bw * bw + bx * bx + by * by + bz * bz)
    bw, bx, by, bz = bw / nd, bx / nd, by / nd, bz / nd
    if bw < 0:
        bw, bx, by, bz = -bw, -bx, -by, -bz
    return (qw * bw - qx * bx - qy * by - qz * bz, qw * bx + qx * bw + qy * bz - qz * by,
            qw * by - qx * bz + qy * bw + qz * bx, qw * bz + qx * by - qy * bx + qz * bw)


def euler_zyx(w, x, y, z):
    """``companion.frames.euler_from_quat``: [roll, pitch, yaw] (rad, Z-Y-X)."""
    return (math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


rk4_rigid, _axpy, rigid_level = njit_inline(rk4_rigid), njit_inline(_axpy), njit_inline(rigid_level)
residual_rotor_speed, wind_accel = njit_inline(residual_rotor_speed), njit_inline(wind_accel)
rate_axis, noisy_quat, euler_zyx = njit_inline(rate_axis), njit_inline(noisy_quat), njit_inline(euler_zyx)
