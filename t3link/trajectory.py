"""Reference trajectory: holds, steps and ramps in x, y, z and yaw.

One pure evaluator that both the companion (``t3link --trajectory FILE``) and
the mission tools (metrics, reports) use, so the reference the controller
tracks and the reference the metrics compare against are the same numbers.
No I/O except :func:`load_trajectory` / :func:`save_trajectory`; no imports of
``mission`` or ``sim_vehicle``.

Units: metres (NED), radians, seconds of vehicle time.

A trajectory is a start value per axis plus a list of segments, applied in
time order per axis:

- ``step``:  ``{kind="step", axis="x", t=30.0, to=0.5}`` — the axis jumps to
  ``to`` at ``t``;
- ``ramp``:  ``{kind="ramp", axis="z", t=1.0, to=-1.5, duration=3.0}`` — the
  axis moves linearly from its value at ``t`` to ``to`` over ``duration``
  seconds (the slope is the velocity feed-forward);
- ``hold``:  ``{kind="hold", t=4.0, position=[0, 0, -1.5], yaw=0.0}`` — every
  given axis steps to the given value at ``t`` (``yaw`` optional).

A segment that starts while an earlier one on the same axis is still ramping
starts from the value reached at that instant. Yaw is not wrapped (a ramp
from 0 to 2π turns a full circle).

File format (``.json`` or ``.toml``; the same keys)::

    format = "t3link-trajectory"
    version = 1
    start = {x = 0.0, y = 0.0, z = 0.0, yaw = 0.0}
    [[segment]]
    kind = "ramp"
    axis = "z"
    t = 1.0
    to = -1.5
    duration = 3.0
"""
from __future__ import annotations

import bisect
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from t3link.types import Reference

__all__ = ["AXES", "Segment", "Trajectory", "TrajectoryError", "load_trajectory",
           "save_trajectory", "FORMAT_NAME", "FORMAT_VERSION"]

AXES = ("x", "y", "z", "yaw")
KINDS = ("hold", "step", "ramp")
FORMAT_NAME = "t3link-trajectory"
FORMAT_VERSION = 1


class TrajectoryError(ValueError):
    """A trajectory description is malformed; the message names the field."""


@dataclass(frozen=True)
class Segment:
    """One reference change on one axis: the axis reaches ``to`` at ``t + duration``
    (``duration`` 0 is a step). Units: s, m, rad."""
    axis: str
    t: float
    to: float
    duration: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        if self.duration > 0.0:
            return {"kind": "ramp", "axis": self.axis, "t": self.t, "to": self.to,
                    "duration": self.duration}
        return {"kind": "step", "axis": self.axis, "t": self.t, "to": self.to}


def _num(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrajectoryError(f"{where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise TrajectoryError(f"{where}: must be finite, got {value!r}")
    return v


def _parse_segment(raw: Any, where: str) -> list[Segment]:
    if not isinstance(raw, Mapping):
        raise TrajectoryError(f"{where}: expected a table, got {raw!r}")
    kind = raw.get("kind")
    if kind not in KINDS:
        raise TrajectoryError(f"{where}.kind: must be one of {', '.join(KINDS)}, got {kind!r}")
    if "t" not in raw:
        raise TrajectoryError(f"{where}.t: missing (start time, s)")
    t = _num(raw["t"], f"{where}.t")
    if t < 0.0:
        raise TrajectoryError(f"{where}.t: must be >= 0 s, got {t}")
    allowed = {"hold": {"kind", "t", "position", "yaw"},
               "step": {"kind", "t", "axis", "to"},
               "ramp": {"kind", "t", "axis", "to", "duration"}}[kind]
    unknown = sorted(set(raw) - allowed)
    if unknown:
        raise TrajectoryError(f"{where}.{unknown[0]}: unknown key for a {kind} segment "
                              f"(allowed: {', '.join(sorted(allowed))})")
    if kind == "hold":
        out: list[Segment] = []
        if "position" not in raw and "yaw" not in raw:
            raise TrajectoryError(f"{where}.position: a hold needs position = [x, y, z] and/or yaw")
        if "position" in raw:
            pos = raw["position"]
            if not isinstance(pos, Sequence) or isinstance(pos, str) or len(pos) != 3:
                raise TrajectoryError(f"{where}.position: expected [x, y, z] in m, got {pos!r}")
            for i, ax in enumerate("xyz"):
                out.append(Segment(ax, t, _num(pos[i], f"{where}.position[{i}]")))
        if "yaw" in raw:
            out.append(Segment("yaw", t, _num(raw["yaw"], f"{where}.yaw")))
        return out
    axis = raw.get("axis")
    if axis not in AXES:
        raise TrajectoryError(f"{where}.axis: must be one of {', '.join(AXES)}, got {axis!r}")
    if "to" not in raw:
        raise TrajectoryError(f"{where}.to: missing (target value, m or rad)")
    to = _num(raw["to"], f"{where}.to")
    duration = 0.0
    if kind == "ramp":
        if "duration" not in raw:
            raise TrajectoryError(f"{where}.duration: missing (ramp duration, s)")
        duration = _num(raw["duration"], f"{where}.duration")
        if duration <= 0.0:
            raise TrajectoryError(f"{where}.duration: must be > 0 s, got {duration}")
    return [Segment(axis, t, to, duration)]


class Trajectory:
    """Piecewise-linear reference per axis; :meth:`at` gives the
    :class:`~t3link.types.Reference` at vehicle time ``t`` (s)."""

    def __init__(self, start: Mapping[str, float] | None = None,
                 segments: Sequence[Segment] = ()):
        start = dict(start or {})
        for k in start:
            if k not in AXES:
                raise TrajectoryError(f"start.{k}: unknown axis (allowed: {', '.join(AXES)})")
        self.start = {ax: float(start.get(ax, 0.0)) for ax in AXES}
        self.segments = tuple(sorted(segments, key=lambda s: s.t))  # stable: file order breaks ties
        # per axis: piece start times and (t0, v0, t1, v1)
        self._pieces: dict[str, list[tuple[float, float, float, float]]] = {}
        self._t0s: dict[str, list[float]] = {}
        for ax in AXES:
            pieces: list[tuple[float, float, float, float]] = []
            for seg in (s for s in self.segments if s.axis == ax):
                v0 = self._eval_pieces(pieces, self.start[ax], seg.t)
                pieces.append((seg.t, v0, seg.t + seg.duration, seg.to))
            self._pieces[ax] = pieces
            self._t0s[ax] = [p[0] for p in pieces]

    # ------------------------------------------------------------ building
    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "") -> "Trajectory":
        """Build from the file layout (``start`` table, ``segment`` list). Raises
        :class:`TrajectoryError` naming the field (prefixed with ``where``)."""
        pre = f"{where}." if where else ""
        if not isinstance(data, Mapping):
            raise TrajectoryError(f"{where or 'trajectory'}: expected a table")
        start_raw = data.get("start", {})
        if not isinstance(start_raw, Mapping):
            raise TrajectoryError(f"{pre}start: expected a table {{x, y, z, yaw}}")
        start = {}
        for k, v in start_raw.items():
            if k not in AXES:
                raise TrajectoryError(f"{pre}start.{k}: unknown axis (allowed: {', '.join(AXES)})")
            start[k] = _num(v, f"{pre}start.{k}")
        segs_raw = data.get("segment", [])
        if not isinstance(segs_raw, Sequence) or isinstance(segs_raw, str):
            raise TrajectoryError(f"{pre}segment: expected a list of tables")
        segments: list[Segment] = []
        for i, raw in enumerate(segs_raw):
            segments += _parse_segment(raw, f"{pre}segment[{i}]")
        return cls(start, segments)

    def as_dict(self) -> dict[str, Any]:
        """The file layout; ``Trajectory.from_dict(t.as_dict())`` evaluates the same."""
        return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "start": dict(self.start),
                "segment": [s.as_dict() for s in self.segments]}

    # ---------------------------------------------------------- evaluating
    @staticmethod
    def _eval_pieces(pieces, initial: float, t: float) -> float:
        value = initial
        for t0, v0, t1, v1 in pieces:
            if t < t0:
                break
            value = v1 if t >= t1 else v0 + (v1 - v0) * (t - t0) / (t1 - t0)
        return value

    def axis_at(self, axis: str, t: float) -> tuple[float, float]:
        """(value, rate) of one axis at time ``t``: m or rad, m/s or rad/s."""
        pieces = self._pieces[axis]
        i = bisect.bisect_right(self._t0s[axis], t) - 1
        if i < 0:
            return self.start[axis], 0.0
        t0, v0, t1, v1 = pieces[i]
        if t >= t1:
            return v1, 0.0
        rate = (v1 - v0) / (t1 - t0)
        return v0 + rate * (t - t0), rate

    def at(self, t: float) -> Reference:
        """The reference at vehicle time ``t`` (s): position (m, NED), yaw (rad),
        velocity feed-forward (m/s; non-zero only on ramps)."""
        vals = [self.axis_at(ax, t) for ax in AXES]
        return Reference(position=np.array([vals[0][0], vals[1][0], vals[2][0]]),
                         yaw=vals[3][0],
                         velocity=np.array([vals[0][1], vals[1][1], vals[2][1]]))

    def sample(self, t: np.ndarray) -> np.ndarray:
        """Vectorised: array (len(t), 4) of x, y, z, yaw at the times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        out = np.empty((t.size, 4))
        for j, ax in enumerate(AXES):
            out[:, j] = self.start[ax]
            for t0, v0, t1, v1 in self._pieces[ax]:
                if t1 > t0:
                    ramp = v0 + (v1 - v0) * np.clip((t - t0) / (t1 - t0), 0.0, 1.0)
                else:
                    ramp = np.full(t.size, v1)
                out[:, j] = np.where(t >= t0, ramp, out[:, j])
        return out

    def change_times(self) -> list[float]:
        """Start times of every segment, sorted (s)."""
        return sorted({s.t for s in self.segments})


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a ``.json`` or ``.toml`` trajectory file; a bad file is one
    :class:`TrajectoryError` naming the file and the field."""
    p = Path(path)
    if not p.is_file():
        raise TrajectoryError(f"trajectory file not found: {p}")
    try:
        if p.suffix.lower() == ".json":
            data = json.loads(p.read_text(encoding="utf-8"))
        else:
            data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise TrajectoryError(f"{p}: not valid {p.suffix.lstrip('.') or 'TOML'}: {exc}") from None
    if isinstance(data, Mapping) and data.get("format", FORMAT_NAME) != FORMAT_NAME:
        raise TrajectoryError(f"{p}: format: expected {FORMAT_NAME!r}, got {data.get('format')!r}")
    try:
        return Trajectory.from_dict(data)
    except TrajectoryError as exc:
        raise TrajectoryError(f"{p}: {exc}") from None


def save_trajectory(traj: Trajectory, path: str | Path) -> Path:
    """Write ``traj`` as JSON (the companion reads it with :func:`load_trajectory`)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(traj.as_dict(), indent=2) + "\n", encoding="utf-8")
    return p
