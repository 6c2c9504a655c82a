"""``t3-mission campaign``: many failures, one table of the SPEC §7 metrics.

Each case: take off (or start airborne) to the hold point (0, 0, -1.5) m,
hover, one motor dies at a time drawn uniformly from a window (seeded:
``numpy.random.default_rng(seed)``), fly ``after`` s more. By default every
case runs in process (:func:`mission.inprocess.run_inprocess`, the lead's
runner: the same controller and StateAssembler as over MAVLink, no sockets),
which is what makes a few dozen cases affordable; ``processes=True`` flies
each one with the MAVLink process runner instead.

Output: ``<out>/campaign-<timestamp>/`` with one truth log per case,
``campaign.json`` (every case's metrics and the aggregate) and
``campaign.md`` (the table and the aggregate against the goals of issue #3).
"""
from __future__ import annotations

import datetime as _dt
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from mission.metrics import ModeSwitch, compute_metrics, load_events, load_truth
from mission.report import format_table
from mission.scenario import scenario_from_dict
from sim_vehicle.truth_log import events_path
from t3link.airframe import load_airframe

__all__ = ["run_campaign", "check_campaign", "draw_cases", "aggregate", "GOALS", "HOLD"]

HOLD = (0.0, 0.0, -1.5)  # m, NED
TAKEOFF = {"kind": "ramp", "axis": "z", "t": 1.0, "to": HOLD[2], "duration": 3.0}
# issue #3 goals: survival 100 %, latency <= 30 ms, peak <= 0.3 m, alt loss <= 0.15 m,
# recovery <= 3 s, yaw hold <= 5 deg
GOALS = {"survival": 1.0, "detection_latency": 0.030, "peak_deviation": 0.3, "altitude_loss": 0.15,
         "recovery_time": 3.0, "yaw_hold_deg": 5.0}


def draw_cases(motors: Sequence[int], per_motor: int, window: tuple[float, float],
               seed: int) -> list[tuple[int, float, int]]:
    """(motor, failure time s, vehicle seed) per case, reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    cases = []
    for m in motors:
        for _ in range(per_motor):
            cases.append((int(m), round(float(rng.uniform(*window)), 3), int(rng.integers(0, 2**31 - 1))))
    return cases


def _scenario(label: str, motor: int, t_f: float, after: float, vseed: int, airframe: str,
              airborne: bool):
    d = {"name": label, "airframe": airframe, "duration": t_f + after, "seed": vseed,
         "mode": "lockstep",
         "description": f"campaign case: motor {motor} dies at {t_f:g} s",
         "initial": {"position": list(HOLD) if airborne else [0.0, 0.0, 0.0], "airborne": airborne},
         "reference": [] if airborne else [TAKEOFF],
         "failures": [{"motor": motor, "time": t_f, "type": "OFF"}]}
    return scenario_from_dict(d, source=f"campaign:{label}")


def check_campaign(motors: Sequence[int], per_motor: int, window: tuple[float, float], after: float,
                   seed: int, airframe: str, airborne: bool = False) -> list:
    """Validate every argument and build every case's scenario before anything is
    written. Raises ValueError (ScenarioError, AirframeError) with one line that
    names the option and the rule; returns [(motor, t_f, vehicle seed, Scenario)]."""
    import math

    if not motors or any(isinstance(m, bool) or m not in (1, 2, 3, 4) for m in motors):
        raise ValueError(f"--motors: each must be 1..4, got {list(motors)}")
    if isinstance(per_motor, bool) or not isinstance(per_motor, int) or per_motor < 1:
        raise ValueError(f"--per-motor: must be an integer >= 1, got {per_motor!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"--seed: must be an integer >= 0, got {seed!r}")
    t0, t1 = (float(x) for x in window)
    if not (math.isfinite(t0) and math.isfinite(t1) and 0 < t0 < t1):
        raise ValueError(f"--window: need finite 0 < T0 < T1 s, got {t0:g},{t1:g}")
    if isinstance(after, bool) or not math.isfinite(float(after)) or not after > 0:
        raise ValueError(f"--after: must be a finite number > 0 s, got {after!r}")
    load_airframe(airframe)  # AirframeError names the file and the field
    out = []
    for motor, t_f, vseed in draw_cases(motors, per_motor, (t0, t1), seed):
        label = f"m{motor}-t{t_f:06.3f}"
        out.append((motor, t_f, vseed, _scenario(label, motor, t_f, after, vseed, airframe, airborne)))
    return out


def _fly_inprocess(sc, case_dir: Path) -> dict:
    from mission.inprocess import Failure, run_inprocess
    from t3link.controller import T3Controller

    af = load_airframe(sc.airframe)
    ctrl = T3Controller(af)
    truth_path = case_dir / "truth.csv"
    res = run_inprocess(af, ctrl, sc.trajectory.at, sc.duration, seed=sc.seed,
                        failures=[Failure(f.time, f.motor, f.type == "OK") for f in sc.failures],
                        airborne_at=sc.position if sc.airborne else None, yaw=sc.yaw,
                        truth_log=truth_path)
    # mode switches with the motors the controller had identified at that time
    dets = sorted(getattr(res, "detections", []) or [], key=lambda d: d[0])
    switches = []
    for t in res.switch_times:
        faulty = tuple(sorted({d[1] for d in dets if d[0] <= t + 1e-6}))
        if not faulty:
            faulty = tuple(getattr(ctrl.status, "faulty", ()))
        switches.append(ModeSwitch(t, 1, faulty))
    return compute_metrics(load_truth(truth_path), sc.trajectory, load_events(events_path(truth_path)),
                           switches)


def _fly_processes(sc, case_dir: Path) -> dict:
    from mission.runner import run_scenario
    import io
    res = run_scenario(sc, run_dir=case_dir, out=io.StringIO(), progress=False)
    return res.metrics


_AGG_UNITS = {"detection_latency": ("detection latency [ms]", 1000.0),
              "peak_deviation": ("peak deviation [m]", 1.0),
              "altitude_loss": ("altitude loss [m]", 1.0),
              "recovery_time": ("recovery time [s]", 1.0),
              "yaw_hold_deg": ("yaw hold [deg]", 1.0)}


def _g(v) -> str:
    return "—" if v is None else f"{v:.3g}"


def aggregate(results: Sequence[dict]) -> dict:
    """Survival rate and the worst / median of each metric over the cases."""
    ms = [r["metrics"] for r in results]

    def vals(k):
        return [m[k] for m in ms if m.get(k) is not None]

    out = {"cases": len(ms), "survival": float(np.mean([bool(m["survived"]) for m in ms])) if ms else 0.0,
           "false_alarms": int(sum(m.get("false_alarms") or 0 for m in ms)),
           "not_detected": sum(1 for m in ms if m.get("detection_latency") is None),
           "not_recovered": sum(1 for m in ms if m.get("recovery_time") is None)}
    for k in ("detection_latency", "peak_deviation", "altitude_loss", "recovery_time", "yaw_hold_deg"):
        v = vals(k)
        out[k] = {"max": max(v) if v else None, "median": float(np.median(v)) if v else None}
    out["meets_goals"] = {
        "survival": out["survival"] >= GOALS["survival"],
        **{k: (out[k]["max"] is not None and out[k]["max"] <= g
               and (k != "recovery_time" or out["not_recovered"] == 0)
               and (k != "detection_latency" or out["not_detected"] == 0))
           for k, g in GOALS.items() if k != "survival"}}
    return out


def run_campaign(motors: Sequence[int] = (1, 2, 3, 4), per_motor: int = 3,
                 window: tuple[float, float] = (6.0, 12.0), after: float = 8.0, seed: int = 0,
                 airframe: str = "inverted", out: str | Path = "runs", airborne: bool = False,
                 processes: bool = False, stream=sys.stdout) -> list[dict]:
    """Fly every case; write the campaign folder; print the table. Returns the
    per-case results ``{"label", "motor", "t_f", "seed", "metrics"}``."""
    # every case is built (and so checked) before the folder exists: a bad argument leaves nothing
    cases = check_campaign(motors, per_motor, window, after, seed, airframe, airborne)
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    cdir = Path(out) / f"campaign-{stamp}"
    cdir.mkdir(parents=True, exist_ok=True)
    print(f"campaign: {len(cases)} cases ({'processes over MAVLink' if processes else 'in process'}), "
          f"seed {seed} -> {cdir}", file=stream, flush=True)
    results = []
    for i, (motor, t_f, vseed, sc) in enumerate(cases):
        label = sc.name
        case_dir = cdir / label
        case_dir.mkdir(exist_ok=True)
        t_case = time.monotonic()  # per case: the line says how long this one took
        try:
            m = (_fly_processes if processes else _fly_inprocess)(sc, case_dir)
        except Exception as exc:  # one broken case must not lose the others
            m = {"survived": False, "error": f"{type(exc).__name__}: {exc}", "failed_motors": [motor],
                 "failure_time": t_f}
        results.append({"label": label, "motor": motor, "t_f": t_f, "seed": vseed, "metrics": m})
        (case_dir / "metrics.json").write_text(json.dumps(m, indent=2, default=str) + "\n")
        lat = m.get("detection_latency")
        print(f"  [{i + 1}/{len(cases)}] motor {motor} at {t_f:6.3f} s: "
              f"{'survived' if m.get('survived') else 'LOST'}"
              f"{'' if lat is None else f', detected in {lat * 1000:.0f} ms'}"
              f"{', ' + m['error'] if 'error' in m else ''}  ({time.monotonic() - t_case:.1f} s)",
              file=stream, flush=True)
    agg = aggregate(results)
    (cdir / "campaign.json").write_text(json.dumps({"seed": seed, "window": window, "after": after,
                                                    "airframe": airframe, "cases": results,
                                                    "aggregate": agg}, indent=2, default=str) + "\n")
    table = format_table(results)
    lines = ["# Campaign", "", f"{len(cases)} cases, seed {seed}, failure window {window} s, "
             f"{after:g} s flown after each failure, airframe {airframe}, "
             f"{'processes over MAVLink' if processes else 'in process'}.", "",
             format_table(results, markdown=True), "", "## Aggregate (goals of issue #3)", "",
             "| metric | median | worst | goal | met |", "|---|---|---|---|---|",
             f"| survival | — | {agg['survival'] * 100:.0f} % | 100 % | {agg['meets_goals']['survival']} |"]
    for k, g in GOALS.items():
        if k == "survival":
            continue
        a = agg[k]
        # the same unit as the case table: latency in ms, the rest as named
        name, scale = _AGG_UNITS.get(k, (k, 1.0))
        med = None if a["median"] is None else a["median"] * scale
        worst = None if a["max"] is None else a["max"] * scale
        lines.append(f"| {name} | {_g(med)} | {_g(worst)} | {g * scale:g} | {agg['meets_goals'][k]} |")
    lines += ["", f"False alarms: {agg['false_alarms']}; not detected: {agg['not_detected']}; "
              f"not recovered: {agg['not_recovered']}.", ""]
    (cdir / "campaign.md").write_text("\n".join(lines), encoding="utf-8")
    print("", file=stream)
    print(table, file=stream)
    lat, peak = agg["detection_latency"]["max"], agg["peak_deviation"]["max"]
    print(f"\nsurvival {agg['survival'] * 100:.0f} %, worst latency "
          f"{'—' if lat is None else f'{lat * 1000:.0f} ms'}, worst peak deviation "
          f"{'—' if peak is None else f'{peak:.3f} m'}; {cdir / 'campaign.md'}", file=stream, flush=True)
    return results
