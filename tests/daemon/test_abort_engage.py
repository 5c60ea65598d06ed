"""``land`` / ``abort`` always win over a pending ``engage``, armed or not, in every ordering (issue 12).

The daemon runs in this process (`Daemon.run`: its real control loop, its real Unix control
socket, its real pymavlink link on a loopback UDP port). The vehicle is a scripted PX4 on that
link (`ScriptedPx4`, the real pymavlink codec over UDP): it answers PARAM_REQUEST_READ, accepts
DO_SET_MODE(OFFBOARD) and ARM as PX4 does, and the test chooses when, so that each ordering of
``land`` against the engage sequence happens for certain instead of by timing:

- disarmed: land while engage awaits its parameter reads; land while OFFBOARD is requested;
  land after the ARM was acknowledged but before the vehicle reports armed (the arm crosses the
  abort), with PX4 accepting or refusing the disarm that follows;
- armed (engaging in the air): land while engage awaits its parameter reads; land while OFFBOARD
  is requested (the LAND lost, the OFFBOARD switch reported afterwards); land after the OFFBOARD ack.

Every wait is on an event (a message seen, an event recorded, a number of control loops run);
nothing is bounded by the wall clock (pytest's timeout catches a hang).
"""

from __future__ import annotations

import asyncio
import json
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from companion.daemon.app import Daemon  # noqa: E402
from companion.daemon.config import load_daemon_config  # noqa: E402
from companion.daemon.vo_sources import VoPose  # noqa: E402
from tests.daemon.harness import free_udp_port  # noqa: E402
from tests.daemon.test_loop_config import SITL  # noqa: E402

mav = mavutil.mavlink
CMD_SET_MODE, CMD_ARM, CMD_LAND = mav.MAV_CMD_DO_SET_MODE, mav.MAV_CMD_COMPONENT_ARM_DISARM, mav.MAV_CMD_NAV_LAND
POSCTL, OFFBOARD, AUTO_LAND = 3 << 16, 6 << 16, (4 << 16) | (6 << 24)
#: values that pass the daemon's default parameter rules (companion.daemon.config.DEFAULT_PARAM_RULES)
PARAMS = {"EKF2_EV_CTRL": 11, "EKF2_HGT_REF": 3, "COM_OF_LOSS_T": 0.5, "COM_OBL_RC_ACT": 4, "COM_RC_IN_MODE": 1,
          "COM_DISARM_PRFLT": 10, "MPC_THR_HOVER": 0.5}
WITHHELD = "COM_DISARM_PRFLT"  # the parameter whose PARAM_VALUE the vehicle holds back when told


class ScriptedPx4:
    """PX4 as seen on the daemon's link: HEARTBEAT (armed flag, PX4 custom mode), PARAM_VALUE,
    COMMAND_ACK. ``trace`` is shared with the daemon's events, in the order things happened."""

    def __init__(self, port: int, trace: list, armed: bool) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1,
                                               dialect="common")
        self.trace = trace
        self.armed, self.custom_mode = armed, POSCTL
        self.withhold: set[str] = set()
        self.held: list[str] = []  # withheld requests, answered by `release`
        self.hold_set_mode = False  # True: DO_SET_MODE is recorded, not acted on, until `apply_offboard`
        self.arm_delayed = False  # True: ARM is accepted at once, but HEARTBEAT reports it only after `complete_arm`
        self.hide_arm = False
        self.refuse_disarm = False  # True: PX4 refuses a disarm (e.g. not landed): ACK DENIED
        self.drop_land = 0  # this many NAV_LAND are lost
        self.commands: list[tuple[int, float]] = []  # (command, param1) in arrival order
        self.intervals: dict[int, float] = {}  # SET_MESSAGE_INTERVAL: message id -> interval (us)

    # -------------------------------------------------------------- wire
    def heartbeat(self) -> None:
        armed = self.armed and not self.hide_arm
        base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mav.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        self.conn.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4, base, self.custom_mode,
                                     mav.MAV_STATE_ACTIVE)

    def _param(self, name: str) -> None:
        self.conn.mav.param_value_send(name.encode(), float(PARAMS[name]), mav.MAV_PARAM_TYPE_REAL32, len(PARAMS), 0)

    def _ack(self, command: int, result: int) -> None:
        self.conn.mav.command_ack_send(command, result)

    def pump(self) -> None:
        while (msg := self.conn.recv_msg()) is not None:
            t = msg.get_type()
            if t == "PARAM_REQUEST_READ":
                name = msg.param_id.rstrip("\x00")
                self.trace.append(("param_request", name))
                if name in self.withhold:
                    self.held.append(name)
                elif name in PARAMS:
                    self._param(name)
            elif t == "COMMAND_LONG":
                self._command(msg.command, msg.param1, msg.param2)

    def _command(self, command: int, p1: float, p2: float) -> None:
        if command == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.intervals[int(p1)] = p2
            return
        self.commands.append((command, p1))
        self.trace.append(("command", command, p1, "armed" if self.armed else "disarmed"))
        if command == CMD_SET_MODE and int(p2) == 6:
            if not self.hold_set_mode:
                self.apply_offboard()
        elif command == CMD_ARM:
            if p1 == 1.0:
                self.armed, self.hide_arm = True, self.arm_delayed
                self._ack(command, mav.MAV_RESULT_ACCEPTED)
                self.trace.append(("arm_ack",))
            elif self.refuse_disarm:
                self._ack(command, mav.MAV_RESULT_DENIED)
            else:
                self.armed = False
                self._ack(command, mav.MAV_RESULT_ACCEPTED)
        elif command == CMD_LAND:
            if self.drop_land > 0:
                self.drop_land -= 1
                return
            self.custom_mode = AUTO_LAND
            self._ack(command, mav.MAV_RESULT_ACCEPTED)
            self.armed = False  # on the ground (or touched down): PX4's land detector disarms

    # -------------------------------------------------------------- the test's hands
    def release(self) -> None:
        self.withhold.clear()
        for name in self.held:
            self._param(name)
        self.held.clear()

    def apply_offboard(self) -> None:
        self.custom_mode = OFFBOARD
        self._ack(CMD_SET_MODE, mav.MAV_RESULT_ACCEPTED)
        self.trace.append(("offboard",))
        self.heartbeat()

    def complete_arm(self) -> None:
        """The HEARTBEAT reports the arm state again (armed, unless a disarm was accepted meanwhile)."""
        self.hide_arm = False
        self.trace.append(("armed",) if self.armed else ("disarmed",))
        self.heartbeat()

    def sent(self, command: int, p1: float | None = None) -> int:
        return sum(1 for c, q in self.commands if c == command and (p1 is None or q == p1))


class Rig:
    """The daemon (in this process) and its scripted vehicle; ``request`` goes over the Unix socket."""

    def __init__(self, tmp_path, armed: bool, withhold: set[str] = frozenset()) -> None:
        link_port = free_udp_port()
        self.sock_path = str(tmp_path / "control.sock")
        cfg = load_daemon_config(SITL, {
            "link.url": f"udpin:127.0.0.1:{link_port}", "vo.udp.port": free_udp_port(),
            "recorder.dir": str(tmp_path / "rec"), "socket.unix": self.sock_path, "socket.tcp_port": None,
            "checkpoint.path": None, "systemd.watchdog": False, "engage.stream_s": 0.2,
            # the link-rate, VO-rate and yaw rows cannot pass against a scripted vehicle: overridden by
            # the daemon's own config (what is judged here is the ordering, not the checks)
            "preflight.override": True})
        self.d = Daemon(cfg)
        self.trace: list = []
        original = self.d.event
        self.d.event = lambda kind, detail="": (self.trace.append(("event", kind, detail)), original(kind, detail))
        self.px4 = ScriptedPx4(link_port, self.trace, armed)
        self.px4.withhold = set(withhold)

    async def __aenter__(self) -> Rig:
        self.task = asyncio.create_task(self.d.run())
        self.feeder = asyncio.create_task(self._feed())
        await self.until(lambda: self.d.link is not None and self.d.vehicle_link_ok() and self.d.socket.servers
                         and "MPC_THR_HOVER" in self.d.link.params)  # the boot-time parameter read has ended
        return self

    async def __aexit__(self, *exc) -> None:
        self.feeder.cancel()
        self.d.stop_event.set()
        await self.task
        self.px4.conn.close()

    async def _feed(self) -> None:
        """The vehicle's HEARTBEAT (10 Hz) and link, and VO poses (100 Hz, at rest 0.1 m up)."""
        n = 0
        while True:
            self.px4.pump()
            if n % 10 == 0:
                self.px4.heartbeat()
            if self.d.link is not None:
                self.d.on_pose(VoPose(n, self.d.clock_ns() // 1000, np.array([0.0, 0.0, 0.1]), np.array([1.0, 0, 0, 0]),
                                      np.zeros(3), np.zeros(3), 0, 100, "udp"))
            n += 1
            await asyncio.sleep(0.01)

    async def until(self, pred) -> None:
        while not pred():
            if self.task.done():  # the daemon ended: say why instead of waiting for ever
                self.task.result()
                raise AssertionError("the daemon stopped")
            await asyncio.sleep(0.005)

    async def loops(self, n: int) -> None:
        """Until the control loop has run ``n`` more periods."""
        target = self.d.scheduler.stats.loops + n
        await self.until(lambda: self.d.scheduler.stats.loops >= target)

    async def request(self, req: dict) -> dict:
        reader, writer = await asyncio.open_unix_connection(self.sock_path)
        try:
            writer.write((json.dumps(req) + "\n").encode())
            await writer.drain()
            return json.loads(await reader.readline())
        finally:
            writer.close()

    def events(self, kind: str) -> list[str]:
        return [e[2] for e in self.trace if e[0] == "event" and e[1] == kind]

    def index(self, pred) -> int:
        return next(i for i, e in enumerate(self.trace) if pred(e))

    def modes_entered(self) -> list[str]:
        return [e[2].split(" -> ")[1].split(":")[0] for e in self.trace if e[0] == "event" and e[1] == "mode"]


def _param_request_after(rig: Rig, mark: int) -> bool:
    return any(e == ("param_request", WITHHELD) for e in rig.trace[mark:])


async def _land_during_param_reads(tmp_path, armed: bool, cmd: str) -> tuple[Rig, dict, dict, dict]:
    async with Rig(tmp_path, armed, withhold={WITHHELD}) as rig:  # PX4 has not answered it: engage reads it
        mark = len(rig.trace)
        engage = asyncio.create_task(rig.request({"cmd": "engage"}))
        await rig.until(lambda: _param_request_after(rig, mark))  # engage is awaiting the PARAM_VALUE
        second = await rig.request({"cmd": "engage"})  # a second engage while the first is pending
        land = await rig.request({"cmd": cmd})
        rig.px4.release()
        engaged = await engage
        await rig.loops(150)  # 1.5 s of loops: beyond engage.stream_s and the OFFBOARD/ARM retry periods
        return rig, land, engaged, second


@pytest.mark.parametrize("cmd", ["land", "abort"])
def test_disarmed_land_before_engage_param_reads_complete(tmp_path, cmd):
    rig, land, engaged, second = asyncio.run(_land_during_param_reads(tmp_path, armed=False, cmd=cmd))
    assert second["ok"] is False and "in progress" in second["error"], second
    assert land["ok"] is True and "engage cancelled" in land["detail"], land
    assert engaged["ok"] is False and "cancelled" in engaged["error"] and cmd in engaged["error"], engaged
    assert rig.d.mode == "idle" and "engaging" not in rig.modes_entered(), rig.trace
    assert rig.px4.sent(CMD_SET_MODE) == 0 and rig.px4.sent(CMD_ARM, 1.0) == 0, rig.px4.commands
    assert len(rig.events("engage_cancelled")) == 1 and "parameter" in rig.events("engage_cancelled")[0]
    assert rig.d.link.stats.setpoints_sent == 0
    # at the first heartbeat: PX4's unused streams off, the two it reads at link.*_rate_hz (defaults 20, 10 Hz)
    assert rig.px4.intervals == {105: -1, 30: -1, 74: -1, 331: -1, 31: 50000, 32: 100000}, rig.px4.intervals


def test_armed_land_before_engage_param_reads_complete(tmp_path):
    """In the air (the daemon passive): LAND is sent at once and is not overwritten by the engage."""
    rig, land, engaged, second = asyncio.run(_land_during_param_reads(tmp_path, armed=True, cmd="land"))
    assert second["ok"] is False and "in progress" in second["error"], second
    assert land["ok"] is True, land
    assert engaged["ok"] is False and "cancelled" in engaged["error"], engaged
    assert "engaging" not in rig.modes_entered() and rig.modes_entered()[-2:] == ["landing", "idle"], rig.trace
    assert rig.px4.sent(CMD_LAND) >= 1 and rig.px4.sent(CMD_SET_MODE) == 0, rig.px4.commands
    assert len(rig.events("engage_cancelled")) == 1


def test_disarmed_land_while_offboard_is_requested(tmp_path):
    async def run() -> tuple[Rig, dict]:
        async with Rig(tmp_path, armed=False) as rig:
            rig.px4.hold_set_mode = True
            assert (await rig.request({"cmd": "engage"}))["ok"]
            await rig.until(lambda: rig.px4.sent(CMD_SET_MODE) >= 1)
            land = await rig.request({"cmd": "land"})
            rig.px4.apply_offboard()  # the OFFBOARD switch crosses the abort
            await rig.loops(150)
            return rig, land

    rig, land = asyncio.run(run())
    assert land["ok"] and "engage cancelled" in land["detail"], land
    assert rig.d.mode == "idle" and rig.px4.sent(CMD_ARM, 1.0) == 0, rig.px4.commands
    assert len(rig.events("engage_cancelled")) == 1
    assert "engaged" not in rig.modes_entered()


@pytest.mark.parametrize("refuse_disarm", [False, True])
def test_disarmed_land_after_the_arm_ack_disarms_or_lands_what_arms(tmp_path, refuse_disarm):
    """The ARM was accepted, the armed HEARTBEAT not seen yet, then land: the vehicle armed behind
    the abort is disarmed (or, PX4 refusing the disarm, landed once it reports armed), never engaged."""
    async def run() -> Rig:
        async with Rig(tmp_path, armed=False) as rig:
            rig.px4.arm_delayed, rig.px4.refuse_disarm = True, refuse_disarm
            assert (await rig.request({"cmd": "engage"}))["ok"]
            await rig.until(lambda: ("arm_ack",) in rig.trace)
            land = await rig.request({"cmd": "land"})
            assert land["ok"] and "engage cancelled" in land["detail"], land
            await rig.until(lambda: rig.px4.sent(CMD_ARM, 0.0) >= 1)  # the abort's disarm has arrived
            rig.px4.complete_arm()  # the vehicle reports its arm state again
            await rig.until(lambda: not rig.px4.armed and rig.d.mode == "idle")
            await rig.loops(50)
            return rig

    rig = asyncio.run(run())
    ack_at = rig.index(lambda e: e == ("arm_ack",))
    after = [e for e in rig.trace[ack_at:] if e[0] == "command"]
    assert any(c[1] == CMD_ARM and c[2] == 0.0 for c in after), rig.trace  # disarm sent with the abort
    if refuse_disarm:  # refused: the daemon saw it armed and landed it
        reported = rig.index(lambda e: e == ("armed",))
        assert any(e[0] == "command" and e[1] == CMD_LAND for e in rig.trace[reported:]), rig.trace
        assert "landing" in rig.modes_entered()
    assert "engaged" not in rig.modes_entered(), rig.trace
    assert rig.d.mode == "idle" and not rig.px4.armed
    assert len(rig.events("engage_cancelled")) == 1


def test_armed_land_while_offboard_is_requested_and_the_land_is_lost(tmp_path):
    """In the air: land while OFFBOARD is requested; the first NAV_LAND is lost and the OFFBOARD
    switch is reported afterwards: the daemon stays landing and sends LAND again."""
    async def run() -> tuple[Rig, dict]:
        async with Rig(tmp_path, armed=True) as rig:
            rig.px4.hold_set_mode, rig.px4.drop_land = True, 1
            assert (await rig.request({"cmd": "engage"}))["ok"]
            await rig.until(lambda: rig.px4.sent(CMD_SET_MODE) >= 1)
            land = await rig.request({"cmd": "land"})
            rig.px4.apply_offboard()
            await rig.until(lambda: rig.d.mode == "idle")  # LAND re-sent, landed, disarmed
            return rig, land

    rig, land = asyncio.run(run())
    assert land["ok"], land
    offboard_at = rig.index(lambda e: e == ("offboard",))
    assert any(e[0] == "command" and e[1] == CMD_LAND for e in rig.trace[offboard_at:]), rig.trace
    assert "engaged" not in rig.modes_entered() and rig.modes_entered()[-2:] == ["landing", "idle"], rig.trace


def test_armed_land_after_the_offboard_ack(tmp_path):
    async def run() -> tuple[Rig, dict]:
        async with Rig(tmp_path, armed=True) as rig:
            assert (await rig.request({"cmd": "engage"}))["ok"]
            await rig.until(lambda: ("offboard",) in rig.trace)
            land = await rig.request({"cmd": "land"})
            await rig.until(lambda: rig.d.mode == "idle")
            return rig, land

    rig, land = asyncio.run(run())
    assert land["ok"], land
    modes = rig.modes_entered()
    assert modes[-2:] == ["landing", "idle"], rig.trace
    land_at = rig.index(lambda e: e[0] == "event" and e[1] == "mode" and "-> landing" in e[2])
    assert not any(e[0] == "event" and e[1] == "mode" and "-> engag" in e[2] for e in rig.trace[land_at:]), rig.trace
