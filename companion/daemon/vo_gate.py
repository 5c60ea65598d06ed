"""`VoGate`: which VO poses the estimate takes (moved out of companion.daemon.vo_sources, which re-exports it).

It rejects NaN/inf, a velocity above ``max_speed_m_s`` and a jump without a reset (never taken
as motion, however long the rejections last: `GateLimits`); a reset_counter change is accepted
and flagged (the estimate re-bases, see ``companion.daemon.estimate``) only with a bounded jump
and at a bounded rate. The arithmetic of a check is on Python floats (numpy's per-call cost on
3-vectors was most of it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from companion.control.elementwise import as_floats
from companion.daemon.config import VoConfig
from companion.validate import default_of

if TYPE_CHECKING:
    from companion.daemon.vo_sources import VoPose


@dataclass(frozen=True)
class GateLimits:
    """What `VoGate` accepts: a pose more than ``max_jump_m + max_speed_m_s * min(dt, jump_dt_max_s)``
    from where the last accepted pose's velocity puts it needs a reset (``dt``: since that pose; the
    cap keeps a run of rejected samples from widening the allowance until a jump fits); a velocity
    above ``max_speed_m_s`` is never accepted; a reset is accepted only with a jump of at most
    ``reset_max_jump_m`` from the last accepted pose and at least ``reset_min_interval_s`` (capture
    time) after the previous accepted reset. After a dropout (no pose rejected for a jump since the
    last accepted one) the vehicle may really have moved: the allowance is then uncapped. Poses that
    jumped are taken again (``reacquired``) only when the caller allows it (on the ground,
    disarmed) and they have agreed with each other for ``reacquire_after_s``."""

    max_jump_m: float = default_of(VoConfig, "max_jump_m")  # declared once: vo.gate.* in the daemon config
    max_speed_m_s: float = default_of(VoConfig, "max_speed_m_s")
    min_quality: int = 1
    reset_max_jump_m: float = default_of(VoConfig, "reset_max_jump_m")
    reset_min_interval_s: float = default_of(VoConfig, "reset_min_interval_s")
    jump_dt_max_s: float = default_of(VoConfig, "jump_dt_max_s")
    reacquire_after_s: float = default_of(VoConfig, "reacquire_after_s")

    @staticmethod
    def of(cfg: VoConfig) -> "GateLimits":
        """The limits of a daemon config's ``vo.gate``."""
        return GateLimits(cfg.max_jump_m, cfg.max_speed_m_s, reset_max_jump_m=cfg.reset_max_jump_m,
                          reset_min_interval_s=cfg.reset_min_interval_s, jump_dt_max_s=cfg.jump_dt_max_s,
                          reacquire_after_s=cfg.reacquire_after_s)


class VoGate:
    """Accepts or rejects poses in order. Returns (accepted, reason); reason "reset" marks a re-base.

    A reset_counter change is the sender saying "new VO world": the estimate re-bases and PX4 is
    told. Since a reset moves the estimate's frame, it is the strongest thing a VO sender can do,
    so it is bounded: the jump from the last accepted pose (``reset_max_jump_m``), the velocity
    (``max_speed_m_s``, as for every pose) and the rate (``reset_min_interval_s``). A rejected
    reset leaves the gate on the old world: later poses of the new world are judged as resets again
    (accepted once they satisfy the bounds; if they never do, VO goes stale and its failsafe acts).
    A jump without a reset is never taken as motion (`GateLimits`): in flight VO goes stale and its
    failsafe lands; on the ground the consistent new poses are ``reacquired`` (reason starts so).
    """

    def __init__(self, limits: GateLimits = GateLimits()) -> None:
        self.limits = limits
        self._last: VoPose | None = None
        self._last_reset_us: int | None = None
        self._chain: tuple[int, VoPose] | None = None  # (first capture us, last pose) of agreeing jumped poses
        self.rejected = 0
        self.resets_rejected = 0
        self.jumps_rejected = 0
        self.reacquired = 0

    def _reject(self, reason: str, reset: bool = False) -> tuple[bool, str]:
        self.rejected += 1
        self.resets_rejected += int(reset)
        return False, reason

    def _allowed_m(self, dt_s: float, capped: bool) -> float:
        lim = self.limits
        return lim.max_jump_m + lim.max_speed_m_s * (min(dt_s, lim.jump_dt_max_s) if capped else dt_s)

    def _jumped(self, pose: VoPose, text: str, may_reacquire: bool) -> tuple[bool, str]:
        """A pose that jumped from the last accepted one: rejected, or (on the ground) reacquired once the
        jumped poses have agreed with each other for ``reacquire_after_s``."""
        chain = self._chain
        if chain is not None:
            dt_s = (pose.capture_time_us - chain[1].capture_time_us) * 1e-6
            agrees = dt_s > 0 and _dist(as_floats(pose.p_enu_m), as_floats(chain[1].p_enu_m)) <= self._allowed_m(dt_s, True)
            chain = (chain[0], pose) if agrees else None
        self._chain = chain or (pose.capture_time_us, pose)
        agreed_s = (pose.capture_time_us - self._chain[0]) * 1e-6
        if may_reacquire and agreed_s >= self.limits.reacquire_after_s:
            self._last, self._chain = pose, None
            self.reacquired += 1
            return True, f"reacquired on the ground after {agreed_s:.2f} s of agreeing poses ({text})"
        self.jumps_rejected += 1
        return self._reject(text)

    def check(self, pose: VoPose, may_reacquire: bool = False) -> tuple[bool, str]:
        """``may_reacquire``: poses that jumped may be taken again (the vehicle is on the ground, disarmed)."""
        lim = self.limits
        if not pose.is_finite():
            return self._reject("non-finite")
        if 0 <= pose.quality < lim.min_quality:
            return self._reject(f"quality {pose.quality} < {lim.min_quality}")
        vx, vy, vz = as_floats(pose.v_enu_m_s)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        last = self._last
        reset = last is not None and pose.reset_counter != last.reset_counter
        if speed > lim.max_speed_m_s:
            return self._reject(f"velocity {speed:.2f} m/s > max_speed_m_s {lim.max_speed_m_s:g}", reset)
        if last is not None:
            dt_s = (pose.capture_time_us - last.capture_time_us) * 1e-6
            if dt_s <= 0:
                return self._reject(f"capture time not increasing ({dt_s * 1e3:.1f} ms)", reset)
            if not reset:
                (lx, ly, lz), (lvx, lvy, lvz) = as_floats(last.p_enu_m), as_floats(last.v_enu_m_s)
                p_pred = (lx + 0.5 * (lvx + vx) * dt_s, ly + 0.5 * (lvy + vy) * dt_s,
                          lz + 0.5 * (lvz + vz) * dt_s)  # where its velocity puts it
                jump_m = _dist(as_floats(pose.p_enu_m), p_pred)
                allowed_m = self._allowed_m(dt_s, capped=self._chain is not None)
                if jump_m > allowed_m:
                    return self._jumped(pose, f"jump {jump_m:.2f} m in {dt_s * 1e3:.0f} ms without reset "
                                              f"(allowed {allowed_m:.2f} m)", may_reacquire)
            else:
                jump_m = _dist(as_floats(pose.p_enu_m), as_floats(last.p_enu_m))
                if jump_m > lim.reset_max_jump_m:
                    return self._reject(f"reset with a jump of {jump_m:.2f} m > reset_max_jump_m "
                                        f"{lim.reset_max_jump_m:g}", True)
                if self._last_reset_us is not None:
                    since_s = (pose.capture_time_us - self._last_reset_us) * 1e-6
                    if since_s < lim.reset_min_interval_s:
                        return self._reject(f"reset {since_s:.3f} s after the previous one < reset_min_interval_s "
                                            f"{lim.reset_min_interval_s:g}", True)
                self._last_reset_us = pose.capture_time_us
        self._last, self._chain = pose, None
        return True, "reset" if reset else "ok"


def _dist(a, b) -> float:
    """|a - b| of two 3-vectors of floats (m)."""
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)
