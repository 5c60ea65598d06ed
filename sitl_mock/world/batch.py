"""The offline loop on the compiled kernel for one or N vehicles: ``offline.run``'s fast path and ``run_batch``.

``offline.run``'s loop (its docstring), with everything between two controller steps compiled
(``sitl_mock.world.fast``, ``kernel``): at each event of the loop (a position step or a record)
the position controllers step in Python, then one kernel call advances every vehicle to the
next event. Controllers: ``neural-fxsmc`` batched over N vehicles (``PositionCascade.batch``:
``run_batch``), or each vehicle's own controller (``offline.run``: any controller). The inner loop
is the PX4-like one; the plant rigid with payload schedules and wind; the sensor model and VO as
``offline.run``. Each vehicle's result equals ``offline.run(..., backend="python")`` of its
scenario to rounding (tests/plant/test_batch_sim.py); a stopped vehicle (diverged, crashed) is
frozen while the rest fly on. All scenarios of one batch share the plant step, the duration and
the loop rates (``ValueError`` names the one that differs). ``SimResult.wall_s`` is the batch's
wall time over N (each vehicle's share); ``realtime_factor`` follows from it.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import replace

import numpy as np

from companion.config import load_controller_config
from companion.trajectory import from_spec
from sitl_mock.world.airframe import thrust_n_from_norm
from sitl_mock.world.controllers import CONTROLLERS, make_position_controller, zero_network
from sitl_mock.world.fast import World, check_compiled, kernel_module, warm_up
from sitl_mock.world.loop_settings import LoopSettings
from sitl_mock.world.offline import SimOptions, _divider
from sitl_mock.world.results import SimResult, SimTrace, metrics
from sitl_mock.world.scenario import Scenario, load_scenario
from sitl_mock.world.tuned import load_tuned_config

BATCHED = {"controller": ("neural-fxsmc",), "inner": ("px4",)}
BATCH_LAWS = ("numba", "numpy")  # SimOptions.batch_law: the batched controller's backend (module docstring)
_REC3 = ("pr", "eud", "S", "eps", "wn")
_REC1 = ("thr", "thrc", "thrn", "hov", "sat")


def _same(values, key: str, names):
    if any(v != values[0] for v in values):
        raise ValueError(f"run_batch: {key} differs between scenarios ({dict(zip(names, values))}): "
                         "one batch shares the plant step, the duration and the loop rates")
    return values[0]


def run_batch(scenarios, options: SimOptions = SimOptions(), config=None) -> list[SimResult]:
    """Fly every scenario of ``scenarios`` (``Scenario`` objects or paths) with ``options`` at once,
    Neural-FxSMC batched over them; one :class:`SimResult` per scenario, in order (module docstring).
    ``options.backend = "python"``: each through ``offline.run``'s Python path (the reference)."""
    scs = [s if isinstance(s, Scenario) else load_scenario(s) for s in scenarios]
    inner_kind = options.inner or ("px4" if options.controller == "px4" else "paper")
    if options.controller not in BATCHED["controller"] or inner_kind not in BATCHED["inner"]:
        raise NotImplementedError(f"run_batch: controller {options.controller!r} with inner {inner_kind!r} is not batched "
                                  f"(batched: controller {BATCHED['controller']}, inner {BATCHED['inner']}); use offline.run")
    if options.backend == "python":
        from sitl_mock.world import offline  # noqa: PLC0415

        return [offline.run(s, options, config) for s in scs]
    return run_compiled(scs, options, config, batched=True)


def run_compiled(scs, options: SimOptions, config=None, batched: bool = False, progress: bool = False) -> list[SimResult]:
    """The compiled loop (module docstring); ``batched``: one Neural-FxSMC batch for all vehicles;
    ``progress``: a line on stderr every ~2 s (as ``offline.run``)."""
    if not scs:
        return []
    if options.batch_law not in BATCH_LAWS:
        raise ValueError(f"batch_law = {options.batch_law!r}: allowed values {list(BATCH_LAWS)}")
    if options.controller not in CONTROLLERS:
        raise ValueError(f"controller = {options.controller!r}: allowed values {list(CONTROLLERS)}")
    if not options.stop_on_divergence and batched:
        raise NotImplementedError("run_batch: stop_on_divergence=False is not batched (a diverged vehicle is frozen)")
    inner_kind = options.inner or ("px4" if options.controller == "px4" else "paper")
    if options.seed is not None:
        scs = [replace(s, seed=options.seed) for s in scs]
    for sc in scs:
        check_compiled(sc, inner_kind)
    K = kernel_module()
    names = [s.name for s in scs]
    loops = [LoopSettings.from_scenario(s) for s in scs]
    cfg = config or (load_tuned_config() if options.config is None else load_controller_config(options.config))
    dt = _same([s.dt_s for s in scs], "dt_s", names)
    duration = options.duration_s if options.duration_s is not None else _same([s.duration_s for s in scs], "duration_s", names)
    rate = 1.0 / dt
    pos_every = _divider(rate, _same([lp.position_rate_hz or options.position_rate_hz for lp in loops], "position_rate_hz", names), "position_rate_hz")
    att_every = _divider(rate, _same([lp.attitude_rate_hz or options.attitude_rate_hz for lp in loops], "attitude_rate_hz", names), "attitude_rate_hz")
    rec_every = _divider(rate, _same([lp.record_rate_hz or options.record_rate_hz for lp in loops], "record_rate_hz", names), "record_rate_hz")
    n, n_steps = len(scs), int(round(duration * rate))
    w = World(K, scs, loops, [lp.vo for lp in loops], dt, n_steps, pos_every, att_every, rec_every, options)
    F, S = w.F, w.S
    p0 = F[:, K.X:K.X + 3].copy()
    trajs = {}
    for i, s in enumerate(scs):
        key = json.dumps([s.trajectory, p0[i].tolist()], sort_keys=True, default=str)
        if key not in trajs:
            trajs[key] = (from_spec(s.trajectory or {"type": "setpoint"}, tuple(p0[i].tolist()), source=s.source), [])
        trajs[key][1].append(i)
    cls = (_BatchedCompiled if options.batch_law == "numba" else _Batched) if batched else _Each
    ctl = cls(K, w, scs, loops, cfg, options, trajs, dt * pos_every)
    n_rec = w.n_rec
    if not K.segment.signatures:  # numba compiles / loads its cache at the first call: not in wall_s
        warm_up()
    t_wall = last_progress = time.perf_counter()
    w.advance(-1, 0)
    k = 0
    while True:
        t = k * dt
        do_pos, do_rec = k % pos_every == 0, k % rec_every == 0
        if do_pos or do_rec:
            ctl.reference(t)
        if do_pos:
            ctl.step()
        row = k // rec_every
        if do_rec and row < n_rec:
            ctl.record(row)
        if k == n_steps:
            w.advance(k, k)
            break
        k_next = min((k // pos_every + 1) * pos_every, (k // rec_every + 1) * rec_every, n_steps)
        if w.advance(k, k_next) == 0 or ctl.all_done():
            break
        k = k_next
        if progress and time.perf_counter() - last_progress > 2.0:
            last_progress = time.perf_counter()
            print(f"  sim {names[0]}{' ...' if n > 1 else ''} {options.controller}: t = {k * dt:.0f}/{duration:.0f} s",
                  file=sys.stderr)
    wall = (time.perf_counter() - t_wall) / n
    out = []
    R, rec, rec1, unit = w.REC, ctl.rec, ctl.rec1, ctl.unit
    for j, sc in enumerate(scs):
        m = int(S[j, K.NREC])
        tr = SimTrace(np.arange(m) * dt * rec_every, R[:m, j, K.R_P:K.R_P + 3].copy(), rec["pr"][:m, j],
                      R[:m, j, K.R_V:K.R_V + 3].copy(), R[:m, j, K.R_EU:K.R_EU + 3].copy(), rec["eud"][:m, j],
                      rec1["thr"][:m, j], rec1["thrc"][:m, j], rec1["thrn"][:m, j], R[:m, j, K.R_TQ:K.R_TQ + 3].copy(),
                      R[:m, j, K.R_TQ:K.R_TQ + 3].copy(), rec["S"][:m, j], rec["eps"][:m, j], rec["wn"][:m, j],
                      rec1["hov"][:m, j], R[:m, j, K.R_MASS].copy(), rec1["sat"][:m, j].astype(bool))
        sim_t = int(S[j, K.KEND]) * dt
        stopped = K.STOP_REASONS[int(S[j, K.STOP])]
        eval_from = float(sc.trajectory.get("takeoff_s", 0.0)) if sc.trajectory else 0.0
        mt = metrics(tr, eval_from, float(ctl.tv_thrust[j]), float(w.F[j, K.TVT]), max(sim_t, dt), unit,
                     int(S[j, K.NFIN]), stopped == "diverged", stopped)
        out.append(SimResult(sc.name, options.controller, inner_kind, options.network, sc.seed, sim_t, wall,
                             sim_t / wall if wall > 0 else math.inf, mt, tr, backend="numba"))
    return out


class _Controllers:
    """The position controllers of a compiled run and the Python part of its records."""

    def __init__(self, K, w, scs, loops, cfg, options, trajs, pos_dt):
        n = len(scs)
        self.K, self.w, self.options, self.trajs, self.pos_dt, self.n = K, w, options, trajs, pos_dt, n
        self.newton = cfg.output.thrust_unit == "newton"
        self.vo_rows = np.flatnonzero(w.P[:, K.VOHAS] != 0.0)
        self.rec = {k: np.zeros((w.n_rec, n, 3)) for k in _REC3}
        self.rec1 = {k: np.zeros((w.n_rec, n)) for k in _REC1}
        self.tv_thrust = np.zeros(n)
        self.unit = None

    def all_done(self) -> bool:
        return False  # the kernel's live count (World.advance) says when every vehicle is done


class _Batched(_Controllers):
    """Neural-FxSMC for all vehicles at once (``PositionCascade.batch``: numpy over the batch axis)."""

    def __init__(self, K, w, scs, loops, cfg, options, trajs, pos_dt):
        super().__init__(K, w, scs, loops, cfg, options, trajs, pos_dt)
        n = self.n
        hover0 = _same([lp.hover_thrust_init for lp in loops], "controller.hover_thrust_init", [s.name for s in scs])
        self.pos = make_position_controller("neural-fxsmc", cfg, options.tuned, hover0).batch(n)
        if not options.network:
            self.pos.subsystem._set_state(np.zeros_like(self.pos.subsystem.w_hat), self.pos.subsystem.eps_hat)
        self.max_t = w.P[:, K.MAXT].copy()
        self.thr_fac = np.array([s.plant.thrust_model_factor for s in scs])
        self.ref_p, self.ref_v, self.ref_a, self.ref_yaw = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros(n)
        self.prev_thrust = None

    def reference(self, t):
        for traj, rows in self.trajs.values():
            r = traj.reference(t)
            if len(rows) == self.n:  # one trajectory for all (the sweep's mission): broadcast, no gather
                rows = slice(None)
            self.ref_p[rows], self.ref_v[rows], self.ref_a[rows], self.ref_yaw[rows] = (
                r.p_enu_m, r.v_enu_m_s, r.a_enu_m_s2, r.yaw_enu_rad)

    def step(self):
        K, F, S, vo, n = self.K, self.w.F, self.w.S, self.vo_rows, self.n
        live = S[:, K.DONE] == 0
        if len(vo) == n:  # every vehicle reads VO (the family's sweep): views, no copy or gather
            p_obs, v_obs = F[:, K.VOP:K.VOP + 3], F[:, K.VOP + 3:K.VOP + 6]
        else:
            p_obs, v_obs = F[:, K.OBS:K.OBS + 3].copy(), F[:, K.OBS + 3:K.OBS + 6].copy()
            if len(vo):
                p_obs[vo], v_obs[vo] = F[vo, K.VOP:K.VOP + 3], F[vo, K.VOP + 3:K.VOP + 6]
        with np.errstate(all="ignore"):
            tg = self.pos.step(p_obs, v_obs, self.ref_p, self.ref_v, self.ref_a, self.ref_yaw, self.pos_dt)
        if not self.options.network:
            self.pos.subsystem._set_state(np.zeros_like(self.pos.subsystem.w_hat), self.pos.subsystem.eps_hat)
        thr, (q0, q1, q2, q3), self.unit = tg.thrust, tg.q_enu_flu_d, tg.thrust_unit
        self.tg = tg
        thrust_n = thr.copy() if self.newton else thrust_n_from_norm(thr, self.max_t, self.thr_fac, np.minimum, np.maximum)
        bad = ~np.isfinite(thrust_n)
        if bad.any():
            S[:, K.NFIN] += bad & live
            thrust_n[bad] = 0.0
        if self.prev_thrust is not None:
            dthr = np.abs(thr - self.prev_thrust)
            self.tv_thrust += dthr if live.all() else np.where(live, dthr, 0.0)
        self.prev_thrust = thr
        # a finite q (unit by construction) has a usable norm; the full check only when one is not
        if not np.isfinite(q0 + q1 + q2 + q3).all():
            qn = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            ok = np.isfinite(qn) & (qn >= 1e-12)
            if not ok[live].all():
                qd = np.stack((q0, q1, q2, q3), axis=-1)
                raise ValueError(f"quaternion {qd[live & ~ok][0].tolist()} has no usable norm")
        F[:, K.THR] = thrust_n
        QD = K.QD
        F[:, QD], F[:, QD + 1], F[:, QD + 2], F[:, QD + 3] = q0, q1, q2, q3
        self.w.ref_p[:] = self.ref_p

    def record(self, row):
        tg, rec, rec1 = self.tg, self.rec, self.rec1
        d = tg.position
        rec["pr"][row] = self.ref_p
        eud = rec["eud"][row]
        eud[:, 0], eud[:, 1], eud[:, 2] = tg.roll_d_rad, tg.pitch_d_rad, tg.yaw_d_rad
        rec["S"][row], rec["eps"][row], rec["wn"][row] = d.S, d.eps_hat, d.w_norm
        rec1["thr"][row], rec1["thrc"][row], rec1["thrn"][row] = tg.thrust, tg.thrust_cmd, self.w.F[:, self.K.THR]
        rec1["hov"][row], rec1["sat"][row] = tg.hover_thrust, tg.saturated


class _BatchedCompiled(_Batched):
    """:class:`_Batched` in one compiled call per position step (``law_kernel.step``, a copy of
    ``PositionCascadeBatch.step`` + :meth:`_Batched.step` checked against them): the state is
    taken from, and the constants read from, the numpy batch built by :class:`_Batched`."""

    def __init__(self, K, w, scs, loops, cfg, options, trajs, pos_dt):
        super().__init__(K, w, scs, loops, cfg, options, trajs, pos_dt)
        from sitl_mock.world import law_kernel as L  # noqa: PLC0415 (numba)

        pos, n = self.pos, self.n
        sub = pos.subsystem
        self.L, self.unit = L, pos.thrust_unit
        self.W, self.WN = sub._w_t.copy(), sub._w_norm_t.copy()  # W_hat (3, neurons, n), |W_hat| (3, n)
        self.E = np.ascontiguousarray(sub.eps_hat)  # (n, 3)
        self.AF, self.VP = np.zeros((n, 3)), np.zeros((n, 3))
        self.AX = np.ascontiguousarray(np.column_stack([np.ravel(c) for c in sub._c3] + [
            np.ravel(sub._w_gain3), np.ravel(sub._w_leak3), np.ravel(sub._eps_gain3)]))
        self.KA = np.zeros(3) if pos._ka is None else np.ascontiguousarray(np.ravel(pos._ka_t))
        C = self.C = np.zeros(L.NC)
        C[L.C_DT] = pos_dt
        if sub._accel:
            C[L.C_ACCEL], C[L.C_HLO], C[L.C_HHI] = 1.0, sub._hover_lo, sub._hover_hi
        C[L.C_TMIN], C[L.C_TMAX], C[L.C_TANT] = pos._tmin, pos._tmax, pos._tan_tilt
        C[L.C_FF], C[L.C_NET], C[L.C_NEWTON] = float(pos._ff), float(options.network), float(self.newton)
        if pos._ka is not None:
            C[L.C_KAON], C[L.C_KLPF] = 1.0, pos_dt / (pos_dt + pos.accel.tau_s)
        obs = np.full(n, K.OBS, dtype=np.int64)
        obs[self.vo_rows] = K.VOP
        self.obs_col, self.out = obs, np.zeros((n, L.NOUT))
        self.prev_thr, self.kappa, self.scratch = np.zeros(n), np.zeros((9, n)), np.zeros((10, n))
        # the records of OUT's columns: views of one (rows, n, NOUT) array, one copy per record row
        self.rec_out = ro = np.zeros((w.n_rec, n, L.NOUT))
        self.rec.update(eud=ro[:, :, L.O_ROLL:L.O_ROLL + 3], S=ro[:, :, L.O_S:L.O_S + 3], eps=ro[:, :, L.O_EPS:L.O_EPS + 3],
                        wn=ro[:, :, L.O_WN:L.O_WN + 3])
        self.rec1.update(thr=ro[:, :, L.O_THR], thrc=ro[:, :, L.O_THRC], hov=ro[:, :, L.O_HOV], sat=ro[:, :, L.O_SAT])
        if not L.step.signatures:  # compile / load numba's cache here, not inside the run's wall time
            L.warm_up()

    def step(self):
        K, L, F, S, C, kappa, sub = self.K, self.L, self.w.F, self.w.S, self.C, self.kappa, self.pos.subsystem
        L.inputs(F, S, self.obs_col, self.ref_p, self.ref_v, kappa)  # [e, e_dot, p_d] (9, n)
        with np.errstate(all="ignore"):  # companion/control's numpy for what needs neither W_hat nor eps_hat:
            phi = sub.rbf.features_t(kappa)  # eq (11), (neurons, n)
            s, _, swp, xi = sub.surface_terms(kappa)  # S (eq 15), |S|**chi (eq 6, 18), diag(Xi) (eq 19)
        bad = L.step(F, S, self.W, self.E, self.WN, self.AF, self.VP, self.AX, self.KA, C, self.obs_col, self.ref_a,
                     self.ref_yaw, self.max_t, self.thr_fac, self.out, self.tv_thrust, self.prev_thr, phi, s, swp, xi,
                     self.scratch)
        C[L.C_HAVE_PREV] = C[L.C_HAVE_V] = 1.0
        if bad >= 0:
            raise ValueError(f"quaternion {F[bad, K.QD:K.QD + 4].tolist()} has no usable norm")
        self.w.ref_p[:] = self.ref_p

    def record(self, row):
        self.rec_out[row] = self.out
        self.rec["pr"][row], self.rec1["thrn"][row] = self.ref_p, self.w.F[:, self.K.THR]


class _Each(_Controllers):
    """Each vehicle's own controller (``make_position_controller``), stepped on Python floats as
    ``offline.run`` steps it."""

    def __init__(self, K, w, scs, loops, cfg, options, trajs, pos_dt):
        super().__init__(K, w, scs, loops, cfg, options, trajs, pos_dt)
        self.ctls = [make_position_controller(options.controller, cfg, options.tuned, lp.hover_thrust_init) for lp in loops]
        self.subs = [getattr(c, "subsystem", None) for c in self.ctls]
        if not options.network and any(s is None for s in self.subs):
            raise ValueError(f"network=False (W_hat held at 0) needs a controller with a network, not {options.controller!r}")
        self.params = [s.plant for s in scs]
        self.refs, self.tgs, self.prev = [None] * self.n, [None] * self.n, [None] * self.n
        vo = set(self.vo_rows.tolist())
        self.obs_col = [K.VOP if i in vo else K.OBS for i in range(self.n)]  # what each controller reads
        self.px4 = options.controller == "px4"
        self.live = list(range(self.n))

    def reference(self, t):
        for traj, rows in self.trajs.values():
            r = traj.reference(t)
            for i in rows:
                self.refs[i] = r

    def step(self):
        K, F, S, refs, ctls, tgs, prev, tv = self.K, self.w.F, self.w.S, self.refs, self.ctls, self.tgs, self.prev, self.tv_thrust
        THR, QD, DONE, network = K.THR, K.QD, K.DONE, self.options.network
        for i in self.live:
            o = self.obs_col[i]
            p, v = F[i, o:o + 3].copy(), F[i, o + 3:o + 6].copy()
            if self.px4:
                tg = ctls[i].step(p, v, refs[i], self.pos_dt, landed=bool(S[i, K.ONG]))
            else:
                tg = ctls[i].step(p, v, refs[i], self.pos_dt)
            if not network:
                zero_network(self.subs[i])
            tgs[i], self.unit = tg, tg.thrust_unit
            thr = tg.thrust
            th_n = thr if self.newton else self.params[i].thrust_n_from_norm(thr)
            if not math.isfinite(th_n):
                S[i, K.NFIN] += 1
                th_n = 0.0
            if prev[i] is not None:
                tv[i] += abs(thr - prev[i])
            prev[i] = thr
            q = tg.q_enu_flu_d
            qw, qx, qy, qz = q.tolist()
            qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            if not math.isfinite(qn) or qn < 1e-12:
                raise ValueError(f"quaternion {[qw, qx, qy, qz]} has no usable norm")
            F[i, THR] = th_n
            F[i, QD:QD + 4] = q
            self.w.ref_p[i] = refs[i].p_enu_m

    def all_done(self) -> bool:
        S, DONE = self.w.S, self.K.DONE
        self.live = [i for i in self.live if not S[i, DONE]]
        return not self.live

    def record(self, row):
        rec, rec1, F, K = self.rec, self.rec1, self.w.F, self.K
        for i, tg in enumerate(self.tgs):
            if tg is None:
                continue
            d = tg.position
            rec["pr"][row, i], rec["eud"][row, i] = self.refs[i].p_enu_m, tg.euler_d_rad
            rec["S"][row, i], rec["eps"][row, i], rec["wn"][row, i] = d.S, d.eps_hat, d.w_norm
            rec1["thr"][row, i], rec1["thrc"][row, i], rec1["thrn"][row, i] = tg.thrust, tg.thrust_cmd, F[i, K.THR]
            rec1["hov"][row, i], rec1["sat"][row, i] = tg.hover_thrust, tg.saturated
