"""Builds the controller's :class:`VehicleState` from sensor samples.

The MAVLink link and the in-process runner feed the same assembler, one call
per kind of sample; the IMU sample is the trigger that closes a state (the
vehicle sends it last in each sample's burst). Motion capture arrives late and
slower than the IMU: its position is carried forward to the IMU time with its
velocity, a first-order latency compensation.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from t3link.rotations import quat_to_euler
from t3link.types import VehicleState

__all__ = ["StateAssembler", "quat_to_euler"]


class StateAssembler:
    def __init__(self) -> None:
        self._s = VehicleState()
        self._pos_t: float | None = None
        self._pos = np.zeros(3)

    def on_attitude(self, quaternion) -> None:
        q = np.asarray(quaternion, dtype=float)
        n = float(np.linalg.norm(q))
        if not math.isfinite(n) or n < 0.5:
            return  # a broken sample is dropped, the last good one stays
        self._s.quaternion = q / n
        self._s.euler = quat_to_euler(self._s.quaternion)

    def on_position(self, t_sample: float, position, velocity) -> None:
        """Motion capture: ``t_sample`` is when the pose was true (s)."""
        p, v = np.asarray(position, float), np.asarray(velocity, float)
        if np.all(np.isfinite(p)) and np.all(np.isfinite(v)):
            self._pos_t, self._pos, self._s.velocity = t_sample, p.copy(), v.copy()

    def on_actuators(self, thrust, alpha, alpha_rate, motor_ok=None) -> None:
        self._s.motor_thrust = np.asarray(thrust, float).copy()
        self._s.alpha = np.asarray(alpha, float).copy()
        self._s.alpha_rate = np.asarray(alpha_rate, float).copy()
        if motor_ok is not None:
            self._s.motor_ok = np.asarray(motor_ok, bool).copy()

    def on_flags(self, armed: bool | None = None, landed: bool | None = None) -> None:
        if armed is not None:
            self._s.armed = bool(armed)
        if landed is not None:
            self._s.landed = bool(landed)

    def on_imu(self, t: float, gyro, accel) -> VehicleState:
        """Close the state of the IMU sample at ``t`` (s) and return a copy."""
        self._s.t = float(t)
        self._s.gyro = np.asarray(gyro, float).copy()
        self._s.accel = np.asarray(accel, float).copy()
        if self._pos_t is not None:
            lag = min(max(t - self._pos_t, 0.0), 0.1)
            self._s.position = self._pos + self._s.velocity * lag
        return replace(self._s)
