"""A scenario's ``controller:`` section: how the companion side runs in ``companion sim``.

Optional; :class:`LoopSettings`, validated here. It sets up the companion side the way the
vehicle runs it::

    controller:
      position_rate_hz: 100      # the daemon's rate (default: SimOptions.position_rate_hz)
      attitude_rate_hz: 250      # PX4's attitude/rate loops (default: SimOptions.attitude_rate_hz)
      record_rate_hz: 50         # trace sampling (default: SimOptions.record_rate_hz)
      hover_thrust_init: 0.5     # MPC_THR_HOVER in the output unit: Neural-FxSMC's eps_hat[z] starts at
                                 # minus it (as the daemon), the PX4 loop's hover estimator starts at it,
                                 # FxSMC / CSMC take it as their nominal hover thrust m0 g0
      vo: {rate_hz: 60, latency_s: 0.045, pos_noise_m: 0.002, vel_noise_m_s: 0.01, phase_s: 0.0}
      px4_gains: {att_p: 1.1, rate_p: 0.8, rate_i: 1.0, rate_d: 1.2}   # x PX4's defaults (inner loop)
      px4_rate_int_limit: 0.3    # MC_RR/PR/YR_INT_LIM: the rate integrators' limit as a fraction of the
                                 # torque limit (default: RateGains.int_limit_rad_s2 times the inertia)
      merge_plant_steps: true    # one RK4 step of 2 dt_s where nothing reads or changes the state at the
                                 # step between (no controller, VO sample or record): ~1/3 fewer steps

With ``vo`` the position controller reads only VO samples: the true position and velocity taken
every ``1 / rate_hz`` (from ``phase_s``), with Gaussian noise, delivered ``latency_s`` later; each
position step uses the newest sample delivered by then (the daemon's estimate holds the last
pose). The inner loop keeps reading the ``sensor`` model (PX4 flies its attitude on the IMU).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_mock.world.scenario import Scenario
from sitl_mock.world.sensors import VoSettings

_VO_KEYS = {"rate_hz", "latency_s", "pos_noise_m", "vel_noise_m_s", "phase_s"}
_GAIN_KEYS = ("att_p", "rate_p", "rate_i", "rate_d")
_LOOP_KEYS = {"position_rate_hz", "attitude_rate_hz", "record_rate_hz", "hover_thrust_init", "vo", "px4_gains",
              "px4_rate_int_limit", "merge_plant_steps"}


@dataclass(frozen=True)
class LoopSettings:
    """A scenario's ``controller:`` section (module docstring). ``None``: not given."""

    position_rate_hz: float | None = None
    attitude_rate_hz: float | None = None
    record_rate_hz: float | None = None
    hover_thrust_init: float | None = None
    vo: VoSettings | None = None
    px4_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # att_p, rate_p, rate_i, rate_d
    px4_rate_int_limit: float | None = None
    merge_plant_steps: bool = False

    @classmethod
    def from_scenario(cls, sc: Scenario) -> "LoopSettings":
        data, where = dict(sc.controller or {}), f"{sc.source}: controller"

        def num(d, key, lo, hi, default=None, path=where):
            v = d.get(key, default)
            if v is None:
                return None
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ValueError(f"{path}.{key} = {v!r}: allowed range [{lo}, {hi}]")
            return float(v)

        def mapping(key, known):
            d = data.get(key)
            if not isinstance(d, dict):
                raise ValueError(f"{where}.{key} = {d!r}: must be a mapping with keys {sorted(known)}")
            extra = sorted(set(d) - set(known))
            if extra:
                raise ValueError(f"{where}: unknown key '{key}.{extra[0]}' (known: {sorted(known)})")
            return d

        extra = sorted(set(data) - _LOOP_KEYS)
        if extra:
            raise ValueError(f"{where}: unknown key {extra[0]!r} (known: {sorted(_LOOP_KEYS)})")
        vo = None
        if data.get("vo") is not None:
            d = mapping("vo", _VO_KEYS)
            if d.get("rate_hz") is None:
                raise ValueError(f"{where}.vo.rate_hz = None: required, a rate in [1, 1000] Hz")
            vo = VoSettings(num(d, "rate_hz", 1.0, 1000.0, path=f"{where}.vo"),
                            num(d, "latency_s", 0.0, 1.0, 0.0, f"{where}.vo"),
                            num(d, "pos_noise_m", 0.0, 1.0, 0.0, f"{where}.vo"),
                            num(d, "vel_noise_m_s", 0.0, 10.0, 0.0, f"{where}.vo"),
                            num(d, "phase_s", 0.0, 1.0, 0.0, f"{where}.vo"))
        gains = (1.0, 1.0, 1.0, 1.0)
        if data.get("px4_gains") is not None:
            d = mapping("px4_gains", _GAIN_KEYS)
            gains = tuple(num(d, k, 0.1, 10.0, 1.0, f"{where}.px4_gains") for k in _GAIN_KEYS)
        merge = data.get("merge_plant_steps", False)
        if not isinstance(merge, bool):
            raise ValueError(f"{where}.merge_plant_steps = {merge!r}: must be true or false")
        return cls(num(data, "position_rate_hz", 1.0, 10000.0), num(data, "attitude_rate_hz", 1.0, 10000.0),
                   num(data, "record_rate_hz", 0.1, 10000.0), num(data, "hover_thrust_init", 0.0, 1e4),
                   vo, gains, num(data, "px4_rate_int_limit", 0.0, 1.0), merge)  # type: ignore[arg-type]
