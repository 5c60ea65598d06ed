"""Disturbances of a scenario: the specs its YAML declares and the plant hooks that apply them.

Each hook is a ``hook(state, dt_s) -> Wrench`` registered on a :class:`sitl_mock.world.body.Plant`
(``Plant.add_disturbance``), called once at the start of every plant step (zero-order hold).
Frames and units: world ENU, body FLU, SI units. ``sitl_mock.world.scenario`` reads the specs from
YAML (the file format is described there); :func:`attach` registers a scenario's hooks.

- d_j (Sec IV-B): ``d = gain * (0.01 zdot + 0.25 xdot sin t + 0.1 ydot sin t)`` with the world
  velocities, an acceleration on the three translational rows (m/s^2) and an angular acceleration
  on the three rotational rows (rad/s^2), as the paper applies it to ``j = 1..6``;
- wind: a steady wind plus seeded 1-cos gusts along its direction, force ``drag * (v_wind - v)``;
- payloads: rigid point masses attached and released on a schedule;
- slosh: a container plus a mass on a damped 3-D spring (a half-filled bottle, Sec V-B).

Randomness (gust times) comes from the ``numpy.random.Generator`` a hook is given
(:func:`attach`: ``default_rng([seed, 1])``), so a run is deterministic.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from companion.frames import quat_to_rot
from sitl_mock.world.body import NO_WRENCH, Plant, PlantState, Wrench

if TYPE_CHECKING:  # pragma: no cover
    from sitl_mock.world.scenario import Scenario


# --------------------------------------------------------------------------------- specs
@dataclass(frozen=True)
class DjSpec:
    """Sec IV-B disturbance, scaled by ``gain``; ``channels`` are eq (13)'s j = 1..6."""

    gain: float = 1.0
    channels: tuple[int, ...] = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True)
class GustSpec:
    """1-cos gusts along the mean wind's direction (one side): peak ``amplitude_m_s`` (m/s),
    length ``duration_s``, starts drawn from an exponential law of mean ``mean_interval_s``."""

    amplitude_m_s: float
    duration_s: float
    mean_interval_s: float


@dataclass(frozen=True)
class WindSpec:
    """Steady wind ``mean_enu_m_s`` between ``start_s`` and ``stop_s``; force on the vehicle
    ``drag_n_s_m * (v_wind - v)`` (N, world)."""

    mean_enu_m_s: tuple[float, float, float]
    drag_n_s_m: float = 0.35
    start_s: float = 0.0
    stop_s: float = math.inf
    gusts: GustSpec | None = None


@dataclass(frozen=True)
class PayloadSpec:
    """Point mass hung off-centre at ``offset_flu_m`` between ``attach_s`` and ``release_s``."""

    name: str
    mass_kg: float
    offset_flu_m: tuple[float, float, float]
    attach_s: float
    release_s: float = math.inf


@dataclass(frozen=True)
class SloshSpec:
    """Container (``container_mass_kg``, rigid) plus a moving mass ``mass_kg`` on a 3-D spring
    (natural ``frequency_hz``, ``damping_ratio``) anchored at ``offset_flu_m``."""

    name: str
    mass_kg: float
    container_mass_kg: float
    offset_flu_m: tuple[float, float, float]
    frequency_hz: float
    damping_ratio: float
    attach_s: float
    release_s: float = math.inf


# ------------------------------------------------------------------------- hooks
class DjDisturbance:
    """Sec IV-B: ``d_j = gain (0.01 zdot + 0.25 xdot sin t + 0.1 ydot sin t)``, j in channels."""

    def __init__(self, spec: DjSpec):
        self.spec = spec

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        v = state.v_enu_m_s
        d = self.spec.gain * (0.01 * v[2] + 0.25 * v[0] * math.sin(state.t_s) + 0.1 * v[1] * math.sin(state.t_s))
        c = self.spec.channels
        ch = [d if j in c else 0.0 for j in range(1, 7)]
        return Wrench(accel_enu_m_s2=(ch[0], ch[1], ch[2]), alpha_flu_rad_s2=(ch[3], ch[4], ch[5]))


class WindDisturbance:
    """Steady wind plus seeded 1-cos gusts along the mean direction (one side).

    Gust start times are drawn up to ``horizon_s`` at construction; ``horizon_s = inf`` (wind
    switched on at run time, no end known) draws them as time advances, the same sequence.
    """

    def __init__(self, spec: WindSpec, rng: np.random.Generator, horizon_s: float):
        self.spec = spec
        self.gust_starts: list[float] = []
        self._rng = rng
        self._t_drawn = spec.start_s
        self._lazy = not math.isfinite(horizon_s)
        if spec.gusts is not None and not self._lazy:
            self._draw_until(horizon_s)
        n = math.hypot(*spec.mean_enu_m_s)
        self.dir = tuple(a / n for a in spec.mean_enu_m_s) if n > 0 else (0.0, 0.0, 0.0)

    def _draw_until(self, t_s: float) -> None:
        while self._t_drawn < min(self.spec.stop_s, t_s):
            self._t_drawn += float(self._rng.exponential(self.spec.gusts.mean_interval_s))
            self.gust_starts.append(self._t_drawn)

    def wind_enu_m_s(self, t_s: float) -> tuple[float, float, float]:
        s = self.spec
        if not (s.start_s <= t_s < s.stop_s):
            return (0.0, 0.0, 0.0)
        g = 0.0
        if s.gusts is not None:
            if self._lazy:
                self._draw_until(t_s)
            dur = s.gusts.duration_s
            starts = self.gust_starts  # sorted: the gusts active at t_s start in (t_s - dur, t_s]
            for i in range(bisect.bisect_right(starts, t_s - dur), bisect.bisect_right(starts, t_s)):
                t0 = starts[i]
                if t0 <= t_s < t0 + dur:
                    g += 0.5 * s.gusts.amplitude_m_s * (1.0 - math.cos(2 * math.pi * (t_s - t0) / dur))
        return tuple(m + g * d for m, d in zip(s.mean_enu_m_s, self.dir))  # type: ignore[return-value]

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        w = self.wind_enu_m_s(state.t_s)
        v = state.v_enu_m_s
        k = self.spec.drag_n_s_m
        if w == (0.0, 0.0, 0.0) and k == 0.0:
            return NO_WRENCH
        return Wrench(force_enu_n=(k * (w[0] - v[0]), k * (w[1] - v[1]), k * (w[2] - v[2])))


class PayloadSchedule:
    """Attaches and releases one rigid payload on the plant at its scheduled times."""

    def __init__(self, spec: PayloadSpec, plant: Plant):
        self.spec, self.plant = spec, plant

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        s = self.spec
        active = s.attach_s <= state.t_s < s.release_s
        if active and s.name not in self.plant.payloads:
            self.plant.attach_payload(s.mass_kg, s.offset_flu_m, s.name)
        elif not active and s.name in self.plant.payloads:
            self.plant.release_payload(s.name)
        return NO_WRENCH


class SloshDisturbance:
    """A container (rigid payload) plus a mass on a damped 3-D spring anchored at the offset.

    The moving mass is integrated here (semi-implicit Euler at the plant step); its spring force
    acts on the vehicle at the anchor (world force + body torque ``r x R^T F``).
    """

    def __init__(self, spec: SloshSpec, plant: Plant):
        self.spec, self.plant = spec, plant
        w = 2 * math.pi * spec.frequency_hz
        self.k = spec.mass_kg * w * w
        self.c = 2 * spec.damping_ratio * spec.mass_kg * w
        self.x: np.ndarray | None = None
        self.v = np.zeros(3)

    def _anchor(self, state: PlantState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r = np.array(self.spec.offset_flu_m)
        R = quat_to_rot(state.q_enu_flu)
        return state.p_enu_m + R @ r, state.v_enu_m_s + R @ np.cross(state.omega_flu_rad_s, r), R

    def __call__(self, state: PlantState, dt_s: float) -> Wrench:
        s = self.spec
        container = f"{s.name}.container"
        active = s.attach_s <= state.t_s < s.release_s
        if not active:
            if container in self.plant.payloads:
                self.plant.release_payload(container)
            self.x = None
            return Wrench()
        if s.container_mass_kg > 0 and container not in self.plant.payloads:
            self.plant.attach_payload(s.container_mass_kg, s.offset_flu_m, container)
        xa, va, R = self._anchor(state)
        g = self.plant.params.gravity_m_s2
        if self.x is None:  # hang at static equilibrium
            self.x = xa - np.array([0.0, 0.0, s.mass_kg * g / self.k])
            self.v = va.copy()
        f_on_mass = -self.k * (self.x - xa) - self.c * (self.v - va)
        self.v = self.v + dt_s * (f_on_mass / s.mass_kg - np.array([0.0, 0.0, g]))
        self.x = self.x + dt_s * self.v
        f = -f_on_mass  # on the vehicle, world
        tb = np.cross(np.array(s.offset_flu_m), R.T @ f)
        return Wrench(force_enu_n=tuple(f), torque_flu_nm=tuple(tb))


def attach(scenario: Scenario, plant: Plant) -> None:
    """Register the scenario's disturbance hooks on ``plant`` (payload schedules first)."""
    for p in scenario.payloads:
        plant.add_disturbance(PayloadSchedule(p, plant))
    for s in scenario.slosh:
        plant.add_disturbance(SloshDisturbance(s, plant))
    if scenario.dj is not None:
        plant.add_disturbance(DjDisturbance(scenario.dj))
    if scenario.wind is not None:
        plant.add_disturbance(WindDisturbance(scenario.wind, np.random.default_rng([scenario.seed, 1]),
                                              scenario.duration_s))
