"""The companion's log: its own view of a flight, one JSON object per line (JSONL).

Two kinds of line, both with ``t`` = vehicle time (s) and ``wall`` = Unix time (s):

``{"kind": "sample", "t", "wall", "phase", "mode", "faulty",
   "pos" [m NED], "vel" [m/s], "euler" [rad roll, pitch, yaw], "gyro" [rad/s],
   "alpha" [rad α_r, α_p], "ref_pos" [m], "ref_yaw" [rad], "ref_vel" [m/s],
   "thrust" [fraction of F_max, motors 1..4], "servo" [fraction of the torque limit τ_r, τ_p],
   "cyc" [µs: rx, update, send, latency, previous log; then skipped samples]}``
   — one per answered IMU sample: the state the controller saw, the reference
   it was given and the command that went out; ``cyc`` is the companion's
   cycle timing (:class:`t3link.companion.CycleTiming`): CPU time reading and
   parsing telemetry since the last cycle, ``controller.update``, packing and
   sending the override, the latency from reading the sample's datagram to the
   override's ``sendto`` returning, the time the previous line took to write,
   and how many newer samples replaced older ones (real time, behind);

``{"kind": "event", "t", "wall", "source", "text"}`` — ``source`` is
   ``controller`` (a mode switch, as announced by STATUSTEXT), ``companion``
   (take-off, hold, landing, link lost / restored, errors) or ``vehicle`` (a
   STATUSTEXT the vehicle sent).

``pandas.read_json(path, lines=True)`` reads it; :func:`read_flight_log` gives
numpy arrays without pandas.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from t3link.types import ActuatorCommand, ControllerStatus, Reference, VehicleState

__all__ = ["FlightLog", "read_flight_log"]

_VECTORS = ("pos", "vel", "euler", "gyro", "alpha", "ref_pos", "ref_vel", "thrust", "servo")


def _r(a) -> list[float]:
    return [round(float(v), 6) for v in a]  # µm / µrad: finer than any sensor, half the bytes


class FlightLog:
    """Append-only JSONL writer (line-buffered by the OS, flushed on close)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", encoding="utf-8", buffering=1 << 16)

    def sample(self, state: VehicleState, ref: Reference, cmd: ActuatorCommand,
               status: ControllerStatus, phase: str, cyc=None) -> None:
        row = {"kind": "sample", "t": round(state.t, 6), "wall": round(time.time(), 4),
               "phase": phase, "mode": int(status.mode), "faulty": list(status.faulty),
               "pos": _r(state.position), "vel": _r(state.velocity), "euler": _r(state.euler),
               "gyro": _r(state.gyro), "alpha": _r(state.alpha), "ref_pos": _r(ref.position),
               "ref_yaw": round(float(ref.yaw), 6), "ref_vel": _r(ref.velocity),
               "thrust": _r(cmd.thrust), "servo": _r(cmd.servo)}
        if cyc is not None:
            row["cyc"] = [round(float(v), 1) for v in cyc]
        self._f.write(json.dumps(row, separators=(",", ":")) + "\n")

    def event(self, t: float | None, source: str, text: str) -> None:
        row = {"kind": "event", "t": None if t is None else round(float(t), 6),
               "wall": round(time.time(), 4), "source": source, "text": text}
        self._f.write(json.dumps(row, separators=(",", ":")) + "\n")
        self._f.flush()  # events are rare and the ones that matter come just before trouble

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()


def read_flight_log(path: str | Path) -> tuple[dict[str, np.ndarray], list[dict]]:
    """(samples, events): samples as arrays keyed like the JSON (``t`` (N,), ``pos`` (N, 3), …,
    ``phase`` and ``mode`` as arrays too); events as the list of event dicts.

    A truncated last line (a killed companion) is skipped."""
    rows, events = [], []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue
            (rows if obj.get("kind") == "sample" else events).append(obj)
    samples: dict[str, np.ndarray] = {}
    if rows:
        samples["t"] = np.array([r["t"] for r in rows])
        samples["wall"] = np.array([r["wall"] for r in rows])
        samples["ref_yaw"] = np.array([r["ref_yaw"] for r in rows])
        samples["mode"] = np.array([r["mode"] for r in rows])
        samples["phase"] = np.array([r["phase"] for r in rows])
        for k in _VECTORS:
            samples[k] = np.array([r[k] for r in rows], dtype=float)
        if all("cyc" in r for r in rows):
            samples["cyc"] = np.array([r["cyc"] for r in rows], dtype=float)
    return samples, events
