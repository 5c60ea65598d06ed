"""A compiled copy of the batched position cascade's W_hat part, for the offline simulator only (numba).

One position step of a batch (``batch._BatchedCompiled.step``, ``SimOptions.batch_law = "numba"``,
run_batch's default) is companion/control's numpy batch for everything that needs neither W_hat
nor eps_hat: the features Phi of eq (11) (``RBFN.features_t``) and S (eq 15), |S|**chi (eq 6,
18) and diag(Xi) (eq 19) (``NeuralFxSMCBatch.surface_terms``: numpy's vector exp / tanh / pow),
then :func:`step` here for the rest, what ``PositionCascadeBatch.step`` (the reference, numpy:
the daemon's equations) followed by ``batch._Batched.step``'s bookkeeping does: W_hat^T Phi,
eq (18) (``NeuralFxSMCBatch._law``), the deviations (feed-forward, acceleration feedback:
``accel_feedback.VelocityDerivative``), the Sec III conversion with its limits
(``cascade.thrust_to_attitude_floats``) and the anti-windup, the update of eq (19)
(``NeuralFxSMCBatch.adapt_t``) with |W_hat|, the quaternion (``cascade.quat_zyx_components``),
then the thrust in newtons (``airframe.thrust_n_from_norm``), the non-finite counts and the
thrust's total variation written into the kernel's arrays. Every element is the reference's
operations in its order, NaN as numpy's; only the sums over the 70 neurons (W_hat^T Phi,
|W_hat|) may be in another order and libm's sin / cos / asin / atan2 / hypot differ from numpy's
in the last bit. tests/plant/test_batch_law.py asserts <= 1e-9 against the numpy batch (every
trace field and metric, the robustness family and hover_payload, the limits, the network held at
zero) and equal sweep verdicts; tests/plant/test_batch_sim.py checks both against the Python path.

Not imported by companion/control or the daemon (tests/plant/test_kernel.py). The gains and
limits come from the numpy batch (``PositionCascadeBatch``) the driver builds first, so the
equations' constants have one source.

Arrays: ``W`` (3, neurons, n) = W_hat (the numpy batch's layout: the batch axis last, so the
sums over the neurons run as vector loops over the vehicles), ``WN`` (3, n) = |W_hat| per axis,
``E`` (n, 3) = eps_hat, ``AF`` (n, 3) the filtered acceleration a_f, ``VP`` (n, 3) the previous
velocity; ``AX`` (3, 14) per axis ``(k1, k2, r1, r2, m, alpha, beta, -Lambda, r2 K2, r2 - 1,
xi_floor, 1/rho1, varsigma/rho1, 1/rho2)``, ``KA`` (3,) K_a; ``C`` the scalars at the ``C_*``
indices; ``OUT`` (n, NOUT): what the records read (the values *used* in the step, before its
update).
"""

from __future__ import annotations

import math

import numpy as np

from sitl_mock.world.kernel import DONE, NFIN, QD, THR
from sitl_mock.world.kernel_jit import njit, njit_inline

G_M_S2 = 9.80665  # companion.control.neural_fxsmc.G_M_S2 (tests/plant/test_batch_law.py checks it is the same)
# C: scalars
(C_DT, C_HLO, C_HHI, C_TMIN, C_TMAX, C_TANT, C_KLPF, C_ACCEL, C_FF, C_KAON, C_NET, C_NEWTON,
 C_HAVE_PREV, C_HAVE_V) = range(14)
NC = 14
# OUT columns: roll_d, pitch_d, yaw_d, S (3), eps_hat (3), |W_hat| (3), thrust, thrust_cmd, hover_thrust, saturated
O_ROLL, O_PITCH, O_YAW, O_S, O_EPS, O_WN, O_THR, O_THRC, O_HOV, O_SAT = 0, 1, 2, 3, 6, 9, 12, 13, 14, 15
NOUT = 16


@njit_inline
def _nan_max(a, b):
    """``np.maximum(a, b)``: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@njit_inline
def _nan_min(a, b):
    """``np.minimum(a, b)``: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a <= b else b


@njit_inline
def _sign(x):
    """``np.sign``: -1, 0, 1, NaN for NaN."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x  # 0.0 (or -0.0: np.sign(-0.0) = 0.0, and k4 * |S|**chi * -0.0 enters u as a zero) or NaN


@njit_inline
def _u(s, swp, k4, eps, m_hat, neg_lam):
    """eq (18) of one axis from ``NeuralFxSMCBatch.surface_terms``' ``S`` and ``|S|**chi``, as
    ``NeuralFxSMCBatch._law``: ``(m_hat (-Lambda)) S - (k4 |S|**chi) sign(S) - eps_hat``."""
    return (m_hat * neg_lam) * s - k4 * swp * _sign(s) - eps


@njit
def inputs(F, S, OBSC, RP, RV, KAPPA):
    """The network input ``kappa = [e, e_dot, p_d]`` (Sec IV; ``e = p - p_d``, ``e_dot = v - v_d``,
    ENU) of every vehicle into ``KAPPA`` (9, n), axis-major as ``NeuralFxSMCBatch.evaluate_t``
    builds it, from the observed state at ``F[i, OBSC[i]:OBSC[i] + 6]``; a stopped vehicle's
    column 0 (its state may be non-finite: no numpy warnings, its outputs are not used)."""
    for i in range(F.shape[0]):
        if S[i, DONE] != 0:
            for d in range(9):
                KAPPA[d, i] = 0.0
            continue
        o = OBSC[i]
        for d in range(3):
            KAPPA[d, i] = F[i, o + d] - RP[i, d]
            KAPPA[3 + d, i] = F[i, o + 3 + d] - RV[i, d]
            KAPPA[6 + d, i] = RP[i, d]


@njit
def step(F, S, W, E, WN, AF, VP, AX, KA, C, OBSC, RA, YAW, MAXT, TFAC, OUT, TV, PREV, PHI, SS, SWP, XI, SC):
    """One position step of every vehicle with ``S[i, DONE] == 0`` (module docstring), after
    companion/control's numpy batch computed what needs neither W_hat nor eps_hat: ``PHI``
    (neurons, n) the features of eq (11) (``RBFN.features_t``), ``SS``, ``SWP``, ``XI`` (3, n)
    S, |S|**chi and diag(Xi) (``NeuralFxSMCBatch.surface_terms``). Reads the observed velocity
    at ``F[i, OBSC[i] + 3:OBSC[i] + 6]`` (ENU, m/s; the acceleration feedback), ``RA`` (n, 3) the
    reference's acceleration (m/s^2), ``YAW`` (n,) (rad); writes ``F[i, THR]`` (N) and
    ``F[i, QD:QD + 4]`` (q_enu_flu_d, w >= 0), the state arrays, ``OUT``, ``TV`` (the thrust's
    total variation) and ``PREV`` (the last thrust). Returns the first live vehicle whose
    quaternion is not usable, or -1. ``SC`` (10, n): scratch."""
    n, nn = F.shape[0], PHI.shape[0]
    dt, accel = C[C_DT], C[C_ACCEL] != 0.0
    have_prev, network = C[C_HAVE_PREV] != 0.0, C[C_NET] != 0.0
    bad_q = -1
    # W_hat^T Phi of every vehicle: per vehicle the sum over the neurons in their order, the vehicles
    # in one vector loop (the batch axis last, as NeuralFxSMCBatch lays W_hat out)
    for a in range(3):
        for i in range(n):
            SC[a, i] = 0.0
        for j in range(nn):
            for i in range(n):
                SC[a, i] += W[a, j, i] * PHI[j, i]
    last_yaw, sy, cy, syh, cyh = math.nan, 0.0, 1.0, 0.0, 1.0
    for i in range(n):
        SC[9, i] = 0.0  # 1: vehicle i's W_hat takes this step's update (below)
        if S[i, DONE] != 0:
            continue
        o = OBSC[i]
        vx, vy, vz = F[i, o + 3], F[i, o + 4], F[i, o + 5]
        w0, w1, w2 = SC[0, i], SC[1, i], SC[2, i]
        eps0, eps1, eps2 = E[i, 0], E[i, 1], E[i, 2]
        # m_hat = clamp(-eps_hat_z, hover range) / g (gain_unit: acceleration), else 1 (neural_fxsmc docstring)
        m_hat = _nan_min(_nan_max(-eps2, C[C_HLO]), C[C_HHI]) / G_M_S2 if accel else 1.0
        s0, s1, s2, x0, x1, x2 = SS[0, i], SS[1, i], SS[2, i], XI[0, i], XI[1, i], XI[2, i]
        u0 = _u(s0, SWP[0, i], abs(w0), eps0, m_hat, AX[0, 7])  # k4 = |W_hat^T Phi| (eq 18)
        u1 = _u(s1, SWP[1, i], abs(w1), eps1, m_hat, AX[1, 7])
        u2 = _u(s2, SWP[2, i], abs(w2), eps2, m_hat, AX[2, 7])
        finite = math.isfinite(u0) and math.isfinite(u1) and math.isfinite(u2)
        OUT[i, O_S], OUT[i, O_S + 1], OUT[i, O_S + 2] = s0, s1, s2
        OUT[i, O_EPS], OUT[i, O_EPS + 1], OUT[i, O_EPS + 2] = eps0, eps1, eps2
        OUT[i, O_WN], OUT[i, O_WN + 1], OUT[i, O_WN + 2] = WN[0, i], WN[1, i], WN[2, i]
        OUT[i, O_HOV] = -eps2
        if C[C_FF] != 0.0:  # deviation: feed-forward + m_hat a_ref
            u0, u1, u2 = u0 + m_hat * RA[i, 0], u1 + m_hat * RA[i, 1], u2 + m_hat * RA[i, 2]
        if C[C_KAON] != 0.0:  # deviation: acceleration feedback - m_hat K_a a_f (VelocityDerivative, batch rows)
            if C[C_HAVE_V] != 0.0:
                k = C[C_KLPF]
                AF[i, 0] = AF[i, 0] + k * ((vx - VP[i, 0]) / dt - AF[i, 0])
                AF[i, 1] = AF[i, 1] + k * ((vy - VP[i, 1]) / dt - AF[i, 1])
                AF[i, 2] = AF[i, 2] + k * ((vz - VP[i, 2]) / dt - AF[i, 2])
            VP[i, 0], VP[i, 1], VP[i, 2] = vx, vy, vz
            u0 = u0 - (m_hat * KA[0]) * AF[i, 0]
            u1 = u1 - (m_hat * KA[1]) * AF[i, 1]
            u2 = u2 - (m_hat * KA[2]) * AF[i, 2]
        # Sec III conversion with limits (cascade.thrust_to_attitude_floats, NaN as numpy's)
        h = math.hypot(u0, u1)
        thrust_cmd = math.sqrt(h * h + u2 * u2)
        uz_l = _nan_max(u2, 0.0)
        h_max = uz_l * C[C_TANT]
        tilt_sat = h > h_max
        if tilt_sat:  # shrink the horizontal part to the tilt limit
            f = h_max / h
            u0, u1, h = u0 * f, u1 * f, h_max
        u1n = math.sqrt(h * h + uz_l * uz_l)  # u1 = |u_p|
        thrust = _nan_min(_nan_max(u1n, C[C_TMIN]), C[C_TMAX])
        t_sat = thrust != u1n or u2 < 0.0  # a downward command too
        yaw = YAW[i]
        if yaw != last_yaw:  # the same heading for every vehicle of one mission: its sines once
            last_yaw = yaw
            sy, cy, syh, cyh = math.sin(yaw), math.cos(yaw), math.sin(yaw * 0.5), math.cos(yaw * 0.5)
        if u1n > 0.0:
            roll = math.asin(_nan_max(-1.0, _nan_min(1.0, (u0 * sy - u1 * cy) / u1n)))  # Sec III roll_d
            pitch = math.atan2(u0 * cy + u1 * sy, uz_l)  # Sec III pitch_d
        else:
            roll = pitch = 0.0 * thrust
        if finite:  # eq (19), explicit Euler; anti-windup: thrust clamped -> no axis, tilt limited -> not x, y
            g01 = 0.0 if (t_sat or tilt_sat) else dt
            g2 = 0.0 if t_sat else dt
            sx0, sx1, sx2 = s0 * x0, s1 * x1, s2 * x2  # S^T Xi (Xi diagonal)
            if accel:  # the learning gains in m/s^2 units -> output unit (the leak is a rate: unscaled)
                sx0, sx1, sx2 = sx0 * m_hat, sx1 * m_hat, sx2 * m_hat
            if network:  # the update's gains dt / rho1 S^T Xi and decay 1 - dt varsigma / rho1, applied below
                SC[3, i], SC[4, i], SC[5, i] = (g01 * AX[0, 11]) * sx0, (g01 * AX[1, 11]) * sx1, (g2 * AX[2, 11]) * sx2
                SC[6, i], SC[7, i], SC[8, i] = 1.0 - g01 * AX[0, 12], 1.0 - g01 * AX[1, 12], 1.0 - g2 * AX[2, 12]
                SC[9, i] = 1.0
            E[i, 0] = eps0 + (g01 * AX[0, 13]) * sx0  # eq (19): eps_hat
            E[i, 1] = eps1 + (g01 * AX[1, 13]) * sx1
            E[i, 2] = eps2 + (g2 * AX[2, 13]) * sx2
        # the quaternion of (roll_d, pitch_d, yaw_d), intrinsic Z-Y-X, w >= 0 (cascade.quat_zyx_components)
        hr, hp = roll * 0.5, pitch * 0.5
        cr, cp, sr, sp = math.cos(hr), math.cos(hp), math.sin(hr), math.sin(hp)
        crcp, srsp, srcp, crsp = cr * cp, sr * sp, sr * cp, cr * sp
        q0, q1, q2, q3 = crcp * cyh + srsp * syh, srcp * cyh - crsp * syh, crsp * cyh + srcp * syh, crcp * syh - srsp * cyh
        if q0 < 0.0:
            q0, q1, q2, q3 = -q0, -q1, -q2, -q3
        if not math.isfinite(q0 + q1 + q2 + q3):
            qn = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            if not (math.isfinite(qn) and qn >= 1e-12) and bad_q < 0:
                bad_q = i
        # the driver's part (batch._Batched.step): thrust in newtons, non-finite counts, total variation
        if C[C_NEWTON] != 0.0:
            th_n = thrust
        else:  # airframe.thrust_n_from_norm (PX4's THR_MDL_FAC curve), u clamped to [0, 1]
            uu = _nan_min(1.0, _nan_max(0.0, thrust))
            th_n = MAXT[i] * ((1.0 - TFAC[i]) * uu + TFAC[i] * uu * uu)
        if not math.isfinite(th_n):
            S[i, NFIN] += 1
            th_n = 0.0
        if have_prev:
            TV[i] += abs(thrust - PREV[i])
        PREV[i] = thrust
        F[i, THR] = th_n
        F[i, QD], F[i, QD + 1], F[i, QD + 2], F[i, QD + 3] = q0, q1, q2, q3
        OUT[i, O_ROLL], OUT[i, O_PITCH], OUT[i, O_YAW] = roll, pitch, yaw
        OUT[i, O_THR], OUT[i, O_THRC] = thrust, thrust_cmd
        OUT[i, O_SAT] = 1.0 if (t_sat or tilt_sat) else 0.0
    if network:  # eq (19): W_hat (1 - dt varsigma / rho1) + (dt / rho1) Phi S^T Xi, |W_hat| of the new W_hat
        for a in range(3):
            for i in range(n):
                SC[a, i] = 0.0
            for j in range(nn):
                for i in range(n):
                    if SC[9, i] != 0.0:
                        w = W[a, j, i] * SC[6 + a, i] + SC[3 + a, i] * PHI[j, i]
                        W[a, j, i] = w
                        SC[a, i] += w * w
            for i in range(n):
                if SC[9, i] != 0.0:
                    WN[a, i] = math.sqrt(SC[a, i])
    return bad_q


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`inputs` and :func:`step` with the batch
    driver's argument types on one vehicle that is done (nothing is computed)."""
    from sitl_mock.world.kernel import ATT, NF  # noqa: PLC0415

    f = lambda *shape: np.zeros(shape)  # noqa: E731
    S = np.zeros((1, ATT + 1), dtype=np.int64)
    S[0, DONE] = 1
    obs = np.zeros(1, dtype=np.int64)
    inputs(f(1, NF), S, obs, f(1, 3), f(1, 3), f(9, 1))
    step(f(1, NF), S, f(3, 70, 1), f(1, 3), f(3, 1), f(1, 3), f(1, 3), f(3, 14), f(3), f(NC), obs, f(1, 3), f(1), f(1),
         f(1), f(1, NOUT), f(1), f(1), f(70, 1), f(3, 1), f(3, 1), f(3, 1), f(10, 1))
