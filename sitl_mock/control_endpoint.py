"""The mock's JSON control endpoint (UDP loopback): what tests and the demo ask of the world.

One JSON object per datagram, one reply per request: ``{"ok": true, ...}`` or ``{"ok": false,
"error": "..."}``. Commands (the protocol, documented in docs/sitl_mock.md "Control endpoint"):
``status`` (alias ``truth``), ``attach_payload``, ``release_payload``, ``set_wind``,
``camera_cut``, ``camera_restore``, ``camera_reset``, ``camera_reboot``, ``shutdown``. Every
accepted command but ``status`` is logged to the truth MCAP's ``/events``. Not PX4: a real
vehicle has no such port; it stands in for the weather, the payload and the hands of a tester.
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from typing import TYPE_CHECKING

import numpy as np

from sitl_mock.nav_states import nav_name
from sitl_mock.world.body import Wrench
from sitl_mock.world.disturbances import GustSpec, WindDisturbance, WindSpec

if TYPE_CHECKING:
    from sitl_mock.vehicle import Vehicle


class RuntimeWind:
    """Wind switched on, changed or off in flight by the control endpoint's ``set_wind``.

    The model is the scenario's (:class:`sitl_mock.world.scenario.WindDisturbance`: force
    ``drag_n_s_m * (v_wind - v)``, seeded 1-cos gusts along the steady direction), stated in the
    force it puts on a vehicle at rest: ``force_enu_n`` (N, world ENU) is the steady force
    (v_wind = force / drag), ``gust_n`` (N) the peak force a gust adds along it. The gusts are
    drawn from ``numpy.random.default_rng([seed, 12])`` starting at the command's simulation time,
    so the same command at the same time gives the same wind. Force 0 and gust 0 switch it off.
    """

    KEYS = {"cmd", "force_enu_n", "gust_n", "gust_duration_s", "gust_mean_interval_s", "drag_n_s_m", "seed"}

    def __init__(self) -> None:
        self.active: WindDisturbance | None = None
        self.request: dict | None = None
        self.hooked = False

    @staticmethod
    def _num(req: dict, key: str, default: float, lo: float, hi: float, lo_open: bool = False) -> float:
        v = req.get(key, default)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and lo <= v <= hi
        if not ok or (lo_open and v <= lo):
            raise ValueError(f"set_wind: {key} = {v!r}: allowed range {'(' if lo_open else '['}{lo}, {hi}]")
        return float(v)

    def set(self, req: dict, t_s: float, default_seed: int) -> None:
        extra = sorted(set(req) - self.KEYS)
        if extra:
            raise ValueError(f"set_wind: unknown key {extra[0]!r} (known: {sorted(self.KEYS - {'cmd'})})")
        f = req.get("force_enu_n", [0.0, 0.0, 0.0])
        if not (isinstance(f, (list, tuple)) and len(f) == 3 and all(
                isinstance(a, (int, float)) and not isinstance(a, bool) and math.isfinite(a) and abs(a) <= 50 for a in f)):
            raise ValueError(f"set_wind: force_enu_n = {f!r}: must be a list of three numbers in [-50, 50] N")
        gust = self._num(req, "gust_n", 0.0, 0.0, 50.0)
        dur = self._num(req, "gust_duration_s", 2.0, 0.0, 60.0, lo_open=True)
        interval = self._num(req, "gust_mean_interval_s", 4.0, 0.0, 3600.0, lo_open=True)
        drag = self._num(req, "drag_n_s_m", 0.35, 0.0, 100.0, lo_open=True)
        seed = req.get("seed", default_seed)
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**31:
            raise ValueError(f"set_wind: seed = {seed!r}: must be an integer in [0, 2^31)")
        steady = math.hypot(*f)
        if gust > 0 and steady < 1e-9:
            raise ValueError(f"set_wind: force_enu_n = {list(f)!r}: must be non-zero when gust_n > 0 (it sets the "
                             "gusts' side)")
        if steady < 1e-9 and gust == 0:
            self.active, self.request = None, None
            return
        spec = WindSpec(tuple(a / drag for a in f), drag, t_s, math.inf,
                        GustSpec(gust / drag, dur, interval) if gust > 0 else None)
        self.active = WindDisturbance(spec, np.random.default_rng([seed, 12]), math.inf)
        self.request = {"force_enu_n": [float(a) for a in f], "gust_n": gust, "gust_duration_s": dur,
                        "gust_mean_interval_s": interval, "drag_n_s_m": drag, "seed": seed, "since_s": t_s}

    def force_at_rest_enu_n(self, t_s: float) -> list[float]:
        """The wind's force on a vehicle at rest now (N, ENU): steady + the gust in progress."""
        w = self.active
        if w is None:
            return [0.0, 0.0, 0.0]
        k = w.spec.drag_n_s_m
        return [k * a for a in w.wind_enu_m_s(t_s)]

    def describe(self, t_s: float) -> dict | None:
        if self.request is None:
            return None
        return {**self.request, "now_force_enu_n": self.force_at_rest_enu_n(t_s)}

    def __call__(self, state, dt_s: float) -> Wrench:
        return Wrench() if self.active is None else self.active(state, dt_s)


def control_request(v: Vehicle, req: dict) -> dict:
    """One request -> its reply (see the module docstring). Raises ValueError, KeyError or
    TypeError on a malformed request (the endpoint answers those with ``ok: false``)."""
    cmd = req.get("cmd")
    if cmd in ("status", "truth"):
        st, ap, e = v.plant.state, v.commander, v.est
        cam = v.camera
        return {"ok": True, "t_s": v.t_s, "armed": ap.armed, "nav_state": nav_name(ap.nav),
                "signing": v.rx.sign_control.status(), "links": v.rx.link_counters(),
                "user_mode": nav_name(ap.user_mode), "failsafe": ap.failsafe_action.name, "landed": ap.landed,
                "p_enu_m": st.p_enu_m.tolist(), "v_enu_m_s": st.v_enu_m_s.tolist(),
                "q_enu_flu": st.q_enu_flu.tolist(), "on_ground": v.plant.on_ground,
                "mass_kg": v.plant.mass_kg,
                "airframe": v.cfg.airframe_name or ("scenario" if not v.cfg.airframe else "unnamed"),
                "hover_thrust_norm": v.plant.params.thrust_norm_from_n(
                    v.plant.mass_kg * v.plant.params.gravity_m_s2),
                "wind": v.wind.describe(v.t_s),
                "estimate": {"p_enu_m": e.p_enu_m.tolist(), "xy_valid": e.xy_valid, "z_valid": e.z_valid,
                             "global_valid": e.global_valid, "ev_fusing": e.ev_fusing,
                             "reset_counter": e.reset_counter,
                             "yaw_misalignment_rad": v.estimator.yaw_misalignment_rad(),
                             "ev_sample_age_s": v.estimator.last_sample_age_s},
                "timesync_converged": v.timesync.converged, "rtf": v.rtf, "cpu": v.cpu_load,
                "lost_s": v.lost_s,
                "mavlink": {link.name: {"rx": link.rx, "rx_errors": link.rx_errors} for link in v.links},
                "dropped_bad": v.dropped_bad,
                "camera": None if cam is None else {
                    "sent": cam.sent, "dropped": cam.dropped, "reset_counter": cam.reset_counter,
                    "frame_yaw_deg": v.cfg.camera.frame_yaw_deg, "clock": v.cfg.camera.clock,
                    "clock_reboots": cam.clock.reboots,
                    # the VIO clock minus this machine's CLOCK_MONOTONIC now (s): what a companion maps
                    "clock_offset_now_s": (cam.clock.now_us(int(time.monotonic() * 1e6), jitter=False)
                                           - int(time.monotonic() * 1e6)) * 1e-6}}
    if cmd == "attach_payload":
        v.plant.attach_payload(float(req["mass_kg"]), req.get("offset_flu_m", (0.0, 0.0, 0.0)),
                               str(req.get("name", "payload")))
    elif cmd == "release_payload":
        if not v.plant.release_payload(str(req.get("name", "payload"))):
            return {"ok": False, "error": f"no payload named {req.get('name', 'payload')!r}"}
    elif cmd == "set_wind":
        v.wind.set(req, v.t_s, v.cfg.seed)
        if not v.wind.hooked:  # (no hook before: hooks cost a state build per physics step)
            v.plant.add_disturbance(v.wind)
            v.wind.hooked = True
    elif cmd == "camera_cut":
        if v.camera is None:
            return {"ok": False, "error": "camera disabled (camera.enabled: false)"}
        d = req.get("duration_s")
        v.camera.cut_until_s = math.inf if d is None else v.t_s + float(d)
    elif cmd == "camera_nan":  # the camera itself sends NaN (its own port: the sender the daemon pinned)
        if v.camera is None:
            return {"ok": False, "error": "camera disabled (camera.enabled: false)"}
        d = req.get("duration_s")
        v.camera.nan_until_s = math.inf if d is None else v.t_s + float(d)
    elif cmd == "camera_restore":
        if v.camera is not None:
            v.camera.cut_until_s = v.camera.nan_until_s = -math.inf
    elif cmd == "camera_reset":
        if v.camera is not None:
            st = v.plant.state
            v.camera.relocalise(v.t_s, st.p_enu_m, st.v_enu_m_s, st.q_enu_flu, st.omega_flu_rad_s)
    elif cmd == "camera_reboot":
        if v.camera is None:
            return {"ok": False, "error": "camera disabled (camera.enabled: false)"}
        st = v.plant.state
        v.camera.reboot(v.t_s, v.mono_us(v.t_s), st.p_enu_m, st.v_enu_m_s, st.q_enu_flu, st.omega_flu_rad_s)
    elif cmd == "shutdown":
        v.stop()
    else:
        return {"ok": False, "error": f"unknown cmd {cmd!r}; known: status, attach_payload, release_payload, "
                                      "set_wind, camera_cut, camera_restore, camera_reset, camera_reboot, shutdown"}
    v.event("control", json.dumps(req))
    return {"ok": True, "t_s": v.t_s}


class ControlEndpoint(asyncio.DatagramProtocol):
    """The endpoint's socket: each datagram is one request, answered to its sender."""

    def __init__(self, vehicle: Vehicle):
        self.vehicle = vehicle
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            reply = control_request(self.vehicle, json.loads(data))
        except (ValueError, KeyError, TypeError) as exc:
            reply = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        self.transport.sendto(json.dumps(reply).encode(), addr)
