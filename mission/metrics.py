"""SPEC §7 metrics, computed on the simulator's ground truth.

Inputs: the truth table (``truth.csv`` columns, see
:mod:`sim_vehicle.truth_log`), the events (``truth.events.csv``), the
reference trajectory and the companion's mode switches (vehicle time s, mode,
identified motors), which only the companion knows; the runner reads them from
its STATUSTEXT / T3_MODE telemetry, the in-process runner from the controller.

From the first failure event t_f (SPEC §7):
- ``survived``: no crash in the whole run and ‖p − p_ref‖ < 2 m from t_f to the end;
- ``detection_latency``: first switch out of nominal at or after t_f, minus t_f (s);
- ``peak_deviation``: max ‖p − p_ref‖ after t_f (m);
- ``altitude_loss``: max(z − z_ref) after t_f (m, NED: positive = below the reference);
- ``recovery_time``: from t_f until ‖p − p_ref‖ stays below 0.1 m to the end (s;
  None if it never settles);
- ``yaw_hold``: max |wrap(yaw − yaw_ref)| after t_f (rad, also in degrees);
- ``false_alarms``: switches out of nominal before any failure was injected.
Plus the nominal hold before t_f (RMS / max position error, max yaw error, RMS
tilt) over the window where the reference has been still for ``settle`` s.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from t3link.rotations import wrap_pi as wrap_angle  # re-exported for report.py and tests
from t3link.trajectory import Trajectory

__all__ = ["ModeSwitch", "load_truth", "load_events", "compute_metrics", "wrap_angle",
           "SURVIVAL_RADIUS", "RECOVERY_RADIUS", "METRIC_FIELDS"]

SURVIVAL_RADIUS = 2.0  # m, SPEC §7
RECOVERY_RADIUS = 0.1  # m, SPEC §7
METRIC_FIELDS = ("survived", "detection_latency", "peak_deviation", "altitude_loss",
                 "recovery_time", "yaw_hold", "false_alarms")


@dataclass(frozen=True)
class ModeSwitch:
    """The companion switched to ``mode`` (0 nominal) at vehicle time ``t`` s,
    with ``faulty`` the motors it identified."""
    t: float
    mode: int
    faulty: tuple[int, ...] = ()


def load_truth(path: str | Path) -> dict[str, np.ndarray]:
    """``truth.csv`` as a dict of float columns. A missing or empty file is a
    clear error."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"truth log not found: {p}")
    with open(p, encoding="utf-8") as f:
        header = f.readline().strip().split(",")
    if header == [""]:
        raise ValueError(f"{p}: empty truth log (no header)")
    with open(p, encoding="utf-8") as f:
        f.readline()
        body = f.read().strip()
    if not body:
        raise ValueError(f"{p}: truth log has a header but no rows")
    data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    if data.size == 0:
        raise ValueError(f"{p}: truth log has a header but no rows")
    return {name: data[:, i] for i, name in enumerate(header)}


def load_events(path: str | Path) -> list[dict[str, Any]]:
    """``truth.events.csv`` rows as dicts (t float, instance int); [] if absent."""
    p = Path(path)
    if not p.is_file():
        return []
    out = []
    with open(p, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            out.append({"t": float(row["t"]), "kind": row["kind"],
                        "instance": int(row.get("instance") or 0), "detail": row.get("detail", "")})
    return out


def _f(v) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


def _nominal_window(traj: Trajectory, t_end: float, settle: float) -> float:
    """Earliest time after which the reference is still until ``t_end``, plus ``settle``."""
    last_change = 0.0
    for s in traj.segments:
        if s.t < t_end:
            last_change = max(last_change, s.t + s.duration)
    return last_change + settle


def compute_metrics(truth: Mapping[str, np.ndarray], traj: Trajectory,
                    events: Sequence[Mapping[str, Any]] = (),
                    switches: Iterable[ModeSwitch] = (),
                    failure_times: Sequence[float] | None = None,
                    settle: float = 3.0) -> dict[str, Any]:
    """All SPEC §7 metrics as a JSON-ready dict (SI units; ``yaw_hold_deg`` too).

    ``failure_times`` overrides the OFF events in ``events`` (truth is the
    default source). With no failure, the post-failure metrics are None and
    every switch out of nominal is a false alarm.
    """
    t = np.asarray(truth["t"], dtype=float)
    if t.size == 0:
        raise ValueError("truth has no rows")
    p = np.column_stack([truth["x"], truth["y"], truth["z"]])
    ref = traj.sample(t)
    err = np.linalg.norm(p - ref[:, :3], axis=1)
    yaw_err = np.abs(wrap_angle(np.asarray(truth["yaw"]) - ref[:, 3]))
    crashed_col = np.asarray(truth.get("crashed", np.zeros_like(t)))
    crash_events = [e for e in events if e["kind"] == "crash"]
    crashed = bool(np.any(crashed_col > 0.5) or crash_events)
    crash_time = (crash_events[0]["t"] if crash_events
                  else (float(t[np.argmax(crashed_col > 0.5)]) if np.any(crashed_col > 0.5) else None))

    fails = [e for e in events if e["kind"] == "failure"]
    if failure_times is None:
        failure_times = sorted({e["t"] for e in fails})
    failure_times = sorted(failure_times)
    switches = sorted(switches, key=lambda s: s.t)
    t_f = failure_times[0] if failure_times else None

    out: dict[str, Any] = {
        "t_end": float(t[-1]), "crashed": crashed, "crash_time": _f(crash_time) if crash_time is not None else None,
        "failure_time": t_f, "failure_times": list(failure_times),
        "failed_motors": sorted({e["instance"] for e in fails}),
    }
    # false alarms: a switch out of nominal with no failure injected yet
    before = [s for s in switches if s.mode != 0 and (t_f is None or s.t < t_f - 1e-9)]
    out["false_alarms"] = len(before)

    if t_f is None:
        after = np.ones_like(t, dtype=bool)
        out.update(survived=bool(not crashed and np.all(err < SURVIVAL_RADIUS)),
                   detection_latency=None, peak_deviation=None, altitude_loss=None,
                   recovery_time=None, yaw_hold=None, yaw_hold_deg=None, detections=[],
                   identified_motors=[])
    else:
        after = t >= t_f - 1e-9
        if not np.any(after):
            raise ValueError(f"truth ends at {t[-1]:g} s, before the failure at {t_f:g} s")
        e_a = err[after]
        out["survived"] = bool(not crashed and np.all(e_a < SURVIVAL_RADIUS))
        out["peak_deviation"] = float(e_a.max())
        out["altitude_loss"] = float(np.max(p[after, 2] - ref[after, 2]))
        out["yaw_hold"] = float(yaw_err[after].max())
        out["yaw_hold_deg"] = math.degrees(out["yaw_hold"])
        outside = np.nonzero(e_a >= RECOVERY_RADIUS)[0]
        ta = t[after]
        if outside.size == 0:
            out["recovery_time"] = 0.0
        elif outside[-1] == e_a.size - 1 or crashed:
            out["recovery_time"] = None  # still outside at the end: never recovered
        else:
            out["recovery_time"] = float(ta[outside[-1] + 1] - t_f)
        first = next((s for s in switches if s.mode != 0 and s.t >= t_f - 1e-9), None)
        out["detection_latency"] = None if first is None else float(first.t - t_f)
        # per failed motor: first switch naming it (dual failures)
        dets = []
        for e in sorted(fails, key=lambda e: e["t"]):
            hit = next((s for s in switches if s.t >= e["t"] - 1e-9 and e["instance"] in s.faulty), None)
            dets.append({"motor": e["instance"], "t_fail": e["t"],
                         "t_detect": None if hit is None else hit.t,
                         "latency": None if hit is None else hit.t - e["t"]})
        out["detections"] = dets
        ident = sorted({m for s in switches if s.t >= t_f - 1e-9 for m in s.faulty})
        out["identified_motors"] = ident

    # nominal hold before the first failure, once the reference has been still
    t_hold_end = t_f if t_f is not None else float(t[-1])
    t_hold0 = _nominal_window(traj, t_hold_end, settle)
    win = (t >= t_hold0) & (t < t_hold_end)
    if np.count_nonzero(win) >= 2:
        tilt = np.arccos(np.clip(np.cos(truth["roll"][win]) * np.cos(truth["pitch"][win]), -1, 1))
        out["nominal"] = {"t_from": float(t_hold0), "t_to": float(t_hold_end),
                          "pos_rms": float(np.sqrt(np.mean(err[win] ** 2))),
                          "pos_max": float(err[win].max()),
                          "yaw_max": float(yaw_err[win].max()),
                          "tilt_rms": float(np.sqrt(np.mean(tilt ** 2)))}
    else:
        out["nominal"] = None
    out["units"] = {"detection_latency": "s", "peak_deviation": "m", "altitude_loss": "m (NED, + = below ref)",
                    "recovery_time": "s", "yaw_hold": "rad", "yaw_hold_deg": "deg",
                    "nominal.pos_rms": "m", "nominal.tilt_rms": "rad"}
    return out
