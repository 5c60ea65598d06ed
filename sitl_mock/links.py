"""MAVLink 2 UDP endpoints laid out as PX4 SITL's (px4-rc.mavlink) and their stream schedules.

PX4 SITL starts two UDP instances: the offboard-API link (``mavlink start -u 14580 -m onboard
-o 14540``: listens on 14580, sends to 14540) and the GCS link (listens on 18570, sends to
14550). Each sends to its configured remote until a packet arrives, then to the sender of the
last packet (mavlink_main.cpp: the remote address follows incoming traffic), so a client that
connects first is answered wherever it is. Stream rates are PX4's defaults for the link's mode
(``Mavlink::configure_streams_to_default``, mavlink_main.cpp) plus, on the GCS link, the rates
that px4-rc.mavlink raises for SITL; SET_MESSAGE_INTERVAL changes them per link.
"""

from __future__ import annotations

import asyncio
import math
from typing import Callable

from pymavlink.dialects.v20 import common as mavlink

from companion.mavlink_datagram import parse_datagram
from sitl_mock.config import MavlinkInstanceConfig

# message name -> rate (Hz), from mavlink_main.cpp configure_streams_to_default
ONBOARD_RATES = {
    "HEARTBEAT": 1.0, "TIMESYNC": 10.0, "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ATTITUDE": 100.0,
    "ODOMETRY": 30.0, "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 10.0, "BATTERY_STATUS": 0.5,
    "ESTIMATOR_STATUS": 1.0, "EXTENDED_SYS_STATE": 5.0, "GLOBAL_POSITION_INT": 50.0, "GPS_RAW_INT": 10.0,
    "HOME_POSITION": 0.5, "SYS_STATUS": 5.0, "VFR_HUD": 10.0,
}
NORMAL_RATES = {
    "HEARTBEAT": 1.0, "ATTITUDE": 15.0, "ATTITUDE_TARGET": 2.0, "BATTERY_STATUS": 0.5, "ESTIMATOR_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 1.0, "GLOBAL_POSITION_INT": 5.0, "GPS_RAW_INT": 1.0, "HOME_POSITION": 0.5,
    "LOCAL_POSITION_NED": 1.0, "SYS_STATUS": 1.0, "VFR_HUD": 4.0,
}
# px4-rc.mavlink, GCS link of SITL: mavlink stream -r 50 -s LOCAL_POSITION_NED ... (and friends)
SITL_GCS_RATES = {"LOCAL_POSITION_NED": 50.0, "GLOBAL_POSITION_INT": 50.0, "ATTITUDE": 50.0,
                  "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 50.0}
STREAM_IDS = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in ONBOARD_RATES}
STREAM_BY_ID = {v: k for k, v in STREAM_IDS.items()}


class MavlinkInstance(asyncio.DatagramProtocol):
    """One of PX4's mavlink instances: a UDP MAVLink endpoint with its stream schedule.

    ``on_message(link, msg)`` gets every decoded message. (The companion's side of a link is
    ``companion.daemon.link.Link``.)"""

    def __init__(self, cfg: MavlinkInstanceConfig, host: str, on_message: Callable, sysid: int = 1, compid: int = 1):
        self.cfg = cfg
        self.name = cfg.name
        self.remote = (host, cfg.remote_port)
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.on_message = on_message
        self.transport: asyncio.DatagramTransport | None = None
        defaults = dict(ONBOARD_RATES if cfg.mode == "onboard" else NORMAL_RATES)
        if cfg.mode == "normal":
            defaults.update(SITL_GCS_RATES)
        self.default_rates = defaults
        self.rates = dict(defaults)
        self.next_due = {name: 0.0 for name in STREAM_IDS}
        self.rx = self.tx = self.rx_errors = 0
        self.heard = False

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        self.remote = addr
        self.heard = True
        try:
            msgs, cut = parse_datagram(self.mav, data)
        except Exception:  # a malformed packet must never stop the vehicle
            self.rx_errors += 1
            return
        self.rx_errors += cut  # a frame cut short by the datagram's end: dropped (companion.mavlink_datagram)
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.rx_errors += 1
                continue
            self.rx += 1
            self.on_message(self, msg)

    def error_received(self, exc) -> None:  # ICMP port unreachable while no client listens
        pass

    def send(self, msg) -> None:
        if self.transport is None:
            return
        try:
            self.transport.sendto(msg.pack(self.mav), self.remote)
            self.mav.seq = (self.mav.seq + 1) % 256  # per-link sequence, as MAVLink.send() counts
            self.tx += 1
        except OSError:
            pass

    def set_interval(self, msg_id: int, interval_us: float) -> bool:
        """SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default; False for unknown streams."""
        name = STREAM_BY_ID.get(msg_id)
        if name is None:
            return False
        if interval_us < 0:
            self.rates[name] = 0.0
        elif interval_us == 0:
            self.rates[name] = self.default_rates.get(name, 0.0)
        else:
            self.rates[name] = min(1e6 / interval_us, 500.0)
        return True

    def due(self, t_s: float) -> list[str]:
        """Streams due at ``t_s`` (their next time advances by one period)."""
        out = []
        for name, rate in self.rates.items():
            if rate <= 0 or t_s + 1e-9 < self.next_due[name]:
                continue
            period = 1.0 / rate
            nd = self.next_due[name] + period
            self.next_due[name] = nd if nd > t_s else t_s + period
            out.append(name)
        return out


def interval_us(link: MavlinkInstance, msg_id: int) -> float:
    name = STREAM_BY_ID.get(msg_id)
    if name is None:
        return 0.0
    rate = link.rates.get(name, 0.0)
    return -1.0 if rate <= 0 else 1e6 / rate if math.isfinite(rate) else 0.0
