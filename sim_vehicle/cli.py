"""`sim-vehicle`: run the simulated T³ vehicle behind its MAVLink endpoint.

``sim-vehicle [options]`` runs the vehicle (docs/mavlink.md);
``sim-vehicle replay ...`` runs the open-loop replay (:mod:`sim_vehicle.replay`).
Exit codes: 0 on a normal end (``--duration`` reached, SIGINT, SIGTERM),
2 on a bad argument or a missing airframe file.
"""
from __future__ import annotations

import argparse
import math
import re
import signal
import sys
from t3link.argtypes import finite as _finite, positive as _positive

__all__ = ["main", "build_parser", "parse_failure", "parse_vector"]

_EPILOG = """\
examples:
  # real time, on the ground, disarmed; a GCS listens on 14550, a companion on 14540
  sim-vehicle --airframe inverted

  # the paper's Flight #1 headless, in lockstep with the companion, motor 2 dies at 26 s
  sim-vehicle --lockstep --seed 1 --fail motor2@26 --duration 40 --log run/truth.csv

  # start hovering at 1.5 m (armed), custom ports, one extra listener
  sim-vehicle --airborne --start 0,0,-1.5 --gcs 127.0.0.1:24550 --companion 127.0.0.1:24540 \\
      --out 127.0.0.1:14560

  # open-loop replay of recorded inputs (see: sim-vehicle replay --help)
  sim-vehicle replay inputs.csv --airframe inverted --out states.csv

how it talks: the vehicle (MAVLink system 1, component 1) sends from one UDP port
(--bind, ephemeral by default) to the GCS, the companion and every --out, and answers
whoever writes to it. Clients listen: pymavlink 'udpin:0.0.0.0:14550', MAVProxy
'--master=udpin:127.0.0.1:14550'. Streams, commands, parameters, the override stream
and the lockstep protocol: docs/mavlink.md.
"""

# argparse's own usage line cannot show the subcommand (main() dispatches it before parsing)
_USAGE = """sim-vehicle [options]
       sim-vehicle replay INPUTS.csv --out STATES.csv [replay options]"""

_DESCRIPTION = """\
Simulated T³-Multirotor (SITL): multibody physics, actuators, sensors and failure
injection behind a MAVLink 2 endpoint over UDP.

  sim-vehicle [options]      run the vehicle (options below)
  sim-vehicle replay ...     open-loop replay of recorded thrusts and torques from a CSV,
                             no MAVLink (its options: sim-vehicle replay --help)"""

_FAIL_RE = re.compile(r"^motor([0-4])(?::(off|ok))?@([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)$")


def parse_failure(text: str):
    """'motor2@26.0' | 'motor2:off@26' | 'motor2:ok@30' (motor0 = all) -> ScheduledFailure."""
    from sim_vehicle.mavlink_endpoint import ScheduledFailure
    m = _FAIL_RE.match(text.strip().lower())
    if not m:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected motorN[:off|:ok]@SECONDS with N in 1..4 (0 = all), e.g. motor2@26.0")
    t = float(m.group(3))
    if not math.isfinite(t):  # '1e999' matches the pattern and is inf
        raise argparse.ArgumentTypeError(f"{text!r}: the time must be a finite number of seconds ≥ 0")
    return ScheduledFailure(t, int(m.group(1)), ok=(m.group(2) == "ok"))


def parse_vector(n: int, what: str):
    def parse(text: str) -> tuple[float, ...]:
        parts = text.split(",")
        try:
            vals = tuple(float(p) for p in parts)
        except ValueError:
            vals = ()
        if len(vals) != n or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {what} ({n} comma-separated numbers)")
        return vals
    return parse


def _address(text: str):
    from sim_vehicle.mavlink_endpoint import parse_address
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _origin(text: str) -> tuple[float, float, float]:
    """'LAT,LON,ALT' (deg, deg, m): latitude in [-90, 90], longitude in [-180, 180]."""
    lat, lon, alt = parse_vector(3, "lat,lon,alt in deg,deg,m")(text)
    if not -90.0 <= lat <= 90.0:
        raise argparse.ArgumentTypeError(f"{text!r}: latitude {lat:g}° must be within ±90°")
    if not -180.0 <= lon <= 180.0:
        raise argparse.ArgumentTypeError(f"{text!r}: longitude {lon:g}° must be within ±180°")
    return lat, lon, alt


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be ≥ 0")
    return v


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        v = float(value)
    except ValueError:
        v = math.nan
    if not sep or not name or not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected NAME=NUMBER, e.g. SYS_FAILURE_EN=0")
    return name.strip().upper(), v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="sim-vehicle", formatter_class=argparse.RawDescriptionHelpFormatter, epilog=_EPILOG,
        usage=_USAGE, description=_DESCRIPTION)
    g = p.add_argument_group("vehicle")
    g.add_argument("--airframe", default="inverted", metavar="inverted|upright|PATH",
                   help="airframe TOML: a shipped name or a file path (default: inverted)")
    g.add_argument("--seed", type=_seed, default=0, help="seed of every noise source (default 0)")
    g.add_argument("--start", type=parse_vector(3, "x,y,z in m, NED"), metavar="X,Y,Z",
                   help="start position, m NED (default 0,0,0 on the ground; 0,0,-1.5 with --airborne)")
    g.add_argument("--yaw", type=_finite, default=0.0, metavar="DEG", help="start heading, degrees (default 0)")
    g.add_argument("--airborne", action="store_true",
                   help="start hovering in the air, armed, hover thrust spinning (needs z < 0)")
    g.add_argument("--fail", type=parse_failure, action="append", default=[], metavar="motorN[:off|:ok]@T",
                   help="schedule a motor failure (or restore with :ok) at vehicle time T s; repeatable")
    g.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="set a vehicle parameter at start, e.g. SYS_FAILURE_EN=0, COM_OVR_TIMEOUT=0.5; repeatable")
    g.add_argument("--origin", type=_origin, metavar="LAT,LON,ALT",
                   help="geodetic origin for GLOBAL_POSITION_INT, deg,deg,m; latitude within ±90, "
                        "longitude within ±180 (default 47.397742,8.545594,488; "
                        "a negative latitude needs '=': --origin=-33.9,151.2,0)")
    t = p.add_argument_group("time")
    t.add_argument("--lockstep", action="store_true",
                   help="advance one IMU sample per SET_ACTUATOR_CONTROL_TARGET answering it "
                        "(time_usec echo); as fast as the companion answers; default: real time")
    t.add_argument("--duration", type=_positive, metavar="S", help="stop after S s of vehicle time (exit 0)")
    n = p.add_argument_group("network")
    n.add_argument("--gcs", type=_address, default=("127.0.0.1", 14550), metavar="HOST:PORT",
                   help="ground-station endpoint (default 127.0.0.1:14550)")
    n.add_argument("--companion", type=_address, default=("127.0.0.1", 14540), metavar="HOST:PORT",
                   help="companion endpoint (default 127.0.0.1:14540)")
    n.add_argument("--out", type=_address, action="append", default=[], metavar="HOST:PORT",
                   help="one more endpoint that gets everything the GCS gets; repeatable")
    n.add_argument("--bind", type=_address, default=("0.0.0.0", 0), metavar="HOST:PORT",
                   help="the vehicle's own UDP address (default 0.0.0.0:0, an ephemeral port; "
                        "clients listen with udpin and answer to whatever port we send from)")
    o = p.add_argument_group("output")
    o.add_argument("--log", metavar="FILE", help="write the ground-truth CSV (and FILE's .events.csv)")
    o.add_argument("--log-rate", type=_positive, default=250.0, metavar="HZ",
                   help="truth log rate (default 250 Hz)")
    o.add_argument("--quiet", action="store_true", help="print nothing but errors")
    return p


def _replay(argv: list[str]) -> int:
    try:
        from sim_vehicle import replay
    except ModuleNotFoundError as exc:
        if exc.name in ("sim_vehicle.replay",):
            print("sim-vehicle replay: not available in this installation (sim_vehicle/replay.py is missing)",
                  file=sys.stderr)
            return 2
        raise
    return int(replay.main(argv) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "replay":
        return _replay(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    say = None if args.quiet else (lambda text: print(f"sim-vehicle: {text}", flush=True))

    start = args.start if args.start is not None else ((0.0, 0.0, -1.5) if args.airborne else (0.0, 0.0, 0.0))
    if args.airborne and start[2] >= 0:
        parser.error(f"argument --start: z = {start[2]:g} m must be < 0 (above the ground, NED) with --airborne")
    if not args.airborne and start[2] != 0:
        parser.error(f"argument --start: z = {start[2]:g} m must be 0 (on the ground) without --airborne")

    # heavy imports only after the arguments are known to be good (fast --help and errors)
    from t3link.airframe import AirframeError, format_airframe_warnings, load_airframe
    from sim_vehicle.mavlink_endpoint import VehicleEndpoint
    from sim_vehicle.messages import Origin
    from sim_vehicle.params import ParamError
    from sim_vehicle.truth_log import TruthLog
    from sim_vehicle.vehicle import Vehicle

    try:
        with format_airframe_warnings("sim-vehicle", stream=sys.stdout, show=say is not None):
            af = load_airframe(args.airframe)
    except AirframeError as exc:
        print(f"sim-vehicle: error: {exc}", file=sys.stderr)
        return 2

    vehicle = Vehicle(af, seed=args.seed, position=start, yaw=math.radians(args.yaw), airborne=args.airborne)
    outputs = [args.gcs, args.companion, *args.out]
    origin = Origin(*args.origin) if args.origin else Origin()
    try:
        log = TruthLog(args.log, rate=args.log_rate) if args.log else None
    except OSError as exc:
        print(f"sim-vehicle: error: argument --log: cannot write {args.log}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    try:
        ep = VehicleEndpoint(vehicle, outputs, bind=args.bind, lockstep=args.lockstep, origin=origin,
                             failures=args.fail, truth_log=log, say=say)
    except OSError as exc:
        if log is not None:
            log.close()
        print(f"sim-vehicle: error: argument --bind: {exc}", file=sys.stderr)
        return 2
    try:
        for name, value in args.param:
            try:
                ep.set_param(name, value)
            except ParamError as exc:
                print(f"sim-vehicle: error: argument --param: {exc}", file=sys.stderr)
                return 2

        def _on_signal(signum, frame):
            ep.stop()
        signal.signal(signal.SIGINT, _on_signal)
        signal.signal(signal.SIGTERM, _on_signal)

        if say is not None:
            outs = ", ".join(f"{h}:{p}" for h, p in outputs)
            say(f"{af.name} seed {args.seed}, {'lockstep' if args.lockstep else 'real time'}, "
                f"UDP {ep.address[0]}:{ep.address[1]} -> {outs}"
                + (f", truth log {args.log}" if args.log else ""))
        ep.run(args.duration)
    finally:
        ep.close()
    if say is not None:
        say(f"stopped at t = {vehicle.t:.3f} s after {ep.samples_sent} samples "
            f"({ep.bad_datagrams} malformed datagrams, {ep.unknown_messages} unknown messages)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
