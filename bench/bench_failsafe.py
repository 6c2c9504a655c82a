"""Fail-safe benchmark: single motor failures from hover, every motor, random times.

Runs the in-process runner (full plant, sensor noise, the companion controller
unchanged) and reports the SPEC §7 metrics per design, side by side in one run:

- ``ours``: Λ^FS on the whole-vehicle attitude θ_w = q_T − κ(α − α_fs), CoG
  column taken as given until it can deliver (t3link defaults);
- ``ours-imu-only``: the same without the ESC-telemetry detection channel;
- ``paper-raw-tp``: the paper's Λ^FS on the raw TP attitude (else identical).

    python bench/bench_failsafe.py [--runs-per-motor 3] [--seed 1] [--airframe inverted] [--dual]

Writes the table to stdout and to bench/FAILSAFE.md (dated, with the machine).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402
from mission.inprocess import Failure, fly_and_measure
from t3link.airframe import load_airframe
from t3link.controller import ControllerConfig, T3Controller
from t3link.detector import DetectorConfig
from t3link.trajectory import Trajectory

DESIGNS = {
    "ours": ControllerConfig(),
    "ours-imu-only": ControllerConfig(detector=DetectorConfig(use_esc=False)),
    "paper-raw-tp": ControllerConfig(compensate_reaction=False),
}
GOALS = "goals: survival 100 %, latency ≤ 30 ms, peak ≤ 0.3 m, alt loss ≤ 0.15 m, recovery ≤ 3 s, yaw ≤ 5°"


def run(design: str, af, failures: list[Failure], seed: int) -> dict:
    """Fly one case from hover; metrics from the first failure on, 8 s (dual: 12 s) after the last."""
    hold = (0.0, 0.0, -1.5)
    traj = Trajectory({"x": 0.0, "y": 0.0, "z": hold[2], "yaw": 0.0})
    ctl = T3Controller(af, DESIGNS[design])
    settle = 12.0 if len(failures) > 1 else 8.0  # two rotors settle slower
    _, m = fly_and_measure(af, ctl, traj, failures[-1].t + settle, failures=failures, seed=seed,
                           airborne_at=hold)
    return m


def cases(dual: bool, per: int, rng) -> list[tuple[list[Failure], int]]:
    """Single failures: motors 1–4 × ``per`` at t ~ U(2, 4) s. Dual: each adjacent pair × ``per``,
    the second motor U(2, 4) s after the first."""
    out = []
    groups = [(1, 2), (2, 3), (3, 4), (4, 1)] if dual else [(1,), (2,), (3,), (4,)]
    for motors in groups:
        for _ in range(per):
            t = float(rng.uniform(2.0, 4.0))
            fails = [Failure(t, motors[0])]
            if dual:
                fails.append(Failure(t + float(rng.uniform(2.0, 4.0)), motors[1]))
            out.append((fails, int(rng.integers(1 << 30))))
    return out


def summarise(rows: list[dict]) -> dict:
    def vals(k):
        return [r[k] for r in rows if r.get(k) is not None]
    surv = [r for r in rows if r["survived"]]
    out = {"runs": len(rows), "survival": 100.0 * len(surv) / len(rows)}
    for k in ("detection_latency", "peak_deviation", "altitude_loss", "recovery_time", "yaw_hold_deg"):
        v = [r[k] for r in surv if r.get(k) is not None]
        out[k] = (float(np.median(v)), float(np.max(v))) if v else None
    out["not_recovered"] = sum(1 for r in surv if r.get("recovery_time") is None)
    return out


def fmt(p, scale=1.0, unit=""):
    return "—" if p is None else f"{p[0] * scale:.3g} / {p[1] * scale:.3g}{unit}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs-per-motor", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--airframe", default="inverted")
    ap.add_argument("--designs", default=",".join(DESIGNS))
    ap.add_argument("--dual", action="store_true", help="two adjacent motors, a few seconds apart")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="override a ControllerConfig field of every design (a trade-off study), "
                         "e.g. --set yaw_torque_limit_fs=0.3; repeatable")
    ap.add_argument("--out", default=str(Path(__file__).with_name("FAILSAFE.md")))
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        field, _, value = item.partition("=")
        if field not in {f.name for f in dataclasses.fields(ControllerConfig)} or not value:
            ap.error(f"--set {item!r}: expected FIELD=VALUE with a ControllerConfig field")
        overrides[field] = float(value)
    for name in DESIGNS:
        DESIGNS[name] = dataclasses.replace(DESIGNS[name], **overrides)
    af = load_airframe(args.airframe)
    rng = np.random.default_rng(args.seed)
    todo = cases(args.dual, args.runs_per_motor, rng)
    what = ("adjacent pairs 12, 23, 34, 41 ×", "second U(2, 4) s later") if args.dual else ("motors 1–4 ×", "")
    lines = [f"## {datetime.date.today().isoformat()} — {af.name}, {len(todo)} "
             f"{'dual failures' if args.dual else 'failures'} ({what[0]} {args.runs_per_motor}, "
             f"t_f ~ U(2, 4) s{', ' + what[1] if what[1] else ''}, seed {args.seed})"
             + (f", overrides {' '.join(args.set)}" if args.set else ""), "",
             f"Machine: {describe()}. In-process runner, full plant, sensor noise on. "
             "Cells: median / worst over the surviving runs.", "", GOALS, "",
             "| design | survival | detection latency | peak deviation | altitude loss | recovery time | yaw hold | never settled | wall s |",
             "|---|---|---|---|---|---|---|---|---|"]
    for design in args.designs.split(","):
        t0 = time.perf_counter()
        rows = [run(design, af, fails, seed) for fails, seed in todo]
        s = summarise(rows)
        lines.append(f"| {design} | {s['survival']:.0f} % | {fmt(s['detection_latency'], 1000, ' ms')} | "
                     f"{fmt(s['peak_deviation'], 1, ' m')} | {fmt(s['altitude_loss'], 1, ' m')} | "
                     f"{fmt(s['recovery_time'], 1, ' s')} | {fmt(s['yaw_hold_deg'], 1, '°')} | "
                     f"{s['not_recovered']} | {time.perf_counter() - t0:.0f} |")
        print(lines[-1], flush=True)
    text = "\n".join(lines) + "\n"
    print(text)
    out = Path(args.out)
    old = out.read_text() if out.exists() else "# Fail-safe benchmark (bench/bench_failsafe.py)\n\n"
    out.write_text(old.rstrip() + "\n\n" + text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
