"""What mission scripts use: MAVSDK for the vehicle, the daemon's control socket for the reference.

A mission script reads like the flight, as MAVSDK's examples do::

    import asyncio
    from companion.client import Drone
    from companion.missions import load_mission

    async def run():
        mission = load_mission("configs/missions/circle.yaml")
        async with Drone(mavlink_url="udpin://0.0.0.0:14541",
                         daemon_url="unix:/run/companion/control.sock") as drone:
            await drone.connect()
            await drone.wait_ready()          # VO flowing, PX4's local position valid
            await drone.arm()
            await drone.takeoff(mission)      # Neural-FxSMC flies it from rest, ramped
            for leg in mission.legs:
                await drone.fly(leg)
            await drone.land()
            await drone.disarm()

    asyncio.run(run())

Who does what:

- MAVSDK (>= 4, the native library) connects to the vehicle (through `companion router`),
  arms, disarms, and reads telemetry (position, armed, landed state, STATUSTEXT).
- The daemon (`companion run`) owns the setpoint stream: it flies the reference it is given,
  and it, not MAVSDK, requests OFFBOARD (MAVSDK's ``offboard.start`` would stream its own
  setpoints and fight the daemon's). The client uploads each reference (a
  ``companion.trajectory`` spec) and asks the daemon to engage, land or abort, over the
  daemon's JSON-lines control socket (``docs/daemon.md``).
- "Ready" is not MAVSDK's ``health.is_local_position_ok``, which PX4 never sets on vision
  alone (its SYS_STATUS has no vision bits). It is the daemon's report that VO flows and PX4's
  ESTIMATOR_STATUS saying the local position is valid: attitude, horizontal velocity, relative
  horizontal position and vertical position, the flags EKF2 sets from
  ``isLocalHorizontalPositionValid()`` / ``isVerticalAidingActive()``
  (PX4-Autopilot ``src/modules/ekf2/EKF/ekf_helper.cpp``, ``Ekf::get_ekf_soln_status``).

Every failure raises `MissionAborted` or `VehicleError` saying what failed and what the vehicle
said (its last STATUSTEXT messages and the daemon's reply).
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import time
from dataclasses import dataclass, field
from typing import Any, Awaitable, Callable

import numpy as np

from companion import frames
from companion.missions import Leg, Mission

#: ESTIMATOR_STATUS flags that make PX4's local position valid (module docstring).
ESTIMATOR_ATTITUDE = 1
ESTIMATOR_VELOCITY_HORIZ = 2
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_POS_VERT_ABS = 32
LOCAL_POSITION_FLAGS = ESTIMATOR_ATTITUDE | ESTIMATOR_VELOCITY_HORIZ | ESTIMATOR_POS_HORIZ_REL | ESTIMATOR_POS_VERT_ABS


class VehicleError(RuntimeError):
    """A vehicle or daemon request that failed; the message says what and what the vehicle said."""


class MissionAborted(VehicleError):
    """The mission was stopped (error bound exceeded, failsafe, vehicle left the daemon's control)."""


# --------------------------------------------------------------------------- daemon socket
class DaemonControl:
    """The daemon's control socket: one JSON object per line each way (``docs/daemon.md``).

    ``url`` is ``unix:/path/to/socket`` or ``tcp://127.0.0.1:PORT``. Each request is
    ``{"cmd": NAME, ...}``; the reply carries ``"ok": true`` or ``"ok": false, "error": "..."``.
    """

    def __init__(self, url: str, timeout_s: float = 5.0):
        self.url, self.timeout_s = url, timeout_s
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None
        self._lock = asyncio.Lock()

    async def open(self) -> None:
        try:
            if self.url.startswith("unix:"):
                self._reader, self._writer = await asyncio.wait_for(
                    asyncio.open_unix_connection(self.url[len("unix:"):]), self.timeout_s)
            elif self.url.startswith("tcp://"):
                host, _, port = self.url[len("tcp://"):].rpartition(":")
                self._reader, self._writer = await asyncio.wait_for(
                    asyncio.open_connection(host, int(port)), self.timeout_s)
            else:
                raise VehicleError(f"daemon url {self.url!r}: expected unix:/PATH or tcp://127.0.0.1:PORT")
        except (OSError, asyncio.TimeoutError) as exc:
            raise VehicleError(f"cannot reach the daemon's control socket {self.url}: {exc!r}; is `companion run` running?") from exc

    async def request(self, cmd: str, **fields: Any) -> dict:
        """Send one request and return the reply; raises `VehicleError` on ``ok: false``."""
        if self._writer is None:
            await self.open()
        async with self._lock:
            try:
                self._writer.write((json.dumps({"cmd": cmd, **fields}) + "\n").encode())
                await self._writer.drain()
                line = await asyncio.wait_for(self._reader.readline(), self.timeout_s)
            except (OSError, asyncio.TimeoutError) as exc:
                self._writer = None
                raise VehicleError(f"daemon {cmd!r}: no reply from {self.url} ({exc!r})") from exc
        if not line:
            self._writer = None
            raise VehicleError(f"daemon {cmd!r}: the daemon closed the control socket {self.url}")
        reply = json.loads(line)
        if not reply.get("ok", False):
            raise VehicleError(f"daemon refused {cmd!r}: {reply.get('error', reply)}")
        return reply

    async def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            try:
                await self._writer.wait_closed()
            except OSError:
                pass
            self._writer = None


# --------------------------------------------------------------------------- progress
@dataclass(frozen=True)
class Progress:
    """One progress sample while flying (ENU metres, mission frame).

    ``p_enu_m`` / ``ref_p_enu_m`` / ``error_m``: the daemon's estimate, reference and their
    distance; ``thrust_norm``: the thrust PX4 reports as commanded (ATTITUDE_TARGET, 0..1);
    ``px4_p_enu_m``: PX4's own local position (MAVSDK), converted from NED.
    """

    phase: str
    t_s: float
    duration_s: float
    p_enu_m: np.ndarray
    ref_p_enu_m: np.ndarray
    error_m: float
    thrust_norm: float
    px4_p_enu_m: np.ndarray
    daemon_mode: str
    failsafe: str = "none"


@dataclass
class PhaseSummary:
    name: str
    duration_s: float
    samples: int = 0
    sum_e2: float = 0.0
    max_error_m: float = 0.0

    @property
    def rmse_m(self) -> float:
        return math.sqrt(self.sum_e2 / self.samples) if self.samples else float("nan")


# --------------------------------------------------------------------------- the drone
@dataclass
class Drone:
    """A vehicle flown by the daemon, driven by a mission script (module docstring).

    ``mavlink_url``: where MAVSDK listens for the vehicle (the router's MAVSDK endpoint),
    MAVSDK 4 syntax, e.g. ``udpin://0.0.0.0:14541``. ``daemon_url``: the daemon's control
    socket. ``on_progress`` is called about ``progress_hz`` times a second while flying.
    """

    mavlink_url: str
    daemon_url: str
    on_progress: Callable[[Progress], None] | None = None
    progress_hz: float = 5.0
    statustext: collections.deque = field(default_factory=lambda: collections.deque(maxlen=8))
    summaries: list[PhaseSummary] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.daemon = DaemonControl(self.daemon_url)
        self._mavsdk = None
        self.system = None
        self._tasks: list[asyncio.Task] = []
        self.p_enu_m = np.full(3, np.nan)
        self.armed = False
        self.landed_state = "UNKNOWN"
        self.flight_mode = "UNKNOWN"
        self.estimator_flags: int | None = None
        self.thrust_norm = float("nan")
        self._t_position = -math.inf

    async def __aenter__(self) -> "Drone":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    # ------------------------------------------------------------------ connection
    async def connect(self, timeout_s: float = 30.0) -> None:
        """Connect MAVSDK to the vehicle and the client to the daemon; start telemetry."""
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        _quiet_mavsdk_logs()
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            await self._mavsdk.add_any_connection(self.mavlink_url)
        except Exception as exc:
            raise VehicleError(f"MAVSDK cannot open {self.mavlink_url}: {exc}") from exc
        self.system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if self.system is None:
            raise VehicleError(f"no autopilot heard on {self.mavlink_url} within {timeout_s} s "
                               "(is the router running with an endpoint to this port?)")
        self.action = ActionAsync(self.system)
        self.telemetry = TelemetryAsync(self.system)
        self.direct = MavlinkDirectAsync(self.system)
        await self.daemon.open()
        for coro in (self._watch_position(), self._watch_armed(), self._watch_landed(),
                     self._watch_mode(), self._watch_statustext(),
                     self._watch_field("ESTIMATOR_STATUS", "flags", int, "estimator_flags"),
                     self._watch_field("ATTITUDE_TARGET", "thrust", float, "thrust_norm")):
            self._tasks.append(asyncio.ensure_future(coro))

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        self._tasks.clear()
        await self.daemon.close()
        if self._mavsdk is not None:
            self._mavsdk.destroy()
            self._mavsdk = None

    async def _watch_position(self) -> None:
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            p = pv.position
            self.p_enu_m = frames.ned_to_enu(np.array([p.north_m, p.east_m, p.down_m]))
            self._t_position = time.monotonic()

    async def _watch_armed(self) -> None:
        async for armed in self.telemetry.subscribe_armed():
            self.armed = bool(armed)

    async def _watch_landed(self) -> None:
        async for state in self.telemetry.subscribe_landed_state():
            self.landed_state = state.name

    async def _watch_mode(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            self.flight_mode = mode.name

    async def _watch_statustext(self) -> None:
        async for st in self.telemetry.subscribe_status_text():
            self.statustext.append(f"{st.type.name}: {st.text}")

    async def _watch_field(self, message: str, key: str, convert, attr: str) -> None:
        """``self.<attr> = convert(<key> of each <message>)`` (MAVSDK's MavlinkDirect, JSON fields);
        a message without a readable ``key`` is skipped."""
        async for msg in self.direct.subscribe_message(message):
            try:
                setattr(self, attr, convert(json.loads(msg.fields_json)[key]))
            except (ValueError, KeyError, TypeError):
                continue

    def vehicle_said(self) -> str:
        return "; ".join(self.statustext) if self.statustext else "nothing (no STATUSTEXT)"

    # ------------------------------------------------------------------ steps of a flight
    async def status(self) -> dict:
        """The daemon's status (``docs/daemon.md``: mode, failsafe, vo_ok, error_m, eps_hat, ...)."""
        return (await self.daemon.request("status"))["status"]

    async def wait_ready(self, timeout_s: float = 30.0) -> dict:
        """Until the daemon reports VO flowing, its VO clock mapping converged (``status.vo_clock``; a
        daemon without one counts as converged) and PX4's ESTIMATOR_STATUS a valid local position."""
        deadline = time.monotonic() + timeout_s
        st: dict = {}
        while time.monotonic() < deadline:
            st = await self.status()
            clock_ok = (st.get("vo_clock") or {}).get("converged", True)
            if (st.get("vo_ok") and clock_ok and self.local_position_valid() and time.monotonic() - self._t_position < 1.0
                    and self.flight_mode != "UNKNOWN"):
                return st
            await asyncio.sleep(0.2)
        raise VehicleError(
            f"not ready after {timeout_s} s: daemon vo_ok={st.get('vo_ok')} (VO age {st.get('vo_age_s')} s, "
            f"{st.get('vo_rate_hz')} Hz, clock {st.get('vo_clock')}), PX4 ESTIMATOR_STATUS flags={self.estimator_flags} (need bits "
            f"{LOCAL_POSITION_FLAGS} set), MAVSDK position fresh={time.monotonic() - self._t_position < 1.0}, "
            f"flight mode {self.flight_mode}; "
            f"the vehicle said: {self.vehicle_said()}"
        )

    def local_position_valid(self) -> bool:
        flags = self.estimator_flags
        return flags is not None and flags & LOCAL_POSITION_FLAGS == LOCAL_POSITION_FLAGS

    async def arm(self, timeout_s: float = 5.0) -> None:
        """Arm with MAVSDK. After a landing PX4 stays in Land, where it refuses to arm: switch
        to Hold first (the daemon has set the global origin Hold needs on a vision-only vehicle)."""
        if self.flight_mode in ("LAND", "RETURN_TO_LAUNCH"):
            await self._action("hold (to leave Land before arming)", self.action.hold())
            await self._until(lambda: self.flight_mode == "HOLD", timeout_s, "the vehicle to report HOLD")
        await self._action("arm", self.action.arm())
        await self._until(lambda: self.armed, timeout_s, "the vehicle to report armed")

    async def disarm(self, timeout_s: float = 5.0) -> None:
        if self.armed:
            await self._action("disarm", self.action.disarm())
        await self._until(lambda: not self.armed, timeout_s, "the vehicle to report disarmed")

    async def takeoff(self, mission: Mission, engage_timeout_s: float = 15.0) -> PhaseSummary:
        """Engage the daemon (it streams, then requests OFFBOARD), then fly the take-off ramp.

        The vehicle is already armed (by `arm`, through MAVSDK), so the daemon takes over where
        it stands; the ramp is the mission's take-off reference (``takeoff_s``, from the
        vehicle's position to the first leg's first point), uploaded once the daemon is engaged.
        """
        reply = await self.daemon.request("engage")
        deadline = time.monotonic() + engage_timeout_s
        while (st := await self.status())["mode"] != "engaged":
            if st["mode"] not in ("engaging",) or time.monotonic() > deadline:
                raise VehicleError(f"engage: the daemon is {st['mode']!r} (vehicle {st['vehicle_mode']}, "
                                   f"armed={st['armed']}, failsafe {st['failsafe']}) {time.monotonic() - deadline + engage_timeout_s:.1f} s "
                                   f"after engage ({reply}); the vehicle said: {self.vehicle_said()}")
            await asyncio.sleep(0.1)
        spec = mission.takeoff_spec()
        leg = Leg(name="takeoff", duration_s=mission.takeoff.ramp_s + mission.takeoff.settle_s, trajectory=spec)
        return await self.fly(leg, mission, check_error=False)

    async def fly(self, leg: Leg, mission: Mission | None = None, check_error: bool = True) -> PhaseSummary:
        """Upload one leg's reference (the daemon starts it at once) and follow it for its duration."""
        reply = await self.daemon.request("upload", trajectory=dict(leg.trajectory))
        if not reply.get("started", False):
            raise VehicleError(f"{leg.name}: the daemon kept the trajectory pending instead of starting it ({reply})")
        return await self._follow(leg, mission.limits if mission is not None and check_error else None)

    async def land(self, timeout_s: float = 30.0) -> None:
        """Ask the daemon to land (PX4 AUTO.LAND); wait until PX4 reports the vehicle on the ground."""
        await self.daemon.request("land")
        await self._until(lambda: self.landed_state == "ON_GROUND", timeout_s,
                          "the vehicle to report ON_GROUND after landing")

    async def abort(self, reason: str) -> None:
        """Stop the trajectory and land (best effort: the daemon may be gone)."""
        with contextlib.suppress(VehicleError, OSError):
            await self.daemon.request("abort", reason=reason)

    # ------------------------------------------------------------------ helpers
    async def _action(self, what: str, coro: Awaitable) -> None:
        try:
            await coro
        except Exception as exc:  # mavsdk's ActionError carries the result (DENIED, TIMEOUT, ...)
            await asyncio.sleep(0.3)  # let the STATUSTEXT that explains it arrive
            raise VehicleError(f"{what} failed: {exc}; the vehicle said: {self.vehicle_said()}") from exc

    async def _until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not pred():
            if time.monotonic() > deadline:
                raise VehicleError(f"timed out after {timeout_s} s waiting for {what} (armed={self.armed}, "
                                   f"landed={self.landed_state}, mode={self.flight_mode}); the vehicle said: {self.vehicle_said()}")
            await asyncio.sleep(0.05)

    async def _follow(self, leg: Leg, limits=None) -> PhaseSummary:
        """Progress of the leg being flown, from the daemon's status, until its duration is over.

        Aborts (the daemon lands) when the daemon stops controlling (a failsafe's landing, a pilot
        takeover) or when the position error stays above ``limits.max_error_m`` for longer than
        ``limits.error_grace_s``. A failsafe the daemon rides out (VO stale for less than its
        grace time) is shown in the progress, not a reason to abort.
        """
        summary = PhaseSummary(leg.name, leg.duration_s)
        self.summaries.append(summary)
        t0 = time.monotonic()
        over_since = None
        period = 1.0 / self.progress_hz
        while (t := time.monotonic() - t0) < leg.duration_s:
            st = await self.status()
            if st["mode"] != "engaged":  # a failsafe that lands, a pilot takeover, a landing
                await asyncio.sleep(0.3)  # the STATUSTEXT that goes with it
                raise MissionAborted(f"{leg.name} at {t:.1f} s: the daemon is {st['mode']!r}, failsafe {st['failsafe']!r}, "
                                     f"vehicle {st['vehicle_mode']}; the vehicle said: {self.vehicle_said()}")
            err = st.get("error_m")
            err = float(err) if isinstance(err, (int, float)) else float("nan")
            if math.isfinite(err):
                summary.samples += 1
                summary.sum_e2 += err * err
                summary.max_error_m = max(summary.max_error_m, err)
            if self.on_progress is not None:
                ref = st.get("ref_p_enu_m")
                self.on_progress(Progress(leg.name, t, leg.duration_s, np.asarray(st["p_enu_m"], float),
                                          np.asarray(ref if ref is not None else [np.nan] * 3, float), err,
                                          self.thrust_norm, self.p_enu_m.copy(), st["mode"], st["failsafe"]))
            if limits is not None and math.isfinite(err) and err > limits.max_error_m:
                over_since = t if over_since is None else over_since
                if t - over_since > limits.error_grace_s:
                    await self.abort(f"{leg.name}: position error {err:.2f} m > {limits.max_error_m} m")
                    raise MissionAborted(f"{leg.name}: position error {err:.2f} m above limits.max_error_m = "
                                         f"{limits.max_error_m} for {t - over_since:.1f} s; aborted (the daemon lands). "
                                         f"The vehicle said: {self.vehicle_said()}")
            else:
                over_since = None
            await asyncio.sleep(max(0.0, period - ((time.monotonic() - t0) - t)))
        return summary


def _quiet_mavsdk_logs() -> None:
    """MAVSDK's own log goes to stdout by default: keep warnings and errors, on stderr only."""
    import sys

    from mavsdk import LogLevel, log_subscribe

    def handler(level, message, _file, _line):
        if level >= LogLevel.WARN:
            print(f"mavsdk {level.name.lower()}: {message}", file=sys.stderr, flush=True)
        return True  # handled: no default printing

    log_subscribe(handler)


async def fly_mission(drone: Drone, mission: Mission, ready_timeout_s: float = 30.0) -> list[PhaseSummary]:
    """The whole flight of a mission file: ready, arm, take off, every leg, land, disarm.

    On any failure after arming the daemon is told to abort (it lands) before the error is raised.
    """
    await drone.wait_ready(ready_timeout_s)
    await drone.arm()
    try:
        await drone.takeoff(mission)
        for leg in mission.legs:
            await drone.fly(leg, mission)
    except BaseException as exc:
        await drone.abort(f"mission {mission.name}: {type(exc).__name__}: {exc}")
        raise
    await drone.land()
    await drone.disarm()
    return drone.summaries
