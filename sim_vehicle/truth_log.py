"""Ground-truth log: the simulator's true state, applied inputs and events.

Two CSV files that numpy and pandas read directly (``pandas.read_csv``,
``numpy.genfromtxt(..., names=True, delimiter=",")``):

``truth.csv`` (one row per log period), columns, SI units, NED / FRD:
  t                     s, vehicle time
  x, y, z               m, TP CoG position
  vx, vy, vz            m/s, TP CoG velocity
  roll, pitch, yaw      rad, TP attitude (R = Rz Ry Rx)
  p, q, r               rad/s, TP body rates
  alpha_r, alpha_p      rad, relative attitude (SPEC §2)
  alpha_r_dot, alpha_p_dot  rad/s
  fp_roll, fp_pitch, fp_yaw rad, FP attitude
  cog_x, cog_y, cog_z   m, whole CoG in the TP frame from the TP CoG (d_C)
  F1..F4                N, thrust as produced by each rotor
  cmd1..cmd4            1, thrust command as a fraction of F_max
  tau_r, tau_p          N m, servo torque as produced
  cmd_tau_r, cmd_tau_p  1, servo command as a fraction of the torque limit
  motor_ok              bitmask, bit i = motor i+1 healthy
  armed, landed, crashed  0/1

``<stem>.events.csv``: t, kind, instance, detail — one row per event
(failure, restore, crash, takeoff, landed, arm, disarm, override_timeout, ...).
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

__all__ = ["TruthLog", "TRUTH_COLUMNS", "EVENT_COLUMNS", "events_path"]

TRUTH_COLUMNS = (
    "t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
    "alpha_r", "alpha_p", "alpha_r_dot", "alpha_p_dot", "fp_roll", "fp_pitch", "fp_yaw",
    "cog_x", "cog_y", "cog_z", "F1", "F2", "F3", "F4", "cmd1", "cmd2", "cmd3", "cmd4",
    "tau_r", "tau_p", "cmd_tau_r", "cmd_tau_p", "motor_ok", "armed", "landed", "crashed",
)
EVENT_COLUMNS = ("t", "kind", "instance", "detail")


def events_path(truth_path: str | Path) -> Path:
    p = Path(truth_path)
    return p.with_name(p.stem + ".events.csv")


class TruthLog:
    """Writes a vehicle's truth at ``rate`` Hz (a divisor of the IMU rate keeps rows even) and every event as it happens."""

    def __init__(self, path: str | Path, rate: float = 250.0):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.period = 1.0 / rate
        self._next_t = 0.0
        self._events_seen = 0
        self._f = open(self.path, "w", newline="", encoding="utf-8")
        self._w = csv.writer(self._f)
        self._w.writerow(TRUTH_COLUMNS)
        self._ef = open(events_path(self.path), "w", newline="", encoding="utf-8")
        self._ew = csv.writer(self._ef)
        self._ew.writerow(EVENT_COLUMNS)

    def update(self, vehicle) -> None:
        """Call after each vehicle step; writes what is due."""
        for ev in vehicle.events[self._events_seen:]:
            self._ew.writerow((f"{ev.t:.6f}", ev.kind, ev.instance, ev.detail))
            self._ef.flush()
        self._events_seen = len(vehicle.events)
        if vehicle.t + 1e-9 < self._next_t:
            return
        # on the grid k·period, so that the rows are evenly spaced whatever the step
        self._next_t = (np.floor(vehicle.t / self.period + 1e-6) + 1) * self.period - 1e-9
        x = vehicle.x
        a = vehicle.act
        ok = int(sum(1 << i for i in range(4) if vehicle.motor_ok[i]))
        row = np.concatenate((
            [vehicle.t], x[0:3], x[7:10], vehicle.euler, x[10:13], x[13:17], vehicle.fp_euler(),
            vehicle.cog(), a.thrust, a.cmd_thrust, a.torque, a.cmd_servo,
            [ok, int(vehicle.armed), int(vehicle.landed), int(vehicle.crashed)]))
        self._w.writerow([f"{v:.7g}" for v in row])

    def close(self) -> None:
        for f in (self._f, self._ef):
            if not f.closed:
                f.close()
