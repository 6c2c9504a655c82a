"""The actuator override stream: SET_ACTUATOR_CONTROL_TARGET (id 139), group 0.

Layout (``t3link.protocol``, SPEC §5): controls[0..3] = motor 1..4 thrust as a
fraction of F_max in [0, 1]; controls[4..5] = servo torque τ_r, τ_p as a
fraction of the servo torque limit in [-1, 1]; controls[6..7] = 0.
``time_usec`` echoes the HIGHRES_IMU sample the command answers, which is how
the vehicle knows, in lockstep, that the current sample has been answered.
"""
from __future__ import annotations

import numpy as np

from t3link import protocol as P
from t3link.link.connection import Connection
from t3link.types import ActuatorCommand

__all__ = ["ActuatorSender", "pack_controls", "ZERO_COMMAND"]

ZERO_COMMAND = ActuatorCommand()  # motors off, servos free: the safe command on the ground


def pack_controls(cmd: ActuatorCommand) -> list[float]:
    """The 8 ``controls`` of group 0 for ``cmd``; clipped to the documented ranges.

    Raises ValueError (and packs nothing) for a wrong shape, NaN or infinity:
    an override the vehicle would have to guess at is never sent.
    """
    thrust = np.asarray(cmd.thrust, dtype=float)
    servo = np.asarray(cmd.servo, dtype=float)
    if thrust.shape != (4,) or servo.shape != (2,):
        raise ValueError(f"actuator command needs 4 thrusts and 2 servo torques, got shapes "
                         f"{thrust.shape} and {servo.shape}")
    if not (np.all(np.isfinite(thrust)) and np.all(np.isfinite(servo))):
        raise ValueError(f"actuator command is not finite: thrust {thrust}, servo {servo}")
    controls = [0.0] * 8
    controls[P.CTRL_THRUST] = np.clip(thrust, 0.0, 1.0).tolist()
    controls[P.CTRL_SERVO] = np.clip(servo, -1.0, 1.0).tolist()
    return controls


class ActuatorSender:
    """Sends overrides to the vehicle of ``conn``; remembers the last one sent."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self.last_controls: list[float] = pack_controls(ZERO_COMMAND)
        self.last_time_usec = 0
        self.sent = 0

    def send(self, cmd: ActuatorCommand, time_usec: int) -> None:
        """Pack and send ``cmd`` answering the IMU sample ``time_usec`` (µs)."""
        controls = pack_controls(cmd)
        self._send(controls, time_usec)

    def resend_last(self) -> None:
        """Send the last command again (link-loss hold): same controls, same time_usec."""
        self._send(self.last_controls, self.last_time_usec)

    def _send(self, controls: list[float], time_usec: int) -> None:
        self.conn.mav.set_actuator_control_target_send(
            int(time_usec), 0, self.conn.target_system, self.conn.target_component, controls)
        self.last_controls, self.last_time_usec = controls, int(time_usec)
        self.sent += 1
