"""The companion loop: telemetry → reference → controller → override, one answer per IMU sample.

:class:`Companion` owns the link pieces (``t3link.link``) around any
controller of the :class:`t3link.types.Controller` protocol and a
:class:`t3link.flight_plan.FlightPlan`:

1. :meth:`setup`: wait for the vehicle heartbeat, set the stream rates;
2. :meth:`run`: answer the first sample with motors off, arm (ARM denied is an
   :class:`~t3link.link.errors.ArmDenied`), start the take-off, then for every
   IMU sample: reference from the plan, ``controller.update``, send the
   command echoing the sample's ``time_usec``, announce mode switches
   (STATUSTEXT + log), the 10 Hz status, the heartbeat; after ``duration`` s of
   vehicle time or :meth:`request_land` (Ctrl-C / SIGTERM in the CLI): land,
   cut the motors, disarm, return.

In lockstep every HIGHRES_IMU gets exactly one answer (a sample the vehicle
re-sends gets the same answer again, and the controller never sees it twice).
In real time the loop answers as fast as samples arrive; when it is behind
(a command wait, a scheduling hiccup) it reads everything already received and
the newest sample wins: the latency stays bounded, at the price of a larger
dt for the controller at that step (``Telemetry.skipped`` counts the skipped
samples; the detector steps on the samples' real spacing). Measured on this
loaded 2-core machine: answering a backlog one by one let the lag grow to
2.4 s and crashed; newest-wins plus the fixes in docs/companion.md ("Why real
time used to fail") fly: latency p99 5.5 ms, no false alarm. In real time the
loop asks for nice −10; in both modes it freezes the GC's view of everything
built before the loop. Each cycle's timing is :attr:`timing_last`
(:class:`CycleTiming`, also the log's ``cyc``).

Link loss: after ``resend_after`` s of silence the last command is sent again
(same controls, same ``time_usec``: in lockstep this unblocks a vehicle whose
answer was lost and is ignored by one that already moved on); after
``link_timeout`` s (0.5 s) without HIGHRES_IMU the link is declared lost (log,
STATUSTEXT) and the last safe command keeps going out at ``hold_rate`` Hz (the
vehicle's own override timeout cuts the motors if it is really gone). When
the vehicle's heartbeats resume, the stream rates are requested again. A stop
request (Ctrl-C) while the link is lost cannot land: :meth:`run` raises
:class:`~t3link.link.errors.LinkLostError`.
A command that is not finite is never sent: the last one goes out instead.
"""
from __future__ import annotations

import gc
import logging
import os
import time
from dataclasses import dataclass

import numpy as np

from t3link.flight_plan import FlightPlan, Phase
from t3link.link.actuators import ZERO_COMMAND, ActuatorSender
from t3link.link.connection import Connection, mavlink
from t3link.link.errors import CommandError, LinkLostError, NoVehicleError
from t3link.link.flightlog import FlightLog
from t3link.link.status import StatusReporter
from t3link.link.telemetry import Telemetry, VehicleText
from t3link.types import ActuatorCommand, Controller, VehicleState

__all__ = ["Companion", "CycleTiming", "LinkTiming", "raise_priority", "stream_rates"]

log = logging.getLogger("t3link.companion")


@dataclass(frozen=True)
class LinkTiming:
    """Wall-clock timing of the link watchdog (s, Hz)."""
    link_timeout: float = 0.5  # s without HIGHRES_IMU: link lost
    resend_after: float = 0.1  # s of silence before the last command is sent again
    hold_rate: float = 50.0  # Hz, repeat rate of the last command while the link is down
    poll: float = 0.02  # s, longest wait for telemetry before the watchdog looks again


REALTIME_NICENESS = -10  # nice value the loop asks for in real time (see Companion.run)


def raise_priority(niceness: int = REALTIME_NICENESS) -> bool:
    """Lower this process's nice value (Linux: root or CAP_SYS_NICE); False if refused."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
        return True
    except (OSError, AttributeError):
        return False


@dataclass
class CycleTiming:
    """One cycle's timing, µs of ``time.perf_counter`` (in the log as ``cyc``, same order).

    ``rx``: reading and parsing telemetry since the previous cycle (skipped samples
    included); ``update``: ``controller.update``; ``send``: packing and sending the
    override; ``latency``: from reading the answered sample's datagram to the
    override's ``sendto`` returning; ``log``: writing the previous cycle's log line;
    ``skipped``: samples passed over since the previous cycle (newest wins)."""
    rx: float = 0.0
    update: float = 0.0
    send: float = 0.0
    latency: float = 0.0
    log: float = 0.0
    skipped: int = 0

    def as_list(self) -> list[float]:
        return [self.rx, self.update, self.send, self.latency, self.log, float(self.skipped)]


def stream_rates(imu_rate: float = 500.0, mocap_rate: float = 100.0) -> dict[int, float]:
    """Message id → rate (Hz) the companion asks for (SPEC §5)."""
    m = mavlink
    return {m.MAVLINK_MSG_ID_HIGHRES_IMU: imu_rate, m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: imu_rate,
            m.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: imu_rate,
            m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: mocap_rate,
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 10.0}


class Companion:
    """Fly ``controller`` along ``plan`` over ``conn``; see the module doc.

    ``rates``: message id → Hz for :meth:`setup` (default :func:`stream_rates`);
    ``log_path``: the JSONL log (``t3link.link.flightlog``), or None.
    """

    def __init__(self, conn: Connection, controller: Controller, plan: FlightPlan, *,
                 lockstep: bool = False, log_path=None, rates: dict[int, float] | None = None,
                 timing: LinkTiming = LinkTiming(), priority: bool = True):
        self.conn = conn
        self.controller = controller
        self.plan = plan
        self.lockstep = lockstep
        self.rates = stream_rates() if rates is None else rates
        self.timing = timing
        self.priority = priority  # real time: ask for a lower nice value (raise_priority)
        self.telemetry = Telemetry(conn, on_text=self._vehicle_text)
        self.actuators = ActuatorSender(conn)
        self.telemetry.on_repeat = self._on_repeat
        self.status = StatusReporter(conn)
        self.flightlog = FlightLog(log_path) if log_path else None
        self.link_lost = False
        self.link_losses = 0
        self.bad_commands = 0
        self.cycles = 0
        self.last_state: VehicleState | None = None
        self.timing_last = CycleTiming()  # the last cycle's timing (also in the log)
        self._rx_mark = 0.0
        self._skip_mark = 0
        self._log_us = 0.0
        self._land_requested = False
        self._lost_wall = 0.0
        self._last_resend = 0.0
        self._t0: float | None = None

    # ---------------------------------------------------------------- api
    def request_land(self) -> None:
        """Ask for a landing at the next sample (safe to call from a signal handler)."""
        self._land_requested = True

    def setup(self, timeout: float = 10.0) -> None:
        """Wait for the vehicle (NoVehicleError after ``timeout`` s) and set the stream rates."""
        self.status.heartbeat()
        self.conn.wait_vehicle(timeout)
        self.request_streams()

    def request_streams(self) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL for each stream; a refusal is logged, not fatal."""
        for msg_id, hz in self.rates.items():
            try:
                self.conn.set_message_interval(msg_id, hz, timeout=0.5, retries=2)
            except CommandError as exc:
                log.warning("stream rate %g Hz for message %d not set: %s", hz, msg_id, exc)

    def run(self, duration: float | None = None, *, arm_timeout: float = 10.0) -> None:
        """Arm, take off, hold, land after ``duration`` s (vehicle time) or on request, disarm."""
        if not self.lockstep and self.priority:
            # real time on a shared machine: at nice 0 other jobs preempted the loop mid-cycle
            # (controller.update p99 9 ms instead of 0.35 ms; docs/companion.md); the loop
            # sleeps in select between samples, so a lower nice value costs others little
            if raise_priority():
                log.info("real time: nice %d", REALTIME_NICENESS)
            else:
                log.warning("real time: could not lower the nice value (no permission); "
                            "expect late cycles on a loaded machine")
        # everything built so far lives for the whole flight: move it out of the collector's
        # reach, or one full collection scans it all in the loop (65 ms measured in real time)
        gc.collect()
        gc.freeze()
        first = self._first_state(arm_timeout)
        if self._land_requested:
            self._event(first.t, "companion", "stop requested before take-off: not arming")
            return
        self._event(first.t, "companion", "arming")
        self.conn.arm()
        self._t0 = first.t
        self.plan.start(first.t, first.position, float(first.euler[2]))
        hold = self.plan.hold
        self._announce(first.t, f"T3 takeoff to {hold[0]:.2f},{hold[1]:.2f},{hold[2]:.2f}")
        phase = self.plan.phase
        while not self.plan.done:
            state = self._next_state()
            if state is None:
                continue
            if self._land_requested or (duration is not None and state.t - self._t0 >= duration):
                self.plan.land(state.t)
            self.cycle(state)
            if self.plan.phase != phase:
                phase = self.plan.phase
                self._announce(state.t, f"T3 {phase.value}")
        self._finish()

    def cycle(self, state: VehicleState) -> ActuatorCommand:
        """One sample: reference, controller, send, announcements, status, log."""
        t0 = time.perf_counter()
        ref = self.plan.reference(state.t, state)
        if self.plan.phase in (Phase.IDLE, Phase.LANDED):
            cmd = ZERO_COMMAND
        else:
            cmd = self.controller.update(state.t, state, ref)
        t1 = time.perf_counter()
        cmd = self._send(state, cmd)
        t2 = time.perf_counter()
        # the command is out: everything below is off the sample-to-command path
        rx, sk = self.conn.rx_time, self.telemetry.skipped
        tm = CycleTiming(rx=(rx - self._rx_mark) * 1e6, update=(t1 - t0) * 1e6, send=(t2 - t1) * 1e6,
                         latency=(t2 - self.telemetry.last_imu_perf) * 1e6, log=self._log_us,
                         skipped=sk - self._skip_mark)
        self._rx_mark, self._skip_mark, self.timing_last = rx, sk, tm
        st = self.controller.status
        for t_ann, text in self.controller.drain_announcements():
            self._announce(t_ann, text, mavlink.MAV_SEVERITY_CRITICAL, source="controller")
        self.status.tick(state.t, st)
        if self.flightlog is not None:
            t3 = time.perf_counter()
            self.flightlog.sample(state, ref, cmd, st, self.plan.phase.value, tm.as_list())
            self._log_us = (time.perf_counter() - t3) * 1e6
        self.cycles += 1
        self.last_state = state
        return cmd

    def _send(self, state: VehicleState, cmd: ActuatorCommand) -> ActuatorCommand:
        """Send ``cmd`` answering ``state``; a command that is not finite is replaced by the last one."""
        try:
            self.actuators.send(cmd, self.telemetry.last_time_usec)
        except ValueError as exc:
            self.bad_commands += 1
            if self.bad_commands <= 5 or self.bad_commands % 500 == 0:
                self._event(state.t, "companion", f"controller command refused ({exc}); "
                            f"last command repeated ({self.bad_commands} so far)")
            self.actuators._send(self.actuators.last_controls, self.telemetry.last_time_usec)
            c = self.actuators.last_controls
            cmd = ActuatorCommand(thrust=np.array(c[0:4]), servo=np.array(c[4:6]))
        return cmd

    def close(self) -> None:
        if self.flightlog is not None:
            self.flightlog.close()

    # ------------------------------------------------------------ internals
    def _first_state(self, timeout: float) -> VehicleState:
        """The first IMU sample, answered with motors off (lockstep needs an answer)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.status.tick_wall()
            state = self.telemetry.next_state(0.1)
            if state is not None:
                self.actuators.send(ZERO_COMMAND, self.telemetry.last_time_usec)
                self.last_state = state
                return state
        raise NoVehicleError(f"vehicle heard but no HIGHRES_IMU within {timeout:g} s "
                             "(stream not running?)")

    def _next_state(self) -> VehicleState | None:
        """The next sample, running the watchdog while there is none."""
        state = (self.telemetry.next_state(self.timing.poll) if self.lockstep
                 else self.telemetry.latest_state(self.timing.poll))
        if state is not None:
            if self.link_lost:
                self.link_lost = False
                self._announce(state.t, "T3 link restored: telemetry resumed")
                self.request_streams()  # a restarted vehicle starts with its default rates
            return state
        self.status.tick_wall()
        age = self.telemetry.imu_age()
        now = time.monotonic()
        if self._land_requested and self.link_lost:
            # no telemetry, no landing: say so and leave; the vehicle's override
            # timeout cuts its motors once the commands stop
            self._event(self.last_state.t if self.last_state else None, "companion",
                        "stop requested while the link is lost: cannot land, giving up")
            raise LinkLostError("stop requested while the link to the vehicle is lost: cannot land; "
                                "the vehicle's override timeout will cut its motors")
        if age >= self.timing.link_timeout and not self.link_lost:
            self.link_lost, self._lost_wall = True, now
            self.link_losses += 1
            self._announce(self.last_state.t if self.last_state else None,
                           f"T3 link lost: no HIGHRES_IMU for {age:.2f} s, holding last command")
        if age >= self.timing.resend_after:
            period = 1.0 / self.timing.hold_rate
            if now - self._last_resend >= period:
                self._last_resend = now
                self.actuators.resend_last()
        hb = self.conn.last_vehicle_heartbeat
        if self.link_lost and hb is not None and hb > self._lost_wall:
            self._lost_wall = now  # one re-request per heartbeat heard while still lost
            self._event(None, "companion", "vehicle heartbeat again: requesting the streams")
            self.request_streams()
        return None

    def _finish(self) -> None:
        t = self.last_state.t if self.last_state else None
        self.actuators.send(ZERO_COMMAND, self.telemetry.last_time_usec or 0)
        try:
            self.conn.disarm()
            self._announce(t, "T3 landed, disarmed")
            self._drain(0.2)
        except CommandError as exc:
            self._event(t, "companion", f"disarm failed: {exc}")
            raise
        finally:
            if self.flightlog is not None:
                self.flightlog.flush()

    def _on_repeat(self, time_usec: int) -> None:
        """The vehicle asked again for a sample already answered: the same answer again."""
        if time_usec == self.actuators.last_time_usec:
            self.actuators.resend_last()

    def _drain(self, seconds: float) -> None:
        """Answer the samples still coming (motors off) for ``seconds`` of wall time, so a
        lockstep vehicle steps past the disarm and its own log shows it."""
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            state = self.telemetry.next_state(max(0.0, deadline - time.monotonic()))
            if state is not None:
                self.actuators.send(ZERO_COMMAND, self.telemetry.last_time_usec)

    def _announce(self, t: float | None, text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE,
                  source: str = "companion") -> None:
        self.status.announce(text, severity)
        self._event(t, source, text)

    def _event(self, t: float | None, source: str, text: str) -> None:
        (log.warning if source != "companion" or "lost" in text else log.info)("[t=%s] %s: %s",
            "-" if t is None else f"{t:.3f}", source, text)
        if self.flightlog is not None:
            self.flightlog.event(t, source, text)

    def _vehicle_text(self, vt: VehicleText) -> None:
        if self.flightlog is not None:
            self.flightlog.event(self.last_state.t if self.last_state else None, "vehicle", vt.text)

