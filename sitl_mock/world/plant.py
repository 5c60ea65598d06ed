"""Quadrotor plant: the paper's eq (13) as printed and a full rigid-body model, one interface.

Frames and units
----------------
- World ENU (x east, y north, z up), body FLU (x forward, y left, z up); quaternions Hamilton,
  scalar first, ``q_enu_flu`` rotates body vectors into the world (``companion.frames``).
- SI units throughout: metres, seconds, newtons, newton-metres, radians. Gravity acts along -z.
- Inputs: collective thrust ``thrust_n`` along body +z (N), torques ``torque_flu_nm`` about the
  body axes (N m). Both are clamped to the actuator limits of :class:`PlantParams` before use
  (thrust in ``[0, max_thrust_n]``, each torque in ``[-max_torque_nm, +max_torque_nm]``); the
  applied values are kept in ``last_thrust_n`` / ``last_torque_flu_nm``.

Models
------
- :class:`RigidBodyPlant`: 6-DoF rigid body, quaternion attitude, body rates, Euler's equations
  with ``omega x J omega``, the rotor gyroscopic torque ``-omega x (0, 0, J_r * Omega_r)`` and
  linear aerodynamic damping. Valid at any attitude.
- :class:`Eq13Plant`: eq (13) exactly as printed (Z-Y-X Euler angles; the attitude rows are in
  Euler-angle rates with the printed signs of the rotor terms), the model of the paper's
  Sec IV simulations. At small angles the two agree (tests/plant/ checks it).

Rotor speeds and the mixer (eq 13's residual rotor speed ``Omega_r``)
--------------------------------------------------------------------
Eq (13) needs ``Omega_r = w4 + w3 - w2 - w1``; the paper gives no mixer, so one is chosen here:
an X quadrotor (F450-like), arm length ``arm_length_m`` = 0.225 m, rotor thrust
``f_i = k_f w_i^2`` with ``k_f`` such that four rotors at ``rotor_speed_max_rad_s`` = 1000 rad/s
give ``max_thrust_n``, reaction torque ``k_m w_i^2`` with ``c = k_m / k_f = drag_to_thrust_m``
(0.016 m). Rotor positions (FLU): 1 front-right, 2 back-left, 3 front-left, 4 back-right; rotors
1, 2 spin clockwise seen from above, 3, 4 counter-clockwise (angular momentum +z), so the rotor
angular momentum along body +z is ``+J_r * Omega_r``. (This spin assignment is the one for which
the rigid body reproduces eq (13)'s phi row; it is internal to the plant.)

    T   = f1 + f2 + f3 + f4
    t_x = L/sqrt2 * (-f1 + f2 + f3 - f4)      roll (FLU +x: left side up)
    t_y = L/sqrt2 * (-f1 + f2 - f3 + f4)      pitch (FLU +y: nose down)
    t_z = c       * ( f1 + f2 - f3 - f4)      yaw (the CCW rotors' reaction turns the body CW)

Commands map to rotor thrusts by the inverse of this matrix; rotor speeds are algebraic in the
commands (no rotor-acceleration reaction), negative rotor thrusts are clipped at zero only for
computing speeds.

Motor lag
---------
``motor_tau_s`` > 0 makes the applied thrust and torques follow the (clamped) commands through a
first-order lag of that time constant, ``y += (u - y) (1 - exp(-dt / tau))`` per step (the exact
discretisation for a command held over the step). The mixer is linear, so this equals a
first-order lag on each rotor's thrust while no rotor clips. 0 (the default) applies the
commands at once, as before.

Eq (13)'s theta row as printed carries ``-I_r/J_y phi_dot Omega_r``, the same sign as the phi row;
a rigid body (a gyroscopic torque is a rotation, it does no work) needs the opposite sign there
(``+``, as in Bouabdallah's model). :class:`Eq13Plant` keeps the printed sign by default;
:class:`RigidBodyPlant` is physical. The printed pair is not a rotation: it couples roll and pitch
rates through ``[[0, -a], [-a, 0]]`` with ``a = J_r Omega_r / J``, whose eigenvalue ``+a`` grows
exponentially (with the paper's J_r = 0.016 and the Omega_r ~ 100 rad/s of a 0.05 N m yaw torque,
at ~100 /s: eq (13) as printed diverges within a second whenever yaw torque is applied).
``PlantParams.eq13_theta_rotor_sign = +1`` selects the consistent sign. They agree exactly when ``Omega_r = 0`` (equal rotor speeds,
zero yaw torque) or ``J_r = 0``.

Rotor inertia caveat: the paper's ``J_r = 0.016 kg m^2`` is about ``J_x``, far above a real
rotor's ~1e-5 kg m^2. :class:`PlantParams` keeps the paper's value (its Sec IV scenario); pass
``rotor_inertia_kg_m2=1.2e-5`` for a realistic F450 (``PlantParams.realistic()``).

Thrust curve
------------
Normalised thrust ``u`` in [0, 1] maps to newtons by PX4's THR_MDL_FAC model
``T = max_thrust_n * ((1 - f) u + f u^2)`` with ``f = thrust_model_factor`` (0: linear, the
default, so hover is 22.54 / 56.35 = 0.4). :meth:`PlantParams.thrust_n_from_norm` and
:meth:`PlantParams.thrust_norm_from_n` convert.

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

Cost of one RK4 step without hooks (``python -m sitl_mock.world.plant`` prints the median of 20000):
rigid 24-26 us, eq13 27-31 us in CPython 3.11 on the 2-core machine at load average 0.3-3
(90 / 116 us at load 5, when five engineers' runs share the two cores). Scenario hooks add
~10-30 us per step (the payload schedule and wind read ``state``, which builds numpy arrays).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.frames import euler_from_quat, quat_from_euler

SQRT1_2 = math.sqrt(0.5)


@dataclass(frozen=True)
class PlantParams:
    """Vehicle parameters (defaults: the Sec IV vehicle of the paper).

    ``drag_*`` are the linear aerodynamic damping coefficients rho of eq (13) (the paper leaves
    them out; the values chosen are small and stated here): force ``-rho_xyz * v`` (N s/m, world
    axes) and torque ``-rho_pqr * omega`` (N m s/rad, body axes).
    """

    mass_kg: float = 2.3
    gravity_m_s2: float = 22.54 / 2.3  # = 9.8, the paper's mg = 22.54 N
    inertia_kg_m2: tuple[float, float, float] = (0.01676, 0.01676, 0.02314)
    rotor_inertia_kg_m2: float = 0.016  # paper's J_r (see the module docstring's caveat)
    max_thrust_n: float = 56.35
    max_torque_nm: float = 1.0
    thrust_model_factor: float = 0.0  # PX4 THR_MDL_FAC; 0 = linear
    motor_tau_s: float = 0.0  # first-order motor (rotor thrust) time constant, s; 0 = no lag
    arm_length_m: float = 0.225
    drag_to_thrust_m: float = 0.016
    rotor_speed_max_rad_s: float = 1000.0
    drag_xyz_n_s_m: tuple[float, float, float] = (0.05, 0.05, 0.05)
    drag_pqr_nm_s_rad: tuple[float, float, float] = (1e-3, 1e-3, 1e-3)
    ground_z_m: float = 0.0
    #: sign of eq (13)'s theta-row rotor term ``-I_r/J_y phi_dot Omega_r``: -1 as printed, +1 the
    #: physically consistent (skew, energy-conserving) form. Only :class:`Eq13Plant` reads it.
    eq13_theta_rotor_sign: float = -1.0

    def __post_init__(self) -> None:
        checks = {
            "mass_kg": (self.mass_kg, 0.0),
            "gravity_m_s2": (self.gravity_m_s2, 0.0),
            "max_thrust_n": (self.max_thrust_n, 0.0),
            "max_torque_nm": (self.max_torque_nm, 0.0),
            "arm_length_m": (self.arm_length_m, 0.0),
            "drag_to_thrust_m": (self.drag_to_thrust_m, 0.0),
            "rotor_speed_max_rad_s": (self.rotor_speed_max_rad_s, 0.0),
        }
        for key, (value, low) in checks.items():
            if not (math.isfinite(value) and value > low):
                raise ValueError(f"plant.{key} = {value!r}: must be a finite number > {low}")
        for key in ("inertia_kg_m2",):
            vals = getattr(self, key)
            if len(vals) != 3 or not all(math.isfinite(v) and v > 0 for v in vals):
                raise ValueError(f"plant.{key} = {vals!r}: must be three finite numbers > 0")
        for key in ("drag_xyz_n_s_m", "drag_pqr_nm_s_rad"):
            vals = getattr(self, key)
            if len(vals) != 3 or not all(math.isfinite(v) and v >= 0 for v in vals):
                raise ValueError(f"plant.{key} = {vals!r}: must be three finite numbers >= 0")
        if not (math.isfinite(self.rotor_inertia_kg_m2) and self.rotor_inertia_kg_m2 >= 0):
            raise ValueError(f"plant.rotor_inertia_kg_m2 = {self.rotor_inertia_kg_m2!r}: must be >= 0")
        if not (0.0 <= self.thrust_model_factor <= 1.0):
            raise ValueError(f"plant.thrust_model_factor = {self.thrust_model_factor!r}: allowed range [0, 1]")
        if not (math.isfinite(self.motor_tau_s) and 0.0 <= self.motor_tau_s <= 1.0):
            raise ValueError(f"plant.motor_tau_s = {self.motor_tau_s!r}: allowed range [0, 1] s")
        if self.eq13_theta_rotor_sign not in (-1.0, 1.0):
            raise ValueError(f"plant.eq13_theta_rotor_sign = {self.eq13_theta_rotor_sign!r}: allowed values -1 (printed), +1")
        if not math.isfinite(self.ground_z_m):
            raise ValueError(f"plant.ground_z_m = {self.ground_z_m!r}: must be finite")

    @classmethod
    def realistic(cls, **overrides) -> "PlantParams":
        """The Sec IV vehicle with a real rotor's inertia (1.2e-5 kg m^2) instead of the paper's."""
        return cls(**{"rotor_inertia_kg_m2": 1.2e-5, **overrides})

    @property
    def hover_thrust_n(self) -> float:
        """Weight of the bare vehicle, N (22.54 for the defaults)."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def k_f(self) -> float:
        """Rotor thrust coefficient, N / (rad/s)^2."""
        return self.max_thrust_n / (4.0 * self.rotor_speed_max_rad_s**2)

    def thrust_n_from_norm(self, thrust_norm: float) -> float:
        """Normalised thrust [0, 1] -> newtons (PX4 THR_MDL_FAC curve; linear by default)."""
        u = min(1.0, max(0.0, float(thrust_norm)))
        f = self.thrust_model_factor
        return self.max_thrust_n * ((1.0 - f) * u + f * u * u)

    def thrust_norm_from_n(self, thrust_n: float) -> float:
        """Newtons -> normalised thrust [0, 1], the inverse of :meth:`thrust_n_from_norm`."""
        t = min(1.0, max(0.0, float(thrust_n) / self.max_thrust_n))
        f = self.thrust_model_factor
        if f < 1e-9:
            return t
        return (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * t)) / (2.0 * f)

    def rotor_speeds_rad_s(self, thrust_n: float, torque_flu_nm) -> tuple[float, float, float, float]:
        """Rotor speeds w1..w4 (rad/s) of the mixer in the module docstring."""
        a = 0.25 * thrust_n
        b = 0.25 * torque_flu_nm[0] / (self.arm_length_m * SQRT1_2)
        c = 0.25 * torque_flu_nm[1] / (self.arm_length_m * SQRT1_2)
        d = 0.25 * torque_flu_nm[2] / self.drag_to_thrust_m
        fs = (a - b - c + d, a + b + c + d, a + b - c - d, a - b + c - d)
        kf = self.k_f
        return tuple(math.sqrt(max(0.0, f) / kf) for f in fs)  # type: ignore[return-value]

    def residual_rotor_speed_rad_s(self, thrust_n: float, torque_flu_nm) -> float:
        """Eq (13)'s ``Omega_r = w4 + w3 - w2 - w1`` (rad/s)."""
        w1, w2, w3, w4 = self.rotor_speeds_rad_s(thrust_n, torque_flu_nm)
        return w4 + w3 - w2 - w1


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


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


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
            self._residual_rotor_speed(th, tq) * P.rotor_inertia_kg_m2 if P.rotor_inertia_kg_m2 else 0.0,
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
    def _residual_rotor_speed(self, th: float, tq) -> float:
        """PlantParams.residual_rotor_speed_rad_s with the same arithmetic, inlined (per step)."""
        P = self.params
        a = 0.25 * th
        b = 0.25 * tq[0] / (P.arm_length_m * SQRT1_2)
        c = 0.25 * tq[1] / (P.arm_length_m * SQRT1_2)
        d = 0.25 * tq[2] / P.drag_to_thrust_m
        kf = P.k_f
        sq = math.sqrt
        w1, w2 = sq(max(0.0, a - b - c + d) / kf), sq(max(0.0, a + b + c + d) / kf)
        w3, w4 = sq(max(0.0, a + b - c - d) / kf), sq(max(0.0, a - b + c - d) / kf)
        return w4 + w3 - w2 - w1

    def _rk4(self, x, ctx, dt):
        f = self._deriv
        k1 = f(x, ctx)
        h = 0.5 * dt
        k2 = f(tuple(a + h * b for a, b in zip(x, k1)), ctx)
        k3 = f(tuple(a + h * b for a, b in zip(x, k2)), ctx)
        k4 = f(tuple(a + dt * b for a, b in zip(x, k3)), ctx)
        s = dt / 6.0
        return self._normalize(tuple(a + s * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4)))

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
        self._deriv_consts = (m, P.gravity_m_s2, *P.drag_xyz_n_s_m, jx, jy, jz, *P.drag_pqr_nm_s_rad, cx, cy, cz)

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


class RigidBodyPlant(Plant):
    """Full 6-DoF rigid body (quaternion attitude, body rates, gyroscopic terms). See module doc.

    Internal state ``x`` = (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz).
    """

    def _from_pose(self, p, v, q, w):
        q = np.asarray(q, float)
        q = q / np.linalg.norm(q)
        return (*p, *v, *[float(a) for a in q], *w)

    def _to_state(self, x, t):
        return PlantState(np.array(x[0:3]), np.array(x[3:6]), np.array(x[6:10]), np.array(x[10:13]), t)

    def _normalize(self, x):
        qw, qx, qy, qz = x[6:10]
        n = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        return (*x[0:6], qw * n, qx * n, qy * n, qz * n, *x[10:13])

    def _level(self, x):
        qw, qx, qy, qz = x[6:10]
        yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
        return (x[0], x[1], max(x[2], self.params.ground_z_m), 0.0, 0.0, 0.0,
                math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw), 0.0, 0.0, 0.0)

    def _deriv(self, x, ctx):
        _, _, _, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz = x
        th, tx, ty, tz, ax, ay, az, bx, by, bz, h_r = ctx
        m, g, dx, dy, dz, jx, jy, jz, rx, ry, rz, cx, cy, cz = self._deriv_consts
        # body z axis in the world: third column of R(q)
        zx = 2.0 * (qx * qz + qw * qy)
        zy = 2.0 * (qy * qz - qw * qx)
        zz = 1.0 - 2.0 * (qx * qx + qy * qy)
        tm = th / m
        ax_ = zx * tm - dx * vx / m + ax
        ay_ = zy * tm - dy * vy / m + ay
        az_ = zz * tm - g - dz * vz / m + az
        # quaternion kinematics q_dot = 0.5 q * (0, w)
        dqw = 0.5 * (-qx * wx - qy * wy - qz * wz)
        dqx = 0.5 * (qw * wx + qy * wz - qz * wy)
        dqy = 0.5 * (qw * wy - qx * wz + qz * wx)
        dqz = 0.5 * (qw * wz + qx * wy - qy * wx)
        # payload weight at its offset: torque = sum m_p r_p x (R^T (0, 0, -g))
        if cx or cy or cz:
            # gravity in the body: R^T (0, 0, -g) = -g * (third row of R)
            gbx, gby, gbz = -2.0 * g * (qx * qz - qw * qy), -2.0 * g * (qy * qz + qw * qx), -g * zz
            tpx, tpy, tpz = cy * gbz - cz * gby, cz * gbx - cx * gbz, cx * gby - cy * gbx
        else:
            tpx = tpy = tpz = 0.0
        # Euler's equations: J w_dot = tau - w x (J w + (0, 0, J_r Omega_r)) - rho w
        hx, hy, hz = jx * wx, jy * wy, jz * wz + h_r
        gx = wy * hz - wz * hy
        gy = wz * hx - wx * hz
        gz = wx * hy - wy * hx
        dwx = (tx + tpx - gx - rx * wx) / jx + bx
        dwy = (ty + tpy - gy - ry * wy) / jy + by
        dwz = (tz + tpz - gz - rz * wz) / jz + bz
        return (vx, vy, vz, ax_, ay_, az_, dqw, dqx, dqy, dqz, dwx, dwy, dwz)


class Eq13Plant(Plant):
    """The paper's eq (13) as printed: Z-Y-X Euler angles, attitude rows in Euler rates.

    Internal state ``x`` = (px, py, pz, vx, vy, vz, phi, theta, psi, phi_dot, theta_dot,
    psi_dot). Torques ``u2, u3, u4`` are ``torque_flu_nm``; ``Omega_r`` comes from the mixer.
    ``state.omega_flu_rad_s`` reports body rates converted from the Euler rates. Off-centre
    payload torques and ``alpha_flu_rad_s2`` are added to the Euler rows (small-angle use).
    """

    def _from_pose(self, p, v, q, w):
        roll, pitch, yaw = euler_from_quat(np.asarray(q, float))
        # body rates -> Euler rates
        sr, cr = math.sin(roll), math.cos(roll)
        tp, cp = math.tan(pitch), math.cos(pitch)
        p_, q_, r_ = w
        droll = p_ + (q_ * sr + r_ * cr) * tp
        dpitch = q_ * cr - r_ * sr
        dyaw = (q_ * sr + r_ * cr) / cp
        return (*p, *v, float(roll), float(pitch), float(yaw), droll, dpitch, dyaw)

    def _to_state(self, x, t):
        roll, pitch, yaw, dr, dp, dy = x[6:12]
        sr, cr = math.sin(roll), math.cos(roll)
        sp, cp = math.sin(pitch), math.cos(pitch)
        w = np.array([dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy])
        return PlantState(np.array(x[0:3]), np.array(x[3:6]), quat_from_euler(roll, pitch, yaw), w, t)

    def _level(self, x):
        return (x[0], x[1], max(x[2], self.params.ground_z_m), 0.0, 0.0, 0.0, 0.0, 0.0, x[8], 0.0, 0.0, 0.0)

    def _deriv(self, x, ctx):
        _, _, _, vx, vy, vz, ph, th_, ps, dph, dth, dps = x
        u1, u2, u3, u4, ax, ay, az, bx, by, bz, h_r = ctx
        P = self.params
        m = self._mass
        g = P.gravity_m_s2
        jx, jy, jz = self._inertia
        rx, ry, rz = P.drag_xyz_n_s_m
        rp, rq, rr = P.drag_pqr_nm_s_rad
        ir_w = h_r  # I_r * Omega_r
        cph, sph = math.cos(ph), math.sin(ph)
        cth, sth = math.cos(th_), math.sin(th_)
        cps, sps = math.cos(ps), math.sin(ps)
        cx, cy, cz = self._payload_torque_coeff
        if cx or cy or cz:
            gbx, gby, gbz = g * sth, -g * cth * sph, -g * cth * cph  # R^T (0, 0, -g), Z-Y-X
            tpx, tpy, tpz = cy * gbz - cz * gby, cz * gbx - cx * gbz, cx * gby - cy * gbx
        else:
            tpx = tpy = tpz = 0.0
        # eq (13), rows as printed
        ddx = -rx * vx / m + (cph * sth * cps + sph * sps) * u1 / m + ax
        ddy = -ry * vy / m + (cph * sth * sps - sph * cps) * u1 / m + ay
        ddz = -g - rz * vz / m + (cph * cth) * u1 / m + az
        ddph = (jy - jz) / jx * dth * dps - ir_w / jx * dth - rp / jx * dph + (u2 + tpx) / jx + bx
        ddth = (jz - jx) / jy * dph * dps + P.eq13_theta_rotor_sign * ir_w / jy * dph - rq / jy * dth + (u3 + tpy) / jy + by
        ddps = (jx - jy) / jz * dph * dth - rr / jz * dps + (u4 + tpz) / jz + bz
        return (vx, vy, vz, ddx, ddy, ddz, dph, dth, dps, ddph, ddth, ddps)


def make_plant(model: str, params: PlantParams | None = None, **kwargs) -> Plant:
    """``"rigid"`` -> :class:`RigidBodyPlant`, ``"eq13"`` -> :class:`Eq13Plant`."""
    models = {"rigid": RigidBodyPlant, "eq13": Eq13Plant}
    if model not in models:
        raise ValueError(f"plant.model = {model!r}: allowed values {sorted(models)}")
    return models[model](params, **kwargs)


def measure_step_us(model: str = "rigid", n: int = 20000) -> float:
    """Median cost (us) of one RK4 step in flight (hover thrust, small torques, no hooks)."""
    import time

    plant = make_plant(model, p_enu_m=(0.0, 0.0, 10.0))
    thrust = plant.params.hover_thrust_n * 1.001
    tq = (0.001, -0.001, 0.0005)
    samples = []
    for _ in range(20):
        t0 = time.perf_counter()
        for _ in range(n // 20):
            plant.step(thrust, tq)
        samples.append((time.perf_counter() - t0) / (n // 20) * 1e6)
    samples.sort()
    return samples[len(samples) // 2]


if __name__ == "__main__":  # pragma: no cover
    for name in ("rigid", "eq13"):
        print(f"{name}: {measure_step_us(name):.1f} us per RK4 step")
