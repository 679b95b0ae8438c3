"""The numbers of the MAVLink Gimbal Protocol v2 (``common.xml``) a gimbal device uses, and how this
gimbal's real state becomes them: ``GIMBAL_DEVICE_FLAGS``, ``GIMBAL_DEVICE_CAP_FLAGS``,
``GIMBAL_DEVICE_ERROR_FLAGS``, the heartbeat's ``MAV_STATE``.

Plain data, no pymavlink: the device (:mod:`.device`) and the tests share them; a test checks each
value against pymavlink's dialect.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from ..config import GimbalConfig

# ---------------------------------------------------------------- GIMBAL_DEVICE_FLAGS (status and set)
RETRACT = 1
NEUTRAL = 2
ROLL_LOCK = 4
PITCH_LOCK = 8
YAW_LOCK = 16
YAW_IN_VEHICLE_FRAME = 32
YAW_IN_EARTH_FRAME = 64
ACCEPTS_YAW_IN_EARTH_FRAME = 128

# ---------------------------------------------------------------- GIMBAL_DEVICE_CAP_FLAGS
CAP_RETRACT = 1
CAP_NEUTRAL = 2
CAP_HAS_ROLL_AXIS = 4
CAP_HAS_ROLL_FOLLOW = 8
CAP_HAS_ROLL_LOCK = 16
CAP_HAS_PITCH_AXIS = 32
CAP_HAS_PITCH_FOLLOW = 64
CAP_HAS_PITCH_LOCK = 128
CAP_HAS_YAW_AXIS = 256
CAP_HAS_YAW_FOLLOW = 512
CAP_HAS_YAW_LOCK = 1024
CAP_SUPPORTS_INFINITE_YAW = 2048
CAP_SUPPORTS_YAW_IN_EARTH_FRAME = 4096

# ---------------------------------------------------------------- GIMBAL_DEVICE_ERROR_FLAGS
AT_ROLL_LIMIT = 1
AT_PITCH_LIMIT = 2
AT_YAW_LIMIT = 4
ENCODER_ERROR = 8
POWER_ERROR = 16
MOTOR_ERROR = 32
SOFTWARE_ERROR = 64
COMMS_ERROR = 128
CALIBRATION_RUNNING = 256
NO_MANAGER = 512

#: the failures ArduPilot counts as unhealthy
UNHEALTHY = ENCODER_ERROR | POWER_ERROR | MOTOR_ERROR | SOFTWARE_ERROR | COMMS_ERROR

# ---------------------------------------------------------------- MAV_STATE, MAV_TYPE, ids
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5
MAV_STATE_EMERGENCY = 6
MAV_TYPE_GIMBAL = 26
MAV_AUTOPILOT_INVALID = 8
MAV_COMP_ID_GIMBAL = 154

#: Dynamixel Hardware Error Status bits → the failure they are. Input voltage and electrical shock
#: are the supply; overheating and overload the motor; the motor encoder its own flag.
HARDWARE_ERROR_FLAGS = {0x01: POWER_ERROR, 0x04: MOTOR_ERROR, 0x08: ENCODER_ERROR, 0x10: POWER_ERROR,
                        0x20: MOTOR_ERROR}

#: how close (rad) to a joint limit counts as "at the limit"
AT_LIMIT_RAD = math.radians(0.5)

AXIS_LIMIT_FLAG = {"roll": AT_ROLL_LIMIT, "pitch": AT_PITCH_LIMIT, "yaw": AT_YAW_LIMIT}


def axis_names(config: GimbalConfig) -> tuple[str, str, str]:
    """The MAVLink axis (``roll``, ``pitch``, ``yaw``) each joint turns, base → payload: the FLU
    axis it is mounted on at rest (x roll, y pitch, z yaw)."""
    return tuple({"x": "roll", "y": "pitch", "z": "yaw"}[j.axis] for j in config.joints)  # type: ignore[return-value]


def hardware_flags(errors: Sequence[int]) -> int:
    """``GIMBAL_DEVICE_ERROR_FLAGS`` of the servos' Hardware Error Status bytes."""
    out = 0
    for bits in errors:
        for bit, flag in HARDWARE_ERROR_FLAGS.items():
            if bits & bit:
                out |= flag
    return out


def limit_flags(config: GimbalConfig, joints: Sequence[float], clipped: Sequence[bool] = (False,) * 3) -> int:
    """``AT_*_LIMIT`` flags: a joint (rad) within :data:`AT_LIMIT_RAD` of a limit, or whose target was
    clipped to one (``clipped``, per joint)."""
    names = axis_names(config)
    out = 0
    for j, name, q, c in zip(config.joints, names, joints, clipped):
        if c or q <= j.min + AT_LIMIT_RAD or q >= j.max - AT_LIMIT_RAD:
            out |= AXIS_LIMIT_FLAG[name]
    return out


def cap_flags(config: GimbalConfig, *, earth_frame: bool) -> int:
    """``GIMBAL_DEVICE_CAP_FLAGS`` that tell the truth about this gimbal: retract with a park pose,
    neutral with a home pose, each axis it has a joint for (follow: always; lock: only with
    ``earth_frame``, i.e. stabilisation from the autopilot's attitude), infinite yaw only if the yaw
    joint turns at least a full turn each way, yaw in earth frame with ``earth_frame``."""
    flags = 0
    if "park" in config.orientations:
        flags |= CAP_RETRACT
    if "home" in config.orientations:
        flags |= CAP_NEUTRAL
    axis = {"roll": (CAP_HAS_ROLL_AXIS, CAP_HAS_ROLL_FOLLOW, CAP_HAS_ROLL_LOCK),
            "pitch": (CAP_HAS_PITCH_AXIS, CAP_HAS_PITCH_FOLLOW, CAP_HAS_PITCH_LOCK),
            "yaw": (CAP_HAS_YAW_AXIS, CAP_HAS_YAW_FOLLOW, CAP_HAS_YAW_LOCK)}
    for j, name in zip(config.joints, axis_names(config)):
        has, follow, lock = axis[name]
        flags |= has | follow | (lock if earth_frame else 0)
        if name == "yaw" and j.min <= -math.pi and j.max >= math.pi:
            flags |= CAP_SUPPORTS_INFINITE_YAW
    if earth_frame:
        flags |= CAP_SUPPORTS_YAW_IN_EARTH_FRAME
    return flags


def axis_limits(config: GimbalConfig) -> dict[str, tuple[float, float]]:
    """Per MAVLink axis the (min, max) angle in rad that its joint allows (NaN, NaN for an axis the
    gimbal lacks), in MAVLink's FRD sense: the angle ``d·(q − zero)`` of a joint with direction ``d``,
    negated about y and z (FLU → FRD: positive pitch is nose up, positive yaw is to the right)."""
    out = {"roll": (math.nan, math.nan), "pitch": (math.nan, math.nan), "yaw": (math.nan, math.nan)}
    for j, name in zip(config.joints, axis_names(config)):
        sign = j.direction * (1 if j.axis == "x" else -1)
        a, b = sign * (j.min - j.zero), sign * (j.max - j.zero)
        out[name] = (min(a, b), max(a, b))
    return out


@dataclass(frozen=True)
class Health:
    """What the device knows of its own health, for the status and the heartbeat."""

    hardware: int = 0        #: flags from the servos' hardware errors
    comms: bool = False      #: the bus lost replies recently, or was lost
    stopped: bool = False    #: the control loop ended on a fault: the gimbal cannot move
    software: bool = False   #: the control loop ended on an unexpected error

    def failure_flags(self) -> int:
        return self.hardware | (COMMS_ERROR if self.comms else 0) | (SOFTWARE_ERROR if self.software else 0)
