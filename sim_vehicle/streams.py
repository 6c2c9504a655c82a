"""Telemetry stream rates: defaults, MAV_CMD_SET_MESSAGE_INTERVAL and the SR_* parameters.

Each stream is one MAVLink message sent periodically. All streams but the
HEARTBEAT are scheduled on *vehicle* time at the IMU samples (so in lockstep
a stream rate is exact per simulated second, and noise draws do not depend on
the wall clock); the HEARTBEAT runs on the wall clock so that a paused
lockstep vehicle still shows it is alive. Rates are global: one table for all
links (a GCS that changes a rate changes it for everyone).

A rate above the IMU rate is capped to the IMU rate (one message per sample).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Stream", "StreamTable", "STREAMS", "UnknownStream"]


@dataclass(frozen=True)
class Stream:
    msg_id: int
    name: str  # MAVLink message name
    param: str  # SR_* parameter name (Hz), ≤ 16 characters
    default_hz: float | None  # None: the IMU rate (decided by the airframe)
    wall_clock: bool = False


# Order matters only for documentation; the endpoint fixes the order of sending.
STREAMS: tuple[Stream, ...] = (
    Stream(0, "HEARTBEAT", "SR_HEARTBEAT", 1.0, wall_clock=True),
    Stream(1, "SYS_STATUS", "SR_SYS_STATUS", 2.0),
    Stream(105, "HIGHRES_IMU", "SR_HIGHRES_IMU", None),
    Stream(31, "ATTITUDE_QUATERNION", "SR_ATT_QUAT", None),
    Stream(30, "ATTITUDE", "SR_ATTITUDE", None),
    Stream(375, "ACTUATOR_OUTPUT_STATUS", "SR_ACT_OUTPUT", None),
    Stream(32, "LOCAL_POSITION_NED", "SR_LOCAL_POS", 100.0),
    Stream(33, "GLOBAL_POSITION_INT", "SR_GLOBAL_POS", 10.0),
    Stream(245, "EXTENDED_SYS_STATE", "SR_EXT_STATE", 5.0),
    Stream(36, "SERVO_OUTPUT_RAW", "SR_SERVO_RAW", 50.0),
)


class UnknownStream(KeyError):
    """The message id is not one of the vehicle's streams."""


class _State:
    __slots__ = ("stream", "interval", "next_due")

    def __init__(self, stream: Stream, interval: float | None):
        self.stream = stream
        self.interval = interval  # s; None = disabled
        self.next_due = 0.0  # s, on the stream's clock


class StreamTable:
    """Current interval of every stream and the 'is it due' decision.

    ``imu_rate`` in Hz sets the default of the IMU-rate streams and the cap.
    """

    def __init__(self, imu_rate: float, streams: tuple[Stream, ...] = STREAMS):
        self.imu_rate = float(imu_rate)
        self._min_interval = 1.0 / self.imu_rate
        self._s: dict[int, _State] = {s.msg_id: _State(s, self.default_interval(s)) for s in streams}

    # ------------------------------------------------------------ queries
    def __contains__(self, msg_id: int) -> bool:
        return msg_id in self._s

    def streams(self) -> list[Stream]:
        return [st.stream for st in self._s.values()]

    def stream(self, msg_id: int) -> Stream:
        try:
            return self._s[msg_id].stream
        except KeyError:
            raise UnknownStream(msg_id) from None

    def default_interval(self, s: Stream) -> float:
        hz = self.imu_rate if s.default_hz is None else s.default_hz
        return 1.0 / hz

    def interval(self, msg_id: int) -> float | None:
        """Current interval in s, None when disabled."""
        return self._s[msg_id].interval if msg_id in self._s else None

    def rate_hz(self, msg_id: int) -> float:
        """Current rate in Hz, 0 when disabled."""
        iv = self.interval(msg_id)
        return 0.0 if iv is None else 1.0 / iv

    def next_due(self, msg_id: int) -> float:
        """When the stream is next due (s, on its clock); inf when disabled."""
        st = self._s[msg_id]
        return math.inf if st.interval is None else st.next_due

    # ------------------------------------------------------------ changes
    def set_interval_us(self, msg_id: int, interval_us: float, now: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 disables, 0 restores the default,
        > 0 is the interval in µs. Raises UnknownStream or ValueError (bad value)."""
        st = self._s.get(msg_id)
        if st is None:
            raise UnknownStream(msg_id)
        if not math.isfinite(interval_us) or (interval_us < 0 and interval_us != -1):
            raise ValueError(f"interval {interval_us} µs: use -1 (disable), 0 (default) or > 0")
        if interval_us == -1:
            st.interval = None
        elif interval_us == 0:
            st.interval = self.default_interval(st.stream)
        else:
            st.interval = max(interval_us * 1e-6, self._min_interval)
        st.next_due = now  # the new rate starts at the next opportunity

    def set_rate_hz(self, msg_id: int, hz: float, now: float) -> None:
        """SR_* parameter semantics: 0 disables, > 0 is the rate in Hz."""
        if not math.isfinite(hz) or hz < 0:
            raise ValueError(f"rate {hz} Hz must be ≥ 0")
        self.set_interval_us(msg_id, -1 if hz == 0 else 1e6 / hz, now)

    # ------------------------------------------------------------ schedule
    def due(self, msg_id: int, now: float) -> bool:
        """True if the stream should send at ``now`` (s, on its clock); then schedules the next.

        The next time advances by whole intervals, so the average rate is exact even when
        the interval is not a multiple of the sample period; after a long gap (a rate
        change, a paused clock) it restarts from ``now`` instead of bursting."""
        st = self._s[msg_id]
        if st.interval is None or now + 1e-7 < st.next_due:
            return False
        st.next_due += st.interval
        if st.next_due <= now:
            st.next_due = now + st.interval
        return True
