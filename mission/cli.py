"""``t3-mission``: run scenarios, monitor a vehicle, run campaigns, list scenarios."""
from __future__ import annotations

import argparse
import sys

__all__ = ["main", "build_parser"]

EPILOG = """examples:
  # the paper's Fail-safe flight #1 end to end (sim-vehicle + t3link over MAVLink, lockstep)
  t3-mission run paper-flight-1

  # the same, shorter, watched live in the browser (rerun web viewer; the URL is printed)
  t3-mission run paper-flight-1 --duration 12 --fail-at 8 --rerun serve

  # any scenario file, live in a native rerun viewer, run folders under /tmp/runs
  t3-mission run my-scenario.toml --rerun spawn --runs-dir /tmp/runs

  # attach to a vehicle started by hand (sim-vehicle --gcs 127.0.0.1:14550 ...)
  t3-mission monitor --connect udpin:0.0.0.0:14550 --rerun save:live.rrd

  # 4 motors x 5 random failure times in process (seeded), a table of the SPEC §7 metrics
  t3-mission campaign --per-motor 5 --seed 7

  t3-mission list

exit codes: 0 done (run: the vehicle survived); 1 the run finished but the vehicle was lost;
2 bad arguments or scenario file; 3 a process died or the link failed; 130 Ctrl-C.
"""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="t3-mission", description=(
        "Missions of the T³-Multirotor: fly scenarios with the simulated vehicle and the companion "
        "as separate processes over MAVLink, record them (ground truth, .tlog, .rrd), measure the "
        "SPEC §7 metrics and write a report."),
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", metavar="run|monitor|campaign|list")
    sub.required = True

    r = sub.add_parser("run", help="fly one scenario end to end", epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("scenario", help="shipped scenario name (see 't3-mission list') or a TOML file")
    r.add_argument("--runs-dir", default="runs", help="parent of the run folder (default ./runs)")
    r.add_argument("--run-dir", help="exact run folder (default RUNS_DIR/<scenario>-<timestamp>)")
    r.add_argument("--rerun", metavar="spawn|serve|save:FILE",
                   help="stream live to rerun (telemetry.rrd is written in any case)")
    r.add_argument("--duration", type=float, metavar="S", help="override the scenario's duration")
    r.add_argument("--fail-at", type=float, metavar="S",
                   help="move the first failure to S s (later ones keep their spacing)")
    r.add_argument("--seed", type=int, help="override the scenario's seed")
    r.add_argument("--mode", choices=("lockstep", "realtime"), help="override the scenario's mode")
    r.add_argument("--quiet", action="store_true", help="no progress line")

    m = sub.add_parser("monitor", help="attach to a running vehicle as a ground station and "
                                       "stream its telemetry to rerun")
    m.add_argument("--connect", default="udpin:0.0.0.0:14550", metavar="URL",
                   help="pymavlink URL to listen on (default udpin:0.0.0.0:14550)")
    m.add_argument("--rerun", default="spawn", metavar="spawn|serve|save:FILE",
                   help="where the telemetry goes (default spawn)")
    m.add_argument("--airframe", default="inverted", help="airframe for the 3D model (default inverted)")
    m.add_argument("--tlog", metavar="FILE", help="also record a .tlog")
    m.add_argument("--duration", type=float, metavar="S", help="stop after S s of wall time")

    c = sub.add_parser("campaign", help="many failures in process: each motor x random times")
    c.add_argument("--per-motor", type=int, default=3, help="failure times per motor (default 3)")
    c.add_argument("--motors", default="1,2,3,4", help="motors to fail (default 1,2,3,4)")
    c.add_argument("--seed", type=int, default=0, help="seed of the failure times and the vehicles")
    c.add_argument("--window", default="6,12", metavar="T0,T1",
                   help="failure times drawn uniformly in [T0, T1] s of hover (default 6,12)")
    c.add_argument("--after", type=float, default=8.0, metavar="S",
                   help="seconds flown after each failure (default 8)")
    c.add_argument("--airframe", default="inverted")
    c.add_argument("--airborne", action="store_true",
                   help="start each run hovering at the hold point instead of taking off")
    c.add_argument("--processes", action="store_true",
                   help="fly each case with the process runner over MAVLink instead of in process")
    c.add_argument("--out", default="runs", metavar="DIR", help="campaign folder parent (default runs)")

    sub.add_parser("list", help="list the shipped scenarios")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    import warnings

    from t3link.airframe import AirframeWarning
    # Table II's inertias break the triangle inequality (SPEC §3): known, documented, not news per run
    warnings.filterwarnings("ignore", category=AirframeWarning)
    from mission.scenario import ScenarioError, list_scenarios, load_scenario

    if args.cmd == "list":
        for n in list_scenarios():
            sc = load_scenario(n)
            print(f"{n:16s} {sc.duration:5.0f} s  {sc.description}")
        return 0
    if args.cmd == "monitor":
        from mission.monitor import monitor
        from mission.telemetry_rerun import parse_rerun_mode
        try:
            parse_rerun_mode(args.rerun)
        except ValueError as exc:
            print(f"t3-mission: {exc}", file=sys.stderr)
            return 2
        return monitor(args.connect, args.rerun, args.airframe, args.duration, args.tlog)
    if args.cmd == "campaign":
        from mission.campaign import run_campaign
        try:
            motors = [int(x) for x in args.motors.split(",")]
            t0, t1 = (float(x) for x in args.window.split(","))
        except ValueError:
            print("t3-mission: --motors takes e.g. 1,2,3,4 and --window T0,T1", file=sys.stderr)
            return 2
        if not (0 < t0 < t1) or any(m not in (1, 2, 3, 4) for m in motors) or args.per_motor < 1:
            print("t3-mission: need 0 < T0 < T1, motors in 1..4 and --per-motor >= 1", file=sys.stderr)
            return 2
        res = run_campaign(motors, args.per_motor, (t0, t1), args.after, args.seed, args.airframe,
                           args.out, airborne=args.airborne, processes=args.processes)
        return 0 if all(r["metrics"].get("survived") for r in res) else 1
    # run
    from mission.runner import ProcessDied, RunError, run_scenario
    from mission.telemetry_rerun import parse_rerun_mode
    try:
        sc = load_scenario(args.scenario).with_overrides(duration=args.duration, fail_at=args.fail_at,
                                                         seed=args.seed, mode=args.mode)
        if args.rerun:
            parse_rerun_mode(args.rerun)
    except (ScenarioError, ValueError) as exc:
        print(f"t3-mission: {exc}", file=sys.stderr)
        return 2
    try:
        res = run_scenario(sc, args.runs_dir, rerun=args.rerun, progress=not args.quiet,
                           run_dir=args.run_dir)
    except KeyboardInterrupt:
        return 130
    except ProcessDied:
        return 3
    except RunError:
        return 3
    return 0 if res.metrics and res.metrics.get("survived") else 1


if __name__ == "__main__":
    sys.exit(main())
