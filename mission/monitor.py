"""Ground-station side: attach to a vehicle, decode its telemetry, stream it to rerun.

:class:`GroundStation` is one pymavlink ``udpin`` link as system 255 (a GCS,
SPEC §5) that reads every datagram, writes every message in and out to a
``.tlog`` (mavutil's logfile format: 8-byte big-endian µs timestamp + the
packet, which ``mavlogdump.py`` reads), and keeps a :class:`TelemetryState`:
vehicle time, pose, actuators, armed flag, the companion's mode switches
(from its T3_MODE / T3_FAULT / T3_DETT status, ``t3link.protocol``) and the
STATUSTEXT lines.

``t3-mission monitor --connect udpin:0.0.0.0:14550`` uses it to show any
running vehicle live in rerun; the mission runner uses it as its own GCS.
"""
from __future__ import annotations

import errno
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from t3link import protocol as P  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink import mavutil

from mission.metrics import ModeSwitch
from mission.telemetry_rerun import Frame, RerunTelemetry

__all__ = ["GroundStation", "GroundStationError", "TelemetryState", "monitor", "mavlink",
           "status_text"]

mavlink = mavutil.mavlink


class GroundStationError(RuntimeError):
    """The ground-station link cannot be opened (port in use, bad URL); one clear line."""


@dataclass
class TelemetryState:
    """What the ground station knows, SI units. ``t`` is vehicle time (s) of the
    newest sample seen (from time_boot_ms / time_usec)."""
    t: float = 0.0
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(4))
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(2))
    motor_ok: np.ndarray = field(default_factory=lambda: np.ones(4, dtype=bool))
    armed: bool = False
    vehicle_seen: bool = False
    companion_seen: bool = False
    mode_seen: bool = False  # the companion's T3_MODE has been heard (else `mode` means nothing)
    mode: int = 0
    crashed: bool = False  # HEARTBEAT MAV_STATE_EMERGENCY or a "CRASH…" STATUSTEXT of the vehicle
    crash_text: str = ""
    landed: bool | None = None  # EXTENDED_SYS_STATE, None until heard
    faulty: tuple[int, ...] = ()
    detect_time: float = -1.0
    switches: list[ModeSwitch] = field(default_factory=list)
    texts: list[tuple[float, int, str]] = field(default_factory=list)  # (t, sysid/compid, text)
    counts: dict[str, int] = field(default_factory=dict)


def _check_udp_port_free(url: str) -> None:
    """For ``udpin:HOST:PORT``: refuse a port another socket holds. mavutil binds
    with SO_REUSEADDR, and on Linux two such UDP sockets share a port silently
    (one of them gets the datagrams); a probe bind without it sees the owner."""
    if not url.startswith("udpin:"):
        return
    host, _, port = url[len("udpin:"):].rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        raise GroundStationError(f"{url}: expected udpin:HOST:PORT, e.g. udpin:0.0.0.0:14550") from None
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host or "0.0.0.0", port_n))
    except OSError as exc:
        hint = (" (another ground station or monitor listens there; pick another port)"
                if exc.errno == errno.EADDRINUSE else "")
        raise GroundStationError(f"cannot listen on {url}: {exc.strerror or exc}{hint}") from None
    finally:
        probe.close()


class GroundStation:
    """A GCS link on ``url`` (``udpin:HOST:PORT``) logging to ``tlog`` if given.

    ``on_frame`` is called with a :class:`Frame` at attitude samples, at most
    ``frame_rate`` Hz of vehicle time;
    ``on_text`` with (t, text) for each STATUSTEXT.
    """

    def __init__(self, url: str, tlog: str | Path | None = None, source_system: int = P.GCS_SYSID,
                 on_frame: Callable[[Frame], None] | None = None,
                 on_text: Callable[[float, str], None] | None = None, frame_rate: float = 50.0):
        _check_udp_port_free(url)
        try:
            self.conn = mavutil.mavlink_connection(
                url, source_system=source_system, source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER)
        except OSError as exc:
            hint = (" (another ground station or monitor listens there; pick another port)"
                    if getattr(exc, "errno", None) == 98 else "")
            raise GroundStationError(f"cannot listen on {url}: {exc.strerror or exc}{hint}") from None
        except Exception as exc:  # mavutil raises plain Exceptions for URLs it cannot parse
            raise GroundStationError(f"cannot open {url!r} as a MAVLink link: {exc}") from None
        if not hasattr(self.conn, "port") or not hasattr(self.conn.port, "fileno"):
            raise GroundStationError(f"{url}: expected a UDP URL such as udpin:0.0.0.0:14550")
        self.mav = self.conn.mav
        self.state = TelemetryState()
        self.on_frame = on_frame
        self.on_text = on_text
        self._tlog = open(tlog, "wb") if tlog else None
        self._acks: dict[int, list] = {}
        self._next_hb = 0.0
        self._frame_period = 1.0 / frame_rate  # s of vehicle time between frames handed on
        self._next_frame_t = -1.0

    # --------------------------------------------------------------- logging
    def _log(self, msg) -> None:
        if self._tlog is not None:
            self._tlog.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())

    def send(self, msg) -> None:
        """Send a message built with ``self.mav.*_encode`` and log it to the tlog."""
        self.mav.send(msg)
        self._log(msg)

    def heartbeat(self) -> None:
        """GCS heartbeat at 1 Hz wall (call often)."""
        now = time.monotonic()
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            try:
                self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                    0, 0, mavlink.MAV_STATE_ACTIVE))
            except OSError:
                pass  # no peer yet

    def close(self) -> None:
        if self._tlog is not None and not self._tlog.closed:
            self._tlog.close()
        try:
            self.conn.close()
        except OSError:
            pass

    # --------------------------------------------------------------- reading
    def poll(self, timeout: float = 0.05, max_datagrams: int = 2000) -> int:
        """Read what has arrived (waiting up to ``timeout`` s for the first
        datagram); returns the number of messages handled."""
        n = 0
        fd = self.conn.port
        r, _, _ = select.select([fd], [], [], timeout)
        if not r:
            return 0
        for _ in range(max_datagrams):
            try:
                data = self.conn.recv()  # mavutil's udpin bookkeeping (who to answer)
            except (BlockingIOError, InterruptedError):
                break
            if not data:
                break
            try:
                msgs = self.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                msgs = []
            self.mav.buf = bytearray()  # a garbled datagram must not swallow the next
            self.mav.buf_index = 0
            for msg in msgs:
                self._handle(msg)
                n += 1
            r, _, _ = select.select([fd], [], [], 0)
            if not r:
                break
        return n

    def _handle(self, msg) -> None:
        self._log(msg)
        st = self.state
        typ = msg.get_type()
        st.counts[typ] = st.counts.get(typ, 0) + 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if typ == "HEARTBEAT":
            if src == (P.VEHICLE_SYSID, P.VEHICLE_COMPID):
                st.vehicle_seen = True
                st.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                if msg.system_status == mavlink.MAV_STATE_EMERGENCY:
                    st.crashed = True
            elif src == (P.VEHICLE_SYSID, P.COMPANION_COMPID):
                st.companion_seen = True
        elif typ == "ATTITUDE_QUATERNION":
            st.t = max(st.t, msg.time_boot_ms / 1000.0)
            st.quaternion = np.array([msg.q1, msg.q2, msg.q3, msg.q4])
            # build frames only as often as rerun takes them: this process shares the CPU
            # with a lockstep vehicle and companion
            if self.on_frame is not None and st.t >= self._next_frame_t:
                self._next_frame_t = st.t + self._frame_period
                self.on_frame(Frame(t=msg.time_boot_ms / 1000.0, position=st.position.copy(),
                                    quaternion=st.quaternion.copy(), alpha=st.alpha.copy(),
                                    thrust=st.thrust.copy(), motor_ok=st.motor_ok.copy(),
                                    mode=st.mode if st.mode_seen else None))
        elif typ == "LOCAL_POSITION_NED":
            st.t = max(st.t, msg.time_boot_ms / 1000.0)
            st.position = np.array([msg.x, msg.y, msg.z])
        elif typ == "HIGHRES_IMU":
            st.t = max(st.t, msg.time_usec / 1e6)
        elif typ == "ACTUATOR_OUTPUT_STATUS":
            st.t = max(st.t, msg.time_usec / 1e6)
            a = msg.actuator
            st.thrust = np.array(a[P.AOS_THRUST], dtype=float)
            st.alpha = np.array(a[P.AOS_ALPHA], dtype=float)
            mask = int(round(a[P.AOS_MOTOR_OK]))
            st.motor_ok = np.array([(mask >> i) & 1 == 1 for i in range(4)])
        elif typ == "NAMED_VALUE_INT":
            name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name
            if name == P.STATUS_MODE:
                st.mode = int(msg.value)
                st.mode_seen = True
            elif name == P.STATUS_FAULTS:
                st.faulty = tuple(i + 1 for i in range(4) if (int(msg.value) >> i) & 1)
        elif typ == "NAMED_VALUE_FLOAT":
            name = msg.name.rstrip("\x00") if isinstance(msg.name, str) else msg.name
            if name == P.STATUS_DETECT_TIME:
                v = float(msg.value)
                # a new detection: its vehicle time is exact (the 10 Hz status only carries it)
                # mode and fault mask came just before in the same burst (t3link.link.status)
                if v >= 0 and (st.detect_time < 0 or abs(v - st.detect_time) > 1e-6):
                    st.detect_time = v
                    st.switches.append(ModeSwitch(v, st.mode, st.faulty))
        elif typ == "STATUSTEXT":
            text = msg.text.rstrip("\x00") if isinstance(msg.text, str) else str(msg.text)
            st.texts.append((st.t, src[1], text))
            if src == (P.VEHICLE_SYSID, P.VEHICLE_COMPID) and text.upper().startswith("CRASH"):
                st.crashed = True
                st.crash_text = st.crash_text or text
            if self.on_text is not None:
                self.on_text(st.t, text)
        elif typ == "EXTENDED_SYS_STATE":
            if src == (P.VEHICLE_SYSID, P.VEHICLE_COMPID):
                st.landed = msg.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
        elif typ == "COMMAND_ACK":
            self._acks.setdefault(msg.command, []).append(msg)

    def take_ack(self, command: int):
        """The oldest unread COMMAND_ACK for ``command`` or None."""
        lst = self._acks.get(command)
        return lst.pop(0) if lst else None

    def wait(self, predicate: Callable[[TelemetryState], bool], timeout: float,
             idle: Callable[[], None] | None = None) -> bool:
        """Poll until ``predicate(state)`` or ``timeout`` s of wall time."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.poll(0.05)
            self.heartbeat()
            if predicate(self.state):
                return True
            if idle is not None:
                idle()
        return predicate(self.state)


def status_text(st: TelemetryState) -> str:
    """The state part of a status line: armed, landed / crashed, the companion's
    mode (only once its T3_MODE was heard), the motors (``o`` alive, ``X`` dead)."""
    parts = ["armed" if st.armed else "disarmed"]
    if st.crashed:
        parts.append(f"CRASHED ({st.crash_text})" if st.crash_text else "CRASHED")
    elif st.landed is not None:
        parts.append("on the ground" if st.landed else "in the air")
    if st.mode_seen:
        parts.append(f"mode {P.MODE_NAMES.get(st.mode, st.mode)}")
    else:
        parts.append("companion: heard, no mode yet" if st.companion_seen else "companion: not heard")
    parts.append(f"motors {''.join('o' if o else 'X' for o in st.motor_ok)}")
    return "  ".join(parts)


def monitor(url: str, rerun_mode: str = "spawn", airframe: str = "inverted",
            duration: float | None = None, tlog: str | None = None, out=sys.stdout) -> int:
    """Attach to a running vehicle on ``url`` and stream it to rerun until
    Ctrl-C (or ``duration`` s of wall time). Returns a process exit code:
    0 done, 2 the link or the rerun sink cannot be opened, 3 no vehicle heard."""
    from mission.progress import ProgressLine
    from mission.telemetry_rerun import RerunUnavailable
    from t3link.airframe import load_airframe

    af = load_airframe(airframe)
    # the socket first: a port in use must fail before a viewer is spawned
    try:
        gcs = GroundStation(url, tlog=tlog)
    except GroundStationError as exc:
        print(f"t3-mission monitor: {exc}", file=sys.stderr)
        return 2
    try:
        rt = RerunTelemetry(af, mode=rerun_mode, name="t3-mission monitor")
    except (RerunUnavailable, OSError) as exc:
        gcs.close()
        print(f"t3-mission monitor: {exc}", file=sys.stderr)
        return 2
    gcs.on_frame = rt.log
    gcs.on_text = lambda t, s: rt.event(t, s, "WARN" if ("fail" in s.lower() or "crash" in s.lower())
                                        else "INFO")
    if rt.viewer_url:
        print(f"rerun web viewer: {rt.viewer_url}", file=out, flush=True)
    print(f"listening on {url} as a ground station (system {P.GCS_SYSID}); Ctrl-C to stop",
          file=out, flush=True)
    line = ProgressLine(out)
    end = None if duration is None else time.monotonic() + duration
    last_print = 0.0
    try:
        while end is None or time.monotonic() < end:
            gcs.poll(0.1)
            gcs.heartbeat()
            now = time.monotonic()
            if now - last_print > 1.0 and gcs.state.vehicle_seen:
                last_print = now
                st = gcs.state
                line.update(f"t {st.t:8.2f} s  pos ({st.position[0]:+.2f}, {st.position[1]:+.2f}, "
                            f"{st.position[2]:+.2f}) m  {status_text(st)}")
    except KeyboardInterrupt:
        pass
    finally:
        line.end()
        gcs.close()
        try:
            rt.close()
        except KeyboardInterrupt:
            pass  # a second Ctrl-C while closing: the files may lack their last frames, no more
    if not gcs.state.vehicle_seen:
        print(f"no vehicle heard on {url}", file=sys.stderr)
        return 3
    return 0
