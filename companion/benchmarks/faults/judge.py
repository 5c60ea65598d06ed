"""Judging one fault on the rig: survived, failed safe or not survived, from the mock's ground
truth (position, speed, nav state, arming) and the daemon's status and records.

- **survived**: after the fault the vehicle is back within ``tol_m`` of where it hovered before
  (true position), hovering, in OFFBOARD under the engaged daemon with no failsafe, for
  ``hold_s``; and it never strayed more than ``dev_m`` from there. ``recover_s``: from the
  fault's onset to the start of that window.
- **failed safe**: the vehicle came down in a controlled way (PX4 Land/Descend or the daemon's
  LAND), landed and disarmed, touching down slower than ``TOUCHDOWN_M_S`` and within ``land_dev_m``
  (horizontally) of its hover point; or a bad input was refused before it could fly. ``recover_s``:
  onset to landed-and-disarmed. A landing that PX4 breaks off by itself (its offboard-loss Land
  cleared when the setpoints come back) and that ends back in OFFBOARD under the daemon, at its
  hover point again, is failed safe too (PX4's failsafe flew the vehicle; the detail says how long);
  ``recover_s`` is then the time until it was back.
- **not survived**: anything else (strayed, crashed, a process died, no recovery before the
  guard, which is a hang guard, not a speed requirement).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from companion.procs import ProcessExited, wait_until

SURVIVED, FAILED_SAFE, NOT_SURVIVED = "survived", "failed_safe", "not_survived"
OUTCOMES = (SURVIVED, FAILED_SAFE, NOT_SURVIVED)  # best first


def at_least(outcome: str, expected: str) -> bool:
    """Is ``outcome`` as good as ``expected`` or better (survived > failed_safe > not_survived)?"""
    return OUTCOMES.index(outcome) <= OUTCOMES.index(expected)
#: a touchdown faster than this (m/s, true vertical speed) is a crash, not a landing
TOUCHDOWN_M_S = 1.5
LANDING_NAV = ("Land", "Descend")


@dataclass
class Result:
    fault: str
    outcome: str
    recover_s: float | None
    records_lost: int | None
    detail: str = ""
    expected: str = ""
    # for the records pass after the run (not printed): the window [t0, t1] (ns) whose loops count
    window: tuple[int, int] | None = None
    extra: dict = field(default_factory=dict)

    def public(self) -> dict:
        d = asdict(self)
        d.pop("window")
        if self.recover_s is not None:
            d["recover_s"] = round(self.recover_s, 3)
        return d


def deviation(rig, anchor: np.ndarray, t0_ns: int, t1_ns: int, horizontal: bool = False) -> float:
    """The largest true distance from ``anchor`` between ``t0_ns`` and ``t1_ns`` (m); ``horizontal``:
    in x/y only (a landing comes down by its height)."""
    n = 2 if horizontal else 3
    d = [float(np.linalg.norm(np.subtract(s.data["p_enu_m"][:n], anchor[:n]))) for s in rig.since(t0_ns)
         if s.t_ns <= t1_ns]
    return max(d) if d else 0.0


def touchdown_speed(rig, t_ground_ns: int) -> float:
    """The largest true downward speed in the 1.5 s before ``t_ground_ns`` (m/s)."""
    v = [-s.data["v_enu_m_s"][2] for s in rig.since(t_ground_ns - 1_500_000_000) if s.t_ns <= t_ground_ns]
    return max(v) if v else 0.0


def landing_seen(rig, t0_ns: int) -> bool:
    return any(s.data["nav_state"] in LANDING_NAV for s in rig.since(t0_ns)) or any(
        s.data["mode"] == "landing" for s in rig.dsince(t0_ns))


def failsafe_during(rig, t_on_ns: int) -> str | None:
    """A PX4 Land/Descend between the fault's onset and now that has ended already (the ground truth's
    history: ``watch`` starts when the fault is over, and a failsafe Land that the returning link cleared
    within a sample or two is not in the latest sample), or None."""
    seen = [s for s in rig.since(t_on_ns) if s.data["nav_state"] in LANDING_NAV]
    if not seen or rig.samples[-1].data["nav_state"] in LANDING_NAV:
        return None
    return (f"{seen[0].data['nav_state']} from {(seen[0].t_ns - t_on_ns) * 1e-9:.1f} s to "
            f"{(seen[-1].t_ns - t_on_ns) * 1e-9:.1f} s after the onset, then back in {rig.samples[-1].data['nav_state']}")


def watch(rig, name: str, anchor: np.ndarray, t_on_ns: int, *, tol_m: float = 0.2, dev_m: float = 0.5,
          land_dev_m: float = 1.5, hold_s: float = 1.0, guard_s: float = 40.0, after_ns: int | None = None) -> Result:
    """After a fault (its onset ``t_on_ns``; recovery counted from ``after_ns``, default the onset):
    until recovered, or landed, or the guard; the outcome by the rules of the module docstring."""
    after_ns = t_on_ns if after_ns is None else after_ns
    deadline = time.monotonic() + guard_s
    window_start: int | None = None
    interludes: list[str] = [interlude] if (interlude := failsafe_during(rig, t_on_ns)) else []
    while True:
        rig.stack.check_alive()
        s = rig.samples[-1]
        m, d = s.data, rig.daemon()
        if (m["nav_state"] in LANDING_NAV or not m["armed"] or (d and d["mode"] == "landing")):
            t_land = s.t_ns
            ended = wait_until(lambda: ("ground" if rig.on_ground() else "resumed" if rig.flying() else None),
                               guard_s, "landed, or back under the daemon", watch=rig.stack, interval_s=0.05)
            if ended == "ground":
                return landed(rig, name, anchor, t_on_ns, rig.wait_grounded(), land_dev_m)
            interludes.append(f"{m['nav_state']} for {(time.monotonic_ns() - t_land) * 1e-9:.1f} s, then back in "
                              f"OFFBOARD under the daemon")
            window_start = None
            continue
        near = float(np.linalg.norm(np.subtract(m["p_enu_m"], anchor))) <= tol_m
        ok = (near and s.t_ns >= after_ns and rig.flying() and np.linalg.norm(m["v_enu_m_s"]) < 0.3
              and rig.dstat[-1].t_ns >= after_ns and d["vo_ok"] and d["vehicle_link_ok"])
        if not ok:
            window_start = None
        elif window_start is None:
            window_start = s.t_ns
        elif (s.t_ns - window_start) * 1e-9 >= hold_s:
            dev = deviation(rig, anchor, t_on_ns, s.t_ns)
            rec = (window_start - t_on_ns) * 1e-9
            if interludes:  # PX4's failsafe fired (it flew the vehicle meanwhile), then cleared
                return Result(name, FAILED_SAFE, rec, None, "PX4 failed safe: " + "; ".join(interludes)
                              + f"; back within {tol_m} m of its hover point ({dev:.2f} m at most away)",
                              window=(t_on_ns, s.t_ns), extra={"deviation_m": dev, "interludes": interludes})
            if dev > dev_m:
                return Result(name, NOT_SURVIVED, rec, None, f"recovered, but strayed {dev:.2f} m (> {dev_m} m) from "
                              f"its hover point", window=(t_on_ns, s.t_ns), extra={"deviation_m": dev})
            return Result(name, SURVIVED, rec, None, f"back within {tol_m} m, strayed at most {dev:.2f} m",
                          window=(t_on_ns, s.t_ns), extra={"deviation_m": dev})
        if time.monotonic() > deadline:
            dev = deviation(rig, anchor, t_on_ns, s.t_ns)
            return Result(name, NOT_SURVIVED, None, None,
                          f"no recovery within the {guard_s:.0f} s guard: {m['nav_state']}, daemon "
                          f"{d and d['mode']}/{d and d['failsafe']}, {dev:.2f} m from its hover point",
                          window=(t_on_ns, s.t_ns), extra={"deviation_m": dev})
        time.sleep(0.05)


def landed(rig, name: str, anchor: np.ndarray, t_on_ns: int, t_ground_ns: int, land_dev_m: float = 1.5,
           why: str = "") -> Result:
    """The vehicle is on the ground and disarmed since ``t_ground_ns``: a controlled landing or not."""
    dev = deviation(rig, anchor, t_on_ns, t_ground_ns, horizontal=True)
    vz = touchdown_speed(rig, t_ground_ns)
    rec = (t_ground_ns - t_on_ns) * 1e-9
    extra = {"deviation_m": dev, "touchdown_m_s": vz}
    how = "LAND" if landing_seen(rig, t_on_ns) else "no LAND seen"
    if vz > TOUCHDOWN_M_S:
        return Result(name, NOT_SURVIVED, rec, None, f"crashed: touchdown at {vz:.2f} m/s ({how})",
                      window=(t_on_ns, t_ground_ns), extra=extra)
    if dev > land_dev_m:
        return Result(name, NOT_SURVIVED, rec, None, f"landed ({how}) {dev:.2f} m (> {land_dev_m} m) beside its "
                      f"hover point", window=(t_on_ns, t_ground_ns), extra=extra)
    if how != "LAND":
        return Result(name, NOT_SURVIVED, rec, None, "on the ground without a landing (fell?)",
                      window=(t_on_ns, t_ground_ns), extra=extra)
    return Result(name, FAILED_SAFE, rec, None, f"landed ({how}{why}), {dev:.2f} m beside its hover point, touchdown "
                  f"{vz:.2f} m/s", window=(t_on_ns, t_ground_ns), extra=extra)


def harness_failure(name: str, exc: BaseException, t_on_ns: int | None) -> Result:
    """A case that ended in an exception: a process that died is the product's failure."""
    kind = "a process exited" if isinstance(exc, ProcessExited) else type(exc).__name__
    text = str(exc).splitlines()[0] if str(exc) else ""
    return Result(name, NOT_SURVIVED, None, None, f"{kind}: {text}"[:300],
                  window=None if t_on_ns is None else (t_on_ns, time.monotonic_ns()))


def finite_or_none(x):
    return x if x is not None and math.isfinite(x) else None
