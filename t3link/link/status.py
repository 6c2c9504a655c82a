"""What the companion says about itself on the link (SPEC §5).

- HEARTBEAT at 1 Hz wall clock, type MAV_TYPE_ONBOARD_CONTROLLER, autopilot
  INVALID, from system 1 component 191; ``custom_mode`` = the fail-safe mode
  (0 nominal, 1 Mode 1, 2 Mode 2, 3 dual), ``system_status`` ACTIVE in
  nominal flight and CRITICAL in a fail-safe mode. Wall clock, because it is
  the liveness signal and must go on while the vehicle is silent.
- STATUSTEXT for each announcement (a mode switch, link lost / restored,
  take-off, landing); MAVLink 2 chunks texts longer than 50 characters (same
  ``id``, ``chunk_seq`` 0, 1, …).
- The periodic status of ``t3link.protocol`` at 10 Hz of vehicle time (so a
  lockstep run is deterministic): NAMED_VALUE_INT ``T3_MODE`` (mode),
  ``T3_FAULT`` (bitmask of identified faulty motors, bit i = motor i+1),
  NAMED_VALUE_FLOAT ``T3_DETT`` (vehicle time s of the last detection, -1 if
  none); ``time_boot_ms`` is the vehicle time of the sample in ms.
"""
from __future__ import annotations

import time

from t3link import protocol as P
from t3link.link.connection import Connection, mavlink
from t3link.types import ControllerStatus

__all__ = ["StatusReporter", "fault_mask", "STATUS_RATE_HZ", "HEARTBEAT_PERIOD"]

STATUS_RATE_HZ = 10.0  # Hz of vehicle time
HEARTBEAT_PERIOD = 1.0  # s wall
_CHUNK = 50  # STATUSTEXT.text length


def fault_mask(faulty) -> int:
    """Bitmask of motors 1..4 (bit i = motor i+1)."""
    mask = 0
    for k in faulty:
        if 1 <= int(k) <= 4:
            mask |= 1 << (int(k) - 1)
    return mask


class StatusReporter:
    """Heartbeat, STATUSTEXT and the 10 Hz status of the companion on ``conn``."""

    def __init__(self, conn: Connection):
        self.conn = conn
        self._next_heartbeat = 0.0  # wall s (monotonic)
        self._next_status = -1.0  # vehicle s
        self._text_id = 0
        self.mode = 0

    def heartbeat(self, status: ControllerStatus | None = None) -> None:
        """Send one HEARTBEAT now."""
        if status is not None:
            self.mode = int(status.mode)
        self.conn.mav.heartbeat_send(
            mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, self.mode,
            mavlink.MAV_STATE_ACTIVE if self.mode == 0 else mavlink.MAV_STATE_CRITICAL)

    def tick_wall(self) -> None:
        """Heartbeat if one is due by the wall clock."""
        now = time.monotonic()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + HEARTBEAT_PERIOD
            self.heartbeat()

    def tick(self, t: float, status: ControllerStatus) -> bool:
        """Heartbeat if due (wall) and the status messages if due at vehicle time ``t`` (s).

        Returns True if the status messages went out."""
        self.mode = int(status.mode)
        self.tick_wall()
        if t + 1e-9 < self._next_status:
            return False
        self._next_status = (self._next_status if self._next_status >= 0 else t) + 1.0 / STATUS_RATE_HZ
        if self._next_status <= t:  # a gap (link loss): restart the grid from now
            self._next_status = t + 1.0 / STATUS_RATE_HZ
        self.publish(t, status)
        return True

    def publish(self, t: float, status: ControllerStatus) -> None:
        """Send T3_MODE, T3_FAULT and T3_DETT for vehicle time ``t`` (s) now."""
        ms = int(round(t * 1000.0)) & 0xFFFFFFFF
        self.conn.mav.named_value_int_send(ms, P.STATUS_MODE.encode(), int(status.mode))
        self.conn.mav.named_value_int_send(ms, P.STATUS_FAULTS.encode(), fault_mask(status.faulty))
        det = -1.0 if status.detect_time is None else float(status.detect_time)
        self.conn.mav.named_value_float_send(ms, P.STATUS_DETECT_TIME.encode(), det)

    def announce(self, text: str, severity: int = mavlink.MAV_SEVERITY_NOTICE) -> None:
        """STATUSTEXT ``text``, chunked if longer than 50 characters."""
        data = text.encode("utf-8", "replace")
        if len(data) <= _CHUNK:
            self.conn.mav.statustext_send(severity, data)
            return
        self._text_id = self._text_id % 65535 + 1
        chunks = [data[i:i + _CHUNK] for i in range(0, len(data), _CHUNK)]
        for seq, chunk in enumerate(chunks):
            self.conn.mav.statustext_send(severity, chunk, self._text_id, seq)
        if len(data) % _CHUNK == 0:  # the receiver needs a short (here empty) chunk to know it ended
            self.conn.mav.statustext_send(severity, b"", self._text_id, len(chunks))
