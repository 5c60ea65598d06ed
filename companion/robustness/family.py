"""The airframe family of `companion bench robustness`: one seeded case -> a scenario.

A case is a pure function of ``(seed, index)``: its parameters come from
``numpy.random.default_rng([seed, index])`` in a fixed order, so any case can be re-drawn alone.
:func:`case_scenario` turns the parameters into a scenario mapping (``sitl_mock.world.scenario`` keys
plus the ``controller:`` loop settings of ``sitl_mock.world.offline``) that ``companion sim`` flies.

Ranges (uniform unless stated; docs/simulation.md "Robustness sweep"):

- ``mass_kg`` 0.8-3; ``hover_thrust`` 0.3-0.75, the bare airframe's normalised hover thrust,
  which sets the maximum thrust with the thrust curve: ``T_max = m g / ((1 - f) u_h + f u_h^2)``;
  ``thrust_model_factor`` f 0-1 (PX4's THR_MDL_FAC: linear to quadratic);
- ``motor_tau_s`` 0.02-0.08 (first-order motor lag);
- ``inertia_scale`` 0.5-2 (log-uniform) of the mass-scaled nominal ``J_F450 (m / 2.3)^(5/3)``
  (a geometrically scaled F450: m ~ L^3, J ~ m L^2); arm ``L = 0.225 (m / 2.3)^(1/3)`` m; torque
  limit (PX4's normalised +-1) ``0.25 T_max L / sqrt 2``: a quarter of the maximum thrust as
  differential thrust across the X arms (about half of what the mixer has at hover);
- PX4 gains: attitude P, rate P, rate I, rate D each x0.7-1.3 of PX4's defaults (in angular
  acceleration, on the bare airframe's inertia: the rate loop is tuned to the airframe); the
  rate integrators limited to 0.3 of the torque limit (MC_*R_INT_LIM's default);
- VO: latency 0.01-0.08 s, rate 30-200 Hz (log-uniform), first sample within one period,
  noise 2 mm / 0.01 m/s (configs/mock/vision.yaml's camera); the position controller runs at
  100 Hz on the newest sample, PX4's attitude loops at 250 Hz;
- payload 0-35 % of the mass, attached at 4-6 s (in the first hold, which the hold RMSE leaves
  out: an off-centre load arriving at once makes every vehicle lurch while PX4's rate integrators
  catch up, up to ~1 m on the light airframes, whoever flies the position loop), hung ``0.04-0.12`` m
  below the centre of mass and up to 8 cm off it horizontally (any direction). The fraction's
  upper bound is lowered where the loaded hover thrust would exceed ``LOADED_HOVER_MAX`` (0.8,
  thrust_max of configs/vehicle.yaml is 0.9): a heavier load cannot be flown by anyone;
- wind: a steady force 0-2 N from any horizontal direction from 3 s on (``drag 0.35 N s/m``,
  so a speed of F / 0.35), gusts along it of 25-50 % of the speed, 1-2.5 s long, every 3-8 s
  on average.

Mission (:data:`MISSION`): a 3 s take-off ramp to (0, 0, 1) m, holds of 5 s at (0, 0, 1) and
after the jumps of 0.5 m in x and in y, a 12 s hold after the third jump (0.5 m up; the
oscillation check's 10 s window is its end), then a circle (r 0.9 m, period 10 s, one lap) from
that point; 40 s in all.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

G_M_S2 = 9.8  # the plant's default gravity (sitl_mock.world.airframe.PlantParams)
J_F450_KG_M2 = (0.01676, 0.01676, 0.02314)
LOADED_HOVER_MAX = 0.8
WIND_DRAG_N_S_M = 0.35
TAKEOFF_S = 3.0
HOLD_S = 5.0
LONG_HOLD_S = 12.0  # the hold after the third jump: the oscillation check's window is its last 10 s
CIRCLE_R_M, CIRCLE_PERIOD_S = 0.9, 10.0
POINTS_ENU_M = ((0.0, 0.0, 1.0), (0.5, 0.0, 1.0), (0.5, 0.5, 1.0), (0.5, 0.5, 1.5))
DT_S = 0.002  # plant step: 1 ms and 2 ms agree (docs/simulation.md)
POSITION_RATE_HZ, ATTITUDE_RATE_HZ, RECORD_RATE_HZ = 100.0, 250.0, 50.0
MPC_THR_HOVER = 0.5  # PX4's default: what every controller starts from


@dataclass(frozen=True)
class Window:
    """A phase of the mission: ``kind`` "hold", "circle", or "payload-hold" (the first hold,
    where the payload arrives: not in the hold RMSE), [t0_s, t1_s)."""

    kind: str
    t0_s: float
    t1_s: float


def _mission():
    t, windows, segments = TAKEOFF_S, [], []
    for i, p in enumerate(POINTS_ENU_M):
        d = LONG_HOLD_S if i == len(POINTS_ENU_M) - 1 else HOLD_S
        segments.append({"type": "setpoint", "p_enu_m": list(p), "duration_s": d})
        windows.append(Window("payload-hold" if i == 0 else "hold", t, t + d))
        t += d
    last = POINTS_ENU_M[-1]
    centre = [last[0] - CIRCLE_R_M, last[1], last[2]]  # the circle starts at centre + (r, 0, 0) = last point
    segments.append({"type": "circle", "center_enu_m": centre, "radius_m": CIRCLE_R_M, "period_s": CIRCLE_PERIOD_S,
                     "duration_s": CIRCLE_PERIOD_S})
    windows.append(Window("circle", t, t + CIRCLE_PERIOD_S))
    t += CIRCLE_PERIOD_S
    return {"type": "sequence", "takeoff_s": TAKEOFF_S, "segments": segments}, tuple(windows), t


MISSION, WINDOWS, DURATION_S = _mission()


@dataclass(frozen=True)
class CaseParams:
    """One airframe + conditions (module docstring for units and ranges)."""

    mass_kg: float
    hover_thrust: float
    thrust_model_factor: float
    motor_tau_s: float
    inertia_scale: float
    att_p: float
    rate_p: float
    rate_i: float
    rate_d: float
    vo_latency_s: float
    vo_rate_hz: float
    vo_phase_s: float
    payload_fraction: float
    payload_offset_flu_m: tuple[float, float, float]
    payload_attach_s: float
    wind_force_n: float
    wind_dir_rad: float
    gust_fraction: float
    gust_duration_s: float
    gust_interval_s: float

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}


def thrust_fraction(u: float, f: float) -> float:
    """PX4's THR_MDL_FAC curve: thrust / T_max at normalised command ``u``."""
    return (1.0 - f) * u + f * u * u


def sample_case(seed: int, index: int) -> CaseParams:
    """Case ``index`` of the family drawn from ``seed`` (a pure function of both)."""
    if seed < 0 or index < 0:
        raise ValueError(f"seed = {seed}, case = {index}: both must be integers >= 0")
    rng = np.random.default_rng([seed, index])
    u = lambda lo, hi: float(rng.uniform(lo, hi))  # noqa: E731
    logu = lambda lo, hi: float(math.exp(rng.uniform(math.log(lo), math.log(hi))))  # noqa: E731
    mass, hover, fac = u(0.8, 3.0), u(0.3, 0.75), u(0.0, 1.0)
    tau, jscale = u(0.02, 0.08), logu(0.5, 2.0)
    att_p, rate_p, rate_i, rate_d = u(0.7, 1.3), u(0.7, 1.3), u(0.7, 1.3), u(0.7, 1.3)
    lat, vo_rate = u(0.01, 0.08), logu(30.0, 200.0)
    phase = u(0.0, 1.0 / vo_rate)
    frac_draw = u(0.0, 1.0)
    r_off, a_off, z_off = u(0.0, 0.08), u(0.0, 2 * math.pi), u(-0.12, -0.04)
    attach = u(4.0, 6.0)
    wind, wdir = u(0.0, 2.0), u(0.0, 2 * math.pi)
    gfrac, gdur, gint = u(0.25, 0.5), u(1.0, 2.5), u(3.0, 8.0)
    # payload: 0-35 % of the mass, at most what keeps the loaded hover thrust <= LOADED_HOVER_MAX
    frac_max = min(0.35, thrust_fraction(LOADED_HOVER_MAX, fac) / thrust_fraction(hover, fac) - 1.0)
    return CaseParams(mass, hover, fac, tau, jscale, att_p, rate_p, rate_i, rate_d, lat, vo_rate, phase,
                      max(0.0, frac_max) * frac_draw,
                      (r_off * math.cos(a_off), r_off * math.sin(a_off), z_off), attach, wind, wdir, gfrac, gdur, gint)


def plant_overrides(c: CaseParams) -> dict:
    """``PlantParams`` fields of the case's airframe."""
    s = c.mass_kg / 2.3
    t_max = c.mass_kg * G_M_S2 / thrust_fraction(c.hover_thrust, c.thrust_model_factor)
    arm = 0.225 * s ** (1.0 / 3.0)
    j = [v * s ** (5.0 / 3.0) * c.inertia_scale for v in J_F450_KG_M2]
    return {"model": "rigid", "mass_kg": c.mass_kg, "max_thrust_n": t_max, "thrust_model_factor": c.thrust_model_factor,
            "motor_tau_s": c.motor_tau_s, "inertia_kg_m2": j, "arm_length_m": arm,
            "max_torque_nm": 0.25 * t_max * arm * math.sqrt(0.5), "rotor_inertia_kg_m2": 1.2e-5}


def case_scenario(seed: int, index: int, params: CaseParams | None = None) -> dict:
    """The scenario mapping (``Scenario.from_dict``) of case ``index``: airframe, payload, wind,
    VO and PX4 settings, the mission; ``companion sim`` flies it when written as YAML."""
    c = params or sample_case(seed, index)
    sc: dict = {
        "name": f"robustness-s{seed}-c{index}",
        "description": f"companion bench robustness, seed {seed}, case {index} (companion/robustness/family.py)",
        "duration_s": DURATION_S,
        "dt_s": DT_S,
        "seed": int(seed) * 100003 + int(index),
        "plant": plant_overrides(c),
        "trajectory": MISSION,
        "controller": {
            "position_rate_hz": POSITION_RATE_HZ, "attitude_rate_hz": ATTITUDE_RATE_HZ,
            "record_rate_hz": RECORD_RATE_HZ, "hover_thrust_init": MPC_THR_HOVER,
            "vo": {"rate_hz": c.vo_rate_hz, "latency_s": c.vo_latency_s, "pos_noise_m": 0.002, "vel_noise_m_s": 0.01,
                   "phase_s": c.vo_phase_s},
            "px4_gains": {"att_p": c.att_p, "rate_p": c.rate_p, "rate_i": c.rate_i, "rate_d": c.rate_d},
            "px4_rate_int_limit": 0.3,
            "merge_plant_steps": True,
        },
    }
    if c.payload_fraction > 0:
        sc["payloads"] = [{"name": "payload", "mass_fraction": c.payload_fraction,
                           "offset_flu_m": list(c.payload_offset_flu_m), "attach_s": c.payload_attach_s}]
    if c.wind_force_n > 0:
        speed = c.wind_force_n / WIND_DRAG_N_S_M
        sc["disturbances"] = {"wind": {
            "mean_enu_m_s": [speed * math.cos(c.wind_dir_rad), speed * math.sin(c.wind_dir_rad), 0.0],
            "drag_n_s_m": WIND_DRAG_N_S_M, "start_s": TAKEOFF_S,
            "gusts": {"amplitude_m_s": c.gust_fraction * speed, "duration_s": c.gust_duration_s,
                      "mean_interval_s": c.gust_interval_s}}}
    return sc


def loaded_hover_thrust(c: CaseParams) -> float:
    """Normalised hover thrust with the payload attached (through the thrust curve)."""
    f = c.thrust_model_factor
    t = thrust_fraction(c.hover_thrust, f) * (1.0 + c.payload_fraction)
    return ((-(1 - f) + math.sqrt((1 - f) ** 2 + 4 * f * t)) / (2 * f)) if f > 1e-9 else t
