"""The VIO camera datagram: one definition shared by the camera (``sitl_mock.camera``) and the daemon.

A T265-like visual-inertial odometry camera wired to the companion sends one UDP datagram per
sample to ``VO_UDP_PORT`` on the companion. Layout (little-endian, 132 bytes, fixed size)::

    offset size field
    0      4    magic b"VIO1"
    4      1    version (=1)
    5      1    reset_counter (uint8, wraps; a change means the VIO relocalised and re-based)
    6      1    quality 0..100 (0 = lost, 100 = best; -1 as 255 = unknown)
    7      1    flags (bit 0: covariance-less sample; reserved otherwise)
    8      4    seq (uint32, +1 per sample, wraps)
    12     8    capture_time_us (uint64, the companion's CLOCK_MONOTONIC in microseconds at capture)
    20     24   p_vio_m         float64[3]  camera position in the VIO world frame
    44     32   q_vio_cam       float64[4]  [w,x,y,z], camera body (FLU) -> VIO world
    76     24   v_vio_m_s       float64[3]  camera velocity in the VIO world frame
    100    24   omega_cam_rad_s float64[3]  camera angular rate in the camera body frame (FLU)
    124    4    pose_var_m2     float32     position variance (m^2), NaN if unknown
    128    4    crc32           uint32      zlib.crc32 of bytes 0..127

The VIO world frame is how most VIO pipelines publish: origin and heading where tracking
started, x forward, y left, z up. The camera body frame is FLU. The camera's mounting on the
vehicle (``R_body_cam``) is configuration that the daemon applies when it converts to the
vehicle's NED/FRD (see ``companion.frames``).
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np

#: Default UDP port on the companion where the camera sends its datagrams.
VO_UDP_PORT = 14660
MAGIC = b"VIO1"
VERSION = 1
_HEAD = struct.Struct("<4sBBBBIQ")
_BODY = struct.Struct("<3d4d3d3df")
_CRC = struct.Struct("<I")
_HEAD_BODY = struct.Struct(_HEAD.format + _BODY.format[1:])  # the whole datagram but its crc, in one unpack
DATAGRAM_SIZE = _HEAD.size + _BODY.size + _CRC.size
assert DATAGRAM_SIZE == 132


class VoDecodeError(ValueError):
    """A datagram that is not a valid VIO sample; the message says which field and why."""


def all_finite(*arrays) -> bool:
    """True when every element of every array is finite (no NaN, no inf)."""
    return all(bool(np.all(np.isfinite(a))) for a in arrays)


@dataclass(frozen=True)
class VoSample:
    """One VIO sample as the camera reports it, in the VIO world frame (z up) and camera FLU body."""

    seq: int
    capture_time_us: int
    p_vio_m: np.ndarray
    q_vio_cam: np.ndarray
    v_vio_m_s: np.ndarray
    omega_cam_rad_s: np.ndarray
    reset_counter: int = 0
    quality: int = 100
    pose_var_m2: float = float("nan")

    def is_finite(self) -> bool:
        """True when every pose, velocity and rate component is finite."""
        return all_finite(self.p_vio_m, self.q_vio_cam, self.v_vio_m_s, self.omega_cam_rad_s)


def encode(sample: VoSample) -> bytes:
    """Pack a sample into its 128-byte datagram (values are sent as they are, NaN included)."""
    quality = sample.quality if 0 <= sample.quality <= 100 else 255
    head = _HEAD.pack(
        MAGIC,
        VERSION,
        sample.reset_counter & 0xFF,
        quality,
        0,
        sample.seq & 0xFFFFFFFF,
        int(sample.capture_time_us) & 0xFFFFFFFFFFFFFFFF,
    )
    body = _BODY.pack(
        *np.asarray(sample.p_vio_m, dtype=float).tolist(),
        *np.asarray(sample.q_vio_cam, dtype=float).tolist(),
        *np.asarray(sample.v_vio_m_s, dtype=float).tolist(),
        *np.asarray(sample.omega_cam_rad_s, dtype=float).tolist(),
        float(sample.pose_var_m2),
    )
    data = head + body
    return data + _CRC.pack(zlib.crc32(data))


def decode(data: bytes) -> VoSample:
    """Unpack and check a datagram. Raises `VoDecodeError` naming the bad field.

    Finite-ness of the values is *not* checked here: a NaN pose is a valid datagram that the
    daemon's VO failsafe must see (``VoSample.is_finite``).
    """
    if len(data) != DATAGRAM_SIZE:
        raise VoDecodeError(f"VIO datagram: size {len(data)} bytes, expected {DATAGRAM_SIZE}")
    (crc,) = _CRC.unpack_from(data, DATAGRAM_SIZE - _CRC.size)
    if zlib.crc32(memoryview(data)[: DATAGRAM_SIZE - _CRC.size]) != crc:
        raise VoDecodeError("VIO datagram: crc32 mismatch")
    magic, version, reset_counter, quality, _flags, seq, t_us, *vals = _HEAD_BODY.unpack_from(data, 0)
    if magic != MAGIC:
        raise VoDecodeError(f"VIO datagram: magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise VoDecodeError(f"VIO datagram: version {version}, this build reads {VERSION}")
    qw, qx, qy, qz = vals[3:7]
    if math.isfinite(qw) and math.isfinite(qx) and math.isfinite(qy) and math.isfinite(qz):
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not math.isclose(norm, 1.0, abs_tol=1e-3):
            raise VoDecodeError(f"VIO datagram: q_vio_cam norm {norm:.6f}, expected 1")
    a = np.array(vals[0:13])  # one allocation; the four vectors are views of it
    s = _new(VoSample)  # VoSample(...) without the frozen dataclass' per-field __setattr__ (the same object)
    s.__dict__.update(seq=seq, capture_time_us=t_us, p_vio_m=a[0:3], q_vio_cam=a[3:7], v_vio_m_s=a[7:10],
                      omega_cam_rad_s=a[10:13], reset_counter=reset_counter, quality=-1 if quality == 255 else quality,
                      pose_var_m2=vals[13])
    return s


_new = object.__new__
