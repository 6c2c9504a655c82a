"""``t3link``: fly a T³ vehicle over MAVLink — arm, take off, hold, land on Ctrl-C.

Example (with ``sim-vehicle --airframe inverted --lockstep`` running)::

    t3link --connect udpin:0.0.0.0:14540 --airframe inverted --hold 0,0,-1.5 --lockstep \\
           --log flight.jsonl --duration 20

Exit codes: 0 landed and disarmed; 1 link or command failure in flight;
2 bad arguments (URL, airframe, hold point); 3 no vehicle heard; 4 ARM denied;
5 the flight controller is not available; 130 aborted by a second Ctrl-C.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import math
import signal
import sys

from t3link.airframe import AirframeError, format_airframe_warnings, load_airframe
from t3link.argtypes import finite as _finite, positive as _positive

__all__ = ["main", "build_parser", "load_controller"]

EXIT_OK, EXIT_LINK, EXIT_USAGE, EXIT_NO_VEHICLE, EXIT_ARM, EXIT_NO_CONTROLLER = 0, 1, 2, 3, 4, 5
EXIT_ABORT = 130
DEFAULT_CONTROLLER = "t3link.controller:T3Controller"

log = logging.getLogger("t3link")


def _triple(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}") from None
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"expected 3 finite numbers x,y,z (m, NED), got {text!r}")
    return vals  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="t3link", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Companion flight stack of the T³-Multirotor: connects to the vehicle over "
                    "MAVLink, arms, takes off to the hold point, holds (surviving a motor failure "
                    "with the fail-safe controller), and on Ctrl-C / SIGTERM lands and disarms.",
        epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", metavar="URL",
                   help="pymavlink URL of the vehicle link (default udpin:0.0.0.0:14540: listen "
                        "where the vehicle sends its companion stream)")
    p.add_argument("--airframe", default="inverted",
                   help="airframe name (inverted, upright) or a TOML file (default inverted)")
    p.add_argument("--hold", type=_triple, default=(0.0, 0.0, -1.5), metavar="X,Y,Z",
                   help="hold point, m NED (up is negative z; default 0,0,-1.5)")
    p.add_argument("--trajectory", metavar="FILE",
                   help="follow this reference trajectory (t3link.trajectory JSON/TOML, vehicle time) "
                        "instead of take-off + hold; --hold and --yaw are then ignored")
    p.add_argument("--yaw", type=_finite, default=0.0, metavar="DEG", help="hold heading, degrees (default 0)")
    p.add_argument("--lockstep", action="store_true",
                   help="the vehicle runs in lockstep (steps when a sample is answered)")
    p.add_argument("--log", metavar="FILE", help="write the companion's JSONL log here")
    p.add_argument("--duration", type=_positive, metavar="S",
                   help="land after S > 0 seconds of vehicle time (default: fly until Ctrl-C)")
    p.add_argument("--timeout", type=_positive, default=10.0, metavar="S",
                   help="give up if no vehicle is heard within S > 0 seconds (default 10)")
    p.add_argument("--climb-speed", type=_positive, default=0.5, metavar="M/S",
                   help="mean take-off speed, m/s (default %(default)s)")
    p.add_argument("--land-speed", type=_positive, default=0.3, metavar="M/S",
                   help="mean landing speed, m/s (default %(default)s)")
    p.add_argument("--controller", default=DEFAULT_CONTROLLER, metavar="MODULE:CLASS",
                   help="controller class, constructed with the airframe (default %(default)s)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def load_controller(spec: str, airframe):
    """Import ``module:Class`` and construct it with ``airframe``; clear SystemExit if missing."""
    mod_name, _, cls_name = spec.partition(":")
    try:
        cls = getattr(importlib.import_module(mod_name), cls_name)
    except (ImportError, AttributeError) as exc:
        raise SystemExit(_fail(EXIT_NO_CONTROLLER,
                               f"the flight controller {spec} is not available ({exc}); "
                               "it is built in t3link/controller.py"))
    return cls(airframe)


def _fail(code: int, message: str) -> int:
    print(f"t3link: error: {message}", file=sys.stderr)
    return code


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", stream=sys.stderr)
    # imports here so that --help answers without loading pymavlink
    from t3link.companion import Companion, stream_rates
    from t3link.flight_plan import FlightPlan
    from t3link.link.connection import Connection
    from t3link.link.errors import ArmDenied, BadUrlError, LinkError, NoVehicleError

    try:
        with format_airframe_warnings("t3link"):  # one line, not Python's two per doubt
            airframe = load_airframe(args.airframe)
    except AirframeError as exc:
        return _fail(EXIT_USAGE, str(exc))
    try:
        trajectory = None
        if args.trajectory:
            from t3link.trajectory import load_trajectory
            trajectory = load_trajectory(args.trajectory)
        plan = FlightPlan(args.hold, math.radians(args.yaw), climb_speed=args.climb_speed,
                          land_speed=args.land_speed, trajectory=trajectory)
    except (ValueError, OSError) as exc:  # TrajectoryError is a ValueError
        return _fail(EXIT_USAGE, str(exc))
    try:
        controller = load_controller(args.controller, airframe)
    except SystemExit as exc:
        return int(exc.code)
    try:
        conn = Connection(args.connect)
    except BadUrlError as exc:
        return _fail(EXIT_USAGE, str(exc))

    companion = Companion(conn, controller, plan, lockstep=args.lockstep, log_path=args.log,
                          rates=stream_rates(airframe.imu.rate_hz, airframe.mocap.rate_hz))
    signals = {"count": 0}

    def on_signal(signum, _frame):
        signals["count"] += 1
        if signals["count"] == 1:
            log.warning("%s: landing (send it again to abort at once)", signal.Signals(signum).name)
            companion.request_land()
        else:
            raise KeyboardInterrupt

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        companion.setup(args.timeout)
        companion.run(args.duration, arm_timeout=args.timeout)
        s = companion.last_state
        log.info("landed and disarmed after %d cycles%s", companion.cycles,
                 f" at t = {s.t:.2f} s" if s else "")
        return EXIT_OK
    except NoVehicleError as exc:
        return _fail(EXIT_NO_VEHICLE, str(exc))
    except ArmDenied as exc:
        return _fail(EXIT_ARM, str(exc))
    except LinkError as exc:
        return _fail(EXIT_LINK, str(exc))
    except KeyboardInterrupt:
        _emergency_stop(companion)
        return _fail(EXIT_ABORT, "aborted: motors cut and vehicle disarmed (forced)")
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        companion.close()
        conn.close()


def _emergency_stop(companion) -> None:
    """Motors off and a forced disarm, best effort (a second Ctrl-C)."""
    from t3link.link.actuators import ZERO_COMMAND
    from t3link.link.errors import LinkError
    try:
        companion.actuators.send(ZERO_COMMAND, companion.telemetry.last_time_usec or 0)
        companion.conn.disarm(force=True, timeout=0.3, retries=1)
    except (LinkError, OSError):
        pass


if __name__ == "__main__":
    sys.exit(main())
