"""What the controllers see of the true state: the scenario's sensor model (noise, latency) and the
offline simulator's VO samples (``LoopSettings.vo``).

Frames and units as the plant's (world ENU, body FLU, SI units). Randomness from the
``numpy.random.Generator`` given (``Scenario.sensor_model``: ``default_rng([seed, 2])``).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.frames import quat_from_euler, quat_mul
from companion.validate import Num, setting
from sitl_mock.world.body import PlantState


@dataclass(frozen=True)
class SensorSpec:
    """Gaussian noise (standard deviations) and a pure delay on the state the controller sees."""

    pos_noise_m: float = 0.0
    vel_noise_m_s: float = 0.0
    att_noise_rad: float = 0.0
    rate_noise_rad_s: float = 0.0
    latency_s: float = 0.0



class SensorModel:
    """What the controller sees: the true state delayed by ``latency_s`` plus Gaussian noise.

    ``observe(state)`` must be called once per plant step (in time order); it returns the state
    of ``latency_s`` ago (the oldest one while the buffer fills) with noise added. Attitude noise
    is a small random rotation (body frame) of std ``att_noise_rad`` per axis.
    """

    def __init__(self, spec: SensorSpec, rng: np.random.Generator):
        self.spec, self.rng = spec, rng
        self._buf: deque[PlantState] = deque()
        self._quiet = spec == SensorSpec()

    def observe(self, state: PlantState) -> PlantState:
        s = self.spec
        if self._quiet:
            return state
        self._buf.append(state)
        while len(self._buf) > 1 and self._buf[1].t_s <= state.t_s - s.latency_s + 1e-12:
            self._buf.popleft()
        old = self._buf[0]
        n = self.rng.standard_normal(12)
        q = old.q_enu_flu
        if s.att_noise_rad > 0:
            dq = quat_from_euler(*(n[6:9] * s.att_noise_rad))
            q = quat_mul(q, dq)
        return PlantState(old.p_enu_m + s.pos_noise_m * n[0:3], old.v_enu_m_s + s.vel_noise_m_s * n[3:6], q,
                          old.omega_flu_rad_s + s.rate_noise_rad_s * n[9:12], state.t_s)


@dataclass(frozen=True)
class VoSettings:
    """The VO the position controller reads (module docstring): sample rate (Hz), latency (s),
    noise standard deviations (m, m/s), time of the first sample (s)."""

    rate_hz: float = setting(Num(1.0, 1000.0, unit="Hz"))
    latency_s: float = setting(Num(0.0, 1.0, unit="s"), 0.0)
    pos_noise_m: float = setting(Num(0.0, 1.0, unit="m"), 0.0)
    vel_noise_m_s: float = setting(Num(0.0, 10.0, unit="m/s"), 0.0)
    phase_s: float = setting(Num(0.0, 1.0, unit="s"), 0.0)


class VoSampler:
    """VO samples of the true state (``LoopSettings.vo``): taken on the plant's time grid every
    ``1 / rate_hz`` from ``phase_s``, noise added, delivered ``latency_s`` later."""

    def __init__(self, vo: VoSettings, rng: np.random.Generator, p0: np.ndarray):
        self.vo, self.rng = vo, rng
        self._period = 1.0 / vo.rate_hz
        self._next_t = vo.phase_s
        self._pending: deque = deque()
        self.p_enu_m, self.v_enu_m_s = np.array(p0, float), np.zeros(3)  # before the first sample: at rest

    def due(self, t_s: float) -> bool:
        return t_s >= self._next_t - 1e-9

    def sample(self, t_s: float, p_enu_m: np.ndarray, v_enu_m_s: np.ndarray) -> None:
        n = self.rng.standard_normal(6)
        self._pending.append((t_s + self.vo.latency_s, p_enu_m + self.vo.pos_noise_m * n[:3],
                              v_enu_m_s + self.vo.vel_noise_m_s * n[3:]))
        while self._next_t <= t_s + 1e-9:
            self._next_t += self._period

    def latest(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        while self._pending and self._pending[0][0] <= t_s + 1e-9:
            _, self.p_enu_m, self.v_enu_m_s = self._pending.popleft()
        return self.p_enu_m, self.v_enu_m_s
