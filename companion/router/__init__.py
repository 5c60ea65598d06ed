"""MAVLink router: one process owns the vehicle's link and shares it with local UDP endpoints.

On a companion computer the flight controller has one serial port, but three programs want it:
the daemon (setpoints, VO), MAVSDK (mission actions, telemetry) and a ground station. This
module does what mavlink-router does there (it cannot be installed here), so a ground station
keeps its link while the daemon restarts. Its rules are mavlink-router's, read from its source
(github.com/mavlink-router/mavlink-router, ``src/mavlink-router/endpoint.cpp``
``Endpoint::accept_msg`` and ``mainloop.cpp`` ``Mainloop::route_msg``):

1. Every endpoint learns each ``(sysid, compid)`` it receives a frame from, before the frame is
   routed (``Endpoint::_add_sys_comp_id``).
2. An endpoint never gets a frame whose source ``(sysid, compid)`` it has seen: this excludes the
   endpoint the frame came from and stops loops.
3. A frame without a target, or with ``target_system == 0``, goes to every other endpoint.
4. A frame with ``target_system != 0`` goes only to the endpoints that have seen that system
   (and that component when ``target_component != 0``). A frame no endpoint accepts is dropped
   and counted (``msg_to_unknown``).
5. The bytes forwarded are the bytes received: frames are parsed (header, length, CRC with the
   message's CRC_EXTRA) to find their boundaries, source and target, and never re-encoded. A
   frame of a message id the dialect does not know is forwarded as a broadcast, as
   mavlink-router does, without its CRC checked (there is no CRC_EXTRA to check it with),
   but never to the vehicle (rule 9).

Hardening (issue 12), beyond mavlink-router:

6. A client endpoint (``udp://``) takes datagrams only from its configured peer (``foreign_drops``).
7. A learned source expires after ``LEARN_TTL_S`` of silence; an endpoint learns at most
   ``MAX_SOURCES``; ``has_system`` is a dictionary lookup (it was a scan of every learned source).
8. A source belongs to one endpoint at a time: a frame claiming a source another endpoint heard
   within its TTL is dropped (``spoof_drops``); the vehicle's endpoint takes a source over. So a
   stranger's HEARTBEAT as 1/1 on the GCS port neither reaches the daemon nor blinds the GCS.
9. The vehicle gets no frame of an unknown message id (``unknown_msgid_drops``), and each endpoint
   sends it at most its rate limit (``rate_drops``; a token bucket in bytes per second).
10. Signing on (``--signing-key``): a frame must be signed with the key and newer than its
    stream's last (`companion.signing.FrameVerifier`; ``unsigned_drops``, ``badsig_drops``),
    unless its message is accepted unsigned (HEARTBEAT, RADIO_STATUS, as PX4). The router checks
    but does not sign: the frames it forwards are the bytes received, signature included.

Per endpoint it counts frames and bytes in and out, CRC errors, transmit drops and a loss
estimate from gaps in each source's sequence number (mavlink-router keeps one sequence per
endpoint, which miscounts as soon as two components share an endpoint; here it is one per
source ``(sysid, compid)``). A frame repeating its source's previous sequence number is counted
as a repeat (``seq_repeats``), not as 255 lost frames: it is a duplicate, or a sender that
does not advance its sequence, and with such a sender loss cannot be measured at all. A source
silent for much longer than its usual interval (4 intervals, at least 0.5 s) is re-synchronised
(``seq_resyncs``): a restarted program starts its sequence again, and what was lost while it
was silent cannot be counted.

Endpoints (URLs)
----------------
- ``serial:/dev/ttyTHS1:921600`` (or ``/dev/ttyTHS1:921600``): a UART, raw 8N1 at that baud.
- ``udp://HOST:PORT``: client mode, sends to HOST:PORT from an ephemeral port and accepts
  replies (mavlink-router's ``Mode = Normal``). A pymavlink ``udpin:`` or MAVSDK
  ``udpin://`` program listening on that port sees the router as it would see the vehicle.
- ``udpin://HOST:PORT``: server mode, binds HOST:PORT and sends to whoever sent to it last
  (``Mode = Server``). Until someone has, frames for it are dropped and counted.

The loop is one thread on a ``selectors`` selector; every socket and the UART are
non-blocking. A UART that cannot take more bytes gets them from a bounded output buffer;
when that is full the frame is dropped and counted, never blocking the other endpoints.
"""

from companion.router.endpoints import (
    LEARN_TTL_S,
    MAX_SOURCES,
    RESYNC_INTERVALS,
    RESYNC_MIN_S,
    SERIAL_TX_BUFFER,
    Endpoint,
    EndpointStats,
    RouterError,
    SerialEndpoint,
    TokenBucket,
    UdpEndpoint,
    configure_raw_serial,
    open_endpoint,
)
from companion.router.frames import MAVLINK1_STX, MAVLINK2_STX, MESSAGE_TABLE, Frame, FrameParser
from companion.router.routing import Router

__all__ = [
    "LEARN_TTL_S", "MAX_SOURCES", "TokenBucket",
    "MAVLINK1_STX", "MAVLINK2_STX", "MESSAGE_TABLE", "RESYNC_INTERVALS", "RESYNC_MIN_S", "SERIAL_TX_BUFFER",
    "Endpoint", "EndpointStats", "Frame", "FrameParser", "Router", "RouterError", "SerialEndpoint",
    "UdpEndpoint", "configure_raw_serial", "open_endpoint",
]
