"""The simulated body: state, external wrenches, payloads, ground contact, motor lag, RK4.

:class:`Plant` is the part both models of ``sitl_mock.world.plant`` share; a model supplies its
equations of motion (``_deriv``) and its internal state vector. Frames and units: world ENU,
body FLU, SI units (``sitl_mock.world.plant``).

Inputs: collective thrust ``thrust_n`` along body +z (N), torques ``torque_flu_nm`` about the body
axes (N m), both clamped to the actuator limits of :class:`~sitl_mock.world.airframe.PlantParams`
before use; the applied values are kept in ``last_thrust_n`` / ``last_torque_flu_nm``.

Motor lag
---------
``motor_tau_s`` > 0 makes the applied thrust and torques follow the (clamped) commands through a
first-order lag of that time constant, ``y += (u - y) (1 - exp(-dt / tau))`` per step (the exact
discretisation for a command held over the step). The mixer is linear, so this equals a
first-order lag on each rotor's thrust while no rotor clips. 0 (the default) applies the
commands at once, as before.

Integration, disturbances, payloads, ground
-------------------------------------------
- Fixed-step RK4; ``dt_s`` = 1e-3 by default. Inputs, disturbances and payload wrench are held
  constant over one step (zero-order hold), evaluated once at the start of the step.
- Disturbance hooks (:meth:`Plant.add_disturbance`): callables ``hook(state, dt_s) -> Wrench``
  adding a world force, a body torque, a world acceleration (eq 13's d1..d3) and a body angular
  acceleration (eq 13's d4..d6). ``sitl_mock.world.scenario`` builds them from YAML.
- Payloads (:meth:`Plant.attach_payload` / :meth:`Plant.release_payload`) at run time: a point
  mass rigidly hung at ``offset_flu_m`` from the centre of mass: the total mass steps, the
  payload's weight acts at the offset (torque ``r x R^T (-m_p g e_z)``) and its inertia
  ``m_p (|r|^2 I - r r^T)`` is added. (The small centre-of-mass shift itself is neglected.)
- Ground: a flat floor at ``ground_z_m``. The vehicle never goes below it. While it touches the
  floor and the thrust cannot lift it, it sits: velocity and body rates zero, roll and pitch
  levelled, yaw kept, torques ignored. It lifts off when the vertical thrust exceeds the weight.
  A descent that meets the floor is a landing; its vertical speed is kept in
  ``last_touchdown_speed_m_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.frames import euler_from_quat, quat_from_euler
from companion.control.elementwise import SCALAR
from sitl_mock.world.airframe import PlantParams, residual_rotor_speed


@dataclass(frozen=True)
class PlantState:
    """Ground-truth state. ``p_enu_m``, ``v_enu_m_s`` world ENU; ``q_enu_flu`` [w, x, y, z];
    ``omega_flu_rad_s`` body rates (FLU); ``t_s`` simulation time (s)."""

    p_enu_m: np.ndarray
    v_enu_m_s: np.ndarray
    q_enu_flu: np.ndarray
    omega_flu_rad_s: np.ndarray
    t_s: float

    @property
    def euler_rad(self) -> np.ndarray:
        """[roll, pitch, yaw] (rad), Z-Y-X, yaw ENU (from east, counter-clockwise)."""
        return euler_from_quat(self.q_enu_flu)


@dataclass(frozen=True)
class Wrench:
    """What a disturbance hook adds for one step (all optional, default zero).

    ``force_enu_n`` world force (N); ``torque_flu_nm`` body torque (N m); ``accel_enu_m_s2``
    world acceleration added directly (eq 13's d1..d3); ``alpha_flu_rad_s2`` body angular
    acceleration added directly (eq 13's d4..d6; in :class:`Eq13Plant` added to the Euler rows).
    """

    force_enu_n: tuple[float, float, float] = (0.0, 0.0, 0.0)
    torque_flu_nm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_enu_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    alpha_flu_rad_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)


#: What a hook returns when it adds nothing this step (shared, immutable; the plant skips it).
NO_WRENCH = Wrench()


class Disturbance(Protocol):
    def __call__(self, state: PlantState, dt_s: float) -> Wrench: ...


@dataclass(frozen=True)
class Payload:
    """A point mass hung rigidly at ``offset_flu_m`` (m, body FLU, from the centre of mass)."""

    mass_kg: float
    offset_flu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)


def rk4(f, x, ctx, dt, *extra):
    """One classic RK4 step of ``x_dot = f(x, ctx, *extra)`` with ``ctx`` held (zero-order hold)
    over ``dt``; ``x`` a tuple of components (floats). (The compiled simulator's RK4 is
    ``kernel_fns.rk4_rigid``: these sums in this order.)"""
    k1 = f(x, ctx, *extra)
    h = 0.5 * dt
    k2 = f(tuple(a + h * b for a, b in zip(x, k1)), ctx, *extra)
    k3 = f(tuple(a + h * b for a, b in zip(x, k2)), ctx, *extra)
    k4 = f(tuple(a + dt * b for a, b in zip(x, k3)), ctx, *extra)
    s = dt / 6.0
    return tuple(a + s * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4))


class Plant:
    """Common part of both models: inputs, hooks, payloads, ground contact, RK4.

    Subclasses hold their own internal state vector (a tuple of floats) and implement
    ``_deriv(x, ctx)``, ``_to_state(x, t)``, ``_from_pose(...)`` and ``_level(x)``.
    """

    def __init__(
        self,
        params: PlantParams | None = None,
        p_enu_m=(0.0, 0.0, 0.0),
        yaw_enu_rad: float = 0.0,
        dt_s: float = 1e-3,
    ) -> None:
        self.params = params or PlantParams()
        if not (math.isfinite(dt_s) and 0 < dt_s <= 0.02):
            raise ValueError(f"plant dt_s = {dt_s!r}: allowed range (0, 0.02] s")
        self.dt_s = float(dt_s)
        self.t_s = 0.0
        self._hooks: list[Disturbance] = []
        self._payloads: dict[str, Payload] = {}
        self._mass = self.params.mass_kg
        self._inertia = tuple(self.params.inertia_kg_m2)
        self._payload_torque_coeff = (0.0, 0.0, 0.0)  # sum m_p * r_p (kg m), body
        self._update_mass_properties()
        self.last_thrust_n = 0.0
        self.last_torque_flu_nm = np.zeros(3)
        self.last_touchdown_speed_m_s = 0.0
        self._lagged = (0.0, 0.0, 0.0, 0.0)  # applied (thrust, torques) under motor lag
        self._lag_dt, self._lag_a = None, 1.0
        p = [float(v) for v in p_enu_m]
        p[2] = max(p[2], self.params.ground_z_m)
        self._x = self._from_pose(p, [0.0, 0.0, 0.0], quat_from_euler(0.0, 0.0, yaw_enu_rad), [0.0, 0.0, 0.0])
        self._on_ground = p[2] <= self.params.ground_z_m + 1e-9
        self._state_cache: PlantState | None = None

    # ---------------------------------------------------------------- public API
    @property
    def state(self) -> PlantState:
        """Current ground-truth :class:`PlantState` (new arrays; safe to keep)."""
        if self._state_cache is None:
            self._state_cache = self._to_state(self._x, self.t_s)
        return self._state_cache

    @property
    def on_ground(self) -> bool:
        """True while the vehicle rests on the floor (contact active)."""
        return self._on_ground

    @property
    def mass_kg(self) -> float:
        """Current total mass (vehicle + attached payloads), kg."""
        return self._mass

    def add_disturbance(self, hook: Disturbance) -> None:
        """Register ``hook(state, dt_s) -> Wrench``, called once at the start of every step."""
        self._hooks.append(hook)

    def attach_payload(self, mass_kg: float, offset_flu_m=(0.0, 0.0, 0.0), name: str = "payload") -> None:
        """Hang a point mass (kg) at ``offset_flu_m`` (m, body) from now on. Replaces ``name``."""
        if not (math.isfinite(mass_kg) and mass_kg > 0):
            raise ValueError(f"payload mass_kg = {mass_kg!r}: must be > 0")
        off = tuple(float(v) for v in offset_flu_m)
        if len(off) != 3 or not all(math.isfinite(v) and abs(v) < 5 for v in off):
            raise ValueError(f"payload offset_flu_m = {offset_flu_m!r}: three numbers in (-5, 5) m")
        self._payloads[name] = Payload(float(mass_kg), off)  # type: ignore[arg-type]
        self._update_mass_properties()

    def release_payload(self, name: str = "payload") -> bool:
        """Drop payload ``name``; returns False if none was attached under that name."""
        found = self._payloads.pop(name, None) is not None
        self._update_mass_properties()
        return found

    @property
    def payloads(self) -> dict[str, Payload]:
        return dict(self._payloads)

    def step(self, thrust_n: float, torque_flu_nm, dt_s: float | None = None) -> PlantState:
        """Advance one RK4 step of ``dt_s`` (default ``self.dt_s``) and return the new state.

        ``thrust_n``: collective thrust (N, body +z); ``torque_flu_nm``: 3 torques (N m, body).
        Non-finite inputs raise ``ValueError``; finite ones are clamped to the actuator limits.
        """
        dt = self.dt_s if dt_s is None else float(dt_s)
        P = self.params
        th = float(thrust_n)
        tq = [float(torque_flu_nm[0]), float(torque_flu_nm[1]), float(torque_flu_nm[2])]
        if not (math.isfinite(th) and all(math.isfinite(v) for v in tq)):
            raise ValueError(f"plant.step: non-finite input thrust_n={th!r} torque_flu_nm={tq!r}")
        th = min(P.max_thrust_n, max(0.0, th))
        lim = P.max_torque_nm
        tq = [min(lim, max(-lim, v)) for v in tq]
        if P.motor_tau_s > 0.0:  # first-order motor lag (module docstring)
            if dt != self._lag_dt:
                self._lag_dt, self._lag_a = dt, 1.0 - math.exp(-dt / P.motor_tau_s)
            a, y = self._lag_a, self._lagged
            th = y[0] + a * (th - y[0])
            tq = [y[1] + a * (tq[0] - y[1]), y[2] + a * (tq[1] - y[2]), y[3] + a * (tq[2] - y[3])]
            self._lagged = (th, *tq)
        self.last_thrust_n = th
        self.last_torque_flu_nm = np.array(tq)

        fx = fy = fz = tx = ty = tz = ax = ay = az = bx = by = bz = 0.0
        if self._hooks:
            st = self.state
            for hook in self._hooks:
                w = hook(st, dt)
                if w is NO_WRENCH:
                    continue
                fx += w.force_enu_n[0]; fy += w.force_enu_n[1]; fz += w.force_enu_n[2]  # noqa: E702
                tx += w.torque_flu_nm[0]; ty += w.torque_flu_nm[1]; tz += w.torque_flu_nm[2]  # noqa: E702
                ax += w.accel_enu_m_s2[0]; ay += w.accel_enu_m_s2[1]; az += w.accel_enu_m_s2[2]  # noqa: E702
                bx += w.alpha_flu_rad_s2[0]; by += w.alpha_flu_rad_s2[1]; bz += w.alpha_flu_rad_s2[2]  # noqa: E702
        m = self._mass
        ctx = (
            th,
            tq[0] + tx, tq[1] + ty, tq[2] + tz,
            ax + fx / m, ay + fy / m, az + fz / m,
            bx, by, bz,
            residual_rotor_speed(SCALAR, th, tq, P.arm_length_m, P.drag_to_thrust_m, P.k_f) * P.rotor_inertia_kg_m2 if P.rotor_inertia_kg_m2 else 0.0,
        )
        x0 = self._x
        if self._on_ground and not self._lifts_off(x0, ctx):
            self._x = self._level(x0)
        else:
            self._on_ground = False
            self._x = self._rk4(x0, ctx, dt)
            self._ground_contact(ctx)
        self.t_s += dt
        self._state_cache = None
        return self.state

    # ---------------------------------------------------------------- internals
    def _rk4(self, x, ctx, dt):
        return self._normalize(rk4(self._deriv, x, ctx, dt))

    def _normalize(self, x):
        return x

    def _vertical_accel(self, x, ctx) -> float:
        return self._deriv(x, ctx)[5]

    def _lifts_off(self, x, ctx) -> bool:
        return self._vertical_accel(self._level(x), ctx) > 0.0

    def _ground_contact(self, ctx) -> None:
        x = self._x
        gz = self.params.ground_z_m
        if x[2] <= gz:
            self.last_touchdown_speed_m_s = max(0.0, -x[5])
            self._x = self._level(x)
            self._on_ground = not self._lifts_off(self._x, ctx)
            if not self._on_ground:  # touching but thrusting up: keep it on the floor, moving up
                xs = list(x)
                xs[2] = gz
                xs[5] = max(0.0, x[5])
                self._x = tuple(xs)

    def _update_mass_properties(self) -> None:
        P = self.params
        m = P.mass_kg
        jx, jy, jz = P.inertia_kg_m2
        cx = cy = cz = 0.0
        for pl in self._payloads.values():
            rx, ry, rz = pl.offset_flu_m
            mp = pl.mass_kg
            m += mp
            jx += mp * (ry * ry + rz * rz)
            jy += mp * (rx * rx + rz * rz)
            jz += mp * (rx * rx + ry * ry)
            cx += mp * rx; cy += mp * ry; cz += mp * rz  # noqa: E702
        self._mass = m
        self._inertia = (jx, jy, jz)
        self._payload_torque_coeff = (cx, cy, cz)
        # what RigidBodyPlant._deriv reads, in one tuple (4 calls per step: attribute look-ups add up)
        self._deriv_consts = (m, P.gravity_m_s2, *P.drag_xyz_n_s_m, jx, jy, jz, *P.drag_pqr_nm_s_rad, cx, cy, cz,
                              bool(cx or cy or cz))

    # subclass hooks
    def _deriv(self, x, ctx):  # pragma: no cover - abstract
        raise NotImplementedError

    def _to_state(self, x, t) -> PlantState:  # pragma: no cover - abstract
        raise NotImplementedError

    def _from_pose(self, p, v, q, w):  # pragma: no cover - abstract
        raise NotImplementedError

    def _level(self, x):  # pragma: no cover - abstract
        raise NotImplementedError

    def set_state(self, p_enu_m, v_enu_m_s, q_enu_flu, omega_flu_rad_s) -> None:
        """Overwrite the state (tests, resets). Clears ground contact unless at the floor."""
        p = [float(v) for v in p_enu_m]
        p[2] = max(p[2], self.params.ground_z_m)
        self._x = self._from_pose(p, [float(v) for v in v_enu_m_s], np.asarray(q_enu_flu, float),
                                  [float(v) for v in omega_flu_rad_s])
        self._on_ground = p[2] <= self.params.ground_z_m + 1e-9 and abs(float(v_enu_m_s[2])) < 1e-9
        self._state_cache = None
