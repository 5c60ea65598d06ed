"""The offline loop on the compiled kernel: ``offline.run`` / ``run_batch`` for N vehicles.

The position controller runs in Python at its rate (Neural-FxSMC batched over N vehicles through
``PositionCascade.batch``, the numpy elementwise path; one vehicle or another controller: each
vehicle's own ``step``); everything between two controller steps (sensor model, VO, PX4-like
attitude + rate loop, plant, motor lag, payloads, wind, ground, records, divergence and crash
checks) is one call of ``sitl_mock.world.kernel.segment`` for all vehicles. The order of the
operations and every random stream are ``offline.run``'s (``default_rng([seed, 1..3])``,
drawn ahead in blocks), so each vehicle's result equals ``offline.run(..., backend="python")`` of
its scenario to rounding (tests/plant/test_batch_sim.py, tests/plant/test_kernel.py).

Covered (:func:`check_compiled`): the rigid plant with payload schedules and wind, the sensor
model, VO, the PX4-like inner loop (``inner="px4"``). Anything else raises
``NotImplementedError`` naming it; ``offline.run`` then flies it on the Python path.
"""

from __future__ import annotations

import math
import time

import numpy as np

from sitl_mock.world.inner_loop import px4_gains
from sitl_mock.world.px4_like import AttitudeControl
from sitl_mock.world.sensors import SensorSpec

_COVERED = "the rigid plant with payloads, wind, the sensor model and VO, on the PX4-like inner loop (inner='px4')"


def check_compiled(sc, inner: str) -> None:
    """Raise ``NotImplementedError`` naming what of scenario ``sc`` / inner loop the kernel does not model."""
    missing = []
    if inner != "px4":
        missing.append(f"inner {inner!r} (only 'px4')")
    if sc.model != "rigid":
        missing.append(f"plant.model {sc.model!r} (only 'rigid')")
    if sc.slosh:
        missing.append("slosh")
    if sc.dj is not None:
        missing.append("d_j disturbance (dj)")
    if missing:
        raise NotImplementedError(f"scenario {sc.name!r} ({sc.source}): not compiled: {', '.join(missing)}; the compiled "
                                  f"simulator covers {_COVERED} (fly it with SimOptions(backend='python'))")


class _Blocks:
    """Per-vehicle standard-normal streams served from blocks drawn ahead (a Generator gives the
    same numbers in one block or one call at a time); ``buf[i, idx[i]]`` is vehicle i's next draw."""

    def __init__(self, rngs, width: int, block: int):
        self.rngs, self.block = rngs, block
        self.budget = block if any(r is not None for r in rngs) else 1 << 62  # draws every row has left, at least
        self.buf = np.zeros((len(rngs), block, width))
        for i, r in enumerate(rngs):
            if r is not None:
                self.buf[i] = r.standard_normal((block, width))

    def refill(self, idx: np.ndarray, margin: int) -> None:
        """Before a segment that draws at most ``margin`` per row: when some row may have fewer left, top up every row."""
        self.budget -= margin
        if self.budget >= 0:
            return
        self.budget = self.block - margin
        for i in np.flatnonzero(idx > 0).tolist():
            j = int(idx[i])
            self.buf[i, :self.block - j] = self.buf[i, j:]
            self.buf[i, self.block - j:] = self.rngs[i].standard_normal((j, self.buf.shape[2]))
            idx[i] = 0


class World:
    """The kernel's arrays for the scenarios ``scs`` (one row each; ``sitl_mock.world.kernel``'s
    column constants), built from the same objects ``offline.run`` builds."""

    def __init__(self, K, scs, loops, vos_settings, dt, n_steps, pos_every, att_every, rec_every, options):
        from sitl_mock.world.disturbances import WindDisturbance  # noqa: PLC0415

        n = len(scs)
        self.K, self.n = K, n
        F, P = np.zeros((n, K.NF)), np.zeros((n, K.NP))
        wp = max([len(s.payloads) for s in scs] + [1])
        S = np.zeros((n, K.ATT + wp), dtype=np.int64)
        PL = np.full((n, wp, 6), np.inf)
        winds = [WindDisturbance(s.wind, np.random.default_rng([s.seed, 1]), s.duration_s) if s.wind is not None else None
                 for s in scs]
        gusts = [w.gust_starts if (w is not None and w.spec.gusts is not None) else [] for w in winds]
        GT = np.full((n, max([len(g) for g in gusts] + [1])), np.inf)
        lat_max, rate_max = 0.0, 1.0
        for i, (sc, lp, w) in enumerate(zip(scs, loops, winds)):
            pp = sc.plant
            p = [float(v) for v in sc.start_enu_m]
            p[2] = max(p[2], pp.ground_z_m)
            yaw = sc.start_yaw_enu_rad
            from companion.frames import quat_from_euler  # noqa: PLC0415
            q = quat_from_euler(0.0, 0.0, yaw)  # body.Plant.__init__
            F[i, K.X:K.X + 13] = (*p, 0.0, 0.0, 0.0, *(q / np.linalg.norm(q)), 0.0, 0.0, 0.0)
            S[i, K.ONG] = p[2] <= pp.ground_z_m + 1e-9
            P[i, K.G], P[i, K.DRAG:K.DRAG + 3], P[i, K.DPQR:K.DPQR + 3] = pp.gravity_m_s2, pp.drag_xyz_n_s_m, pp.drag_pqr_nm_s_rad
            P[i, K.MAXT], P[i, K.MAXTQ], P[i, K.TAU] = pp.max_thrust_n, pp.max_torque_nm, pp.motor_tau_s
            P[i, K.ARM], P[i, K.CDRAG], P[i, K.KF], P[i, K.JR] = pp.arm_length_m, pp.drag_to_thrust_m, pp.k_f, pp.rotor_inertia_kg_m2
            P[i, K.GZ], P[i, K.M0], P[i, K.J0:K.J0 + 3] = pp.ground_z_m, pp.mass_kg, pp.inertia_kg_m2
            if pp.motor_tau_s > 0.0:  # body.Plant: 1 - exp(-dt / tau) for the step and a merged step
                P[i, K.LAGA1], P[i, K.LAGA2] = 1.0 - math.exp(-dt / pp.motor_tau_s), 1.0 - math.exp(-float(2 * dt) / pp.motor_tau_s)
            F[i, K.MP:K.MP + 7] = (pp.mass_kg, *pp.inertia_kg_m2, 0.0, 0.0, 0.0)
            for j, ps in enumerate(sc.payloads):
                PL[i, j] = (ps.attach_s, ps.release_s, ps.mass_kg, *(float(v) for v in ps.offset_flu_m))
            if w is not None:
                gs = w.spec.gusts
                P[i, K.WIND:K.WIND + 12] = (1.0, w.spec.drag_n_s_m, w.spec.start_s, w.spec.stop_s, *w.spec.mean_enu_m_s,
                                            *w.dir, gs.amplitude_m_s if gs else 0.0, gs.duration_s if gs else 1.0)
                GT[i, :len(gusts[i])] = gusts[i]
            att, rate = px4_gains(lp.px4_gains, lp.px4_rate_int_limit, pp.inertia_kg_m2, pp.max_torque_nm)
            ac = AttitudeControl(att)
            P[i, K.ATTP:K.ATTP + 3], P[i, K.ATTLIM:K.ATTLIM + 3], P[i, K.YAWW] = ac._p_t, ac._lim_t, ac._yaw_w
            P[i, K.RP:K.RP + 3], P[i, K.RI:K.RI + 3], P[i, K.RD:K.RD + 3] = rate.p, rate.i, rate.d
            P[i, K.RFF:K.RFF + 3], P[i, K.RJ:K.RJ + 3], P[i, K.ILIM:K.ILIM + 3] = rate.ff, pp.inertia_kg_m2, rate.int_limit_rad_s2
            P[i, K.TLIM] = pp.max_torque_nm
            self.cutoff = rate.dterm_cutoff_hz
            vo = vos_settings[i]
            if vo is not None:
                P[i, K.VOHAS], P[i, K.VOPER], P[i, K.VOLAT] = 1.0, 1.0 / vo.rate_hz, vo.latency_s
                P[i, K.VOPN], P[i, K.VOVN] = vo.pos_noise_m, vo.vel_noise_m_s
                F[i, K.VON], F[i, K.VOP:K.VOP + 3] = vo.phase_s, p
                lat_max, rate_max = max(lat_max, vo.latency_s), max(rate_max, vo.rate_hz)
            ss = sc.sensor
            noisy = ss != SensorSpec()
            P[i, K.SNOISY], P[i, K.SPOS], P[i, K.SVEL] = float(noisy), ss.pos_noise_m, ss.vel_noise_m_s
            P[i, K.SATT], P[i, K.SRATE], P[i, K.SLAT] = ss.att_noise_rad, ss.rate_noise_rad_s, ss.latency_s
            P[i, K.MERGE_OK] = float(lp.merge_plant_steps and not noisy)
            P[i, K.AIRFROM] = float(sc.trajectory.get("takeoff_s", 0.0)) + 1.0 if sc.trajectory else 1.0
        S[:, K.KEND] = n_steps
        self.F, self.S, self.P, self.PL, self.GT = F, S, P, PL, GT
        # VO samples waiting: taken within the latency, plus those delivered since the last event (a segment)
        seg_s = max(pos_every, rec_every) * dt
        self.VOQ = np.zeros((n, int(math.ceil((lat_max + seg_s) * rate_max)) + 4, 7))
        sens_lat = max(float(s.sensor.latency_s) for s in scs)
        self.SH = np.zeros((n, int(math.ceil(sens_lat / dt)) + 4, 14))
        block = 512
        self.margin = max(pos_every, rec_every) + 2
        self.vo_noise = _Blocks([np.random.default_rng([s.seed, 3]) if v is not None else None
                                 for s, v in zip(scs, vos_settings)], 6, block)
        self.sensor_noise = _Blocks([np.random.default_rng([s.seed, 2]) if s.sensor != SensorSpec() else None
                                     for s in scs], 12, block)
        self.n_rec = n_steps // rec_every + 1
        self.REC = np.zeros((self.n_rec, n, K.NR))
        att_dt = dt * att_every
        self.CF = np.array([dt, att_dt, att_dt / (att_dt + 1.0 / (2 * math.pi * self.cutoff)), options.divergence_m,
                            math.cos(math.radians(options.crash_tilt_deg))])
        self.CI = np.array([pos_every, att_every, rec_every, n_steps, self.n_rec, int(options.stop_on_divergence),
                            int(options.stop_on_crash)], dtype=np.int64)
        self.ref_p = np.zeros((n, 3))

    def advance(self, k0: int, k1: int) -> int:
        """``kernel.segment`` from grid step ``k0`` to ``k1`` (blocks of random numbers refilled first);
        returns the number of vehicles still live."""
        K = self.K
        self.vo_noise.refill(self.S[:, K.VOI], self.margin + k1 - k0)
        self.sensor_noise.refill(self.S[:, K.SNI], self.margin + k1 - k0)
        return K.segment(self.F, self.S, self.P, self.PL, self.GT, self.VOQ, self.vo_noise.buf, self.SH, self.sensor_noise.buf,
                  self.REC, self.ref_p, self.CF, self.CI, k0, k1)


def kernel_module():
    """``sitl_mock.world.kernel`` (imports numba: an ImportError naming the pip command without it)."""
    from sitl_mock.world import kernel  # noqa: PLC0415

    return kernel


def warm_up() -> float:
    """Compile (or load from numba's cache) the kernel on a tiny world and the batch's compiled controller; returns the seconds it took."""
    t0 = time.perf_counter()
    K = kernel_module()
    from sitl_mock.world.offline import SimOptions  # noqa: PLC0415
    from sitl_mock.world.loop_settings import LoopSettings  # noqa: PLC0415
    from sitl_mock.world.scenario import load_scenario  # noqa: PLC0415

    sc = load_scenario("hover_payload")
    w = World(K, [sc], [LoopSettings.from_scenario(sc)], [None], sc.dt_s, 4, 2, 1, 2, SimOptions())
    w.F[:, K.QD] = 1.0
    w.advance(-1, 0)
    w.advance(0, 2)
    from sitl_mock.world import law_kernel  # noqa: PLC0415 (the batch's compiled controller: batch.run_batch)

    law_kernel.warm_up()
    return time.perf_counter() - t0
