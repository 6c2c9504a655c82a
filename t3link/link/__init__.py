"""The companion's MAVLink link, one module per capability (MAVSDK style).

- :mod:`~t3link.link.connection`: open a URL, wait for the vehicle, commands with ACK (arm, rates);
- :mod:`~t3link.link.telemetry`: vehicle telemetry → :class:`t3link.types.VehicleState` per IMU sample;
- :mod:`~t3link.link.actuators`: the SET_ACTUATOR_CONTROL_TARGET override stream;
- :mod:`~t3link.link.status`: the companion's heartbeat, STATUSTEXT and 10 Hz status;
- :mod:`~t3link.link.flightlog`: the companion's JSONL log;
- :mod:`~t3link.link.errors`: the typed errors.
"""
from t3link.link.actuators import ZERO_COMMAND, ActuatorSender, pack_controls
from t3link.link.connection import Connection, parse_url
from t3link.link.errors import (ArmDenied, BadUrlError, CommandDenied, CommandError, CommandTimeout,
                                LinkError, LinkLostError, NoVehicleError)
from t3link.link.flightlog import FlightLog, read_flight_log
from t3link.link.status import StatusReporter, fault_mask
from t3link.link.telemetry import Telemetry, VehicleText

__all__ = ["Connection", "parse_url", "Telemetry", "VehicleText", "ActuatorSender", "pack_controls",
           "ZERO_COMMAND", "StatusReporter", "fault_mask", "FlightLog", "read_flight_log",
           "LinkError", "BadUrlError", "NoVehicleError", "CommandError", "CommandDenied",
           "CommandTimeout", "ArmDenied", "LinkLostError"]
