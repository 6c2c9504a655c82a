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

import select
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

__all__ = ["GroundStation", "TelemetryState", "monitor", "mavlink"]

mavlink = mavutil.mavlink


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
    mode: int = 0
    faulty: tuple[int, ...] = ()
    detect_time: float = -1.0
    switches: list[ModeSwitch] = field(default_factory=list)
    texts: list[tuple[float, int, str]] = field(default_factory=list)  # (t, sysid/compid, text)
    counts: dict[str, int] = field(default_factory=dict)


class GroundStation:
    """A GCS link on ``url`` (``udpin:HOST:PORT``) logging to ``tlog`` if given.

    ``on_frame`` is called with a :class:`Frame` at attitude samples, at most
    ``frame_rate`` Hz of vehicle time;
    ``on_text`` with (t, text) for each STATUSTEXT.
    """

    def __init__(self, url: str, tlog: str | Path | None = None, source_system: int = P.GCS_SYSID,
                 on_frame: Callable[[Frame], None] | None = None,
                 on_text: Callable[[float, str], None] | None = None, frame_rate: float = 50.0):
        self.conn = mavutil.mavlink_connection(url, source_system=source_system,
                                               source_component=mavlink.MAV_COMP_ID_MISSIONPLANNER)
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
                                    mode=st.mode))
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
            if self.on_text is not None:
                self.on_text(st.t, text)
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


def monitor(url: str, rerun_mode: str = "spawn", airframe: str = "inverted",
            duration: float | None = None, tlog: str | None = None, out=sys.stdout) -> int:
    """Attach to a running vehicle on ``url`` and stream it to rerun until
    Ctrl-C (or ``duration`` s of wall time). Returns a process exit code."""
    from t3link.airframe import load_airframe

    af = load_airframe(airframe)
    rt = RerunTelemetry(af, mode=rerun_mode, name="t3-mission monitor")
    if rt.viewer_url:
        print(f"rerun web viewer: {rt.viewer_url}", file=out, flush=True)
    gcs = GroundStation(url, tlog=tlog, on_frame=rt.log,
                        on_text=lambda t, s: rt.event(t, s, "WARN" if "fail" in s.lower() else "INFO"))
    print(f"listening on {url} as a ground station (system {P.GCS_SYSID}); Ctrl-C to stop",
          file=out, flush=True)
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
                print(f"\rt {st.t:8.2f} s  pos ({st.position[0]:+.2f}, {st.position[1]:+.2f}, "
                      f"{st.position[2]:+.2f}) m  {'armed' if st.armed else 'disarmed'}  "
                      f"mode {P.MODE_NAMES.get(st.mode, st.mode)}  "
                      f"motors {''.join('o' if o else 'X' for o in st.motor_ok)}",
                      end="", file=out, flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        print("", file=out)
        gcs.close()
        rt.close()
    if not gcs.state.vehicle_seen:
        print(f"no vehicle heard on {url}", file=sys.stderr)
        return 3
    return 0
