"""Open-loop replay: recorded rotor thrusts and servo torques in, the plant's motion out.

For validation (against an independent engine) and for system identification.
The plant is the same multibody model the SITL flies, with *ideal* actuators:
no rotor or servo lag, no saturation, no joint friction and no hard stops
(``params_from_airframe(af, joint_effects=False)``), no sensors, no ground.
The vehicle starts at rest, TP level, heading 0, at (0, 0, −10) m NED, with
α_r, α_p from ``--init`` (default 0).

Input CSV (header row, columns in any order, extra columns ignored):
``t`` (s, strictly increasing), ``F1..F4`` (N, thrust of motor 1..4 as it acts
on the TP), ``tau_r``, ``tau_p`` (N m, servo torques, positive drives α
positive, SPEC §2). Row i holds from its ``t`` until the next row's ``t``; the
last row's ``t`` ends the run (its values are not applied).

Output CSV: ``t,x,y,z,roll,pitch,yaw,alpha_r,alpha_p`` (s, m NED of the TP
CoG, rad TP Euler roll-pitch-yaw, rad joint angles) at ``--rate`` Hz from the
first input time to the last. The integrator (RK4, step ≤ ``--dt``) lands
exactly on every input switch and every output sample, so a switch between
two grid points is not smeared over a step.

    sim-vehicle replay INPUTS.csv --airframe inverted --out STATES.csv [--rate 100] [--dt 0.001]
    python -m sim_vehicle.replay INPUTS.csv --airframe FILE.toml --out STATES.csv --init alpha_r=-0.53
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from t3link.airframe import Airframe, AirframeError, format_airframe_warnings, load_airframe
from sim_vehicle import dynamics as dyn
from t3link.argtypes import positive as _positive

__all__ = ["replay", "read_inputs", "write_states", "parse_init", "main", "ReplayError",
           "INPUT_COLUMNS", "OUTPUT_COLUMNS", "START_POSITION"]

INPUT_COLUMNS = ("t", "F1", "F2", "F3", "F4", "tau_r", "tau_p")
OUTPUT_COLUMNS = ("t", "x", "y", "z", "roll", "pitch", "yaw", "alpha_r", "alpha_p")
START_POSITION = (0.0, 0.0, -10.0)  # m NED: high enough that nothing touches z = 0 in a test
INIT_KEYS = ("alpha_r", "alpha_p")


class ReplayError(ValueError):
    """Bad replay input (file, columns, values or options); the message says which."""


def _check_inputs(inputs: np.ndarray, source: str = "inputs",
                  lines: Sequence[int] | None = None) -> np.ndarray:
    """Validate an N×7 input array. ``lines`` (the file line of each row, the header being
    line 1) makes the messages say "line N of FILE"; without it they say "row N" (1-based)."""
    arr = np.asarray(inputs, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != len(INPUT_COLUMNS):
        raise ReplayError(f"{source}: expected an (N, 7) array of {','.join(INPUT_COLUMNS)}, got shape {arr.shape}")
    if arr.shape[0] < 1:
        raise ReplayError(f"{source}: no input rows")

    def count(r: int) -> str:  # one way of counting: file lines, else array rows from 1
        return f"line {lines[r]}" if lines is not None else f"row {r + 1}"

    def where(r: int) -> str:
        return f"{count(r)} of {source}"

    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = (int(i) for i in np.argwhere(bad)[0])
        raise ReplayError(f"{where(r)}, column '{INPUT_COLUMNS[c]}': {float(arr[r, c])} (NaN or infinite)")
    dt = np.diff(arr[:, 0])
    if (dt <= 0).any():
        r = int(np.argmax(dt <= 0)) + 1
        t, t_before = float(arr[r, 0]), float(arr[r - 1, 0])  # plain floats: repr is the shortest exact form
        raise ReplayError(f"{where(r)}: t must increase strictly; t = {t!r} comes after t = {t_before!r} "
                          f"({count(r - 1)})")
    return arr


def parse_init(text: str | None) -> dict[str, float]:
    """``"alpha_r=-0.53,alpha_p=0"`` -> ``{"alpha_r": -0.53, "alpha_p": 0.0}`` (rad)."""
    out: dict[str, float] = {}
    if not text:
        return out
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in INIT_KEYS:
            raise ReplayError(f"--init: expected key=value with key in {', '.join(INIT_KEYS)}, got {item!r}")
        try:
            v = float(value)
        except ValueError:
            raise ReplayError(f"--init: {key} must be a number (rad), got {value.strip()!r}") from None
        if not math.isfinite(v):
            raise ReplayError(f"--init: {key} must be finite, got {v}")
        out[key] = v
    return out


def _sample_times(t0: float, t_end: float, rate: float) -> np.ndarray:
    n = int(math.floor((t_end - t0) * rate + 1e-9))
    return t0 + np.arange(n + 1) / rate


def replay(inputs: np.ndarray, airframe: Airframe, dt: float = 1e-3, rate: float = 100.0,
           init: Mapping[str, float] | None = None) -> np.ndarray:
    """Integrate the ideal-actuator plant through ``inputs`` (N×7, columns
    :data:`INPUT_COLUMNS`); returns an M×9 array of :data:`OUTPUT_COLUMNS`
    sampled at ``rate`` Hz. ``dt`` (s) is the largest RK4 step; ``init`` may
    give ``alpha_r``, ``alpha_p`` (rad). Raises :class:`ReplayError` on bad input."""
    arr = _check_inputs(inputs)
    if not (math.isfinite(dt) and dt > 0):
        raise ReplayError(f"dt must be a positive number of seconds, got {dt}")
    if not (math.isfinite(rate) and rate > 0):
        raise ReplayError(f"rate must be a positive number of Hz, got {rate}")
    init = dict(init or {})
    unknown = set(init) - set(INIT_KEYS)
    if unknown:
        raise ReplayError(f"init: unknown key(s) {', '.join(sorted(unknown))} (allowed: {', '.join(INIT_KEYS)})")
    p = dyn.params_from_airframe(airframe, joint_effects=False)
    x = dyn.rest_state(START_POSITION, 0.0, (init.get("alpha_r", 0.0), init.get("alpha_p", 0.0)))

    t_in = arr[:, 0]
    samples = _sample_times(t_in[0], t_in[-1], rate)
    out = np.empty((samples.size, len(OUTPUT_COLUMNS)))

    def record(j: int, t: float) -> None:
        out[j, 0] = t
        out[j, 1:4] = x[0:3]
        out[j, 4:7] = dyn.quat_to_euler(x[3:7])
        out[j, 7:9] = x[13:15]

    # Walk the merged timeline of input switches and output samples; between two
    # consecutive marks the inputs are constant and n equal steps ≤ dt are taken.
    t = t_in[0]
    row = 0
    record(0, t)
    j = 1
    tol = 1e-12 * max(1.0, abs(t_in[-1]))
    while j < samples.size or t < t_in[-1] - tol:
        while row + 1 < len(t_in) and t_in[row + 1] <= t + tol:
            row += 1
        t_next_in = t_in[row + 1] if row + 1 < len(t_in) else t_in[-1]
        t_next_out = samples[j] if j < samples.size else math.inf
        t_next = min(t_next_in, t_next_out)
        span = t_next - t
        if span > tol:
            n = max(1, int(math.ceil(span / dt - 1e-9)))
            x = dyn.rk4_steps(x, arr[row, 1:5].copy(), arr[row, 5:7].copy(), p, span / n, n)
        t = t_next
        if j < samples.size and samples[j] <= t + tol:
            record(j, samples[j])
            j += 1
    return out


def read_inputs(path: str | os.PathLike) -> np.ndarray:
    """Read an input CSV into an N×7 array of :data:`INPUT_COLUMNS` (validated)."""
    path = Path(path)
    if not path.is_file():
        raise ReplayError(f"input file not found: {path}")
    with path.open(newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise ReplayError(f"{path}: empty file (expected a header row {','.join(INPUT_COLUMNS)})")
        header = [h.strip() for h in header]
        missing = [c for c in INPUT_COLUMNS if c not in header]
        if missing:
            raise ReplayError(f"{path}: missing column(s) {', '.join(missing)} "
                              f"(header has {', '.join(header)}; need {','.join(INPUT_COLUMNS)})")
        idx = [header.index(c) for c in INPUT_COLUMNS]
        rows, lines = [], []
        for lineno, rec in enumerate(reader, start=2):  # the header is line 1
            if not rec or all(not f.strip() for f in rec):
                continue
            if len(rec) < len(header):
                raise ReplayError(f"line {lineno} of {path}: {len(rec)} fields, the header has {len(header)}")
            vals = []
            for c, i in zip(INPUT_COLUMNS, idx):
                try:
                    vals.append(float(rec[i]))
                except ValueError:
                    raise ReplayError(f"line {lineno} of {path}, column '{c}': not a number: {rec[i]!r}") from None
            rows.append(vals)
            lines.append(lineno)
    if not rows:
        raise ReplayError(f"{path}: no data rows after the header")
    return _check_inputs(np.array(rows), str(path), lines)


def write_states(path: str | os.PathLike, states: np.ndarray) -> None:
    """Write an output array as CSV; written to a temporary file and renamed,
    so a failed run never leaves a half file in place of a good one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    np.savetxt(tmp, states, delimiter=",", header=",".join(OUTPUT_COLUMNS), comments="", fmt="%.12g")
    os.replace(tmp, path)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="sim-vehicle replay", usage="sim-vehicle replay INPUTS.csv --out STATES.csv [options]",
        description="Open-loop replay of rotor thrusts and servo torques through the T³ plant "
                    "(ideal actuators, no sensors, no ground; start at rest, level, at (0,0,-10) m NED).",
        epilog="Input columns: t,F1,F2,F3,F4,tau_r,tau_p (s, N, N m); each row holds until the next, the "
               "last row's t ends the run. Output columns: t,x,y,z,roll,pitch,yaw,alpha_r,alpha_p "
               "(s, m NED, rad).")
    ap.add_argument("inputs", help="input CSV file")
    ap.add_argument("--airframe", default="inverted",
                    help="shipped airframe name (inverted, upright) or a TOML file (default: inverted)")
    ap.add_argument("--out", required=True, help="output CSV file (states)")
    ap.add_argument("--rate", type=_positive, default=100.0, help="output rate, Hz (default 100)")
    ap.add_argument("--dt", type=_positive, default=1e-3, help="largest integrator step, s (default 0.001)")
    ap.add_argument("--init", default=None, help="initial joint angles, e.g. alpha_r=-0.53,alpha_p=0 (rad)")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry (``sim-vehicle replay`` and ``python -m sim_vehicle.replay``); returns the exit code."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        init = parse_init(args.init)
        inputs = read_inputs(args.inputs)
        try:
            with format_airframe_warnings("sim-vehicle replay"):  # one line, not Python's two per doubt
                af = load_airframe(args.airframe)
        except AirframeError as exc:
            raise ReplayError(str(exc)) from None
        states = replay(inputs, af, dt=args.dt, rate=args.rate, init=init)
        write_states(args.out, states)
    except (ReplayError, OSError) as exc:
        print(f"sim-vehicle replay: error: {exc}", file=sys.stderr)
        return 2
    print(f"replayed {inputs[-1, 0] - inputs[0, 0]:.3f} s on {af.name}: {len(states)} samples -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
