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

from dataclasses import dataclass

from companion.validate import FILE, Flag, Num, Reader, default_of, setting
from sitl_mock.world.scenario import Scenario
from sitl_mock.world.sensors import VoSettings

_GAIN_KEYS = ("att_p", "rate_p", "rate_i", "rate_d")
_GAIN = Num(0.1, 10.0)
_RATE = Num(1.0, 10000.0, unit="Hz")


@dataclass(frozen=True)
class LoopSettings:
    """A scenario's ``controller:`` section (module docstring). ``None``: not given."""

    position_rate_hz: float | None = setting(_RATE, None)
    attitude_rate_hz: float | None = setting(_RATE, None)
    record_rate_hz: float | None = setting(Num(0.1, 10000.0, unit="Hz"), None)
    hover_thrust_init: float | None = setting(Num(0.0, 1e4), None)
    vo: VoSettings | None = None
    px4_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)  # att_p, rate_p, rate_i, rate_d
    px4_rate_int_limit: float | None = setting(Num(0.0, 1.0), None)
    merge_plant_steps: bool = setting(Flag(), False)

    @classmethod
    def from_scenario(cls, sc: Scenario) -> "LoopSettings":
        """Read through ``companion.validate``: errors name the scenario file and ``controller.<key>``."""
        r = Reader(sc.controller or {}, sc.source, "controller", FILE)
        vo = r.sub("vo").read(VoSettings) if r.has("vo") else None
        gains = default_of(cls, "px4_gains")
        if r.has("px4_gains"):
            g = r.sub("px4_gains")
            gains = tuple(g.get(k, _GAIN, d) for k, d in zip(_GAIN_KEYS, gains))
        r.raw("vo", None), r.raw("px4_gains", None)
        return r.read(cls, vo=vo, px4_gains=gains)
