"""The companion's own reference generator for the ``t3link`` command.

With a ``trajectory`` (:class:`t3link.trajectory.Trajectory`, ``t3link
--trajectory FILE``) the plan follows it instead of take-off + hold, in
vehicle time, and still lands on request.

Phases: ``idle`` (on the ground, not started) → ``takeoff`` (a smooth ramp
from where the vehicle stands to the hold point) → ``hold`` → ``land`` (on
request: a smooth ramp down to ``flare_height`` above the ground, then a
constant ``touchdown_speed`` descent to ``sink`` m below the ground, so that
the vehicle touches down slowly, whatever the landing speed, and the position
loop then pulls thrust below weight) → ``landed`` (the companion cuts the motors and disarms).

The ramps are minimum-jerk (quintic) profiles s(τ) = 10τ³ − 15τ⁴ + 6τ⁵: zero
velocity and acceleration at both ends, so the reference never asks for a
step the attitude loops would have to chase. A ramp of length d at the mean
speed v lasts d / v (at least ``min_ramp`` s); its peak speed is 1.875·v.
Yaw follows the same profile along the shortest turn.

Touch-down is recognised from the vehicle's landed flag (EXTENDED_SYS_STATE,
``state.landed``) or, if the vehicle never reports one, from the position:
within 5 cm of the ground and slower than 0.1 m/s for 0.5 s.

All times are vehicle times (s), positions NED (m), angles rad.
"""
from __future__ import annotations

import math
from enum import Enum

import numpy as np

from t3link.types import Reference, VehicleState

__all__ = ["FlightPlan", "Phase", "min_jerk"]


class Phase(str, Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"
    HOLD = "hold"
    LAND = "land"
    LANDED = "landed"


def min_jerk(tau: float) -> tuple[float, float]:
    """(s, ds/dτ) of the quintic minimum-jerk profile at τ in [0, 1] (clamped)."""
    if tau <= 0.0:
        return 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0
    t2 = tau * tau
    return t2 * tau * (10 - 15 * tau + 6 * t2), 30 * t2 * (1 - tau) ** 2


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class _Ramp:
    def __init__(self, t0: float, p0, y0: float, p1, y1: float, speed: float, min_time: float):
        self.t0, self.p0, self.p1 = t0, np.asarray(p0, float), np.asarray(p1, float)
        self.y0, self.dy = y0, _wrap(y1 - y0)
        dist = float(np.linalg.norm(self.p1 - self.p0))
        self.T = max(dist / speed, min_time)

    def at(self, t: float) -> Reference:
        s, ds = min_jerk((t - self.t0) / self.T)
        return Reference(position=self.p0 + s * (self.p1 - self.p0), yaw=_wrap(self.y0 + s * self.dy),
                         velocity=(ds / self.T) * (self.p1 - self.p0))

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.T


class FlightPlan:
    """Take off to ``hold`` (m, NED), hold with heading ``yaw`` (rad), land on request.

    ``climb_speed`` and ``land_speed`` are the mean ramp speeds (m/s);
    ``ground_z`` the ground height (m, NED, 0 in the simulator); ``sink`` how
    far below the ground the landing ramp ends (m).
    """

    def __init__(self, hold=(0.0, 0.0, -1.5), yaw: float = 0.0, *, climb_speed: float = 0.5,
                 land_speed: float = 0.3, ground_z: float = 0.0, sink: float = 0.1,
                 min_ramp: float = 1.0, trajectory=None, flare_height: float = 0.3,
                 touchdown_speed: float = 0.15):
        hold = np.asarray(hold, dtype=float)
        if hold.shape != (3,) or not np.all(np.isfinite(hold)):
            raise ValueError(f"hold point must be 3 finite numbers x,y,z (m, NED), got {hold}")
        if hold[2] >= ground_z:
            raise ValueError(f"hold point z = {hold[2]} m is not above the ground (z < {ground_z} "
                             "in NED: up is negative)")
        if not (climb_speed > 0 and land_speed > 0 and math.isfinite(yaw)):
            raise ValueError("climb_speed and land_speed must be > 0 and yaw finite")
        self.hold, self.yaw = hold, float(yaw)
        self.trajectory = trajectory
        self.climb_speed, self.land_speed = climb_speed, land_speed
        self.ground_z, self.sink, self.min_ramp = ground_z, sink, min_ramp
        self.flare_height, self.touchdown_speed = flare_height, touchdown_speed
        self.phase = Phase.IDLE
        self._ramp: _Ramp | None = None
        self._last = Reference(position=hold.copy(), yaw=self.yaw)
        self._still_since: float | None = None
        self._flag_seen_airborne = False
        self.phase_changes: list[tuple[float, Phase]] = []

    # ------------------------------------------------------------ control
    def start(self, t: float, position, yaw: float) -> None:
        """Begin the take-off from ``position`` (m) and heading ``yaw`` (rad) at time ``t``.

        With a ``trajectory`` the plan follows it from now on (phase ``hold``):
        the trajectory itself holds the take-off ramp."""
        if self.trajectory is not None:
            self._set(t, Phase.HOLD)
            return
        self._ramp = _Ramp(t, position, yaw, self.hold, self.yaw, self.climb_speed, self.min_ramp)
        self._set(t, Phase.TAKEOFF)

    def land(self, t: float) -> None:
        """Begin the landing from the current reference (idempotent)."""
        if self.phase in (Phase.LAND, Phase.LANDED):
            return
        if self.phase == Phase.IDLE:
            self._set(t, Phase.LANDED)  # never took off: nothing to land
            return
        p0 = self._last.position
        target = np.array([p0[0], p0[1], max(self.ground_z - self.flare_height, p0[2])])
        self._ramp = _Ramp(t, p0, self._last.yaw, target, self._last.yaw, self.land_speed, self.min_ramp)
        self._still_since = None
        self._set(t, Phase.LAND)

    @property
    def done(self) -> bool:
        """True once touched down after a landing (the companion then disarms)."""
        return self.phase == Phase.LANDED

    def reference(self, t: float, state: VehicleState) -> Reference:
        """The reference at vehicle time ``t`` (s) given the latest ``state``."""
        self._flag_seen_airborne |= self.phase != Phase.IDLE and not state.landed
        if self.phase in (Phase.TAKEOFF, Phase.LAND):
            self._last = self._ramp.at(t)
            if self.phase == Phase.LAND and self._ramp.done(t):  # the flare: slow and steady
                t_end = self._ramp.t0 + self._ramp.T
                z = min(self._ramp.p1[2] + self.touchdown_speed * (t - t_end), self.ground_z + self.sink)
                v = self.touchdown_speed if z < self.ground_z + self.sink else 0.0
                self._last = Reference(position=np.array([*self._ramp.p1[:2], z]), yaw=self._last.yaw,
                                       velocity=np.array([0.0, 0.0, v]))
            if self.phase == Phase.TAKEOFF and self._ramp.done(t):
                self._last = Reference(position=self.hold.copy(), yaw=self.yaw)
                self._set(t, Phase.HOLD)
            elif self.phase == Phase.LAND and self._touched_down(t, state):
                self._set(t, Phase.LANDED)
        elif self.phase == Phase.HOLD:
            self._last = (self.trajectory.at(t) if self.trajectory is not None
                          else Reference(position=self.hold.copy(), yaw=self.yaw))
        return Reference(position=self._last.position.copy(), yaw=self._last.yaw,
                         velocity=np.asarray(self._last.velocity, float).copy())

    # ------------------------------------------------------------ helpers
    def _touched_down(self, t: float, state: VehicleState) -> bool:
        # the landed flag counts only once the vehicle has reported "in air": a
        # vehicle that never sends EXTENDED_SYS_STATE leaves it at its default
        self._flag_seen_airborne |= not state.landed
        if self._flag_seen_airborne and state.landed and state.position[2] > self.ground_z - 0.1:
            return True
        near = state.position[2] > self.ground_z - 0.05 and float(np.linalg.norm(state.velocity)) < 0.1
        if not near:
            self._still_since = None
            return False
        if self._still_since is None:
            self._still_since = t
        return t - self._still_since >= 0.5

    def _set(self, t: float, phase: Phase) -> None:
        self.phase = phase
        self.phase_changes.append((t, phase))
