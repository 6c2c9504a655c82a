"""Vehicle telemetry → :class:`t3link.types.VehicleState`, one state per IMU sample.

The vehicle sends, per IMU sample, ATTITUDE_QUATERNION, ACTUATOR_OUTPUT_STATUS,
LOCAL_POSITION_NED (when due) and LAST the HIGHRES_IMU, which closes the
sample (SPEC §5 and the endpoint's contract). Every message is fed into the
one :class:`t3link.state.StateAssembler` that the in-process runner uses too,
so the controller cannot tell MAVLink from in-process.

Units on the wire are SI already (HIGHRES_IMU: m/s², rad/s; LOCAL_POSITION_NED:
m, m/s; ACTUATOR_OUTPUT_STATUS: see ``t3link.protocol``); times are vehicle
times (``time_usec`` µs, ``time_boot_ms`` ms).

Broken samples: a NaN or infinite field never reaches the controller. The
assembler drops bad attitude and position samples; here a bad actuator report
is dropped and a bad IMU sample reuses the last good gyro and accelerometer
values, so the sample still closes a state and is still answered (lockstep
would stall otherwise). :attr:`Telemetry.dropped` counts them.

Repeated samples: an IMU sample whose ``time_usec`` is not newer than the last
one (the lockstep vehicle re-sends its sample when the answer is late) closes
no state; ``on_repeat(time_usec)`` is called instead so the companion can send
the same answer again.
"""
from __future__ import annotations

import logging
import math
import time
from collections import deque
from typing import Callable, Iterator, NamedTuple

import numpy as np

from t3link import protocol as P
from t3link.link.connection import Connection, mavlink
from t3link.state import StateAssembler
from t3link.types import VehicleState

__all__ = ["Telemetry", "VehicleText"]

log = logging.getLogger("t3link.link")

_LANDED = {mavlink.MAV_LANDED_STATE_ON_GROUND: True, mavlink.MAV_LANDED_STATE_IN_AIR: False,
           mavlink.MAV_LANDED_STATE_TAKEOFF: False, mavlink.MAV_LANDED_STATE_LANDING: False}


class VehicleText(NamedTuple):
    """A STATUSTEXT heard on the link."""
    wall: float  # s, time.time() when it arrived
    severity: int  # MAV_SEVERITY
    text: str
    source: tuple[int, int]  # (system, component) of the sender


def _finite(*values) -> bool:
    return all(math.isfinite(v) for v in values)


class Telemetry:
    """Decode the vehicle's telemetry of one :class:`Connection`.

    ``next_state(timeout)`` returns the state of the next IMU sample or None;
    iterating yields states forever (MAVSDK style). ``last_time_usec`` is the
    exact ``time_usec`` of the last IMU sample, which the answering
    SET_ACTUATOR_CONTROL_TARGET must echo. ``on_text`` is called for every
    STATUSTEXT that does not come from this companion.
    """

    def __init__(self, conn: Connection, assembler: StateAssembler | None = None,
                 on_text: Callable[[VehicleText], None] | None = None):
        self.conn = conn
        self.assembler = assembler or StateAssembler()
        self.on_text = on_text
        self.last_time_usec: int | None = None
        self.last_imu_wall: float | None = None  # time.monotonic() of the last IMU sample
        self.last_imu_perf = 0.0  # time.perf_counter() when the last IMU sample's datagram was read
        self.samples = 0  # IMU samples closed
        self.dropped = 0  # broken samples (NaN / inf) kept from the controller
        self.repeats = 0  # IMU samples heard again (same or older time_usec)
        self.skipped = 0  # states passed over by latest_state (real time, behind)
        self.on_repeat: Callable[[int], None] | None = None  # called with the repeated time_usec
        self.texts: deque[VehicleText] = deque(maxlen=200)
        self._gyro = np.zeros(3)
        self._accel = np.array([0.0, 0.0, -9.81])  # at rest: specific force points up (FRD)
        self._dispatch = {
            "HIGHRES_IMU": self._imu, "ATTITUDE_QUATERNION": self._attitude,
            "LOCAL_POSITION_NED": self._position, "ACTUATOR_OUTPUT_STATUS": self._actuators,
            "HEARTBEAT": self._heartbeat, "EXTENDED_SYS_STATE": self._extended,
            "STATUSTEXT": self._statustext,
        }

    # --------------------------------------------------------------- api
    def feed(self, msg) -> VehicleState | None:
        """Take one message; return the closed state if it was an IMU sample."""
        handler = self._dispatch.get(msg.get_type())
        if handler is None:
            return None
        if msg.get_type() != "STATUSTEXT" and not self.conn.is_vehicle(msg):
            return None  # a routed GCS heartbeat or another component: not the vehicle's state
        return handler(msg)

    def next_state(self, timeout: float) -> VehicleState | None:
        """Read until an IMU sample closes a state; None after ``timeout`` s without one."""
        deadline = time.monotonic() + timeout
        while True:
            msg = self.conn.recv(max(0.0, deadline - time.monotonic()))
            if msg is not None:
                state = self.feed(msg)
                if state is not None:
                    return state
            elif time.monotonic() >= deadline:
                return None

    def latest_state(self, timeout: float) -> VehicleState | None:
        """Like :meth:`next_state`, then everything already received is read too and the
        newest state wins (real time: a late state is worse than a skipped one).
        :attr:`skipped` counts the states passed over."""
        state = self.next_state(timeout)
        if state is None:
            return None
        while True:
            msg = self.conn.recv(0.0)
            if msg is None:
                return state
            newer = self.feed(msg)
            if newer is not None:
                self.skipped += 1
                state = newer

    def __iter__(self) -> Iterator[VehicleState]:
        while True:
            state = self.next_state(1.0)
            if state is not None:
                yield state

    def imu_age(self) -> float:
        """Wall seconds since the last IMU sample (infinity before the first)."""
        return math.inf if self.last_imu_wall is None else time.monotonic() - self.last_imu_wall

    # ---------------------------------------------------------- handlers
    def _imu(self, m) -> VehicleState | None:
        if self.last_time_usec is not None and m.time_usec <= self.last_time_usec:
            # a re-sent (lockstep: our answer was late or lost) or stale sample: it closes
            # no new state, the controller must not see the same instant twice
            self.repeats += 1
            if self.on_repeat is not None:
                self.on_repeat(int(m.time_usec))
            return None
        gyro = (m.xgyro, m.ygyro, m.zgyro)
        accel = (m.xacc, m.yacc, m.zacc)
        if _finite(*gyro, *accel):
            self._gyro = np.array(gyro, dtype=float)
            self._accel = np.array(accel, dtype=float)
        else:
            self._drop("HIGHRES_IMU")
        self.last_time_usec = int(m.time_usec)
        self.last_imu_wall = time.monotonic()
        self.last_imu_perf = self.conn.rx_perf
        self.samples += 1
        return self.assembler.on_imu(m.time_usec * 1e-6, self._gyro, self._accel)

    def _attitude(self, m) -> None:
        if not _finite(m.q1, m.q2, m.q3, m.q4):
            self._drop("ATTITUDE_QUATERNION")
            return
        self.assembler.on_attitude((m.q1, m.q2, m.q3, m.q4))

    def _position(self, m) -> None:
        if not _finite(m.x, m.y, m.z, m.vx, m.vy, m.vz):
            self._drop("LOCAL_POSITION_NED")
            return
        self.assembler.on_position(m.time_boot_ms * 1e-3, (m.x, m.y, m.z), (m.vx, m.vy, m.vz))

    def _actuators(self, m) -> None:
        a = m.actuator
        n = min(int(m.active), len(a))
        if n < P.AOS_ALPHA_RATE.stop:
            self._drop("ACTUATOR_OUTPUT_STATUS (too few actuators)")
            return
        thrust, alpha, rate = a[P.AOS_THRUST], a[P.AOS_ALPHA], a[P.AOS_ALPHA_RATE]
        if not _finite(*thrust, *alpha, *rate):
            self._drop("ACTUATOR_OUTPUT_STATUS")
            return
        ok = None
        if n > P.AOS_MOTOR_OK and math.isfinite(a[P.AOS_MOTOR_OK]):
            bits = int(a[P.AOS_MOTOR_OK])
            ok = [bool(bits >> i & 1) for i in range(4)]
        self.assembler.on_actuators(thrust, alpha, rate, ok)

    def _heartbeat(self, m) -> None:
        self.assembler.on_flags(armed=bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))

    def _extended(self, m) -> None:
        landed = _LANDED.get(m.landed_state)
        if landed is not None:
            self.assembler.on_flags(landed=landed)

    def _statustext(self, m) -> None:
        src = (m.get_srcSystem(), m.get_srcComponent())
        if src == (self.conn.mav.srcSystem, self.conn.mav.srcComponent):
            return  # our own text routed back
        text = m.text if isinstance(m.text, str) else bytes(m.text).decode("utf-8", "replace")
        text = text.rstrip("\x00")
        vt = VehicleText(time.time(), int(m.severity), text, src)
        self.texts.append(vt)
        log.log(logging.WARNING if m.severity <= mavlink.MAV_SEVERITY_WARNING else logging.INFO,
                "STATUSTEXT from %d:%d: %s", src[0], src[1], text)
        if self.on_text is not None:
            self.on_text(vt)

    def _drop(self, what: str) -> None:
        self.dropped += 1
        if self.dropped <= 5 or self.dropped % 1000 == 0:
            log.warning("dropped a broken %s sample (NaN or inf); %d so far", what, self.dropped)
