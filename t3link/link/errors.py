"""Typed errors of the companion's MAVLink link (MAVSDK style: one result per failure).

Every error is a :class:`LinkError`, so a caller that only wants "the link
failed" catches one class; the CLI maps each kind to a clear message and an
exit code.
"""
from __future__ import annotations

__all__ = ["LinkError", "BadUrlError", "NoVehicleError", "CommandError", "CommandDenied",
           "CommandTimeout", "ArmDenied", "LinkLostError"]


class LinkError(RuntimeError):
    """Anything that went wrong on the companion's MAVLink link."""


class BadUrlError(LinkError, ValueError):
    """The connection URL cannot be opened (unknown scheme, bad host:port, busy port)."""


class NoVehicleError(LinkError, TimeoutError):
    """No vehicle heartbeat (system 1, component 1) was heard within the timeout."""


class CommandError(LinkError):
    """A COMMAND_LONG did not succeed.

    ``command`` is the MAV_CMD number, ``result`` the MAV_RESULT the vehicle
    answered (None when it never answered)."""

    def __init__(self, message: str, command: int, result: int | None = None):
        super().__init__(message)
        self.command = command
        self.result = result


class CommandDenied(CommandError):
    """The vehicle answered the command with a result other than ACCEPTED."""


class CommandTimeout(CommandError, TimeoutError):
    """The vehicle never acknowledged the command (after all retries)."""


class ArmDenied(CommandDenied):
    """The vehicle refused MAV_CMD_COMPONENT_ARM_DISARM (arm or disarm)."""


class LinkLostError(LinkError):
    """The vehicle's telemetry stopped and the companion cannot go on (e.g. asked to land)."""
