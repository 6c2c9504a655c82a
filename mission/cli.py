"""``t3-mission``: run scenarios, monitor a vehicle, run campaigns, list scenarios."""
from __future__ import annotations

import argparse
import math
import sys
import warnings

__all__ = ["main", "build_parser", "install_warning_format", "finite", "nonneg_int"]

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


class _Formatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilog's layout and shows every meaningful default."""

    def _get_help_string(self, action):
        h = action.help or ""
        d = action.default  # identity: 0 == False, and a default of 0 is worth showing
        if (d is not None and d is not False and d is not argparse.SUPPRESS and "%(default)" not in h
                and action.option_strings):
            h += " (default: %(default)s)"
        return h


class _Parser(argparse.ArgumentParser):
    """Bad arguments: one line naming the option and the rule, exit 2 (no usage dump)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def finite(lo: float, strict: bool, unit: str = "s"):
    """argparse type: a finite float >= lo (> lo if ``strict``)."""
    rule = f"{'>' if strict else '>='} {lo:g}"

    def conv(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number of {unit}, got {text!r}") from None
        if not math.isfinite(v) or v < lo or (strict and v == lo):
            raise argparse.ArgumentTypeError(f"must be a finite number {rule} {unit}, got {text!r}")
        return v
    conv.__name__ = "number"
    return conv


def nonneg_int(lo: int = 0):
    """argparse type: an integer >= lo."""
    def conv(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"must be an integer >= {lo}, got {text!r}")
        return v
    conv.__name__ = "integer"
    return conv


_SAID: set[str] = set()  # AirframeWarning texts already printed by this process


def _say_airframe_warnings(texts: list[str], stream=None) -> None:
    """One ``warning: …`` line for ``texts`` not said yet; the triangle doubts of one
    file (J_T and J_F of Table II) merge into one sentence."""
    import re
    new = [t for t in dict.fromkeys(texts) if t not in _SAID]
    if not new:
        return
    _SAID.update(new)
    tri = re.compile(r"^(?P<src>.*): inertia '(?P<key>[^']+)' = (?P<val>\[[^\]]*\]) "
                     r"violates the triangle inequality")
    found = [tri.match(t) for t in new]
    ms = [m for m in found if m]
    if len(ms) > 1 and len({m["src"] for m in ms}) == 1:
        merged = (f"{ms[0]['src']}: inertias " + " and ".join(f"{m['key']} = {m['val']}" for m in ms)
                  + " violate the triangle inequality (no rigid body has them); the simulator "
                    "accepts them, other engines will not")
        new = [merged] + [t for t, m in zip(new, found) if not m]
    print("warning: " + "; ".join(new), file=stream or sys.stderr, flush=True)


def install_warning_format(stream=None) -> None:
    """Print each distinct t3link AirframeWarning once as ``warning: …`` (one line, no
    source line); every other warning keeps Python's format. Table II's inertias break
    the triangle inequality (SPEC §3): known and documented, worth one line, not a dump."""
    from t3link.airframe import AirframeWarning

    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):
        if isinstance(category, type) and issubclass(category, AirframeWarning):
            _say_airframe_warnings([str(message)], stream)
            return
        default(message, category, filename, lineno, file, line)

    warnings.showwarning = show
    warnings.simplefilter("always", AirframeWarning)  # dedup is ours: per message, not per line


def _wrap(text: str) -> str:
    """A description wrapped to 88 columns (the raw formatter keeps the epilog's layout)."""
    import textwrap
    return textwrap.fill(text, 88)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="t3-mission", description=(
        "Missions of the T³-Multirotor: fly scenarios with the simulated vehicle and the companion "
        "as separate processes over MAVLink, record them (ground truth, .tlog, .rrd), measure the "
        "SPEC §7 metrics and write a report."),
        epilog=EPILOG, formatter_class=_Formatter)
    sub = p.add_subparsers(dest="cmd", metavar="run|monitor|campaign|list", parser_class=_Parser)
    sub.required = True

    r = sub.add_parser("run", help="fly one scenario end to end", epilog=EPILOG,
                       formatter_class=_Formatter, description=_wrap(
                           "Fly one scenario end to end: sim-vehicle and t3link as separate "
                           "processes over MAVLink, this process as the ground station that "
                           "injects the failures; writes a run folder with the ground truth, "
                           "gcs.tlog, telemetry.rrd, metrics.json and report.md."))
    r.add_argument("scenario", help="shipped scenario name (see 't3-mission list') or a TOML file")
    r.add_argument("--runs-dir", default="runs", help="parent of the run folder")
    r.add_argument("--run-dir", help="exact run folder (default RUNS_DIR/<scenario>-<timestamp>)")
    r.add_argument("--rerun", metavar="spawn|serve|save:FILE",
                   help="stream live to rerun (telemetry.rrd is written in any case); "
                        "spawn needs a display")
    r.add_argument("--duration", type=finite(0.0, True), metavar="S",
                   help="override the scenario's duration (s, > 0)")
    r.add_argument("--fail-at", type=finite(0.0, False), metavar="S",
                   help="move the first failure to S s (>= 0; later ones keep their spacing)")
    r.add_argument("--seed", type=nonneg_int(0), metavar="N",
                   help="override the scenario's seed (integer >= 0)")
    r.add_argument("--mode", choices=("lockstep", "realtime"), help="override the scenario's mode")
    r.add_argument("--quiet", action="store_true", help="no progress line")

    m = sub.add_parser("monitor", help="attach to a running vehicle as a ground station and "
                                       "stream its telemetry to rerun",
                       formatter_class=_Formatter, description=_wrap(
                           "Listen as a ground station (system 255) where a vehicle sends its GCS "
                           "stream (sim-vehicle --gcs 127.0.0.1:14550 is the default), stream the "
                           "telemetry to rerun and print a status line; Ctrl-C stops it."))
    m.add_argument("--connect", default="udpin:0.0.0.0:14550", metavar="URL",
                   help="pymavlink URL to listen on")
    m.add_argument("--rerun", default="spawn", metavar="spawn|serve|save:FILE",
                   help="where the telemetry goes (spawn needs a display)")
    m.add_argument("--airframe", default="inverted",
                   help="airframe of the 3D model: inverted | upright | an airframe TOML")
    m.add_argument("--tlog", metavar="FILE", help="also record a .tlog")
    m.add_argument("--duration", type=finite(0.0, True), metavar="S",
                   help="stop after S s of wall time (default: until Ctrl-C)")

    c = sub.add_parser("campaign", help="many failures in process: each motor x random times",
                       formatter_class=_Formatter, description=_wrap(
                           "Many single-motor failures: each motor fails at N times drawn "
                           "uniformly in the window (seeded), each case flown in process (or over "
                           "MAVLink with --processes); writes campaign.json and campaign.md with "
                           "the SPEC §7 table and the aggregate against the goals of issue #3."))
    c.add_argument("--per-motor", type=nonneg_int(1), default=3, metavar="N",
                   help="failure times per motor (integer >= 1)")
    c.add_argument("--motors", default="1,2,3,4", help="motors to fail, comma separated, each 1..4")
    c.add_argument("--seed", type=nonneg_int(0), default=0, metavar="N",
                   help="seed of the failure times and the vehicles (integer >= 0)")
    c.add_argument("--window", default="6,12", metavar="T0,T1",
                   help="failure times drawn uniformly in [T0, T1] s of hover (0 < T0 < T1)")
    c.add_argument("--after", type=finite(0.0, True), default=8.0, metavar="S",
                   help="seconds flown after each failure (> 0)")
    c.add_argument("--airframe", default="inverted",
                   help="airframe flown: inverted | upright | an airframe TOML")
    c.add_argument("--airborne", action="store_true",
                   help="start each run hovering at the hold point instead of taking off")
    c.add_argument("--processes", action="store_true",
                   help="fly each case with the process runner over MAVLink instead of in process")
    c.add_argument("--out", default="runs", metavar="DIR", help="campaign folder parent")

    sub.add_parser("list", help="list the shipped scenarios", description="List the shipped scenarios.")
    return p


def _fail(cmd: str, msg) -> int:
    print(f"t3-mission {cmd}: {msg}", file=sys.stderr)
    return 2


def _check_airframe(name: str) -> None:
    """Load it once now, so a bad --airframe is one line before anything starts, and its
    warnings are said together as one line (later loads of the same file say nothing)."""
    from t3link.airframe import AirframeWarning, load_airframe
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", AirframeWarning)
        load_airframe(name)
    _say_airframe_warnings([str(w.message) for w in caught if issubclass(w.category, AirframeWarning)])
    for w in caught:
        if not issubclass(w.category, AirframeWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    install_warning_format()
    from mission.scenario import ScenarioError, list_scenarios, load_scenario
    from t3link.airframe import AirframeError

    if args.cmd == "list":
        for n in list_scenarios():
            sc = load_scenario(n)
            print(f"{n:16s} {sc.duration:5.0f} s  {sc.description}")
        return 0
    if args.cmd == "monitor":
        from mission.monitor import monitor
        from mission.telemetry_rerun import check_rerun_mode
        try:
            check_rerun_mode(args.rerun)
            _check_airframe(args.airframe)
        except (ValueError, AirframeError) as exc:
            return _fail("monitor", exc)
        return monitor(args.connect, args.rerun, args.airframe, args.duration, args.tlog)
    if args.cmd == "campaign":
        from mission.campaign import check_campaign, run_campaign
        try:
            motors = [int(x) for x in args.motors.split(",")]
        except ValueError:
            return _fail("campaign", f"--motors: expected e.g. 1,2,3,4, got {args.motors!r}")
        try:
            t0, t1 = (float(x) for x in args.window.split(","))
        except ValueError:
            return _fail("campaign", f"--window: expected T0,T1 in s, e.g. 6,12, got {args.window!r}")
        try:
            check_campaign(motors, args.per_motor, (t0, t1), args.after, args.seed, args.airframe,
                           airborne=args.airborne)
        except (ScenarioError, AirframeError, ValueError) as exc:
            return _fail("campaign", exc)
        try:
            res = run_campaign(motors, args.per_motor, (t0, t1), args.after, args.seed, args.airframe,
                               args.out, airborne=args.airborne, processes=args.processes)
        except KeyboardInterrupt:
            return 130
        except OSError as exc:
            return _fail("campaign", f"--out: cannot write the campaign folder: {exc}")
        return 0 if all(r["metrics"].get("survived") for r in res) else 1
    # run
    from mission.runner import ProcessDied, RunError, RunSetupError, run_scenario
    from mission.telemetry_rerun import check_rerun_mode
    try:
        sc = load_scenario(args.scenario).with_overrides(duration=args.duration, fail_at=args.fail_at,
                                                         seed=args.seed, mode=args.mode)
        if args.rerun:
            check_rerun_mode(args.rerun)
        _check_airframe(sc.airframe)
    except (ScenarioError, AirframeError, ValueError) as exc:
        return _fail("run", exc)
    try:
        res = run_scenario(sc, args.runs_dir, rerun=args.rerun, progress=not args.quiet,
                           run_dir=args.run_dir)
    except KeyboardInterrupt:
        return 130
    except RunSetupError as exc:
        return _fail("run", exc)
    except ProcessDied:
        return 3
    except RunError:
        return 3
    return 0 if res.metrics and res.metrics.get("survived") else 1


if __name__ == "__main__":
    sys.exit(main())
