"""MAVLink conventions shared by the vehicle and the companion (SPEC §5).

One place for ids, the layout of the actuator override and of the actuator
report, parameter names and the companion's status messages, so neither side
hard-codes the other's numbers. Import this module before pymavlink anywhere:
it selects MAVLink 2 (the MAVLink 1 dialects drop message ids above 255).
"""
from __future__ import annotations

import os

os.environ.setdefault("MAVLINK20", "1")

__all__ = [
    "VEHICLE_SYSID", "VEHICLE_COMPID", "COMPANION_COMPID", "GCS_SYSID",
    "CTRL_THRUST", "CTRL_SERVO", "AOS_THRUST", "AOS_SERVO_TORQUE", "AOS_ALPHA", "AOS_ALPHA_RATE",
    "AOS_MOTOR_OK", "AOS_COUNT",
    "FAILURE_UNIT_MOTOR", "FAILURE_UNIT_SERVO", "FAILURE_TYPE_OK", "FAILURE_TYPE_OFF",
    "PARAM_FAILURE_EN", "STATUS_MODE", "STATUS_FAULTS", "STATUS_DETECT_TIME",
    "MODE_NAMES", "DEFAULT_COMPANION_URL", "DEFAULT_GCS_URL",
]

VEHICLE_SYSID = 1
VEHICLE_COMPID = 1  # MAV_COMP_ID_AUTOPILOT1
COMPANION_COMPID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
GCS_SYSID = 255

DEFAULT_COMPANION_URL = "udpin:0.0.0.0:14540"
DEFAULT_GCS_URL = "udpin:0.0.0.0:14550"

# SET_ACTUATOR_CONTROL_TARGET, group 0: controls[] indices
CTRL_THRUST = slice(0, 4)  # motor 1..4 thrust, fraction of F_max in [0, 1]
CTRL_SERVO = slice(4, 6)  # tau_r, tau_p, fraction of the servo torque limit in [-1, 1]

# ACTUATOR_OUTPUT_STATUS.actuator[] indices: what the actuators really produce
AOS_THRUST = slice(0, 4)  # N, per motor; a dead motor reads 0
AOS_SERVO_TORQUE = slice(4, 6)  # N m, tau_r, tau_p as applied
AOS_ALPHA = slice(6, 8)  # rad, measured alpha_r, alpha_p (joint encoders)
AOS_ALPHA_RATE = slice(8, 10)  # rad/s, encoder rates
AOS_MOTOR_OK = 10  # bitmask as a float: bit i set = motor i+1 healthy (ESC telemetry)
AOS_COUNT = 11  # 'active' field

FAILURE_UNIT_MOTOR = 101  # FAILURE_UNIT_SYSTEM_MOTOR
FAILURE_UNIT_SERVO = 102  # FAILURE_UNIT_SYSTEM_SERVO
FAILURE_TYPE_OK = 0
FAILURE_TYPE_OFF = 1

PARAM_FAILURE_EN = "SYS_FAILURE_EN"

# The companion's periodic status (NAMED_VALUE_INT / NAMED_VALUE_FLOAT, 10 Hz)
STATUS_MODE = "T3_MODE"  # int: 0 nominal, 1 Mode 1 (k = 2, 4), 2 Mode 2 (k = 1, 3), 3 dual
STATUS_FAULTS = "T3_FAULT"  # int: bitmask of identified faulty motors (bit i = motor i+1)
STATUS_DETECT_TIME = "T3_DETT"  # float: vehicle time (s) of the last detection, -1 if none
MODE_NAMES = {0: "nominal", 1: "mode1", 2: "mode2", 3: "dual"}
