"""``t3-mission run SCENARIO``: fly one scenario with real processes over MAVLink.

What happens, in order:

1. a run folder ``runs/<scenario>-<YYYYmmdd-HHMMSS>/`` and the scenario's
   trajectory file (``trajectory.json``) for the companion;
2. this process opens its ground-station link first (``udpin`` on a free UDP
   port), then starts ``t3link`` (the companion, listening on another free
   port) and ``sim-vehicle`` (sending to both), each in its own process group,
   with their stdout/stderr in ``sim-vehicle.log`` / ``t3link.log``;
3. it waits for the vehicle's heartbeat and for the companion to arm it;
4. at each scheduled failure time (vehicle time, read from telemetry) it sends
   MAV_CMD_INJECT_FAILURE in a COMMAND_LONG as any ground station would, and
   checks the COMMAND_ACK (ACCEPTED, else the run stops with the result);
5. it records every message in and out to ``gcs.tlog``, streams to rerun
   (``telemetry.rrd`` always, live with ``--rerun``), prints a progress line;
6. when the vehicle reaches the scenario's duration it exits; the companion is
   stopped; then ``metrics.json``, ``report.md`` and the PNGs are written and a
   summary table is printed.

Stops cleanly on every path: the end of the run, Ctrl-C / SIGTERM, a process
that dies (:class:`ProcessDied` names it, its exit code and its last stderr
lines), a timeout. Each child runs in its own session; the whole group is sent
SIGTERM, then SIGKILL, so no orphan is left.

In lockstep the failure lands a little after its scheduled time (the vehicle
runs on while the command travels); the report gives both times, and the
metrics use the vehicle's own event time from the ground truth.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time

from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from t3link import protocol as P

from mission.metrics import compute_metrics, load_events, load_truth
from mission.monitor import GroundStation, mavlink, status_text
from mission.reference import write_trajectory_file
from mission.report import format_summary, write_report
from mission.scenario import Scenario
from mission.progress import ProgressLine
from mission.telemetry_rerun import RerunTelemetry, RerunUnavailable
from sim_vehicle.truth_log import events_path
from t3link.airframe import load_airframe

__all__ = ["run_scenario", "RunResult", "RunError", "RunSetupError", "ProcessDied", "Child", "free_udp_port",
           "RUN_FILES"]

RUN_FILES = ("truth.csv", "truth.events.csv", "companion.jsonl", "gcs.tlog", "telemetry.rrd",
             "metrics.json", "report.md", "flight.png", "trajectory.json", "sim-vehicle.log",
             "t3link.log")
MAV_CMD_INJECT_FAILURE = 420


class RunError(RuntimeError):
    """The run could not complete; the message says why."""


class RunSetupError(RunError):
    """Nothing was started: the run folder or a sink cannot be made (a bad argument)."""


class ProcessDied(RunError):
    def __init__(self, name: str, code: int | None, tail: str):
        self.name, self.code, self.tail = name, code, tail
        super().__init__(f"{name} exited with code {code} before the end of the run"
                         + (f"; its last output:\n{tail}" if tail else " (no output)"))


def free_udp_port() -> int:
    """A UDP port free right now on 127.0.0.1 (the kernel picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Child:
    """One child process in its own process group, output to ``log``."""
    name: str
    argv: list[str]
    log: Path
    proc: subprocess.Popen | None = None
    _fh: IO | None = None

    def start(self, env=None) -> None:
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=self._fh,
                                     stderr=subprocess.STDOUT, start_new_session=True, env=env)

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def tail(self, n: int = 12) -> str:
        try:
            lines = self.log.read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join("    " + ln for ln in lines[-n:])

    def signal_group(self, sig: int) -> None:
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def stop(self, grace: float = 5.0, first: int = signal.SIGTERM) -> int | None:
        """``first`` to the whole group, wait ``grace`` s, then SIGKILL the group."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.signal_group(first)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                pass
        # the group may hold children of the child: kill whatever is left of it
        self.signal_group(signal.SIGKILL)
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        if self._fh is not None and not self._fh.closed:
            self._fh.close()
        return self.proc.returncode


@dataclass
class RunResult:
    run_dir: Path
    metrics: dict | None
    injections: list[dict] = field(default_factory=list)
    wall_time: float = 0.0
    vehicle_time: float = 0.0
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _exe(name: str) -> list[str]:
    """The console script next to this Python, or ``python -m`` as a fallback."""
    p = Path(sys.executable).with_name(name)
    if p.exists():
        return [str(p)]
    found = shutil.which(name)
    if found:
        return [found]
    module = {"sim-vehicle": "sim_vehicle", "t3link": "t3link"}[name]
    return [sys.executable, "-m", module]


class _Stop(Exception):
    """SIGTERM arrived: stop like Ctrl-C."""


def run_scenario(sc: Scenario, runs_dir: str | Path = "runs", rerun: str | None = None,
                 out=sys.stdout, startup_timeout: float = 60.0, stall_timeout: float = 30.0,
                 progress: bool = True, run_dir: str | Path | None = None,
                 extra_companion_args: list[str] | None = None) -> RunResult:
    """Fly ``sc`` end to end with real processes (see the module docstring).

    Raises :class:`RunError` (or :class:`ProcessDied`) after cleaning up when
    the run fails, ``KeyboardInterrupt`` after cleaning up on Ctrl-C.
    """
    t_wall0 = time.monotonic()
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    rd = Path(run_dir) if run_dir else Path(runs_dir) / f"{sc.name}-{stamp}"
    k = 1
    while run_dir is None and rd.exists():
        k += 1
        rd = Path(runs_dir) / f"{sc.name}-{stamp}-{k}"
    try:
        rd.mkdir(parents=True, exist_ok=True)
        probe = rd / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise RunSetupError(f"cannot create the run folder {rd}: {exc.strerror or exc}") from None
    af = load_airframe(sc.airframe)
    lockstep = sc.mode == "lockstep"
    traj_file = write_trajectory_file(sc, rd / "trajectory.json")
    (rd / "scenario.json").write_text(json.dumps(
        {k2: v for k2, v in sc.raw.items()} | {"duration": sc.duration,
                                               "failures": [f.__dict__ for f in sc.failures]},
        indent=2, default=str) + "\n")

    line = ProgressLine(out)  # in place on a terminal, one line per update in a log

    def say(msg: str) -> None:
        line.end()
        print(msg, file=out, flush=True)

    gcs_port = free_udp_port()
    try:
        rt = RerunTelemetry(af, mode=rerun, files=[rd / "telemetry.rrd"], name=f"{sc.name} {stamp}")
    except RerunUnavailable as exc:
        raise RunSetupError(str(exc)) from None
    if rt.viewer_url:
        say(f"rerun web viewer: {rt.viewer_url}")
    gcs = GroundStation(f"udpin:127.0.0.1:{gcs_port}", tlog=rd / "gcs.tlog",
                        on_frame=lambda f: rt.log(_with_ref(f, sc)),
                        on_text=lambda t, s: rt.event(t, s, "WARN" if ("fail" in s.lower()
                                                                       or "crash" in s.lower()) else "INFO"))
    comp_port = free_udp_port()
    comp_argv = _exe("t3link") + [
        "--connect", f"udpin:127.0.0.1:{comp_port}", "--airframe", sc.airframe,
        "--trajectory", str(traj_file), "--log", str(rd / "companion.jsonl"),
        "--duration", f"{sc.duration + 5.0:g}", "--timeout", f"{startup_timeout:g}"]
    if lockstep:
        comp_argv.append("--lockstep")
    comp_argv += extra_companion_args or []
    veh_argv = _exe("sim-vehicle") + [
        "--airframe", sc.airframe, "--seed", str(sc.seed),
        "--start", ",".join(f"{v:g}" for v in sc.position), "--yaw", f"{sc.yaw * 57.29577951308232:g}",
        "--gcs", f"127.0.0.1:{gcs_port}", "--companion", f"127.0.0.1:{comp_port}",
        "--duration", f"{sc.duration:g}", "--log", str(rd / "truth.csv")]
    if sc.airborne:
        veh_argv.append("--airborne")
    if lockstep:
        veh_argv.append("--lockstep")
    companion = Child("t3link (companion)", comp_argv, rd / "t3link.log")
    vehicle = Child("sim-vehicle (vehicle)", veh_argv, rd / "sim-vehicle.log")
    (rd / "commands.txt").write_text(" ".join(comp_argv) + "\n" + " ".join(veh_argv) + "\n")

    old_term = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):
        raise _Stop()

    in_main = _is_main_thread()
    if in_main:
        signal.signal(signal.SIGTERM, on_term)
    injections: list[dict] = []
    pending = list(sc.failures)
    awaiting: dict | None = None
    error: str | None = None
    vehicle_done = False
    try:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        companion.start(env)
        vehicle.start(env)
        say(f"run {sc.name}: {sc.mode}, {sc.duration:g} s, airframe {sc.airframe}, seed {sc.seed}"
            f" -> {rd}")
        say(f"  vehicle pid {vehicle.pid}, companion pid {companion.pid}, GCS udpin:127.0.0.1:{gcs_port}")

        def check_children() -> None:
            for c in (companion, vehicle):
                code = c.poll()
                if code is not None and not (c is vehicle and code == 0):
                    raise ProcessDied(c.name, code, c.tail())

        if not gcs.wait(lambda s: s.vehicle_seen, startup_timeout, check_children):
            check_children()
            raise RunError(f"no heartbeat from the vehicle within {startup_timeout:g} s "
                           f"(see {vehicle.log})")
        if not gcs.wait(lambda s: s.armed or s.t > 0.5, startup_timeout, check_children):
            check_children()
            raise RunError(f"the companion did not arm the vehicle within {startup_timeout:g} s "
                           f"(see {companion.log})")
        say(f"  link up after {time.monotonic() - t_wall0:.1f} s wall: vehicle armed "
            f"{'(companion heartbeat seen)' if gcs.state.companion_seen else ''}")
        last_progress = time.monotonic()
        last_t, last_t_wall = gcs.state.t, time.monotonic()
        while True:
            gcs.poll(0.02)
            gcs.heartbeat()
            st = gcs.state
            now = time.monotonic()
            # scheduled failures, by vehicle time from telemetry
            if awaiting is None and pending and st.t >= pending[0].time:
                f = pending.pop(0)
                msg = gcs.mav.command_long_encode(
                    P.VEHICLE_SYSID, P.VEHICLE_COMPID, MAV_CMD_INJECT_FAILURE, 0,
                    P.FAILURE_UNIT_MOTOR, P.FAILURE_TYPE_OFF if f.type == "OFF" else P.FAILURE_TYPE_OK,
                    f.motor, 0, 0, 0, 0)
                gcs.send(msg)
                awaiting = {"motor": f.motor, "type": f.type, "scheduled": f.time, "sent_at": st.t,
                            "wall": now, "tries": 1}
                rt.event(st.t, f"GCS: INJECT_FAILURE motor {f.motor} {f.type} sent", "WARN")
            if awaiting is not None:
                ack = gcs.take_ack(MAV_CMD_INJECT_FAILURE)
                if ack is not None:
                    awaiting["result"] = mavlink.enums["MAV_RESULT"][ack.result].name
                    awaiting["ack_at"] = st.t
                    injections.append(awaiting)
                    say(f"  t {awaiting['sent_at']:7.3f} s  INJECT_FAILURE motor {awaiting['motor']} "
                        f"{awaiting['type']} -> {awaiting['result']}")
                    if ack.result != mavlink.MAV_RESULT_ACCEPTED:
                        raise RunError(f"the vehicle refused MAV_CMD_INJECT_FAILURE for motor "
                                       f"{awaiting['motor']}: {awaiting['result']}")
                    awaiting = None
                elif now - awaiting["wall"] > 1.0:
                    if awaiting["tries"] >= 3:
                        raise RunError(f"no COMMAND_ACK for MAV_CMD_INJECT_FAILURE (motor "
                                       f"{awaiting['motor']}) after 3 tries")
                    awaiting["tries"] += 1
                    awaiting["wall"] = now
                    gcs.send(gcs.mav.command_long_encode(
                        P.VEHICLE_SYSID, P.VEHICLE_COMPID, MAV_CMD_INJECT_FAILURE,
                        awaiting["tries"] - 1, P.FAILURE_UNIT_MOTOR,
                        P.FAILURE_TYPE_OFF if awaiting["type"] == "OFF" else P.FAILURE_TYPE_OK,
                        awaiting["motor"], 0, 0, 0, 0))
            # the vehicle exits 0 at the end of the scenario
            code = vehicle.poll()
            if code is not None:
                if code == 0:
                    gcs.poll(0.2)  # the last datagrams
                    vehicle_done = True
                    break
                raise ProcessDied(vehicle.name, code, vehicle.tail())
            code = companion.poll()
            if code is not None:
                raise ProcessDied(companion.name, code, companion.tail())
            if st.t > last_t:
                last_t, last_t_wall = st.t, now
            elif now - last_t_wall > stall_timeout:
                raise RunError(f"vehicle time stuck at {st.t:.3f} s for {stall_timeout:g} s wall")
            if progress and now - last_progress >= 1.0:
                last_progress = now
                el = now - t_wall0
                line.update(f"  t {st.t:6.1f}/{sc.duration:g} s  ({st.t / max(el, 1e-6):4.1f}x real "
                            f"time)  pos ({st.position[0]:+.2f}, {st.position[1]:+.2f}, "
                            f"{st.position[2]:+.2f}) m  {status_text(st)}")
    except (KeyboardInterrupt, _Stop):
        error = "aborted (Ctrl-C / SIGTERM)"
        raise KeyboardInterrupt from None
    except RunError as exc:
        error = str(exc)
        raise
    finally:
        line.end()
        # SIGINT lets t3link land and disarm when the vehicle still runs; after the end it just exits
        companion.stop(grace=3.0 if vehicle_done else 2.0, first=signal.SIGINT)
        vehicle.stop(grace=3.0)
        gcs.close()
        rt.close()
        if in_main:
            signal.signal(signal.SIGTERM, old_term)
        if error is not None:
            (rd / "error.txt").write_text(error + "\n")
            print(f"run stopped: {error}\n  run folder: {rd}", file=sys.stderr, flush=True)
    st = gcs.state
    missed = [f for f in pending]
    notes = [f"GCS: INJECT_FAILURE motor {i['motor']} {i['type']} scheduled at {i['scheduled']:g} s, "
             f"sent at vehicle time {i['sent_at']:.3f} s, ACK {i['result']}" for i in injections]
    if missed:
        notes.append(f"not injected (the run ended first): {missed}")
    truth = load_truth(rd / "truth.csv")
    events = load_events(events_path(rd / "truth.csv"))
    metrics = compute_metrics(truth, sc.trajectory, events, st.switches)
    metrics["scenario"] = sc.name
    metrics["injections"] = injections
    metrics["wall_time"] = time.monotonic() - t_wall0
    metrics["messages"] = dict(sorted(st.counts.items()))
    (rd / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    files = sorted(p.name for p in rd.iterdir()) + ["metrics.json", "report.md"]
    write_report(rd, sc, truth, metrics, events, st.switches, files=sorted(set(files)), notes=notes)
    say("")
    say(format_summary(metrics, f"{sc.name}: {'SURVIVED' if metrics['survived'] else 'LOST'} "
                                f"({metrics['wall_time']:.1f} s wall, {truth['t'][-1]:.1f} s vehicle)"))
    say(f"  run folder: {rd}")
    return RunResult(rd, metrics, injections, metrics["wall_time"], float(truth["t"][-1]))


def _with_ref(frame, sc: Scenario):
    r = sc.trajectory.at(frame.t)
    frame.reference = [float(r.position[0]), float(r.position[1]), float(r.position[2]), float(r.yaw)]
    return frame


def _is_main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()
