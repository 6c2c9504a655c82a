"""The companion's MAVLink connection to one vehicle (SPEC §5).

:class:`Connection` opens a URL (pymavlink syntax, default
``udpin:0.0.0.0:14540``: listen where the vehicle sends its companion stream),
waits for the vehicle's heartbeat (system 1, component 1), sends
COMMAND_LONG with ACK checks and retries (arm, disarm, stream rates) and hands
every other message on in arrival order.

Why a backlog: while a command waits for its ACK the telemetry keeps coming;
in lockstep the vehicle stops until its current sample is answered, so a
sample dropped while waiting would stall it forever. Every message read while
waiting is queued and :meth:`recv` returns the queue first.

Why not ``recv_match``: mavutil's receive path costs more than the decode; a
datagram is parsed here with ``parse_buffer`` (all packets in it at once) and
mavutil's ``recv`` still does the UDP client bookkeeping that ``udpin``
replies need. On UDP the parser is reset at each datagram: a garbled packet
that claims a long length would otherwise swallow the good ones after it.
"""
from __future__ import annotations

import logging
import re
import select
import socket
import time
from collections import deque

from t3link import protocol as P  # noqa: F401  (sets MAVLINK20 before pymavlink)
from pymavlink import mavutil

from t3link.link.errors import ArmDenied, BadUrlError, CommandDenied, CommandTimeout, NoVehicleError

__all__ = ["Connection", "parse_url", "RESULT_NAMES"]

log = logging.getLogger("t3link.link")
mavlink = mavutil.mavlink

RESULT_NAMES = {k: v.name for k, v in mavlink.enums["MAV_RESULT"].items()}  # MAV_RESULT -> name

_HOSTPORT = re.compile(r"^(?P<host>[A-Za-z0-9_.\-]+):(?P<port>\d{1,5})$")
_NET_SCHEMES = ("udpin", "udpout", "udp", "tcp", "tcpin")
_BACKLOG_MAX = 20000  # messages; far more than a command wait can collect at 2 kHz


def parse_url(url: str) -> tuple[str, str]:
    """Check a connection URL; return (scheme, rest). Raises :class:`BadUrlError`.

    Accepted: ``udpin:HOST:PORT`` (listen), ``udpout:HOST:PORT``, ``udp:HOST:PORT``,
    ``tcp:HOST:PORT``, ``tcpin:HOST:PORT`` and serial devices ``/dev/…[,BAUD]``.
    MAVSDK's ``udpin://HOST:PORT`` spelling is accepted too.
    """
    if not isinstance(url, str) or not url.strip():
        raise BadUrlError("empty connection URL (expected e.g. udpin:0.0.0.0:14540)")
    url = url.strip()
    if url.startswith("/dev/") or re.match(r"^COM\d+", url):
        return "serial", url
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in _NET_SCHEMES:
        raise BadUrlError(f"bad connection URL {url!r}: scheme must be one of "
                          f"{', '.join(s + ':' for s in _NET_SCHEMES)} or a serial device /dev/…")
    rest = rest[2:] if rest.startswith("//") else rest
    m = _HOSTPORT.match(rest)
    if not m or not 0 < int(m["port"]) < 65536:
        raise BadUrlError(f"bad connection URL {url!r}: expected {scheme}:HOST:PORT with a port 1..65535")
    return scheme, rest


class Connection:
    """One MAVLink link, companion side (system 1, component 191 by default).

    ``url``: see :func:`parse_url`. The socket opens in the constructor; a busy
    port or an unknown host is a :class:`BadUrlError`.
    """

    def __init__(self, url: str = P.DEFAULT_COMPANION_URL, *, source_system: int = P.VEHICLE_SYSID,
                 source_component: int = P.COMPANION_COMPID, target_system: int = P.VEHICLE_SYSID,
                 target_component: int = P.VEHICLE_COMPID):
        scheme, rest = parse_url(url)
        self.url = url
        self.target_system = target_system
        self.target_component = target_component
        device = url if scheme == "serial" else f"{scheme}:{rest}"
        baud = 57600
        if scheme == "serial" and "," in device:
            device, _, b = device.partition(",")
            baud = int(b)
        try:
            self.master = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                                     source_component=source_component)
        except (OSError, ValueError) as exc:
            raise BadUrlError(f"cannot open {url!r}: {exc}") from None
        self._backlog: deque = deque(maxlen=_BACKLOG_MAX)
        self._datagrams = isinstance(self.master, mavutil.mavudp)  # packet-oriented transport
        if self._datagrams:  # room for bursts (a GC pause, a command wait) before the kernel drops
            try:
                self.master.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            except OSError:
                pass
        self.bad_packets = 0  # datagrams or bytes that did not parse (CRC, garbage)
        self.rx_time = 0.0  # s of CPU spent reading and parsing (perf_counter), for cycle timing
        self.rx_perf = 0.0  # time.perf_counter() when the last datagram was read
        self._udp_server = self._datagrams and bool(getattr(self.master, "udp_server", False))
        self.last_vehicle_heartbeat: float | None = None  # wall s (time.monotonic)
        self.vehicle_armed: bool | None = None  # from the vehicle's last heartbeat

    # ------------------------------------------------------------------ io
    @property
    def mav(self):
        """The pymavlink ``MAVLink`` encoder (``*_send`` methods)."""
        return self.master.mav

    def close(self) -> None:
        try:
            self.master.close()
        except OSError:
            pass

    def _recv_raw(self):
        """One datagram (or chunk of a stream), b"" if none is waiting.

        ``udpin``: straight ``recvfrom`` on the socket, keeping mavutil's client
        bookkeeping (its ``write`` answers the addresses in ``clients``) but not
        its other per-call work; the companion reads ~1000 datagrams/s."""
        if not self._udp_server:
            return self.master.recv()
        m = self.master
        try:
            data, addr = m.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""  # e.g. ECONNREFUSED queued by an ICMP error: nothing to read
        if addr not in m.clients:
            m.clients.add(addr)
        m.clients_last_alive[addr] = time.time()
        return data

    def _read_socket(self, timeout: float) -> list:
        """Parse whatever one read returns; wait up to ``timeout`` s for it."""
        t0 = time.perf_counter()
        data = self._recv_raw()
        if not data:
            if timeout > 0:
                try:
                    ready, _, _ = select.select([self.master.fd], [], [], timeout)
                except (OSError, ValueError):
                    return []
                if not ready:
                    return []
                t0 = time.perf_counter()
                data = self._recv_raw()
            if not data:
                return []
        self.rx_perf = t0
        try:
            return self._parse(data)
        finally:
            self.rx_time += time.perf_counter() - t0

    def _parse(self, data) -> list:
        """The messages of one read (bad ones counted and dropped)."""
        if isinstance(data, str):
            data = data.encode("latin-1")
        mav = self.mav
        if self._datagrams and mav.buf_len():
            # UDP never splits a packet across datagrams: leftover bytes are the
            # tail of a garbled one. Drop them, or a bogus length field would
            # swallow the good packets that follow.
            mav.buf, mav.buf_index = bytearray(), 0
            mav.expected_length = mavlink.HEADER_LEN_V1 + 2
            self.bad_packets += 1
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # robust parsing makes this rare; a broken datagram must not stop us
            self.bad_packets += 1
            return []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            if m.get_type() == "HEARTBEAT" and self.is_vehicle(m):
                self.last_vehicle_heartbeat = time.monotonic()
                self.vehicle_armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            out.append(m)
        return out

    def recv(self, timeout: float = 0.0):
        """The next message (backlog first), or None after ``timeout`` s of silence."""
        if self._backlog:
            return self._backlog.popleft()
        deadline = time.monotonic() + timeout
        while True:
            msgs = self._read_socket(max(0.0, deadline - time.monotonic()))
            if msgs:
                self._backlog.extend(msgs[1:])
                return msgs[0]
            if time.monotonic() >= deadline:
                return None

    def is_vehicle(self, msg) -> bool:
        """True if ``msg`` comes from the vehicle (its autopilot component)."""
        return msg.get_srcSystem() == self.target_system and msg.get_srcComponent() == self.target_component

    # ----------------------------------------------------------- discovery
    def wait_vehicle(self, timeout: float = 10.0):
        """Block until the vehicle's HEARTBEAT arrives; return it.

        Other messages that arrive meanwhile are kept for :meth:`recv`.
        Raises :class:`NoVehicleError` after ``timeout`` s.
        """
        deadline = time.monotonic() + timeout
        kept = []
        try:
            while time.monotonic() < deadline:
                for m in self._read_socket(min(0.1, max(0.0, deadline - time.monotonic()))):
                    if m.get_type() == "HEARTBEAT" and self.is_vehicle(m):
                        log.info("vehicle %d:%d heard on %s (type %d, %s)", self.target_system,
                                 self.target_component, self.url, m.type,
                                 "armed" if self.vehicle_armed else "disarmed")
                        return m
                    kept.append(m)
        finally:
            self._backlog.extend(kept)
        raise NoVehicleError(f"no vehicle heartbeat (system {self.target_system}, component "
                             f"{self.target_component}) on {self.url} within {timeout:g} s")

    # ------------------------------------------------------------ commands
    def command_long(self, command: int, params=(), *, timeout: float = 1.0, retries: int = 3) -> int:
        """Send COMMAND_LONG and wait for its COMMAND_ACK; return MAV_RESULT_ACCEPTED.

        Retries up to ``retries`` times (``confirmation`` counts up), ``timeout``
        s each. Raises :class:`CommandDenied` for any other result and
        :class:`CommandTimeout` when no ACK came.
        """
        p = list(params) + [0.0] * (7 - len(params))
        kept = []
        try:
            for attempt in range(retries + 1):
                self.mav.command_long_send(self.target_system, self.target_component, command,
                                           attempt, *p)
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    for m in self._read_socket(max(0.0, deadline - time.monotonic())):
                        if m.get_type() == "COMMAND_ACK" and m.command == command and self._for_us(m):
                            if m.result == mavlink.MAV_RESULT_IN_PROGRESS:
                                deadline = time.monotonic() + timeout
                                continue
                            if m.result != mavlink.MAV_RESULT_ACCEPTED:
                                raise CommandDenied(
                                    f"vehicle answered command {_cmd_name(command)} with "
                                    f"{RESULT_NAMES.get(m.result, m.result)}", command, m.result)
                            return m.result
                        kept.append(m)
            raise CommandTimeout(f"no COMMAND_ACK for {_cmd_name(command)} after {retries + 1} tries "
                                 f"of {timeout:g} s", command)
        finally:
            self._backlog.extend(kept)

    def _for_us(self, ack) -> bool:
        if not self.is_vehicle(ack):
            return False
        ts, tc = ack.target_system, ack.target_component
        return ts in (0, self.mav.srcSystem) and tc in (0, self.mav.srcComponent)

    def set_message_interval(self, msg_id: int, rate_hz: float, **kw) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0, 0 = vehicle default, < 0 = off."""
        interval = -1.0 if rate_hz < 0 else 0.0 if rate_hz == 0 else 1e6 / rate_hz
        return self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), interval), **kw)

    def arm(self, *, timeout: float = 1.0, retries: int = 3) -> None:
        """Arm the vehicle. Raises :class:`ArmDenied` if it refuses."""
        self._arm_disarm(True, timeout, retries)

    def disarm(self, *, force: bool = False, timeout: float = 1.0, retries: int = 3) -> None:
        """Disarm (``force`` sets param2 = 21196, the MAVLink 'force' magic)."""
        self._arm_disarm(False, timeout, retries, force)

    def _arm_disarm(self, arm: bool, timeout: float, retries: int, force: bool = False) -> None:
        cmd = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        try:
            self.command_long(cmd, (1.0 if arm else 0.0, 21196.0 if force else 0.0),
                              timeout=timeout, retries=retries)
        except CommandDenied as exc:
            raise ArmDenied(f"{'ARM' if arm else 'DISARM'} denied by the vehicle: "
                            f"{RESULT_NAMES.get(exc.result, exc.result)}", cmd, exc.result) from None
        self.vehicle_armed = arm


def _cmd_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return f"{entry.name} ({command})" if entry is not None else str(command)
