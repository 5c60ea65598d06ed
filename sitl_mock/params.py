"""The parameters the mock honours, with PX4's names, types, defaults and its wire encoding.

PX4 sends integer parameters *bytewise*: the int32's four bytes are copied into PARAM_VALUE's
float field (``memcpy`` in src/modules/mavlink/mavlink_parameters.cpp, ``send_param`` and
``handle_message`` for PARAM_SET), and reads PARAM_SET the same way, using the parameter's own
type whatever ``param_type`` the sender declared. MAVSDK and QGC know this for PX4.
Defaults are PX4's (src/modules/commander/commander_params.c, ekf2_params.c, mc_pos_control
params); a few mock-only knobs are not exposed as parameters but as configuration.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, ``int`` or ``float``, default and allowed closed range."""

    name: str
    kind: type
    default: float
    lo: float
    hi: float
    doc: str


#: One row a parameter: PX4 name, type, default, allowed closed range [min, max], meaning (with unit).
_TABLE = """
name              type   default  min     max       meaning
COM_DISARM_LAND   float  2.0      -1.0    20.0      auto-disarm delay after landing, s (<=0 off)
COM_DISARM_PRFLT  float  10.0     -1.0    20.0      auto-disarm if no take-off after arming, s (<=0 off)
COM_OBL_RC_ACT    int    0        0       7         offboard loss action: 0 Pos,1 Alt,2 Stab,3 RTL,4 Land,5 Hold,6 Term,7 Disarm
COM_OF_LOSS_T     float  1.0      0.0     60.0      offboard setpoint timeout, s
COM_POSCTL_NAVL   int    0        0       1         position loss in POSCTL: 0 Alt/Manual, 1 Land/Descend
COM_RC_IN_MODE    int    3        0       8         manual input: 0 RC only (MANUAL_CONTROL ignored), 1 MAVLink, 2/3 either, 4 none
COM_RC_LOSS_T     float  0.5      0.0     35.0      manual control loss timeout, s
COM_RC_OVERRIDE   int    1        0       3         stick override: bit0 auto modes, bit1 offboard
COM_RC_STICK_OV   float  30.0     5.0     80.0      stick deflection for override, %
COM_RCL_EXCEPT    int    0        0       7         RC loss exceptions: bit0 mission, bit1 hold, bit2 offboard
EKF2_BARO_CTRL    int    1        0       1         barometer height fusion
EKF2_EV_CTRL      int    15       0       15        vision fusion: bit0 hpos, bit1 vpos, bit2 vel, bit3 yaw
EKF2_EV_DELAY     float  0.0      0.0     300.0     vision delay relative to IMU, ms
EKF2_EV_QMIN      int    0        0       100       minimum accepted vision quality
EKF2_GPS_CTRL     int    7        0       15        GNSS fusion: bit0 lon/lat, bit1 alt, bit2 3D vel
EKF2_HGT_REF      int    1        0       3         height reference: 0 baro, 1 GNSS, 2 range, 3 vision
EKF2_MAG_DECL     float  0.0      -180.0  180.0     magnetic declination used without GNSS, deg
EKF2_NOAID_TOUT   int    5000000  500000  10000000  max inertial dead-reckoning time, us
LNDMC_TRIG_TIME   float  1.0      0.1     10.0      land detector trigger time, s
MIS_TAKEOFF_ALT   float  2.5      0.0     100.0     take-off altitude above home, m
MPC_LAND_SPEED    float  0.7      0.6     5.0       landing descent speed, m/s
MPC_MAN_Y_MAX     float  150.0    0.0     400.0     max manual yaw rate, deg/s
MPC_THR_HOVER     float  0.5      0.1     0.8       hover thrust, normalised
MPC_THR_MIN       float  0.12     0.05    0.5       min collective thrust in auto modes, normalised
MPC_TKO_SPEED     float  1.5      1.0     5.0       take-off climb rate, m/s
MPC_VEL_MANUAL    float  10.0     3.0     20.0      max horizontal velocity in POSCTL, m/s
MPC_XY_VEL_MAX    float  12.0     0.0     20.0      max horizontal velocity, m/s
MPC_Z_VEL_MAX_DN  float  1.5      0.5     4.0       max descent speed, m/s
MPC_Z_VEL_MAX_UP  float  3.0      0.5     8.0       max climb speed, m/s
NAV_DLL_ACT       int    0        0       6         GCS loss action (not simulated: the mock has no GCS-loss detector)
NAV_RCL_ACT       int    2        0       6         manual control loss action: 0 off,1 Hold,2 RTL,3 Land,5 Term,6 Disarm
SYS_AUTOSTART     int    10040    0       9999999   airframe id (informational)
"""


def _parse_table(text: str) -> tuple[ParamSpec, ...]:
    kinds = {"int": int, "float": float}
    specs = []
    for line in text.strip().splitlines()[1:]:  # (the header row names the columns)
        name, kind, default, lo, hi, doc = line.split(None, 5)
        k = kinds[kind]
        specs.append(ParamSpec(name, k, k(default), k(lo), k(hi), doc))
    return tuple(specs)


SPECS: tuple[ParamSpec, ...] = _parse_table(_TABLE)
_BY_NAME = {s.name: s for s in SPECS}


class ParamError(ValueError):
    """An unknown parameter or a value outside its range; the message names both."""


def encode_value(spec: ParamSpec, value: float) -> tuple[float, int]:
    """``(param_value, param_type)`` for PARAM_VALUE: int32 bytes reinterpreted as float32."""
    if spec.kind is int:
        (f,) = struct.unpack("<f", struct.pack("<i", int(value)))
        return f, MAV_PARAM_TYPE_INT32
    return float(value), MAV_PARAM_TYPE_REAL32


def decode_value(spec: ParamSpec, wire_value: float) -> float:
    """Value carried by a PARAM_SET float field for this parameter (bytewise for int32)."""
    if spec.kind is int:
        (i,) = struct.unpack("<i", struct.pack("<f", wire_value))
        return i
    return float(wire_value)


class ParamStore:
    """Current parameter values, by name, in PX4's index order (alphabetical)."""

    def __init__(self, overrides: dict | None = None):
        self._values = {s.name: s.default for s in SPECS}
        for name, value in (overrides or {}).items():
            self.set(name, value, where="config params")

    names = tuple(sorted(_BY_NAME))

    def spec(self, name: str) -> ParamSpec:
        try:
            return _BY_NAME[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}; the mock honours: {', '.join(self.names)}") from None

    def set(self, name: str, value: float, where: str = "PARAM_SET") -> float:
        spec = self.spec(name)
        v = float(value)
        if not math.isfinite(v) or not spec.lo <= v <= spec.hi:
            raise ParamError(f"{where}: {name}={value} outside [{spec.lo}, {spec.hi}]")
        self._values[name] = int(v) if spec.kind is int else v
        return self._values[name]

    def __getitem__(self, name: str) -> float:
        return self._values[name]

    def index(self, name: str) -> int:
        return self.names.index(name)

