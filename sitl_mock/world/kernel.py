"""The compiled simulator kernel: N vehicles' plant + PX4-like inner loop between two controller steps.

One call (:func:`segment`) advances every live vehicle over the plant steps between two events of
the offline loop (a position-controller step or a record): what ``offline.run``'s loop does at
each plant step except the position controller, in its order:

- ``pre(k)``: the sensor model (``sensors.SensorModel``: latency buffer, Gaussian noise, the
  attitude noise as a small body rotation) and the VO sampler (``sensors.VoSampler``: samples
  due at ``k dt``, noise, latency) on the true state;
- ``post(k)``: the PX4-like inner loop when due (attitude P ``px4_like.attitude_p`` compiled = PX4
  AttitudeControl; rate PID ``kernel_fns.rate_axis`` = PX4 RateControl, its D-term low-pass),
  the torque's finiteness and total variation, the state part of the record, then one plant step
  (``body.Plant.step``: clamps, first-order motor lag ``y += a (u - y)``, the payload schedule
  and its mass properties, wind + gusts, the rotor gyroscopic ``J_r Omega_r``, RK4 of
  ``plant.rigid_deriv``, ground contact) of ``dt`` or, where ``offline``'s ``merge_plant_steps``
  allows it, ``2 dt``; after a position step's plant step the divergence and crash checks.

A call runs ``post(k0)``, then ``pre(k), post(k)`` for ``k0 < k < k1``, then ``pre(k1)`` and
the VO delivered by ``k1`` (what the controller reads at ``k1``). ``k0 = -1`` runs ``pre(k1)``
only (the start). The random numbers are the single path's streams, drawn ahead in blocks by the
caller (``sitl_mock.world.fast``). State lives in the arrays described by the column constants
below (one row per vehicle); the caller (``fast.py``) builds and reads them.
"""

from __future__ import annotations

import math

from sitl_mock.world.kernel_fns import (attitude_p, euler_zyx, noisy_quat, rate_axis, residual_rotor_speed, rigid_level,
                                        rigid_deriv, rk4_rigid, wind_accel)
from sitl_mock.world.kernel_jit import njit, njit_inline

# F (n, NF) float: per-vehicle state
X, LAG, MP, T, TQ, PTQ, INTEG, ACC, PREV, TVT, VON, VOP, THR, QD, OBS, TD, LT = (
    0, 13, 17, 24, 25, 28, 31, 34, 37, 40, 41, 42, 48, 49, 53, 66, 67)
NF = 68
# S (n, NS) int: per-vehicle flags and counters; ATT.. the attached payloads in attach order
ONG, HPR, HPT, NFIN, SKIP, DONE, STOP, KEND, VOH, VOC, VOI, SNI, SCNT, SHEAD, NATT, WASAIR, NREC, ATT = range(18)
STOP_REASONS = ("", "diverged", "crash: nan", "crash: tilt", "crash: ground", "no take-off")
# P (n, NP) float: per-vehicle constants
(G, DRAG, DPQR, MAXT, MAXTQ, TAU, ARM, CDRAG, KF, JR, GZ, M0, J0, LAGA1, LAGA2, WIND, ATTP, ATTLIM, YAWW, RP, RI,
 RD, RFF, RJ, ILIM, TLIM, VOHAS, VOPER, VOLAT, VOPN, VOVN, SNOISY, SPOS, SVEL, SATT, SRATE, SLAT, MERGE_OK, AIRFROM) = (
    0, 1, 4, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 19, 20, 21, 33, 36, 39, 40, 43, 46, 49, 52, 55, 58, 59, 60, 61,
    62, 63, 64, 65, 66, 67, 68, 69, 70, 71)
NP = 72
# CF float scalars, CI int scalars
C_DT, C_ATT_DT, C_DTERM_A, C_DIV_M, C_CRASH_COS = range(5)
C_POS, C_ATT, C_REC, C_NSTEPS, C_NREC, C_STOP_DIV, C_STOP_CRASH = range(7)
# REC (n_rec, n, NR): the state part of a record row
R_P, R_V, R_EU, R_TQ, R_MASS = 0, 3, 6, 9, 12
NR = 13


@njit_inline
def _mass_properties(F, S, P, PL, i):
    """``body.Plant._update_mass_properties``: the attached payloads in attach order."""
    m, jx, jy, jz = P[i, M0], P[i, J0], P[i, J0 + 1], P[i, J0 + 2]
    cx = cy = cz = 0.0
    for a in range(S[i, NATT]):
        j = S[i, ATT + a]
        mp, rx, ry, rz = PL[i, j, 2], PL[i, j, 3], PL[i, j, 4], PL[i, j, 5]
        m += mp
        jx += mp * (ry * ry + rz * rz)
        jy += mp * (rx * rx + rz * rz)
        jz += mp * (rx * rx + ry * ry)
        cx += mp * rx
        cy += mp * ry
        cz += mp * rz
    F[i, MP], F[i, MP + 1], F[i, MP + 2], F[i, MP + 3] = m, jx, jy, jz
    F[i, MP + 4], F[i, MP + 5], F[i, MP + 6] = cx, cy, cz


@njit_inline
def _payload_schedule(F, S, P, PL, i):
    """``disturbances.PayloadSchedule`` of every payload of vehicle ``i``, in spec order."""
    t = F[i, T]
    for j in range(PL.shape[1]):
        if not math.isfinite(PL[i, j, 0]):
            continue
        active = PL[i, j, 0] <= t < PL[i, j, 1]
        pos = -1
        for a in range(S[i, NATT]):
            if S[i, ATT + a] == j:
                pos = a
        if active and pos < 0:
            S[i, ATT + S[i, NATT]] = j
            S[i, NATT] += 1
            _mass_properties(F, S, P, PL, i)
        elif not active and pos >= 0:
            for a in range(pos, S[i, NATT] - 1):
                S[i, ATT + a] = S[i, ATT + a + 1]
            S[i, NATT] -= 1
            _mass_properties(F, S, P, PL, i)


@njit_inline
def _plant_step(F, S, P, PL, GT, i, th, t0, t1, t2, dt, merged):
    """``body.Plant.step`` of vehicle ``i`` (module docstring)."""
    th = min(P[i, MAXT], max(0.0, th))
    lim = P[i, MAXTQ]
    t0, t1, t2 = min(lim, max(-lim, t0)), min(lim, max(-lim, t1)), min(lim, max(-lim, t2))
    if P[i, TAU] > 0.0:
        a = P[i, LAGA2] if merged else P[i, LAGA1]
        th = F[i, LAG] + a * (th - F[i, LAG])
        t0 = F[i, LAG + 1] + a * (t0 - F[i, LAG + 1])
        t1 = F[i, LAG + 2] + a * (t1 - F[i, LAG + 2])
        t2 = F[i, LAG + 3] + a * (t2 - F[i, LAG + 3])
        F[i, LAG], F[i, LAG + 1], F[i, LAG + 2], F[i, LAG + 3] = th, t0, t1, t2
    F[i, LT] = th
    _payload_schedule(F, S, P, PL, i)
    m = F[i, MP]
    x0 = (F[i, 0], F[i, 1], F[i, 2], F[i, 3], F[i, 4], F[i, 5], F[i, 6], F[i, 7], F[i, 8], F[i, 9], F[i, 10],
          F[i, 11], F[i, 12])
    ax, ay, az = wind_accel(F[i, T], x0[3], x0[4], x0[5], m, P[i, WIND:WIND + 12], GT[i])
    h_r = residual_rotor_speed(th, t0, t1, t2, P[i, ARM], P[i, CDRAG], P[i, KF]) * P[i, JR] if P[i, JR] else 0.0
    ctx = (th, t0, t1, t2, ax, ay, az, 0.0, 0.0, 0.0, h_r)
    cx, cy, cz = F[i, MP + 4], F[i, MP + 5], F[i, MP + 6]
    consts = (m, P[i, G], P[i, DRAG], P[i, DRAG + 1], P[i, DRAG + 2], F[i, MP + 1], F[i, MP + 2], F[i, MP + 3],
              P[i, DPQR], P[i, DPQR + 1], P[i, DPQR + 2], cx, cy, cz, bool(cx != 0.0 or cy != 0.0 or cz != 0.0))
    gz = P[i, GZ]
    if S[i, ONG] and not rigid_deriv(rigid_level(x0, gz), ctx, consts)[5] > 0.0:
        x = rigid_level(x0, gz)
    else:
        S[i, ONG] = 0
        x = rk4_rigid(x0, ctx, dt, consts)
        if x[2] <= gz:  # body.Plant._ground_contact
            F[i, TD] = max(0.0, -x[5])
            lev = rigid_level(x, gz)
            if not rigid_deriv(rigid_level(lev, gz), ctx, consts)[5] > 0.0:
                S[i, ONG] = 1
                x = lev
            else:
                x = (x[0], x[1], gz, x[3], x[4], max(0.0, x[5]), x[6], x[7], x[8], x[9], x[10], x[11], x[12])
    for c in range(13):
        F[i, c] = x[c]
    F[i, T] += dt


@njit_inline
def _pre(F, S, P, VOQ, VONZ, SH, SNZ, i, k, dt):
    """Sensor model and VO sampler of vehicle ``i`` at grid step ``k`` (module docstring)."""
    if P[i, SNOISY] != 0.0:  # SensorModel.observe: the state of latency ago, noise added
        D = SH.shape[1]
        if S[i, SCNT] - S[i, SHEAD] >= D:
            raise RuntimeError("kernel: sensor latency buffer full (fast.World sizes it from the latency)")
        c = S[i, SCNT] % D
        for j in range(13):
            SH[i, c, j] = F[i, j]
        SH[i, c, 13] = F[i, T]
        S[i, SCNT] += 1
        t_now = F[i, T]
        while S[i, SCNT] - S[i, SHEAD] > 1 and SH[i, (S[i, SHEAD] + 1) % D, 13] <= t_now - P[i, SLAT] + 1e-12:
            S[i, SHEAD] += 1
        h = S[i, SHEAD] % D
        nz = SNZ[i, S[i, SNI]]
        S[i, SNI] += 1
        for j in range(3):
            F[i, OBS + j] = SH[i, h, j] + P[i, SPOS] * nz[j]
            F[i, OBS + 3 + j] = SH[i, h, 3 + j] + P[i, SVEL] * nz[3 + j]
            F[i, OBS + 10 + j] = SH[i, h, 10 + j] + P[i, SRATE] * nz[9 + j]
        qw, qx, qy, qz = SH[i, h, 6], SH[i, h, 7], SH[i, h, 8], SH[i, h, 9]
        if P[i, SATT] > 0:
            qw, qx, qy, qz = noisy_quat(qw, qx, qy, qz, nz[6] * P[i, SATT], nz[7] * P[i, SATT], nz[8] * P[i, SATT])
        F[i, OBS + 6], F[i, OBS + 7], F[i, OBS + 8], F[i, OBS + 9] = qw, qx, qy, qz
    else:
        for j in range(13):
            F[i, OBS + j] = F[i, j]
    t = k * dt
    if P[i, VOHAS] != 0.0 and t >= F[i, VON] - 1e-9:  # VoSampler.due / sample
        R = VOQ.shape[1]
        if S[i, VOC] >= R:
            raise RuntimeError("kernel: VO queue full (fast.World sizes it from the latency, rate and segment)")
        nz = VONZ[i, S[i, VOI]]
        S[i, VOI] += 1
        slot = (S[i, VOH] + S[i, VOC]) % R
        VOQ[i, slot, 0] = t + P[i, VOLAT]
        for j in range(3):
            VOQ[i, slot, 1 + j] = F[i, j] + P[i, VOPN] * nz[j]
            VOQ[i, slot, 4 + j] = F[i, 3 + j] + P[i, VOVN] * nz[3 + j]
        S[i, VOC] += 1
        while F[i, VON] <= t + 1e-9:
            F[i, VON] += P[i, VOPER]


@njit_inline
def _inner(F, S, P, i, att_dt, dterm_a):
    """PX4-like attitude P + rate PID of vehicle ``i`` on its observed state (``InnerLoop.px4``)."""
    o = OBS
    sp0, sp1, sp2 = attitude_p(F[i, o + 6], F[i, o + 7], F[i, o + 8], F[i, o + 9], F[i, QD], F[i, QD + 1],
                               F[i, QD + 2], F[i, QD + 3], P[i, ATTP], P[i, ATTP + 1], P[i, ATTP + 2], P[i, YAWW],
                               P[i, ATTLIM], P[i, ATTLIM + 1], P[i, ATTLIM + 2], 0.0)
    r0, r1, r2 = F[i, o + 10], F[i, o + 11], F[i, o + 12]
    if S[i, HPR] and att_dt > 0:  # D-term: low-passed derivative of the measured rate
        F[i, ACC] = F[i, ACC] + dterm_a * ((r0 - F[i, PREV]) / att_dt - F[i, ACC])
        F[i, ACC + 1] = F[i, ACC + 1] + dterm_a * ((r1 - F[i, PREV + 1]) / att_dt - F[i, ACC + 1])
        F[i, ACC + 2] = F[i, ACC + 2] + dterm_a * ((r2 - F[i, PREV + 2]) / att_dt - F[i, ACC + 2])
    F[i, PREV], F[i, PREV + 1], F[i, PREV + 2] = r0, r1, r2
    S[i, HPR] = 1
    landed = S[i, ONG] != 0
    lim = P[i, TLIM]
    rates, sps = (r0, r1, r2), (sp0, sp1, sp2)
    ok = True
    out = (0.0, 0.0, 0.0)
    new = (0.0, 0.0, 0.0)
    for a in range(3):
        tq, nw = rate_axis(sps[a] - rates[a], sps[a], F[i, INTEG + a], F[i, ACC + a], P[i, RP + a], P[i, RI + a],
                           P[i, RD + a], P[i, RFF + a], P[i, RJ + a], lim, att_dt, landed)
        ok = ok and math.isfinite(nw)
        if a == 0:
            out, new = (tq, out[1], out[2]), (nw, new[1], new[2])
        elif a == 1:
            out, new = (out[0], tq, out[2]), (new[0], nw, new[2])
        else:
            out, new = (out[0], out[1], tq), (new[0], new[1], nw)
    if not landed and ok:
        for a in range(3):
            F[i, INTEG + a] = min(P[i, ILIM + a], max(-P[i, ILIM + a], new[a]))
    if not (math.isfinite(out[0]) and math.isfinite(out[1]) and math.isfinite(out[2])):
        S[i, NFIN] += 1
        out = (0.0, 0.0, 0.0)
    if S[i, HPT]:
        F[i, TVT] += abs(out[0] - F[i, PTQ]) + abs(out[1] - F[i, PTQ + 1]) + abs(out[2] - F[i, PTQ + 2])
    for a in range(3):
        F[i, TQ + a] = out[a]
        F[i, PTQ + a] = out[a]
    S[i, HPT] = 1


@njit_inline
def _post(F, S, P, PL, GT, REC, ref_p, CF, CI, i, k):
    """Inner loop, record, plant step and checks of vehicle ``i`` at grid step ``k``."""
    dt, pos_every, att_every, rec_every, n_steps = CF[C_DT], CI[C_POS], CI[C_ATT], CI[C_REC], CI[C_NSTEPS]
    if k % att_every == 0:
        _inner(F, S, P, i, CF[C_ATT_DT], CF[C_DTERM_A])
    if k % rec_every == 0 and k // rec_every < CI[C_NREC]:
        row = k // rec_every
        for j in range(6):
            REC[row, i, R_P + j] = F[i, j]
        e = euler_zyx(F[i, 6], F[i, 7], F[i, 8], F[i, 9])
        for j in range(3):
            REC[row, i, R_EU + j] = e[j]
            REC[row, i, R_TQ + j] = F[i, TQ + j]
        REC[row, i, R_MASS] = F[i, MP]
        S[i, NREC] = row + 1
    if k == n_steps:
        return
    k1 = k + 1
    merge = (P[i, MERGE_OK] != 0.0 and k1 < n_steps and k1 % pos_every != 0 and k1 % att_every != 0
             and k1 % rec_every != 0 and not (P[i, VOHAS] != 0.0 and k1 * dt >= F[i, VON] - 1e-9))
    _plant_step(F, S, P, PL, GT, i, F[i, THR], F[i, TQ], F[i, TQ + 1], F[i, TQ + 2], 2 * dt if merge else dt, merge)
    S[i, SKIP] = 1 if merge else 0
    if k % pos_every == 0:
        code = 0
        px, py, pz = F[i, 0], F[i, 1], F[i, 2]
        if CI[C_STOP_DIV]:
            dx, dy, dz = px - ref_p[i, 0], py - ref_p[i, 1], pz - ref_p[i, 2]
            if not (math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)) or \
                    math.sqrt(dx * dx + dy * dy + dz * dz) > CF[C_DIV_M]:
                code = 1
        if code == 0 and CI[C_STOP_CRASH]:  # offline._crash
            if not S[i, ONG]:
                S[i, WASAIR] = 1
            if S[i, NFIN]:
                code = 2
            elif 1.0 - 2.0 * (F[i, 7] * F[i, 7] + F[i, 8] * F[i, 8]) < CF[C_CRASH_COS]:
                code = 3
            elif k * dt >= P[i, AIRFROM] and S[i, ONG]:
                code = 4 if S[i, WASAIR] else 5
        if code:
            S[i, STOP], S[i, DONE], S[i, KEND] = code, 1, k


@njit
def segment(F, S, P, PL, GT, VOQ, VONZ, SH, SNZ, REC, ref_p, CF, CI, k0, k1):
    """Advance every live vehicle from grid step ``k0`` to ``k1`` (module docstring); returns how
    many are still live."""
    dt = CF[C_DT]
    live = 0
    for i in range(F.shape[0]):
        if S[i, DONE]:
            continue
        for k in range(max(k0, 0), k1 + 1):
            if k > k0:
                if S[i, SKIP]:  # the previous (merged) plant step covered this grid step
                    S[i, SKIP] = 0
                    continue
                _pre(F, S, P, VOQ, VONZ, SH, SNZ, i, k, dt)
            if k < k1 or k0 == k1:  # k0 == k1: the last grid step (inner loop and record, no plant step)
                _post(F, S, P, PL, GT, REC, ref_p, CF, CI, i, k)
                if S[i, DONE]:
                    break
        if S[i, DONE]:
            continue
        t = k1 * dt  # VoSampler.latest: the newest sample delivered by k1
        R = VOQ.shape[1]
        while S[i, VOC] > 0 and VOQ[i, S[i, VOH] % R, 0] <= t + 1e-9:
            h = S[i, VOH] % R
            for j in range(6):
                F[i, VOP + j] = VOQ[i, h, 1 + j]
            S[i, VOH] += 1
            S[i, VOC] -= 1
        live += 1
    return live
