"""What a ``companion sim`` run returns: the trace, the metrics, a text report and a plot.

Metrics (:class:`SimMetrics`) are computed over the evaluation window, from the end of the
take-off ramp (``trajectory.takeoff_s``) to the end: ``mse_m2`` = mean of |p - p_ref|^2 (the
paper's "MSE (m)" in Table I), per-axis MSE, RMSE, max error, thrust statistics (mean, std, min,
max in the output unit and newtons; ``thrust_cmd_peak`` before clamping), mean |roll_d|,
|pitch_d|, peak torque (after and before clamping), the chattering index (total variation of the
thrust and torque commands per second), the saturated fraction, and the real-time factor.
"""

from __future__ import annotations

import math
import pathlib
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class SimTrace:
    """Time series at ``record_rate_hz``. World ENU / body FLU; angles rad; thrust in the
    controller's output unit (``thrust_n``: newtons applied); (N, 3) arrays unless noted."""

    t_s: np.ndarray
    p_enu_m: np.ndarray
    p_ref_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    euler_rad: np.ndarray
    euler_d_rad: np.ndarray
    thrust: np.ndarray  # (N,)
    thrust_cmd: np.ndarray  # (N,) before clamping
    thrust_n: np.ndarray  # (N,) applied to the plant
    torque_nm: np.ndarray
    torque_cmd_nm: np.ndarray
    S: np.ndarray
    eps_hat: np.ndarray
    w_norm: np.ndarray
    hover_thrust: np.ndarray  # (N,) the controller's hover-thrust estimate (-eps_hat[z] for Neural-FxSMC)
    mass_kg: np.ndarray  # (N,) plant mass (payloads)
    saturated: np.ndarray  # (N,) bool


@dataclass(frozen=True)
class SimMetrics:
    eval_from_s: float
    mse_m2: float
    mse_axis_m2: tuple[float, float, float]
    rmse_m: float
    max_err_m: float
    final_err_m: float
    thrust_mean: float
    thrust_std: float
    thrust_min: float
    thrust_max: float
    thrust_cmd_peak: float
    thrust_unit: str
    roll_d_mean_abs_rad: float
    pitch_d_mean_abs_rad: float
    tilt_max_rad: float
    torque_peak_nm: float
    torque_cmd_peak_nm: float
    chatter_thrust_per_s: float
    chatter_torque_per_s: float
    saturated_fraction: float
    hover_thrust_final: float
    nonfinite_commands: int
    diverged: bool
    stopped: str = ""  # why it ended early: "", "diverged", "crash: tilt", "crash: ground", "crash: nan", "no take-off"


@dataclass(frozen=True)
class SimResult:
    scenario: str
    controller: str
    inner: str
    network: bool
    seed: int
    duration_s: float
    wall_s: float
    real_time_factor: float
    metrics: SimMetrics
    trace: SimTrace
    backend: str = "python"  # "numba": the compiled loop (sitl_mock.world.batch / kernel), "python": offline.run's own

    def summary(self) -> dict:
        """JSON-serialisable summary (no trace)."""
        return {"scenario": self.scenario, "controller": self.controller, "inner": self.inner,
                "network": self.network, "seed": self.seed, "duration_s": self.duration_s,
                "wall_s": round(self.wall_s, 3), "real_time_factor": round(self.real_time_factor, 2),
                "metrics": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.metrics).items()}}


def metrics(tr: SimTrace, eval_from: float, tv_thrust: float, tv_torque: float, sim_t: float, unit: str,
             nonfinite: int, diverged: bool, stopped: str = "") -> SimMetrics:
    m = tr.t_s >= eval_from - 1e-9
    if not m.any():
        m = np.ones_like(tr.t_s, dtype=bool)
    err = tr.p_enu_m[m] - tr.p_ref_enu_m[m]
    e2 = np.sum(err * err, axis=1)
    thr = tr.thrust[m]
    tilt = np.arccos(np.clip(np.cos(tr.euler_rad[m, 0]) * np.cos(tr.euler_rad[m, 1]), -1, 1))
    f = lambda x: float(x)  # noqa: E731
    return SimMetrics(
        eval_from_s=eval_from, mse_m2=f(e2.mean()), mse_axis_m2=tuple(f(v) for v in (err * err).mean(axis=0)),
        rmse_m=f(math.sqrt(e2.mean())), max_err_m=f(math.sqrt(e2.max())), final_err_m=f(math.sqrt(e2[-1])),
        thrust_mean=f(thr.mean()), thrust_std=f(thr.std()), thrust_min=f(thr.min()), thrust_max=f(thr.max()),
        thrust_cmd_peak=f(tr.thrust_cmd.max()), thrust_unit=unit,
        roll_d_mean_abs_rad=f(np.abs(tr.euler_d_rad[m, 0]).mean()),
        pitch_d_mean_abs_rad=f(np.abs(tr.euler_d_rad[m, 1]).mean()), tilt_max_rad=f(tilt.max()),
        torque_peak_nm=f(np.abs(tr.torque_nm).max()), torque_cmd_peak_nm=f(np.abs(tr.torque_cmd_nm).max()),
        chatter_thrust_per_s=tv_thrust / sim_t, chatter_torque_per_s=tv_torque / sim_t,
        saturated_fraction=f(tr.saturated.mean()), hover_thrust_final=f(tr.hover_thrust[-1]),
        nonfinite_commands=nonfinite, diverged=diverged, stopped=stopped,
    )


def report(result: SimResult) -> str:
    """Human-readable summary of a run."""
    m = result.metrics
    u = m.thrust_unit
    lines = [
        f"scenario {result.scenario}: controller {result.controller} (inner loop {result.inner}"
        f"{', W_hat held at 0' if not result.network else ''}), seed {result.seed}",
        f"  simulated {result.duration_s:.1f} s in {result.wall_s:.1f} s wall: real-time factor {result.real_time_factor:.1f}x",
        f"  tracking from t = {m.eval_from_s:g} s: MSE {m.mse_m2:.5f} m^2 (x {m.mse_axis_m2[0]:.5f}, y {m.mse_axis_m2[1]:.5f},"
        f" z {m.mse_axis_m2[2]:.5f}), RMSE {m.rmse_m:.4f} m, max {m.max_err_m:.4f} m, final {m.final_err_m:.4f} m",
        f"  thrust [{u}]: mean {m.thrust_mean:.3f}, std {m.thrust_std:.3f}, min {m.thrust_min:.3f}, max {m.thrust_max:.3f},"
        f" peak command before clamping {m.thrust_cmd_peak:.3f}; hover estimate at end {m.hover_thrust_final:.3f}",
        f"  attitude: mean |roll_d| {math.degrees(m.roll_d_mean_abs_rad):.2f} deg, mean |pitch_d|"
        f" {math.degrees(m.pitch_d_mean_abs_rad):.2f} deg, max tilt {math.degrees(m.tilt_max_rad):.1f} deg",
        f"  torque: peak {m.torque_peak_nm:.3f} N m (command before clamping {m.torque_cmd_peak_nm:.3f});"
        f" chattering (total variation per s): thrust {m.chatter_thrust_per_s:.3f} {u}/s, torque {m.chatter_torque_per_s:.3f} N m/s",
        f"  saturated {100 * m.saturated_fraction:.1f}% of the time; non-finite commands {m.nonfinite_commands}"
        f"{'; DIVERGED' if m.diverged else ''}{'; stopped: ' + m.stopped if m.stopped and not m.diverged else ''}",
    ]
    return "\n".join(lines)


def plot(result: SimResult, outdir: pathlib.Path) -> list[pathlib.Path]:
    """Position vs reference, S, eps_hat, |W_hat|, thrust and torques: one PNG."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415

    tr = result.trace
    fig, ax = plt.subplots(6, 1, figsize=(9, 15), sharex=True)
    for i, c in enumerate("xyz"):
        ax[0].plot(tr.t_s, tr.p_enu_m[:, i], label=c)
        ax[0].plot(tr.t_s, tr.p_ref_enu_m[:, i], "--", color=f"C{i}", lw=0.8)
        ax[1].plot(tr.t_s, tr.S[:, i], label=f"S_{c}")
        ax[2].plot(tr.t_s, tr.eps_hat[:, i], label=f"eps_hat_{c}")
        ax[3].plot(tr.t_s, tr.w_norm[:, i], label=f"|W_hat|_{c}")
        ax[5].plot(tr.t_s, tr.torque_nm[:, i], label=f"tau_{c}", lw=0.7)
    ax[4].plot(tr.t_s, tr.thrust, label=f"thrust [{result.metrics.thrust_unit}]")
    ax[4].plot(tr.t_s, tr.hover_thrust, "--", label="hover estimate")
    for a, yl in zip(ax, ["position [m] (dashed: ref)", "S", "eps_hat", "|W_hat| columns", "thrust", "torque [N m]"]):
        a.set_ylabel(yl)
        a.legend(loc="upper right", fontsize=7)
        a.grid(alpha=0.3)
    ax[-1].set_xlabel("t [s]")
    fig.suptitle(f"{result.scenario}: {result.controller} (inner {result.inner}{', no network' if not result.network else ''})")
    fig.tight_layout()
    outdir.mkdir(parents=True, exist_ok=True)
    path = outdir / f"sim_{result.scenario}_{result.controller}{'' if result.network else '_nonet'}.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return [path]
