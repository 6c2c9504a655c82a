"""Typed values that cross the controller boundary.

The controller contract (RotorPy style) is ``update(t, state, reference) ->
ActuatorCommand``. The same :class:`VehicleState` is built from MAVLink
telemetry (``t3link.link``) and from the simulator's sensor samples in process
(``mission.inprocess``) by one :class:`t3link.state.StateAssembler`, so a
controller cannot tell the two apart.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["VehicleState", "Reference", "ActuatorCommand", "ControllerStatus", "Controller"]


def _zeros3() -> np.ndarray:
    return np.zeros(3)


@dataclass
class VehicleState:
    """What the companion knows at one IMU sample. SI units, NED / FRD."""
    t: float = 0.0  # s, vehicle time of the IMU sample
    position: np.ndarray = field(default_factory=_zeros3)  # m, TP CoG (motion capture)
    velocity: np.ndarray = field(default_factory=_zeros3)  # m/s
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))  # w,x,y,z
    euler: np.ndarray = field(default_factory=_zeros3)  # rad, TP roll, pitch, yaw
    gyro: np.ndarray = field(default_factory=_zeros3)  # rad/s, TP body rates
    accel: np.ndarray = field(default_factory=_zeros3)  # m/s², specific force, TP body
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(2))  # rad, α_r, α_p
    alpha_rate: np.ndarray = field(default_factory=lambda: np.zeros(2))  # rad/s
    motor_thrust: np.ndarray | None = None  # N per motor as reported by the ESCs, if any
    motor_ok: np.ndarray | None = None  # bool per motor as reported, if any
    armed: bool = False
    landed: bool = True


@dataclass
class Reference:
    """Where the vehicle should be."""
    position: np.ndarray = field(default_factory=_zeros3)  # m, NED
    yaw: float = 0.0  # rad
    velocity: np.ndarray = field(default_factory=_zeros3)  # m/s, feed-forward


@dataclass
class ActuatorCommand:
    """The override: what SET_ACTUATOR_CONTROL_TARGET carries (SPEC §5)."""
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(4))  # fraction of F_max, [0, 1]
    servo: np.ndarray = field(default_factory=lambda: np.zeros(2))  # fraction of torque limit, [-1, 1]


@dataclass
class ControllerStatus:
    mode: int = 0  # 0 nominal, 1 Mode 1 (k = 2, 4), 2 Mode 2 (k = 1, 3), 3 dual
    faulty: tuple[int, ...] = ()  # identified faulty motors, 1..4
    detect_time: float | None = None  # s, vehicle time of the last detection


class Controller(Protocol):
    status: ControllerStatus

    def update(self, t: float, state: VehicleState, reference: Reference) -> ActuatorCommand: ...

    def drain_announcements(self) -> list[tuple[float, str]]:
        """(vehicle time s, text) of every mode switch since the last call."""
        ...
