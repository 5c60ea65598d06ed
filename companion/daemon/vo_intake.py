"""VO intake: what happens to a sample between the wire and `Daemon.on_pose`. Pure (no I/O, no clock read).

- *Who*: ODOMETRY is taken only from the configured VIO sender (``vo.mavlink.sysid``, default the
  vehicle's; ``vo.mavlink.compid``, default 197 MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY); any other
  sender's ODOMETRY is counted per (sysid, compid) and ignored.
- *Which address* (camera datagrams): the sender is pinned (``vo.udp.sender`` HOST:PORT, default
  the first sender seen, `SenderPin`); a datagram from any other address is counted per address
  (bounded) and dropped before it is decoded, with a ``vo_foreign_sender`` event at most every
  5 s (`companion.daemon.counters`). (MAVLink VO: the link pins the vehicle's address, and ODOMETRY is
  taken only from the configured sysid/compid.)
- *When*: the sender's stamp is mapped onto the companion's CLOCK_MONOTONIC by its
  `companion.daemon.vo_clock.VoClock` (TIMESYNC answers from the VIO component feed it too); camera
  datagrams are mapped the same way when ``vo.udp.clock: sender``.
- *Where*: a pose in a frame of arbitrary heading (ODOMETRY MAV_FRAME_LOCAL_FRD; every source
  with ``vo.yaw_align: always``) is rotated about z so that its heading is PX4's: the yaw
  ``PX4 - VIO`` is taken from the first sample once PX4's attitude is known (PX4 then fuses the
  forwarded poses without a heading jump, as after EKF2's EV yaw alignment), and taken again at
  an engage from the ground (`realign`), which the caller treats as a VO reset so that the
  estimate re-bases and PX4 is told (reset_counter). Until PX4's attitude is known such poses are
  not used.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from companion.frames import euler_from_quat, wrap_pi
from companion.daemon.counters import MAX_COUNTED_SENDERS, BoundedCounts, EventLimiter  # noqa: F401 (re-exported)
from companion.daemon.vo_clock import OneWayLimits, VoClock
from companion.daemon.vo_sources import VoPose, odometry_problem, pose_from_odometry, rotate_pose_yaw


def yaw_enu_of_q_ned_frd(q_ned_frd) -> float:
    """PX4's heading (ATTITUDE_QUATERNION, FRD in NED) as an ENU yaw (CCW from east); NaN if unknown."""
    q = np.asarray(q_ned_frd, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 0.5:
        return math.nan
    return float(wrap_pi(math.pi / 2 - float(euler_from_quat(q / np.linalg.norm(q))[2])))


class SenderPin:
    """The one address camera datagrams are accepted from: ``configured`` ("HOST:PORT") or, when
    None, the first sender seen. Others are counted (bounded) and rejected.

    A pin taken from the first sender (not a configured one) moves to a new sender only when the
    pinned one has sent nothing for ``repin_after_s`` and the caller allows it (``may_repin``: the
    daemon is not flying), so a camera driver restarted on a new source port is taken again on the
    ground; in flight the pin never moves (a silent camera is the VO failsafe's case)."""

    def __init__(self, configured: str | None = None, repin_after_s: float = 2.0) -> None:
        from companion.daemon.config import parse_host_port  # noqa: PLC0415

        self.pinned: tuple[str, int] | None = parse_host_port(configured) if configured else None
        self.configured = configured is not None
        self.repin_after_us = int(repin_after_s * 1e6)
        self.rejected = BoundedCounts()
        self.rejected_total = 0
        self.repins = 0
        self._last_ok_us: int | None = None
        self._events = EventLimiter()

    def check(self, addr, now_us: int, may_repin: bool = False) -> tuple[bool, str]:
        """Is the datagram from ``addr`` (host, port) accepted? And an event text ("" if none is due)."""
        addr = (str(addr[0]), int(addr[1]))
        if self.pinned is None:
            self.pinned, self._last_ok_us = addr, now_us
            return True, f"camera sender pinned to {addr[0]}:{addr[1]} (the first sender; vo.udp.sender)"
        if addr == self.pinned:
            self._last_ok_us = now_us
            return True, ""
        silent = self._last_ok_us is None or now_us - self._last_ok_us >= self.repin_after_us
        if may_repin and not self.configured and silent:
            old, self.pinned, self._last_ok_us = self.pinned, addr, now_us
            self.repins += 1
            return True, (f"camera sender re-pinned to {addr[0]}:{addr[1]}: {old[0]}:{old[1]} silent for "
                          f"{self.repin_after_us * 1e-6:g} s while not flying")
        self.rejected_total += 1
        self.rejected.add(f"{addr[0]}:{addr[1]}")
        if self._events.due(now_us):
            text = (f"datagram from {addr[0]}:{addr[1]} dropped: the camera is {self.pinned[0]}:{self.pinned[1]} "
                    f"({self.rejected_total} dropped so far)")
            return False, text
        return False, ""

    def stats(self) -> dict:
        return {"pinned": None if self.pinned is None else f"{self.pinned[0]}:{self.pinned[1]}",
                "configured": self.configured, "repins": self.repins,
                "rejected_total": self.rejected_total, "rejected": dict(self.rejected)}


class VoIntake:
    """Sender filter, clock mapping and yaw alignment for one configured VO source (``cfg``: VoConfig)."""

    def __init__(self, cfg, vehicle_sysid: int) -> None:
        self.cfg = cfg
        self.sysid = cfg.mavlink_sysid if cfg.mavlink_sysid is not None else vehicle_sysid
        self.compid = cfg.mavlink_compid
        identity = cfg.source == "replay" or (cfg.source == "udp" and cfg.udp_clock == "monotonic")
        self.clock = VoClock("identity" if identity else "sender", OneWayLimits(future_s=cfg.max_future_s))
        self.foreign = BoundedCounts()  # "sysid/compid" -> ODOMETRY ignored (bounded)
        self.foreign_total = 0
        self._foreign_events = EventLimiter()
        self.pin = SenderPin(cfg.udp_sender, cfg.udp_repin_after_s)  # camera datagrams: one sender
        self.yaw_align_rad: float | None = None
        self.align_resets = 0  # added to reset_counter: a re-alignment is a new VO frame for PX4

    # ------------------------------------------------------------------ who
    def is_vio(self, msg) -> bool:
        return msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid

    def foreign_odometry(self, msg, now_us: int = 0) -> bool:
        """Count an ODOMETRY from someone else; True when an event is due: the first time one of the
        first `MAX_COUNTED_SENDERS` senders is seen, else at most once every 5 s (`EventLimiter`)."""
        key = f"{msg.get_srcSystem()}/{msg.get_srcComponent()}"
        self.foreign_total += 1
        new_named = key not in self.foreign and len(self.foreign) < MAX_COUNTED_SENDERS
        self.foreign.add(key)
        due = self._foreign_events.due(now_us)
        return new_named or due

    # ------------------------------------------------------------------ when
    def timesync_answer(self, msg, now_us: int) -> None:
        """A TIMESYNC from the VIO component; answers to our requests (tc1 > 0) feed its filter."""
        if msg.tc1 > 0:
            self.clock.timesync_answer(now_us, int(msg.tc1), int(msg.ts1))

    def odometry(self, msg, mount, arrival_us: int) -> tuple[VoPose, str]:
        """ODOMETRY from the VIO -> pose with its capture time mapped; and a clock event ("" if none)."""
        if odometry_problem(msg):
            return pose_from_odometry(msg, mount, arrival_us), ""
        mapped, event = self.clock.map(int(msg.time_usec), arrival_us)
        return pose_from_odometry(msg, mount, mapped), event

    def datagram(self, pose: VoPose, arrival_us: int) -> tuple[VoPose, str]:
        """A camera datagram's pose with its capture time mapped (identity for ``vo.udp.clock: monotonic``)."""
        mapped, event = self.clock.map(int(pose.capture_time_us), arrival_us)
        return pose.with_capture_time(mapped), event

    # ------------------------------------------------------------------ where
    def needs_alignment(self, pose: VoPose) -> bool:
        mode = self.cfg.yaw_align
        return mode == "always" or (mode == "auto" and pose.frame == "frd")

    def align(self, pose: VoPose, px4_yaw_enu_rad: float) -> tuple[VoPose | None, str]:
        """The pose in PX4's heading; (None, reason) while PX4's heading is unknown. The second value
        is an event text when the alignment was just taken."""
        event = ""
        if not self.needs_alignment(pose):
            return pose, ""
        if self.yaw_align_rad is None:
            if not pose.is_finite():
                return pose, ""
            if not math.isfinite(px4_yaw_enu_rad):
                return None, f"{pose.frame.upper()} frame: waiting for PX4's attitude to align the VO heading"
            yaw_vo = float(euler_from_quat(pose.q_enu_flu)[2])
            self.yaw_align_rad = float(wrap_pi(px4_yaw_enu_rad - yaw_vo))
            event = f"VO heading aligned to PX4's: rotated {math.degrees(self.yaw_align_rad):+.1f} deg"
        out = rotate_pose_yaw(pose, self.yaw_align_rad)
        if self.align_resets:
            out = replace(out, reset_counter=(out.reset_counter + self.align_resets) & 0xFF)
        return out, event

    def realign(self, last_aligned: VoPose | None, px4_yaw_enu_rad: float, tol_deg: float = 1.0) -> str:
        """At an engage from the ground: take PX4's heading again if it moved off by more than
        ``tol_deg``; returns the event text ("" if nothing changed). The next pose is a VO reset."""
        if self.yaw_align_rad is None or last_aligned is None or not math.isfinite(px4_yaw_enu_rad):
            return ""
        d = float(wrap_pi(px4_yaw_enu_rad - float(euler_from_quat(last_aligned.q_enu_flu)[2])))
        if abs(math.degrees(d)) <= tol_deg:
            return ""
        self.yaw_align_rad = float(wrap_pi(self.yaw_align_rad + d))
        self.align_resets += 1
        return f"VO heading re-aligned to PX4's at engage: {math.degrees(d):+.1f} deg (a VO reset for PX4)"

    # ------------------------------------------------------------------ what status shows
    def stats(self, now_us: int) -> dict:
        out = self.clock.stats(now_us)
        out["sender"] = f"{self.sysid}/{self.compid}" if self.cfg.source == "mavlink" else self.cfg.source
        out["yaw_align_deg"] = None if self.yaw_align_rad is None else round(math.degrees(self.yaw_align_rad), 3)
        out["foreign_odometry"] = dict(self.foreign)
        if self.cfg.source == "udp":
            out["udp_sender"] = self.pin.stats()
        return out
