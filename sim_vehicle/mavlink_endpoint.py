"""The simulated vehicle's MAVLink endpoint: one UDP socket, MAVLink 2, system 1 component 1.

:class:`VehicleEndpoint` drives a :class:`~sim_vehicle.vehicle.Vehicle` and
talks to the world (SPEC §5, docs/mavlink.md):

- sends from ONE socket to every link: the configured outputs (GCS,
  companion, extra ``--out``) and whoever wrote to it (:mod:`sim_vehicle.routing`);
- telemetry per IMU sample in a fixed order, HIGHRES_IMU last (it is the
  companion's trigger): ATTITUDE_QUATERNION, ATTITUDE, ACTUATOR_OUTPUT_STATUS,
  LOCAL_POSITION_NED, GLOBAL_POSITION_INT, SERVO_OUTPUT_RAW, SYS_STATUS,
  EXTENDED_SYS_STATE, STATUSTEXT of new events, HIGHRES_IMU — each when its
  stream is due (:mod:`sim_vehicle.streams`); HEARTBEAT at 1 Hz wall clock;
- COMMAND_LONG with a COMMAND_ACK for every one (AUTOPILOT_VERSION and HOME_POSITION on
  request, as MAVSDK asks on connect), the PARAM protocol
  (:mod:`sim_vehicle.params`), SET_ACTUATOR_CONTROL_TARGET as the override;
- real-time mode (samples paced to the wall clock) or lockstep (one sample per
  answer whose time_usec echoes the sample).

Malformed datagrams are counted (SYS_STATUS.errors_comm) and dropped; each
datagram is parsed by a fresh parser, so garbage can never swallow the bytes
of the next valid datagram.
"""
from __future__ import annotations

import copy
import gc
import math
import os
import select
import socket
import time
from dataclasses import dataclass
from functools import partial
from typing import Callable, Iterable

from t3link import protocol as proto  # sets MAVLINK20 before pymavlink loads
from pymavlink.dialects.v20 import common as mav

from sim_vehicle import messages as msgs
from sim_vehicle.params import Param, ParamError, ParamTable, decode_param_value
from sim_vehicle.routing import Router
from sim_vehicle.streams import StreamTable, UnknownStream

__all__ = ["VehicleEndpoint", "ScheduledFailure", "parse_address", "RESEND_TIMEOUT",
           "LAG_LIMIT", "CATCH_UP", "raise_priority", "DEFAULT_GCS", "DEFAULT_COMPANION", "DEFAULT_BIND"]

Address = tuple[str, int]
DEFAULT_GCS: Address = ("127.0.0.1", 14550)
DEFAULT_COMPANION: Address = ("127.0.0.1", 14540)
DEFAULT_BIND: Address = ("0.0.0.0", 0)  # ephemeral: clients listen (udpin) and learn our port
RESEND_TIMEOUT = 0.2  # s wall, lockstep: re-send the current sample when no answer came
LAG_LIMIT = 0.25  # s wall, real time: a lag this large is reported (once) by STATUSTEXT
CATCH_UP = 1.0  # samples, real time: a lag up to this many sample periods is caught up (the grid holds);
                # a larger one moves the grid (vehicle time pauses; no burst of back-to-back samples)
NOTICE_PERIOD = 1.0  # s wall between two rate-limited STATUSTEXTs of one kind
MAX_DATAGRAM = 1400  # bytes: a sample's packets share one datagram up to this size (fits an Ethernet MTU)
MAX_DATAGRAMS_PER_POLL = 2000  # a flood cannot starve the sample loop and the heartbeat
_SEVERITY = {"crash": mav.MAV_SEVERITY_ALERT, "failure": mav.MAV_SEVERITY_CRITICAL,
             "override_timeout": mav.MAV_SEVERITY_WARNING}
_PER_SAMPLE_ORDER = (31, 30, 375, 32, 33, 36, 1, 245)  # then STATUSTEXT, then HIGHRES_IMU (105)
_HIGHRES_IMU = 105
_AUTOPILOT_VERSION = 148
_HOME_POSITION = 242
_REQUEST_AUTOPILOT_CAPABILITIES = 520  # MAV_CMD, the deprecated predecessor of REQUEST_MESSAGE 148


def raise_priority(niceness: int = -10) -> bool:
    """Real time: lower this process's nice value (Linux: root or CAP_SYS_NICE); False if refused.

    Why: on a loaded 2-core machine the vehicle loop was preempted by other jobs for tens of
    ms (samples late, then a burst); a lower nice value makes the scheduler wake it on time
    while it still yields the CPU between samples (it sleeps in select most of the time)."""
    try:
        os.setpriority(os.PRIO_PROCESS, 0, niceness)
        return True
    except (OSError, AttributeError):
        return False


@dataclass(frozen=True)
class ScheduledFailure:
    """A failure (or restore) applied at vehicle time ``t`` s (``--fail``)."""
    t: float
    motor: int  # 1..4, 0 = all
    ok: bool = False  # True restores


def parse_address(text: str) -> Address:
    """'HOST:PORT' -> (host, port); ValueError with the reason otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"{text!r} is not HOST:PORT")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"{text!r}: port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise ValueError(f"{text!r}: port {p} out of range 0..65535")
    return host, p


class VehicleEndpoint:
    """A vehicle behind MAVLink. ``run()`` blocks until :meth:`stop` or ``duration``.

    ``outputs``: links to send to from the start (GCS, companion, extras).
    ``bind``: own address (port 0 = ephemeral; see :attr:`address`).
    ``failures``: :class:`ScheduledFailure` list. ``truth_log``: a
    :class:`~sim_vehicle.truth_log.TruthLog` updated after every sample.
    ``say``: where human-readable event lines go (None = silent).
    """

    def __init__(self, vehicle, outputs: Iterable[Address] = (DEFAULT_GCS, DEFAULT_COMPANION), *,
                 bind: Address = DEFAULT_BIND, lockstep: bool = False,
                 origin: msgs.Origin = msgs.Origin(), failures: Iterable[ScheduledFailure] = (),
                 truth_log=None, say: Callable[[str], None] | None = None,
                 resend_timeout: float = RESEND_TIMEOUT, priority: bool = True):
        self.vehicle = vehicle
        self.priority = priority  # real time: ask for a lower nice value (raise_priority)
        self.lockstep = lockstep
        self.origin = origin
        self.truth_log = truth_log
        self.say = say
        self.resend_timeout = resend_timeout
        self.failures = sorted(failures, key=lambda f: f.t)
        self.sample_dt = vehicle.dt * vehicle.steps_per_sample  # s, IMU period
        imu_rate = 1.0 / self.sample_dt
        self._mocap_every = max(1, int(round(imu_rate / vehicle.af.mocap.rate_hz)))

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, opt, 1 << 20)
            except OSError:
                pass  # the kernel's default is only a smaller buffer
        try:
            self.sock.bind(bind)
        except OSError as exc:
            self.sock.close()
            raise OSError(f"cannot bind UDP {bind[0]}:{bind[1]}: {exc.strerror or exc}") from None
        self.sock.setblocking(False)
        self.address: Address = self.sock.getsockname()

        self.mav = mav.MAVLink(None, proto.VEHICLE_SYSID, proto.VEHICLE_COMPID)
        self.router = Router(proto.VEHICLE_SYSID, proto.VEHICLE_COMPID, list(outputs))
        self.streams = StreamTable(imu_rate)
        self.params = self._make_params()
        # home = the ground point below the start (HOME_POSITION; MAVSDK asks for it on connect)
        self.home_ned = (float(vehicle.x[0]), float(vehicle.x[1]))  # m, north, east
        self.home_yaw = float(vehicle.euler[2])  # rad

        # counters (docs/mavlink.md: SYS_STATUS.errors_comm is bad_datagrams)
        self.bad_datagrams = 0
        self.unknown_messages = 0
        self.send_errors = 0
        self.samples_sent = 0
        self.companion_seen = False

        self._stop = False
        self._events_sent = 0
        self._chunk_id = 0
        self._notice_t: dict[str, float] = {}
        self._lag_reported = False
        self.resyncs = 0  # real time: times the sample grid was moved (the loop was late)
        self.time_lost = 0.0  # s wall by which the vehicle clock fell behind the wall clock
        self._answer_pending = False
        self._sample_index = 0
        self._mocap = None
        self._snapshot: msgs.Snapshot | None = None
        self._sample_msgs: list = []  # the current sample's messages, for a lockstep re-send
        self._load = 0.0
        self._batch: bytearray | None = None  # packets of the current sample, not yet sent

    # ---------------------------------------------------------------- params
    def _make_params(self) -> ParamTable:
        v = self.vehicle
        t = ParamTable()
        t.add(Param(proto.PARAM_FAILURE_EN, 1, 0, 1, integer=True,
                    doc="1 allows MAV_CMD_INJECT_FAILURE, 0 answers it DENIED",
                    on_set=lambda x: setattr(v, "failure_enabled", bool(x))))
        t.add(Param("COM_OVR_TIMEOUT", v.command_timeout, 0.01, 60.0,
                    doc="s of vehicle time without SET_ACTUATOR_CONTROL_TARGET before the actuators go to zero",
                    on_set=lambda x: setattr(v, "command_timeout", x)))
        for s in self.streams.streams():
            t.add(Param(s.param, self.streams.rate_hz(s.msg_id), 0.0, 10000.0,
                        doc=f"Hz, {s.name} stream rate (0 disables)",
                        on_set=partial(self._set_stream_rate, s.msg_id)))
        v.failure_enabled = True
        return t

    def _stream_now(self, msg_id: int) -> float:
        return time.monotonic() if self.streams.stream(msg_id).wall_clock else self.vehicle.t

    def _set_stream_rate(self, msg_id: int, hz: float) -> None:
        try:
            self.streams.set_rate_hz(msg_id, hz, self._stream_now(msg_id))
        except ValueError as exc:
            raise ParamError(str(exc)) from None

    def set_param(self, name: str, value: float) -> None:
        """Set a parameter as PARAM_SET does (ParamError on a bad name or value)."""
        p = self.params.set(name, value)
        if p.name.startswith("SR_"):
            # the table caps rates at the IMU rate: report what is really used
            sid = next(s.msg_id for s in self.streams.streams() if s.param == p.name)
            self.params.set_quiet(p.name, self.streams.rate_hz(sid))

    # ------------------------------------------------------------------ send
    def _send(self, msg, dests: Iterable[Address] | None = None) -> None:
        """Pack with the next sequence number and send to ``dests`` (None: every link).
        Inside a sample, messages for every link are collected into one datagram: one
        sendto per link instead of one per message (sendto dominates the loop's cost)."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        if dests is None and self._batch is not None:
            if len(self._batch) + len(buf) > MAX_DATAGRAM:
                self._flush_batch()
            self._batch += buf
            return
        self._send_raw(buf, self.router.links() if dests is None else dests)

    def _flush_batch(self) -> None:
        if self._batch:
            self._send_raw(bytes(self._batch), self.router.links())
            self._batch = bytearray()

    def _send_raw(self, buf: bytes, dests: Iterable[Address]) -> None:
        for addr in dests:
            try:
                self.sock.sendto(buf, addr)
            except OSError:
                self.send_errors += 1  # full buffer, unreachable peer: UDP loses it, we keep going

    def statustext(self, text: str, severity: int = mav.MAV_SEVERITY_INFO,
                   dests: Iterable[Address] | None = None) -> None:
        """Send a STATUSTEXT (chunked when longer than 50 characters) and echo it to ``say``."""
        self._chunk_id = self._chunk_id % 65535 + 1
        for m in msgs.build_statustext(text, severity, self._chunk_id):
            self._send(m, dests)
        if self.say is not None:
            self.say(f"[t={self.vehicle.t:8.3f}] {text}")

    def _notice(self, kind: str, text: str, severity: int = mav.MAV_SEVERITY_WARNING) -> None:
        """A STATUSTEXT at most once per NOTICE_PERIOD per kind (bad inputs can come at 500 Hz)."""
        now = time.monotonic()
        if now - self._notice_t.get(kind, -math.inf) >= NOTICE_PERIOD:
            self._notice_t[kind] = now
            self.statustext(text, severity)

    def _flush_events(self) -> None:
        events = self.vehicle.events
        while self._events_sent < len(events):
            ev = events[self._events_sent]
            self._events_sent += 1
            self.statustext(f"{ev.detail} (t={ev.t:.3f} s)", _SEVERITY.get(ev.kind, mav.MAV_SEVERITY_INFO))

    def _heartbeat(self) -> None:
        v = self.vehicle
        ok = int(sum(1 << i for i in range(4) if v.motor_ok[i]))
        self._send(msgs.build_heartbeat(None, v.armed, v.crashed, ok))

    def _heartbeat_if_due(self, now: float) -> None:
        if self.streams.due(0, now):
            self._heartbeat()

    # --------------------------------------------------------------- samples
    def _build(self, msg_id: int, s: msgs.Snapshot):
        if msg_id == 33:
            return msgs.build_global_position_int(s, self.origin)
        return msgs.BUILDERS[msg_id](s)

    def _take_sample(self) -> None:
        """Snapshot the vehicle and send the sample's messages, HIGHRES_IMU last."""
        v = self.vehicle
        if self._sample_index % self._mocap_every == 0 or self._mocap is None:
            self._mocap = v.mocap()  # on the mocap grid, whatever LOCAL_POSITION_NED's rate
        s = msgs.take_snapshot(v, self._mocap, self.bad_datagrams, self._load)
        self._snapshot = s
        out = []
        for mid in _PER_SAMPLE_ORDER:
            if self.streams.due(mid, s.t):
                out.append(self._build(mid, s))
        self._batch = bytearray()
        try:
            for m in out:
                self._send(m)
            self._flush_events()
            # in lockstep the HIGHRES_IMU is the clock: sent every sample whatever its rate
            if self.streams.due(_HIGHRES_IMU, s.t) or self.lockstep:
                imu = msgs.build_highres_imu(s)
                self._send(imu)
                out.append(imu)
            self._flush_batch()
        finally:
            self._batch = None
        self._sample_msgs = out
        self.samples_sent += 1

    def _resend_sample(self) -> None:
        """Lockstep: the current sample again (fresh sequence numbers), in one datagram."""
        self._batch = bytearray()
        try:
            for m in self._sample_msgs:
                self._send(m)
            self._flush_batch()
        finally:
            self._batch = None

    def _advance(self) -> None:
        """One IMU sample of physics, applying scheduled failures at their physics step."""
        v = self.vehicle
        remaining = v.steps_per_sample
        while True:
            while self.failures and self.failures[0].t <= v.t + 1e-9:
                f = self.failures.pop(0)
                v.inject_failure(f.motor, ok=f.ok)
            if remaining == 0:
                break
            k = remaining
            if self.failures:
                k = min(remaining, max(1, math.ceil((self.failures[0].t - v.t) / v.dt - 1e-9)))
            v.step(k)
            remaining -= k
        self._sample_index += 1
        if self.truth_log is not None:
            self.truth_log.update(v)

    # -------------------------------------------------------------- receive
    def _poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for datagrams and handle all that are queued."""
        try:
            ready, _, _ = select.select([self.sock], [], [], max(0.0, timeout))
        except (InterruptedError, ValueError, OSError):
            return
        if not ready:
            return
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue  # e.g. an ICMP error queued on the socket: nothing to read, keep going
            self.handle_datagram(data, addr)
            if self._answer_pending:
                return  # lockstep: step now, the rest waits in the socket buffer

    def handle_datagram(self, data: bytes, addr: Address) -> None:
        """Parse one datagram (fresh parser: no state carried between datagrams) and handle it."""
        parser = mav.MAVLink(None, 0, 0)
        parser.robust_parsing = True
        try:
            found = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises more than MAVError on hostile input
            self.bad_datagrams += 1
            return
        bad = parser.buf_len() > 0  # a truncated packet at the end
        for m in found:
            if isinstance(m, mav.MAVLink_bad_data):
                bad = True
            elif isinstance(m, mav.MAVLink_unknown):
                self.unknown_messages += 1  # other dialect (or garbage that looks framed): not routed
            else:
                try:
                    self._handle_message(m, addr)
                except Exception as exc:  # a handler bug must not kill the vehicle
                    self.bad_datagrams += 1
                    self._notice("handler", f"error handling {m.get_type()}: {exc}"[:200])
        if bad:
            self.bad_datagrams += 1

    def _handle_message(self, m, addr: Address) -> None:
        sysid, compid = m.get_srcSystem(), m.get_srcComponent()
        if not self.router.learn(sysid, compid, addr):
            return  # claims to be us: an echo or an impostor
        if compid == proto.COMPANION_COMPID:
            self.companion_seen = True
        route = self.router.route(addr, getattr(m, "target_system", None),
                                  getattr(m, "target_component", None))
        if route.forward:
            self._send_raw(bytes(m.get_msgbuf()), route.forward)
        if not route.local:
            return
        handler = self._HANDLERS.get(m.get_msgId())
        if handler is not None:
            handler(self, m, addr)

    # ------------------------------------------------------------- overrides
    def _on_override(self, m, addr: Address) -> None:
        if m.group_mlx != 0:
            self._notice("group", f"SET_ACTUATOR_CONTROL_TARGET group {m.group_mlx} ignored (only group 0)")
            return
        self.companion_seen = True
        c = m.controls
        if self.lockstep:
            s = self._snapshot
            if s is None or m.time_usec != s.time_usec or self._answer_pending:
                return  # a stale or duplicate answer: the sample it answers is gone
            self._answer_pending = True
        try:
            self.vehicle.set_command(c[proto.CTRL_THRUST], c[proto.CTRL_SERVO])
        except ValueError:
            # the last valid command stays; in lockstep the sample still advances
            self._notice("nan", "override with NaN/inf ignored; keeping the last command")

    # -------------------------------------------------------------- commands
    def _on_command_long(self, m, addr: Address) -> None:
        handler = self._COMMANDS.get(m.command)
        result = mav.MAV_RESULT_UNSUPPORTED
        after = None
        if handler is not None:
            result, after = handler(self, m)
        ack = mav.MAVLink_command_ack_message(m.command, result, 0, 0, m.get_srcSystem(),
                                              m.get_srcComponent())
        self._send(ack, [addr])
        if after is not None:
            after(addr)
        self._flush_events()

    def _on_command_int(self, m, addr: Address) -> None:
        ack = mav.MAVLink_command_ack_message(m.command, mav.MAV_RESULT_UNSUPPORTED, 0, 0,
                                              m.get_srcSystem(), m.get_srcComponent())
        self._send(ack, [addr])

    @staticmethod
    def _finite(*values: float) -> bool:
        return all(math.isfinite(x) for x in values)

    def _cmd_arm(self, m):
        if not self._finite(m.param1):
            return mav.MAV_RESULT_DENIED, None
        if m.param1 == 1:
            if self.vehicle.crashed:
                self._notice("arm", "arming denied: the vehicle has crashed", mav.MAV_SEVERITY_ERROR)
                return mav.MAV_RESULT_DENIED, None
            self.vehicle.arm(True)
        elif m.param1 == 0:
            self.vehicle.arm(False)
        else:
            return mav.MAV_RESULT_DENIED, None
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_inject_failure(self, m):
        unit, ftype, inst = m.param1, m.param2, m.param3
        if not self._finite(unit, ftype, inst):
            return mav.MAV_RESULT_DENIED, None
        if self.params.value(proto.PARAM_FAILURE_EN) == 0:
            self._notice("failen", f"failure injection disabled ({proto.PARAM_FAILURE_EN}=0)")
            return mav.MAV_RESULT_DENIED, None
        if unit != proto.FAILURE_UNIT_MOTOR:
            return mav.MAV_RESULT_UNSUPPORTED, None
        if ftype not in (proto.FAILURE_TYPE_OK, proto.FAILURE_TYPE_OFF):
            return mav.MAV_RESULT_UNSUPPORTED, None
        if inst != int(inst) or not 0 <= inst <= 4:
            return mav.MAV_RESULT_DENIED, None
        self.vehicle.inject_failure(int(inst), ok=(ftype == proto.FAILURE_TYPE_OK))
        return mav.MAV_RESULT_ACCEPTED, None

    def _cmd_request_message(self, m):
        mid = m.param1
        if not self._finite(mid) or mid != int(mid) or int(mid) not in mav.mavlink_map:
            return mav.MAV_RESULT_DENIED, None
        mid = int(mid)
        if mid == _AUTOPILOT_VERSION:
            return mav.MAV_RESULT_ACCEPTED, lambda addr: self._send(msgs.build_autopilot_version(), [addr])
        if mid == 0:
            return mav.MAV_RESULT_ACCEPTED, lambda addr: self._heartbeat()
        if mid == _HOME_POSITION:
            return mav.MAV_RESULT_ACCEPTED, lambda addr: self._send(self._home_position(), [addr])
        if (mid in msgs.BUILDERS or mid == 33) and self._snapshot is not None:
            s = self._snapshot
            return mav.MAV_RESULT_ACCEPTED, lambda addr: self._send(self._build(mid, s), [addr])
        return mav.MAV_RESULT_UNSUPPORTED, None

    def _home_position(self):
        return msgs.build_home_position(*self.home_ned, self.home_yaw, self.origin,
                                        int(round(self.vehicle.t * 1e6)))

    def _cmd_request_autopilot_capabilities(self, m):
        """MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES (520), p1 = 1: ACCEPTED, then AUTOPILOT_VERSION."""
        if m.param1 != 1:
            return mav.MAV_RESULT_DENIED, None  # also NaN
        return mav.MAV_RESULT_ACCEPTED, lambda addr: self._send(msgs.build_autopilot_version(), [addr])

    def _cmd_set_message_interval(self, m):
        mid, iv = m.param1, m.param2
        if not self._finite(mid, iv) or mid != int(mid):
            return mav.MAV_RESULT_DENIED, None
        mid = int(mid)
        if mid not in self.streams:
            return (mav.MAV_RESULT_UNSUPPORTED if mid in mav.mavlink_map else mav.MAV_RESULT_DENIED), None
        try:
            self.streams.set_interval_us(mid, iv, self._stream_now(mid))
        except (ValueError, UnknownStream):
            return mav.MAV_RESULT_DENIED, None
        self.params.set_quiet(self.streams.stream(mid).param, self.streams.rate_hz(mid))
        return mav.MAV_RESULT_ACCEPTED, None

    _COMMANDS = {
        mav.MAV_CMD_COMPONENT_ARM_DISARM: _cmd_arm,
        mav.MAV_CMD_INJECT_FAILURE: _cmd_inject_failure,
        mav.MAV_CMD_REQUEST_MESSAGE: _cmd_request_message,
        mav.MAV_CMD_SET_MESSAGE_INTERVAL: _cmd_set_message_interval,
        _REQUEST_AUTOPILOT_CAPABILITIES: _cmd_request_autopilot_capabilities,
    }

    # ---------------------------------------------------------------- params
    def _param_value(self, p: Param):
        return mav.MAVLink_param_value_message(p.name.encode("ascii"), float(p.value), p.mav_type,
                                               len(self.params), self.params.index(p.name))

    def _on_param_request_list(self, m, addr: Address) -> None:
        for name in self.params.names():
            self._send(self._param_value(self.params.get(name)), [addr])

    @staticmethod
    def _param_name(raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return raw.split("\x00", 1)[0]

    def _on_param_request_read(self, m, addr: Address) -> None:
        try:
            if m.param_index >= 0:
                p = self.params.by_index(m.param_index)
            else:
                p = self.params.get(self._param_name(m.param_id))
        except ParamError as exc:
            self.statustext(f"PARAM_REQUEST_READ: {exc}", mav.MAV_SEVERITY_ERROR, [addr])
            return
        self._send(self._param_value(p), [addr])

    def _on_param_set(self, m, addr: Address) -> None:
        name = self._param_name(m.param_id)
        if name not in self.params:
            self.statustext(f"PARAM_SET: unknown parameter {name!r}, nothing changed", mav.MAV_SEVERITY_ERROR)
            return
        try:
            self.set_param(name, decode_param_value(m.param_value, m.param_type))
        except ParamError as exc:
            self.statustext(f"PARAM_SET refused: {exc}", mav.MAV_SEVERITY_ERROR)
            self._send(self._param_value(self.params.get(name)), [addr])  # the unchanged value
            return
        self._send(self._param_value(self.params.get(name)))  # everyone learns the new value

    _HANDLERS = {
        mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: _on_override,
        mav.MAVLINK_MSG_ID_COMMAND_LONG: _on_command_long,
        mav.MAVLINK_MSG_ID_COMMAND_INT: _on_command_int,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_request_list,
        mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_request_read,
        mav.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
    }

    # ------------------------------------------------------------------ loop
    def stop(self) -> None:
        """Ask :meth:`run` to return (safe from a signal handler)."""
        self._stop = True

    def _done(self, duration: float | None) -> bool:
        return self._stop or (duration is not None and self.vehicle.t >= duration - 1e-9)

    def run(self, duration: float | None = None) -> None:
        """Serve until :meth:`stop` or until ``duration`` s of vehicle time have passed."""
        self._warm_up()
        if self.truth_log is not None and self._sample_index == 0:
            self.truth_log.update(self.vehicle)
        self._heartbeat_if_due(time.monotonic())
        self._take_sample()
        if self.lockstep:
            self._run_lockstep(duration)
        else:
            self._run_realtime(duration)

    def _warm_up(self) -> None:
        """Run every vehicle call once on a throwaway copy: the first call of a numba function
        loads (or compiles) it, which would otherwise be a lag spike at t = 0 in real time."""
        twin = copy.deepcopy(self.vehicle)
        twin.events = []
        twin.step_sample()
        msgs.take_snapshot(twin)

    def _run_realtime(self, duration: float | None) -> None:
        """One sample per ``sample_dt`` on a steady wall-clock grid; overrides are applied as
        they arrive, so each sample steps with the newest command.

        A late loop (a preempted process) catches up at most :data:`CATCH_UP` samples; beyond
        that the grid moves and vehicle time pauses for the lost wall time. Catching up a long
        lag would send a burst of samples back to back and step the physics for the whole lag
        on one stale command: open loop, and a companion that answers only the newest sample
        sees a gap. Pausing keeps vehicle-time sample spacing at ``sample_dt`` and bounds the
        vehicle-time age of every command by the companion's own latency."""
        dt = self.sample_dt
        if self.priority and not raise_priority() and self.say is not None:
            self.say("real time: could not lower the nice value (no permission); "
                     "expect late samples on a loaded machine")
        gc.collect()
        gc.freeze()  # a full collection of the loaded modules' objects was a pause of tens of ms
        next_wall = time.monotonic()
        while not self._done(duration):
            next_wall += dt
            self._poll(0.0)  # at least once per sample, even when behind
            while True:
                now = time.monotonic()
                self._heartbeat_if_due(now)
                rem = next_wall - now
                if rem <= 0 or self._stop:
                    break
                self._poll(min(rem, 0.05))
            busy_start = time.monotonic()
            lag = busy_start - next_wall
            if lag > CATCH_UP * dt:
                if lag > LAG_LIMIT and not self._lag_reported:
                    self._lag_reported = True
                    self.statustext(f"real-time loop {lag * 1e3:.0f} ms behind the wall clock; "
                                    "resyncing (physics slower than real time)", mav.MAV_SEVERITY_WARNING)
                self.resyncs += 1
                self.time_lost += lag
                next_wall = busy_start  # vehicle time pauses instead of bursting to catch up
            self._advance()
            self._take_sample()
            self._load += 0.02 * ((time.monotonic() - busy_start) / dt - self._load)

    def _run_lockstep(self, duration: float | None) -> None:
        last_sent = time.monotonic()
        while not self._done(duration):
            now = time.monotonic()
            self._heartbeat_if_due(now)
            if self._answer_pending:
                self._answer_pending = False
                self._advance()
                self._take_sample()
                last_sent = time.monotonic()
                continue
            if now - last_sent >= self.resend_timeout:
                self._resend_sample()  # packet loss (or nobody there yet): the same sample again
                last_sent = now
            wait = min(last_sent + self.resend_timeout, self._next_heartbeat()) - now
            self._poll(max(0.0, min(wait, 0.05)))

    def _next_heartbeat(self) -> float:
        return self.streams.next_due(0)

    def close(self) -> None:
        """Close the socket and the truth log (idempotent)."""
        if self.truth_log is not None:
            self.truth_log.update(self.vehicle)
            self.truth_log.close()
        try:
            self.sock.close()
        except OSError:
            pass

