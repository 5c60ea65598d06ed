"""An offline flight of a controller config the way the vehicle flies it (shared by tests/sim).

Every part is the product's own code, reduced to its timing:

- the plant (``sitl_mock.world.plant`` via a ``sitl_mock.world.scenario`` dict: airframe, payload attached in
  flight, wind and gusts) at 1 kHz;
- PX4's attitude P + rate PID (``sitl_mock.world.inner_loop.InnerLoop.px4``, tuned to the bare
  airframe's inertia) at 250 Hz on the undelayed attitude, as mc_att_control / mc_rate_control
  run on the IMU (sitl_mock's inner_hz);
- the position cascade (``PositionCascade``; normalized thrust mapped by the plant's thrust curve)
  at 100 Hz, the daemon's rate, fed the VO position and velocity (camera noise of
  configs/mock/vision.yaml) ``latency_s`` old, its command applied ``command_delay_s`` later
  (the transport to PX4); eps_hat[z] starts at minus the hover thrust, as the daemon starts it
  from MPC_THR_HOVER.

``companion sim`` cannot show this: its sensor latency also delays the attitude the inner loop
reads, which PX4 never sees.
"""

from __future__ import annotations

import math
import pathlib
from collections import deque
from dataclasses import dataclass, replace

import numpy as np

from companion.config import load_controller_config
from companion.control.cascade import PositionCascade, Reference
from sitl_mock.world.inner_loop import InnerLoop
from sitl_mock.world.scenario import Scenario

ROOT = pathlib.Path(__file__).resolve().parents[2]
VEHICLE = ROOT / "configs" / "vehicle.yaml"

PLANT_HZ, INNER_HZ, POSITION_HZ = 1000, 250, 100
POS_NOISE_M, VEL_NOISE_M_S = 0.002, 0.01  # configs/mock/vision.yaml camera

#: sitl_mock's default airframe (sitl_mock/vehicle.py DEFAULT_SCENARIO): the Sec IV vehicle, 2.3 kg,
#: 56.35 N, linear thrust (hover 0.40), J = (0.01676, 0.01676, 0.02314), no motor lag
DEFAULT_AIRFRAME = {"model": "rigid", "rotor_inertia_kg_m2": 1.2e-5}
#: another airframe, the field report's kind: lighter (1.4 kg), a THR_MDL_FAC 0.6 thrust curve
#: hovering at 0.63, 50 ms motors, a smaller and different inertia, less torque
LIGHT_AIRFRAME = {"model": "rigid", "rotor_inertia_kg_m2": 1.0e-5, "mass_kg": 1.4, "max_thrust_n": 28.0,
                  "thrust_model_factor": 0.6, "motor_tau_s": 0.05, "inertia_kg_m2": [0.011, 0.012, 0.019],
                  "max_torque_nm": 0.8, "arm_length_m": 0.2, "drag_xyz_n_s_m": [0.1, 0.1, 0.1]}


@dataclass(frozen=True)
class Leg:
    """From ``t_s`` on: hold ``p_enu_m`` (kind "hold") or fly a circle (kind "circle") of
    ``radius_m`` and ``period_s`` about ``p_enu_m`` starting at its +x point; heading ``yaw_enu_rad``."""

    t_s: float
    kind: str
    p_enu_m: tuple[float, float, float]
    radius_m: float = 0.0
    period_s: float = 10.0
    yaw_enu_rad: float = 0.0


@dataclass(frozen=True)
class Flight:
    """100 Hz traces: ``t_s``, true ``p_enu_m``, ``ref_enu_m``, true ``euler_rad`` (roll, pitch,
    yaw), the controller's ``m_hat`` and ``hover`` (-eps_hat[z]); ``legs`` flown; ``hover_true``
    the bare airframe's hover thrust (normalized)."""

    t_s: np.ndarray
    p_enu_m: np.ndarray
    ref_enu_m: np.ndarray
    euler_rad: np.ndarray
    m_hat: np.ndarray
    hover: np.ndarray
    legs: tuple[Leg, ...]
    hover_true: float

    def window(self, t0: float, t1: float) -> np.ndarray:
        return (self.t_s >= t0) & (self.t_s < t1)

    def rmse(self, t0: float, t1: float) -> float:
        e = self.p_enu_m[self.window(t0, t1)] - self.ref_enu_m[self.window(t0, t1)]
        return float(math.sqrt(np.mean(np.sum(e * e, axis=1))))

    def tilt_amplitude_deg(self, t0: float, t1: float) -> float:
        """Half the peak-to-peak of roll and pitch (the larger) in [t0, t1): an oscillation's amplitude."""
        eu = self.euler_rad[self.window(t0, t1)]
        return float(np.degrees(np.ptp(eu[:, :2], axis=0).max() / 2))

    def holds(self, last_s: float = 2.0) -> list[tuple[float, float]]:
        """(start, end) of the last ``last_s`` of each hold leg."""
        out = []
        for i, leg in enumerate(self.legs):
            end = self.legs[i + 1].t_s if i + 1 < len(self.legs) else float(self.t_s[-1]) + 0.01
            if leg.kind == "hold":
                out.append((end - last_s, end))
        return out

    def step(self, leg_index: int, axis: int) -> tuple[float, float]:
        """(overshoot %, settling time s to 10 % of the step) of the jump into leg ``leg_index``."""
        leg, prev = self.legs[leg_index], self.legs[leg_index - 1]
        end = self.legs[leg_index + 1].t_s if leg_index + 1 < len(self.legs) else float(self.t_s[-1])
        w = self.window(leg.t_s, end)
        size = leg.p_enu_m[axis] - prev.p_enu_m[axis]
        x = (self.p_enu_m[w, axis] - prev.p_enu_m[axis]) / size
        t = self.t_s[w] - leg.t_s
        over = max(0.0, float(x.max()) - 1.0) * 100.0
        out = np.nonzero(np.abs(x - 1.0) > 0.1)[0]
        settle = float(t[out[-1] + 1]) if len(out) and out[-1] + 1 < len(t) else (0.0 if not len(out) else math.inf)
        return over, settle


def reference(legs: tuple[Leg, ...], t: float, p0, takeoff_s: float) -> Reference:
    leg = [g for g in legs if g.t_s <= t][-1]
    if t < takeoff_s:  # the daemon's take-off ramp: straight up at constant speed
        z1 = legs[0].p_enu_m[2]
        f = t / takeoff_s
        return Reference(np.array([p0[0], p0[1], p0[2] + f * (z1 - p0[2])]),
                         np.array([0.0, 0.0, (z1 - p0[2]) / takeoff_s]), np.zeros(3), legs[0].yaw_enu_rad)
    c = np.asarray(leg.p_enu_m, float)
    if leg.kind == "hold":
        return Reference.hold(c, leg.yaw_enu_rad)
    w = 2 * math.pi / leg.period_s
    th = w * (t - leg.t_s)
    r = leg.radius_m
    return Reference(c + r * np.array([math.cos(th), math.sin(th), 0.0]),
                     r * w * np.array([-math.sin(th), math.cos(th), 0.0]),
                     -r * w * w * np.array([math.cos(th), math.sin(th), 0.0]), leg.yaw_enu_rad)


def fly(config=VEHICLE, airframe: dict = DEFAULT_AIRFRAME, legs: tuple[Leg, ...] = (Leg(0.0, "hold", (0, 0, 1)),),
        duration_s: float = 14.0, latency_s: float = 0.015, command_delay_s: float = 0.005, takeoff_s: float = 3.0,
        payload: dict | None = None, wind: dict | None = None, seed: int = 0, hover_init: float | None = None) -> Flight:
    """Take off from rest (a ``takeoff_s`` ramp to the first leg's height), then fly ``legs``.
    ``payload``: a sitl_mock.world.scenario payload (``mass_fraction``, ``offset_flu_m``, ``attach_s``);
    ``wind``: a scenario wind (``mean_enu_m_s``, ``drag_n_s_m``, ``gusts``); ``hover_init``:
    eps_hat[z] starts at minus this (default: the bare airframe's hover thrust, MPC_THR_HOVER)."""
    cfg = config if not isinstance(config, (str, pathlib.Path)) else load_controller_config(config)
    spec = {"name": "flight", "duration_s": duration_s, "seed": seed, "plant": dict(airframe)}
    if payload:
        spec["payloads"] = [{"name": "payload", **payload}]
    if wind:
        spec["disturbances"] = {"wind": wind}
    plant = Scenario.from_dict(spec).make_plant()
    pp = plant.params
    hover_norm = pp.thrust_norm_from_n(pp.hover_thrust_n)
    cascade = PositionCascade(cfg)
    snap = cascade.snapshot()
    h0 = hover_norm if hover_init is None else hover_init
    cascade.restore(replace(snap, eps_hat=np.array([0.0, 0.0, -h0])))  # daemon: -MPC_THR_HOVER
    inner = InnerLoop.px4(pp.inertia_kg_m2, pp.max_torque_nm)
    rng = np.random.default_rng(seed)
    dt = 1.0 / PLANT_HZ
    inner_every, pos_every = PLANT_HZ // INNER_HZ, PLANT_HZ // POSITION_HZ
    lat_steps, cmd_steps = int(round(latency_s * PLANT_HZ)), int(round(command_delay_s * PLANT_HZ))
    observed: deque = deque(maxlen=lat_steps + 1)
    commands: deque = deque()
    p0 = plant.state.p_enu_m.copy()
    q_d, thrust_n = np.array([1.0, 0.0, 0.0, 0.0]), 0.0
    torque = np.zeros(3)
    out = {k: [] for k in ("t", "p", "r", "eu", "m", "h")}
    for k in range(int(round(duration_s * PLANT_HZ))):
        t = k * dt
        st = plant.state
        observed.append((st.p_enu_m + POS_NOISE_M * rng.standard_normal(3),
                         st.v_enu_m_s + VEL_NOISE_M_S * rng.standard_normal(3)))
        if k % pos_every == 0:
            ref = reference(legs, t, p0, takeoff_s)
            p_obs, v_obs = observed[0]
            tgt = cascade.step(p_obs, v_obs, ref, 1.0 / POSITION_HZ, adapt=True)
            commands.append((k + cmd_steps, tgt.q_enu_flu_d, pp.thrust_n_from_norm(tgt.thrust)))
            for key, v in (("t", t), ("p", st.p_enu_m), ("r", ref.p_enu_m), ("eu", st.euler_rad),
                           ("m", tgt.position.m_hat), ("h", tgt.hover_thrust)):
                out[key].append(v)
        while commands and commands[0][0] <= k:
            _, q_d, thrust_n = commands.popleft()
        if k % inner_every == 0:
            torque = inner.step(st.q_enu_flu, st.omega_flu_rad_s, q_d, inner_every * dt, landed=plant.on_ground).torque_flu_nm
        plant.step(thrust_n, torque)
    a = {k: np.array(v) for k, v in out.items()}
    return Flight(a["t"], a["p"], a["r"], a["eu"], a["m"], a["h"], tuple(legs), hover_norm)


#: the jump flight of the issue: hold, 0.5 m in x, in y, in z, back; then the circle r 0.9 m, 10 s
JUMPS = (Leg(0.0, "hold", (0.0, 0.0, 1.0)), Leg(6.0, "hold", (0.5, 0.0, 1.0)), Leg(12.0, "hold", (0.5, 0.5, 1.0)),
         Leg(18.0, "hold", (0.5, 0.5, 1.5)), Leg(24.0, "hold", (0.9, 0.0, 1.0)), Leg(30.0, "circle", (0.0, 0.0, 1.0), 0.9, 10.0))
#: the same after a longer first hold, in which a payload is attached (at 4 s): the holds after it
#: are judged once the hover estimate has followed the new weight
JUMPS_LONG = tuple(replace(g, t_s=g.t_s + 4.0) if i else g for i, g in enumerate(JUMPS))


# ----------------------------------------------------------------------------- the measurements
PAYLOAD_25 = {"mass_fraction": 0.25, "offset_flu_m": [0.05, 0.05, -0.08], "attach_s": 4.0}  # 7 cm off-centre, 8 cm below
WIND_GUSTS = {"mean_enu_m_s": [4.3, 0.0, 0.0], "drag_n_s_m": 0.35,  # 1.5 N steady, +0.5 N 1-cos gusts
              "gusts": {"amplitude_m_s": 1.5, "duration_s": 1.5, "mean_interval_s": 4.0}}
CASES = {
    **{f"{a}, VO {int(vo * 1e3)} ms": dict(airframe=af, latency_s=vo)
       for a, af in (("A", DEFAULT_AIRFRAME), ("B", LIGHT_AIRFRAME)) for vo in (0.01, 0.045, 0.08)},
    **{f"{a}, 25 % payload at 4 s, VO 30 ms": dict(airframe=af, latency_s=0.03, payload=PAYLOAD_25, legs=JUMPS_LONG)
       for a, af in (("A", DEFAULT_AIRFRAME), ("B", LIGHT_AIRFRAME))},
    **{f"{a}, payload + 1.5 N wind + gusts, VO 30 ms": dict(airframe=af, latency_s=0.03, payload=PAYLOAD_25,
                                                             wind=WIND_GUSTS, legs=JUMPS_LONG)
       for a, af in (("A", DEFAULT_AIRFRAME), ("B", LIGHT_AIRFRAME))},
}


def measure(config=VEHICLE, airframe=DEFAULT_AIRFRAME, latency_s=0.015, payload=None, wind=None, legs=JUMPS) -> dict:
    """One flight of ``legs`` (+ 12 s after the circle starts): jump overshoot / settling (x, y, z),
    hold RMSE and roll/pitch amplitude of each hold's last 2 s, circle RMSE after its first 2 s."""
    circle = [g for g in legs if g.kind == "circle"][0]
    duration = circle.t_s + 12.0
    f = fly(config, airframe, legs, duration, latency_s=latency_s, payload=payload, wind=wind)
    holds = f.holds()
    return {"steps": [f.step(i, ax) for i, ax in ((1, 0), (2, 1), (3, 2))],
            "hold_rmse_m": [f.rmse(a, b) for a, b in holds], "tilt_amp_deg": [f.tilt_amplitude_deg(a, b) for a, b in holds],
            "circle_rmse_m": f.rmse(circle.t_s + 2.0, duration)}


if __name__ == "__main__":  # python -m tests.sim.flight [CONFIG]: the table of README "Robust gains"
    import sys

    cfg = sys.argv[1] if len(sys.argv) > 1 else VEHICLE
    print(f"{cfg}: jump overshoot / settled to 5 cm (x, y, z); hold RMSE and roll/pitch amplitude (last 2 s of each hold); circle RMSE")
    for name, kw in CASES.items():
        r = measure(cfg, **kw)
        steps = " / ".join(f"{o:.0f} % {s:.2f} s" for o, s in r["steps"])
        print(f"{name:<42} {steps:<34} hold {min(r['hold_rmse_m']) * 1e3:.1f}-{max(r['hold_rmse_m']) * 1e3:.1f} mm, "
              f"tilt <= {max(r['tilt_amp_deg']):.2f} deg, circle {r['circle_rmse_m'] * 1e3:.0f} mm", flush=True)
