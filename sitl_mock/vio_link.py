"""The VIO board's outputs: camera datagrams to the companion, and its MAVLink ODOMETRY.

Separate hardware in the mock as on a vehicle (a T265-like board, MAVLink component 197,
MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY):

- every sample as a ``companion.vo`` datagram to ``camera.port`` (UDP, the companion's);
- ODOMETRY (LOCAL_FRD / BODY_FRD, :func:`sitl_mock.camera.odometry_fields`) decimated to
  ``camera.odometry_rate_hz`` (0 = every sample) to ``camera.odometry_port`` from the board's own
  port, which answers TIMESYNC requests on the board's clock while ``camera.timesync`` is true;
- and/or, with ``camera.odometry_on_api``, the same ODOMETRY on the vehicle's API link, as PX4
  forwards a VIO component's messages (no TIMESYNC answers from 197 there).

Send errors are ignored (nobody listening is not the board's problem).
"""

from __future__ import annotations

import asyncio
import math
import socket
import time

from pymavlink.dialects.v20 import common as m

from companion import vo
from companion.mavlink_datagram import parse_datagram
from sitl_mock.camera import MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY, VioCamera, odometry_fields
from sitl_mock.config import CameraConfig
from sitl_mock.links import MavlinkInstance


class _VioPort(asyncio.DatagramProtocol):
    """The board's own port: TIMESYNC requests answered on the camera's clock."""

    def __init__(self, out: VioOutput):
        self.out = out

    def datagram_received(self, data, addr):
        out = self.out
        if not out.cfg.timesync:
            return
        mav = out.odo_mav
        try:
            msgs, _ = parse_datagram(mav, data)  # a cut frame dropped at the datagram's end
        except Exception:  # a malformed request must never stop the camera
            return
        for msg in msgs:
            if msg.get_type() == "TIMESYNC" and msg.tc1 == 0:
                now_ns = out.camera.clock.now_us(int(time.monotonic() * 1e6), jitter=False) * 1000
                out.odo_transport.sendto(mav.timesync_encode(now_ns, msg.ts1).pack(mav), addr)
                mav.seq = (mav.seq + 1) % 256


class VioOutput:
    """Sends what :class:`sitl_mock.camera.VioCamera` produces (see the module docstring)."""

    def __init__(self, cfg: CameraConfig, host: str, camera: VioCamera, sysid: int):
        self.cfg, self.host, self.camera = cfg, host, camera
        self.odo_mav = m.MAVLink(None, srcSystem=sysid, srcComponent=MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
        self.odo_mav.robust_parsing = True
        self.odo_transport: asyncio.DatagramTransport | None = None
        self._api_mav = m.MAVLink(None, srcSystem=sysid, srcComponent=MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY)
        self._sock: socket.socket | None = None
        self._last_odo_t = -math.inf

    async def open(self, loop: asyncio.AbstractEventLoop) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setblocking(False)
        if self.cfg.odometry_port:
            self.odo_transport, _ = await loop.create_datagram_endpoint(lambda: _VioPort(self),
                                                                        local_addr=(self.host, 0))

    def send(self, sample: vo.VoSample, t_s: float, api: MavlinkInstance | None) -> None:
        """One sample out: the datagram, and ODOMETRY where configured (``api``: the API link)."""
        try:
            self._sock.sendto(vo.encode(sample), (self.host, self.cfg.port))
        except OSError:
            pass
        cam = self.cfg
        if not cam.odometry_port and not cam.odometry_on_api:
            return
        if cam.odometry_rate_hz > 0:  # a VIO board's ODOMETRY rate (30-50 Hz), decimated from the camera's
            if t_s - self._last_odo_t < 1.0 / cam.odometry_rate_hz - 0.5 / cam.rate_hz:
                return
            self._last_odo_t = t_s
        fields = odometry_fields(sample)
        if cam.odometry_port:
            mav = self.odo_mav
            try:
                self.odo_transport.sendto(mav.odometry_encode(**fields).pack(mav), (self.host, cam.odometry_port))
                mav.seq = (mav.seq + 1) % 256
            except (OSError, AttributeError):
                pass
        if cam.odometry_on_api and api is not None:
            mav = self._api_mav
            try:
                api.transport.sendto(mav.odometry_encode(**fields).pack(mav), api.remote)
                mav.seq = (mav.seq + 1) % 256
            except (OSError, AttributeError):
                pass

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
