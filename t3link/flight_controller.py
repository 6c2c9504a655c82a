"""Flight controller (FC, paper Fig. "control scheme" B): I_X,d → u_d.

Position and height PIDs turn the reference into a desired acceleration, and
that into the desired TP attitude and thrust I_X,d = [q_T,d, F_T,d] (paper
§II-B: translation depends only on the TP attitude and the thrust). Attitude
PIDs Λ_r, Λ_p, Λ_y turn I_X,d into torque demands; in fail-safe Mode i the
crippled channel switches to its own Λ^FS (slower: it acts through the CoG).
Every PID can be re-seeded so that a mode switch is bumpless.

Gains are for this model (the paper's Table II gains are in its own units and
hardware): nominal attitude ≈ 15 rad/s closed loop on the whole vehicle's
inertia, position ≈ 2 rad/s; see docs/controller.md.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from t3link.airframe import G, Airframe
from t3link.rotations import quat_to_rot, wrap_pi
from t3link.types import Reference, VehicleState

__all__ = ["PID", "Gains", "PositionController", "AttitudeController"]


class PID:
    """u = kp e + ki ∫e + kd ė_meas, with the integral clamped to ±i_limit (units of u)."""

    def __init__(self, kp: float, ki: float, kd: float, i_limit: float):
        self.kp, self.ki, self.kd, self.i_limit = kp, ki, kd, i_limit
        self.integral = 0.0

    def __call__(self, e: float, e_rate: float, dt: float, integrate: bool = True) -> float:
        """``integrate=False`` holds the integral (anti-windup while the axis is not being served)."""
        if integrate:
            self.integral = max(-self.i_limit, min(self.i_limit, self.integral + self.ki * e * dt))
        return self.kp * e + self.integral + self.kd * e_rate

    def seed(self, output: float, e: float, e_rate: float) -> None:
        """Set the integral so that the next output equals ``output`` (bumpless transfer)."""
        self.integral = max(-self.i_limit, min(self.i_limit, output - self.kp * e - self.kd * e_rate))


@dataclass(frozen=True)
class Gains:
    # position (per axis, acceleration m/s² per m, per m/s, per m·s)
    pos: tuple[float, float, float] = (3.0, 0.6, 3.0)  # kp, ki, kd (kd on velocity)
    height: tuple[float, float, float] = (6.0, 1.5, 4.5)
    max_tilt: float = math.radians(30.0)
    # attitude: angular acceleration per rad, per rad·s, per rad/s; times inertia gives torque
    att: tuple[float, float, float] = (225.0, 60.0, 24.0)
    yaw: tuple[float, float, float] = (25.0, 4.0, 9.0)
    att_fs: tuple[float, float, float] = (144.0, 12.0, 22.0)  # crippled channel (through the CoG)
    att_dual: tuple[float, float, float] = (100.0, 6.0, 26.0)  # both channels through the CoG (two motors out)


class PositionController:
    """Reference → desired TP attitude (roll, pitch, yaw) and collective thrust (N)."""

    def __init__(self, af: Airframe, gains: Gains = Gains()):
        self.af, self.g = af, gains
        kp, ki, kd = gains.pos
        self.pid = [PID(kp, ki, kd, 2.0), PID(kp, ki, kd, 2.0), PID(*gains.height, 4.0)]

    def __call__(self, state: VehicleState, ref: Reference, dt: float):
        e = ref.position - state.position
        ev = ref.velocity - state.velocity
        a = np.array([self.pid[i](e[i], ev[i], dt) for i in range(3)])
        f = self.af.M * (a - np.array([0.0, 0.0, G]))  # thrust vector wanted, world NED
        # tilt limit: keep the vertical component, shorten the horizontal one
        fz = min(f[2], -0.2 * self.af.M * G)
        h = f[:2]
        hmax = abs(fz) * math.tan(self.g.max_tilt)
        hn = float(np.hypot(*h))
        if hn > hmax:
            h = h * (hmax / hn)
        f = np.array([h[0], h[1], fz])
        yaw = ref.yaw
        # body z axis points along −f; roll and pitch for that axis at this yaw
        zb = -f / np.linalg.norm(f)
        c, s = math.cos(yaw), math.sin(yaw)
        xc = np.array([c, s, 0.0])
        yb = np.cross(zb, xc)
        yb /= np.linalg.norm(yb)
        xb = np.cross(yb, zb)
        pitch = math.asin(max(-1.0, min(1.0, -xb[2])))
        roll = math.atan2(yb[2], zb[2])
        R_T = quat_to_rot(state.quaternion)
        thrust = float(-(f @ R_T[:, 2]))  # the component the current attitude can deliver
        return np.array([roll, pitch, yaw]), max(thrust, 0.0)


class AttitudeController:
    """Desired attitude → torque demands τ_d (N m), per channel nominal or fail-safe."""

    def __init__(self, inertia: np.ndarray, gains: Gains = Gains()):
        self.J = np.asarray(inertia, float)  # roll, pitch, yaw inertia of the whole vehicle, kg m²
        self.g = gains
        self.nominal = [PID(*gains.att, 10.0), PID(*gains.att, 10.0), PID(*gains.yaw, 2.0)]
        # Λ^FS for roll and pitch; yaw keeps Λ_y (its demand is capped in fail-safe flight instead)
        self.failsafe = [PID(*gains.att_fs, 3.0), PID(*gains.att_fs, 3.0)]
        self.crippled: set[int] = set()  # channels (0 roll, 1 pitch) on their Λ^FS

    def errors(self, state: VehicleState, att_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        e = att_d - state.euler
        e[2] = wrap_pi(e[2])
        return e, -state.gyro

    def __call__(self, state: VehicleState, att_d: np.ndarray, dt: float,
                 hold_integral: tuple[int, ...] = ()) -> np.ndarray:
        """Torque demands; the channels in ``hold_integral`` do not integrate this sample."""
        e, er = self.errors(state, att_d)
        tau = np.empty(3)
        for i in range(3):
            pid = self.failsafe[i] if i in self.crippled else self.nominal[i]
            tau[i] = self.J[i] * pid(e[i], er[i], dt, integrate=i not in hold_integral)
        return tau

    def use_dual_gains(self) -> None:
        """Two motors out: both crippled channels share the CoG and fly softer (integrators kept)."""
        for i in (0, 1):
            pid = self.failsafe[i]
            pid.kp, pid.ki, pid.kd = self.g.att_dual

    def switch(self, channel: int, failsafe: bool, state: VehicleState, att_d: np.ndarray,
               tau_now: float) -> None:
        """Move ``channel`` to Λ^FS (or back) so that its torque demand continues from ``tau_now``."""
        e, er = self.errors(state, att_d)
        (self.crippled.add if failsafe else self.crippled.discard)(channel)
        pid = self.failsafe[channel] if failsafe else self.nominal[channel]
        pid.seed(tau_now / self.J[channel], e[channel], er[channel])
