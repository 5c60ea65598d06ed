"""THE table of fault cases: what each injects, what the product must do (``expected``), and,
where it does not do that yet, why (``xfail``: tests/faults holds the case as a strict expected
failure with this reason). When a fix lands, the case's measured outcome becomes ``expected``,
the strict xfail turns into a failure (XPASS), and the fix's author deletes the ``xfail`` text
here: nothing else changes.

Order matters: cases run in this order on one rig, in as few flights as the outcomes allow
(a case that ends the flight is followed by a new take-off). ``soak``: only with ``--soak``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from companion.benchmarks.faults import cases as c
from companion.benchmarks.faults.judge import FAILED_SAFE, SURVIVED


@dataclass(frozen=True)
class Case:
    name: str
    injects: str
    expected: str
    run: Callable | None  # None: a result of the case named ``part_of``
    xfail: str | None = None
    xfail_strict: bool = True  # False only where the outcome was seen to vary between runs (the reason says so)
    flight: bool = True  # needs the vehicle hovering under the daemon (else: runs wherever the last case left it)
    soak: bool = False
    part_of: str | None = None
    exact: bool = False  # the outcome must be ``expected`` itself, not better (a better one would hide a fault)


CASES: tuple[Case, ...] = (
    # --- VO (camera datagrams through the proxy)
    Case("vo_dropout_50ms", "no VIO datagrams for 50 ms", SURVIVED, c.proxy_fault("vo", "silence", 0.05)),
    Case("vo_dropout_300ms", "no VIO datagrams for 300 ms", SURVIVED, c.proxy_fault("vo", "silence", 0.3)),
    Case("vo_nan", "every VIO value NaN for 200 ms", SURVIVED, c.vo_nonfinite("nan", 0.2)),
    Case("vo_inf", "position/velocity/rate +inf for 200 ms", SURVIVED, c.vo_nonfinite("inf", 0.2)),
    Case("vo_jump_reset", "VIO relocalises: +1.0/+0.5 m with a new reset_counter (stays)", SURVIVED,
         c.proxy_fault("vo", "offset", 0.05, offset_m=[1.0, 0.5, 0.0], reset=True, persist=True)),
    Case("vo_stamp_repeat", "capture time repeated for 300 ms", SURVIVED, c.proxy_fault("vo", "stamp_repeat", 0.3)),
    Case("vo_stamp_back", "capture time 0.5 s back for 300 ms", SURVIVED,
         c.proxy_fault("vo", "stamp_back", 0.3, back_s=0.5)),
    Case("vo_stamp_future", "capture time 190 ms ahead for 1 s", SURVIVED,
         c.proxy_fault("vo", "stamp_future", 1.0, ahead_s=0.19)),
    Case("vo_rate_10hz", "VIO rate falls to 10 Hz for 3 s", SURVIVED, c.proxy_fault("vo", "rate", 3.0, hz=10)),
    # --- the vehicle's world and the companion's resources
    Case("actuator_saturation", "at 3 m, a payload 2 % past the thrust cap for 1.5 s (on over 3 s, off over 4 s)", SURVIVED,
         c.saturation),
    Case("link_flood", "3 s of valid MAVLink frames from a stranger (up to 100k/s)", SURVIVED, c.flood),
    # --- the MAVLink link (both directions through the proxy)
    Case("link_silence_0.5s", "link silent both ways for 0.5 s", SURVIVED, c.proxy_fault("link", "silence", 0.5)),
    Case("link_loss_1pct", "1 % datagram loss both ways for 3 s", SURVIVED, c.proxy_fault("link", "loss", 3.0, p=0.01)),
    Case("link_loss_10pct", "10 % loss for 3 s", SURVIVED, c.proxy_fault("link", "loss", 3.0, p=0.10)),
    Case("link_loss_30pct", "30 % loss for 3 s", SURVIVED, c.proxy_fault("link", "loss", 3.0, p=0.30)),
    Case("link_duplicate", "every datagram twice for 3 s", SURVIVED, c.proxy_fault("link", "dup", 3.0)),
    Case("link_reorder", "datagrams swapped in pairs for 3 s", SURVIVED, c.proxy_fault("link", "reorder", 3.0)),
    Case("engage_after_loss", "on the ground after the lossy-link cases: preflight passes, engage is possible",
         SURVIVED, c.engage_after_loss, flight=False),
    # --- untrusted input and flight-ending faults (each may end a flight)
    Case("vo_spoof", "a second VIO sender for 2 s: 1 kHz, 3 ms newer than the camera, 1 mm further each", SURVIVED,
         c.spoof),
    # failed safe, not survived: a jump without a reset_counter change is never taken as motion (VoGate caps the
    # allowance's dt at jump_dt_max_s and gates against the velocity's prediction), so a VIO that stays 1 m off
    # goes stale in flight and the VO-stale failsafe lands; flying on a world that jumped without saying so is
    # what a flight stack must not do. On the ground the agreeing new poses are re-acquired (vo_reacquired).
    Case("vo_jump_no_reset", "VIO jumps +1.0 m without a reset_counter change (stays)", FAILED_SAFE,
         c.proxy_fault("vo", "offset", 0.05, offset_m=[1.0, 0.0, 0.0], reset=False, persist=True)),
    Case("geofence_reference", "a setpoint 3 m outside the geofence uploaded in flight", SURVIVED,
         c.geofence_reference),
    Case("vo_dropout_3s", "no VIO datagrams for 3 s", FAILED_SAFE, c.proxy_fault("vo", "silence", 3.0)),
    # failed safe by PX4's offboard-loss Land to touchdown: the daemon hands the vehicle to PX4 after 0.8 x
    # COM_OF_LOSS_T of silence and streams nothing until an engage, so the returning link cannot end PX4's
    # failsafe (it would: the mode fallback clears when the setpoints are fresh, PX4 flies OFFBOARD again)
    Case("link_silence_3s", "link silent both ways for 3 s", FAILED_SAFE, c.link_silence(3.0), exact=True),
    Case("daemon_sigterm", "SIGTERM to the daemon in flight", FAILED_SAFE, c.sigterm),
    Case("daemon_sigkill", "SIGKILL to the daemon in flight", FAILED_SAFE, c.sigkill),
    Case("daemon_restart", "the restart after the SIGKILL, by the unit's Restart=/RestartSec=", SURVIVED, None,
         part_of="daemon_sigkill"),
    Case("vehicle_reboot", "PX4 (the mock) killed and started again mid-flight", FAILED_SAFE, c.vehicle_reboot),
    Case("disk_full", "the recording disk full for 3 s (last: it may stop the recording)", SURVIVED, c.disk_full),
    # --- configuration
    Case("gains_out_of_range", "a controller file with lambda_x = -1.1", FAILED_SAFE, c.gains_out_of_range,
         flight=False),
    Case("gains_below_margins", "a controller file with K2_xy = 0.2 (x/y loop unstable)", FAILED_SAFE,
         c.gains_below_margins, flight=False),
    # --- soaks (--soak)
    Case("soak_vo_dropout_300ms_x20", "20 VIO dropouts of 300 ms", SURVIVED,
         c.repeated("vo", "silence", 0.3, 20), soak=True),
    Case("soak_link_loss_10pct_60s", "10 % link loss for 60 s", SURVIVED, c.proxy_fault("link", "loss", 60.0, p=0.10),
         soak=True),
)

BY_NAME = {case.name: case for case in CASES}


def select(only: list[str] | None = None, soak: bool = False) -> list[Case]:
    """The cases to run, in table order: ``only`` by name (an unknown one raises), else all but the
    soaks unless ``soak``. A result that another case produces brings that case along."""
    if only:
        unknown = [n for n in only if n not in BY_NAME]
        if unknown:
            raise ValueError(f"unknown fault {unknown[0]!r}; known: {', '.join(BY_NAME)}")
        wanted = set(only) | {BY_NAME[n].part_of for n in only if BY_NAME[n].part_of}
        return [case for case in CASES if case.name in wanted]
    return [case for case in CASES if soak or not case.soak]
