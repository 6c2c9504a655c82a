"""Attitude conventions in one place (SPEC §2): R = R_z(yaw) R_y(pitch) R_x(roll),
quaternions w, x, y, z rotating body (FRD) vectors into the world (NED).

Plain numpy, used by the companion, the mission tools and the simulator's
Python side (the simulator's compiled kernels carry their own numba copies).
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["quat_to_euler", "euler_to_quat", "quat_to_rot", "wrap_pi"]


def quat_to_euler(q) -> np.ndarray:
    """Roll, pitch, yaw (rad) of a unit quaternion w, x, y, z."""
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion w, x, y, z of roll, pitch, yaw (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


def quat_to_rot(q) -> np.ndarray:
    """Rotation matrix (world from body) of a unit quaternion w, x, y, z."""
    w, x, y, z = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def wrap_pi(a):
    """Angle(s) wrapped to (−π, π] (rad); scalars stay scalars, arrays stay arrays."""
    out = np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)
    return float(out) if np.ndim(out) == 0 else out
