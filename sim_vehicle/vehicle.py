"""The simulated vehicle: plant + actuators + ground + sensors + failures.

:class:`Vehicle` is what the MAVLink endpoint and the in-process runner both
drive. It knows nothing of MAVLink. Time advances only through :meth:`step`
(physics at ``physics_rate`` Hz); sensor samples come at the IMU rate.

Actuators (SPEC §2–4):
- rotors: first-order thrust lag (``rotor.tau``), saturation to 0..F_max; a
  failed motor's target is 0 and it spins down with the same lag;
- servos: torque actuators, first-order lag at ``servo.bandwidth_hz``,
  saturation at ``servo.torque_max``; friction and hard stops are in the plant.
Disarmed, or with the override stream silent for ``command_timeout`` s of
vehicle time, every target is 0.

Ground: the vehicle starts at rest on the ground (TP CoG at z = 0). On the
ground it is held at rest, joints included (it stands on its gear), until the
rotors' thrust exceeds its weight. Touching the ground again (z ≥ 0 moving
down) lands it, or crashes it when faster than 1 m/s; |roll| or |pitch| of the
TP beyond 80° is a crash at once. After a crash the motors are cut and the
vehicle falls to the ground and stays there.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from t3link.airframe import G, Airframe
from sim_vehicle import dynamics as dyn
from sim_vehicle.sensors import Sensors

_F64 = np.dtype(np.float64)

__all__ = ["Vehicle", "Event", "CRASH_SPEED", "CRASH_TILT"]

CRASH_SPEED = 1.0  # m/s, SPEC §2
CRASH_TILT = math.radians(80.0)  # rad, SPEC §2


@dataclass(frozen=True)
class Event:
    """Something that happened, for STATUSTEXT and the ground-truth log."""
    t: float  # s, vehicle time
    kind: str  # failure | restore | crash | takeoff | landed | arm | disarm | override_timeout | ...
    detail: str = ""
    instance: int = 0  # motor number for failures, else 0


@dataclass
class _Actuators:
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(4))  # N, as produced
    torque: np.ndarray = field(default_factory=lambda: np.zeros(2))  # N m, as produced
    cmd_thrust: np.ndarray = field(default_factory=lambda: np.zeros(4))  # fraction [0, 1]
    cmd_servo: np.ndarray = field(default_factory=lambda: np.zeros(2))  # fraction [-1, 1]


class Vehicle:
    """One simulated T³ vehicle.

    Parameters: ``airframe``; ``seed`` for every noise source; ``physics_rate``
    in Hz (must be a multiple of the IMU rate); ``position`` (m, NED) and
    ``yaw`` (rad) of the start; ``airborne`` starts it hovering in the air at
    rest instead of on the ground, armed, with hover thrust already spinning;
    ``command_timeout`` in s of vehicle time.
    """

    def __init__(self, airframe: Airframe, seed: int = 0, physics_rate: float = 1000.0,
                 position=(0.0, 0.0, 0.0), yaw: float = 0.0, airborne: bool = False,
                 command_timeout: float = 0.2, ideal_sensors: bool = False):
        self.af = airframe
        self.params = dyn.params_from_airframe(airframe)
        self.dt = 1.0 / physics_rate
        ratio = physics_rate / airframe.imu.rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"physics_rate {physics_rate} Hz must be a multiple of the IMU rate "
                             f"{airframe.imu.rate_hz} Hz")
        self.steps_per_sample = int(round(ratio))
        self.command_timeout = command_timeout
        self.t = 0.0
        self.step_count = 0
        self.x = dyn.rest_state(position, yaw)
        self.act = _Actuators()
        self.motor_ok = np.ones(4, dtype=bool)
        self.failure_enabled = True
        self.armed = False
        self.crashed = False
        self.landed = not airborne
        self.events: list[Event] = []
        self._last_command_t = 0.0
        self._timed_out = False
        self._xdot = np.zeros(dyn.NX)
        self._rotor_alpha = 1.0 - math.exp(-self.dt / airframe.rotor.tau)
        self._servo_alpha = 1.0 - math.exp(-self.dt * 2 * math.pi * airframe.servo.bandwidth_hz)
        self.sensors = Sensors(airframe, seed, ideal=ideal_sensors)
        # kernel scratch: RK4 stages, Cholesky workspace, trial state, pose history ring
        self._use_fast = True
        self._K = np.empty((5, dyn.NX))
        self._W = np.empty((9, 8))
        self._xt = np.empty(dyn.NX)
        n_hist = int(math.ceil(self.sensors.latency / self.dt)) + 3
        self._hist = np.empty((n_hist, 1 + dyn.NX))
        self._flags = np.zeros(4, dtype=np.bool_)  # armed, timed out, crashed, landed
        self._scal = np.zeros(3)  # t, last command t, command timeout (s)
        self._consts = np.array([airframe.F_max, airframe.servo.torque_max, self._rotor_alpha,
                                 self._servo_alpha, airframe.M * G, self.dt])
        if airborne:
            self.armed = True
            self.act.thrust[:] = airframe.hover_thrust
            self.act.cmd_thrust[:] = airframe.hover_thrust / airframe.F_max
        self._xdot = dyn.derivative(self.x, self.act.thrust, self.act.torque, self.params)
        if self.landed:
            self._xdot[:] = 0.0
        self.sensors.record(self.t, self.x)

    # ----------------------------------------------------------------- inputs
    def set_command(self, thrust_frac, servo_frac) -> None:
        """Actuator override: thrust per motor as a fraction of F_max (0..1) and
        servo torque as a fraction of the limit (-1..1). Out-of-range values are
        clipped; NaN or infinity is refused with ValueError and changes nothing."""
        thrust = np.asarray(thrust_frac, dtype=float).reshape(4)
        servo = np.asarray(servo_frac, dtype=float).reshape(2)
        if not (np.all(np.isfinite(thrust)) and np.all(np.isfinite(servo))):
            raise ValueError("actuator command contains NaN or infinity; command ignored")
        self.act.cmd_thrust = np.clip(thrust, 0.0, 1.0)
        self.act.cmd_servo = np.clip(servo, -1.0, 1.0)
        self._last_command_t = self.t
        if self._timed_out:
            self._timed_out = False
            self._event("override_resumed", "actuator override stream resumed")

    def arm(self, armed: bool = True) -> None:
        if armed != self.armed:
            self.armed = armed
            self._last_command_t = self.t
            self._event("arm" if armed else "disarm", "armed" if armed else "disarmed")

    def inject_failure(self, motor: int, ok: bool = False) -> None:
        """Motor ``motor`` (1..4, 0 = all) fails (``ok=False``) or is restored."""
        if motor not in range(0, 5):
            raise ValueError(f"motor instance must be 0..4, got {motor}")
        motors = range(1, 5) if motor == 0 else (motor,)
        for m in motors:
            self.motor_ok[m - 1] = ok
            self._event("restore" if ok else "failure",
                        f"motor {m} {'restored' if ok else 'failed (OFF)'}", instance=m)

    # ------------------------------------------------------------------ time
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps.

        Runs of steps in which nothing happens (no event, no flag change) go
        through one compiled kernel (:func:`_advance`); the step that would
        raise an event (timeout, take-off, touchdown, crash) is then taken by
        the Python path below, so both paths give the same flight.
        """
        done = 0
        while done < n:
            if self._use_fast:
                done += self._fast_steps(n - done)
                if done >= n:
                    break
            self._step_slow()
            done += 1

    def _step_slow(self) -> None:
        """One physics step, the plain Python path (reference for the kernel)."""
        self._update_actuators()
        if self.landed:
            self._ground_step()
        else:
            self.x = dyn.rk4_step(self.x, self.act.thrust, self.act.torque, self.params, self.dt)
            self._check_ground_and_crash()
        self.step_count += 1
        self.t = self.step_count * self.dt
        self.sensors.record(self.t, self.x)

    def _fast_steps(self, n: int) -> int:
        """Up to ``n`` uneventful steps in the kernel; returns how many were taken."""
        a = self.act
        arrays = (a.thrust, a.torque, a.cmd_thrust, a.cmd_servo)
        if not all(type(v) is np.ndarray and v.dtype == _F64 and v.flags.c_contiguous for v in arrays):
            # someone assigned a list or another dtype: normalise once, then the kernel can use them
            for name in ("thrust", "torque", "cmd_thrust", "cmd_servo"):
                setattr(a, name, np.ascontiguousarray(getattr(a, name), dtype=np.float64))
        xdot = self._xdot
        if type(xdot) is not np.ndarray or xdot.dtype != _F64 or xdot.shape != (dyn.NX,):
            self._xdot = xdot = np.array(xdot, dtype=np.float64).reshape(dyn.NX)
        x = np.array(self.x, dtype=np.float64)  # a new array: holders of the old self.x keep theirs
        s = self._scal
        s[0], s[1], s[2] = self.t, self._last_command_t, self.command_timeout
        fl = self._flags
        fl[0], fl[1], fl[2], fl[3] = self.armed, self._timed_out, self.crashed, self.landed
        k = _advance(x, a.thrust, a.torque, a.cmd_thrust, a.cmd_servo, np.asarray(self.motor_ok, np.bool_),
                     fl, s, self._consts, self.params, n, self.step_count, self._hist, xdot,
                     self._K, self._W, self._xt)
        if k:
            self.x = x
            # Sensors only need the poses of the last latency window (mocap delay):
            # record those, in order; the older ones would be dropped at once.
            h = self._hist
            m = h.shape[0]
            for j in range(max(0, k - m), k):
                row = h[j % m]
                self.sensors.record(float(row[0]), row[1:])
            self.step_count += k
            self.t = self.step_count * self.dt
        return k

    def step_sample(self) -> None:
        """Advance to the next IMU sample."""
        self.step(self.steps_per_sample)

    def _update_actuators(self) -> None:
        af, a = self.af, self.act
        if self.armed and not self._timed_out and self.t - self._last_command_t > self.command_timeout:
            self._timed_out = True
            self._event("override_timeout",
                        f"no actuator override for {self.command_timeout:.2f} s: motors and servos to zero")
        live = self.armed and not self._timed_out and not self.crashed
        target_f = np.where(self.motor_ok & live, a.cmd_thrust * af.F_max, 0.0)
        target_t = a.cmd_servo * af.servo.torque_max if live else np.zeros(2)
        a.thrust += (target_f - a.thrust) * self._rotor_alpha
        a.torque += (target_t - a.torque) * self._servo_alpha

    def _ground_step(self) -> None:
        if self.crashed:
            return
        if self.act.thrust.sum() > self.af.M * G:
            self.landed = False
            self._event("takeoff", "lift-off")
            self.x = dyn.rk4_step(self.x, self.act.thrust, self.act.torque, self.params, self.dt)
            self._xdot = dyn.derivative(self.x, self.act.thrust, self.act.torque, self.params)
        else:
            self._xdot[:] = 0.0

    def _check_ground_and_crash(self) -> None:
        x = self.x
        rpy = dyn.quat_to_euler(x[3:7])
        if not self.crashed and (abs(rpy[0]) > CRASH_TILT or abs(rpy[1]) > CRASH_TILT):
            self._crash(f"tilt beyond 80° (roll {math.degrees(rpy[0]):.0f}°, pitch {math.degrees(rpy[1]):.0f}°)")
        if x[2] >= 0.0 and x[9] > 0.0:
            if x[9] > CRASH_SPEED and not self.crashed:
                self._crash(f"ground impact at {x[9]:.2f} m/s")
            elif not self.crashed:
                self._event("landed", f"touchdown at {x[9]:.2f} m/s")
            self.landed = True
            self.x = dyn.rest_state((x[0], x[1], 0.0), rpy[2], alpha=x[13:15])
            self._xdot[:] = 0.0
            return
        self._xdot = dyn.derivative(x, self.act.thrust, self.act.torque, self.params)

    def _crash(self, why: str) -> None:
        self.crashed = True
        self._event("crash", f"CRASH: {why}")

    def _event(self, kind: str, detail: str, instance: int = 0) -> None:
        self.events.append(Event(self.t, kind, detail, instance))

    # --------------------------------------------------------------- outputs
    @property
    def acceleration(self) -> np.ndarray:
        """TP CoG acceleration, m/s², world NED."""
        return self._xdot[7:10].copy()

    @property
    def euler(self) -> np.ndarray:
        """TP roll, pitch, yaw, rad."""
        return dyn.quat_to_euler(self.x[3:7])

    def imu(self):
        """TP IMU sample now: see :class:`sim_vehicle.sensors.ImuSample`."""
        return self.sensors.imu(self.t, self.x, self._xdot)

    def mocap(self):
        """Motion-capture sample (delayed, noisy): :class:`sim_vehicle.sensors.MocapSample`."""
        return self.sensors.mocap(self.t)

    def attitude_estimate(self) -> np.ndarray:
        """The autopilot's TP attitude estimate (quaternion w,x,y,z): truth plus noise."""
        return self.sensors.attitude(self.x)

    def encoders(self) -> np.ndarray:
        """Joint encoders: α_r, α_p (rad), α̇_r, α̇_p (rad/s)."""
        return self.sensors.encoders(self.x)

    def cog(self) -> np.ndarray:
        """Whole-vehicle CoG in the TP frame relative to the TP CoG (d_C), m."""
        return dyn.cog_in_tp(self.x, self.params)

    def fp_euler(self) -> np.ndarray:
        """FP roll, pitch, yaw, rad."""
        R_F = dyn.quat_to_rot(self.x[3:7]) @ dyn._rot_x(-self.x[13]) @ dyn._rot_y(-self.x[14])
        roll = math.atan2(R_F[2, 1], R_F[2, 2])
        pitch = -math.asin(max(-1.0, min(1.0, R_F[2, 0])))
        yaw = math.atan2(R_F[1, 0], R_F[0, 0])
        return np.array([roll, pitch, yaw])


@njit(cache=True)
def _advance(x, thrust, torque, cmd_thrust, cmd_servo, motor_ok, flags, scal, consts, params,
             n, step_count, hist, xdot, K, W, xt):
    """Up to ``n`` steps of :meth:`Vehicle._step_slow` that raise no event.

    Mutates ``x``, ``thrust``, ``torque``, ``xdot`` and writes row ``j %
    len(hist)`` = (t, x) after step j. ``flags`` = armed, timed out, crashed,
    landed; ``scal`` = t, last command t, command timeout (s); ``consts`` =
    F_max (N), servo torque limit (N m), rotor and servo lag factors per step,
    weight (N), dt (s). Stops *before* a step that would time
    out the override stream, take off, touch down or crash (nothing of that
    step is committed) and returns the number of steps taken.
    """
    armed, timed_out, crashed, landed = flags[0], flags[1], flags[2], flags[3]
    t, last_command_t, command_timeout = scal[0], scal[1], scal[2]
    F_max, torque_max, rotor_alpha, servo_alpha, weight, dt = (consts[0], consts[1], consts[2],
                                                               consts[3], consts[4], consts[5])
    nt = np.empty(4)
    nq = np.empty(2)
    airborne_last = False
    k = 0
    while k < n:
        if armed and not timed_out and t - last_command_t > command_timeout:
            break
        live = armed and not timed_out and not crashed
        for i in range(4):
            target = cmd_thrust[i] * F_max if (motor_ok[i] and live) else 0.0
            nt[i] = thrust[i] + (target - thrust[i]) * rotor_alpha
        for i in range(2):
            target = cmd_servo[i] * torque_max if live else 0.0
            nq[i] = torque[i] + (target - torque[i]) * servo_alpha
        if landed:
            if not crashed:
                if nt[0] + nt[1] + nt[2] + nt[3] > weight:
                    break  # take-off: the Python path raises the event
                xdot[:] = 0.0
            airborne_last = False
        else:
            dyn._rk4_into(x, nt, nq, params, dt, xt, K, W)
            qw, qx, qy, qz = xt[3], xt[4], xt[5], xt[6]
            roll = np.arctan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
            s = min(1.0, max(-1.0, 2 * (qw * qy - qz * qx)))
            pitch = np.arcsin(s)
            if not crashed and (abs(roll) > CRASH_TILT or abs(pitch) > CRASH_TILT):
                break
            if xt[2] >= 0.0 and xt[9] > 0.0:
                break
            x[:] = xt
            airborne_last = True
        thrust[:] = nt
        torque[:] = nq
        k += 1
        t = (step_count + k) * dt
        row = hist[(k - 1) % hist.shape[0]]
        row[0] = t
        row[1:] = x
    if airborne_last:
        dyn._derivative_into(x, thrust, torque, params, xdot, W)
    return k
