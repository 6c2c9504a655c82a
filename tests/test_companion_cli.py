"""The ``t3link`` command as a real process: errors, and a real flight against ``sim-vehicle``.

:func:`sitl_pair` is the importable helper that starts the pair (``from
test_companion_cli import sitl_pair``; pytest puts ``tests/`` on sys.path):
``t3link`` first (it binds its port and waits for the vehicle), then
``sim-vehicle``, each as a real subprocess on free UDP ports, with a
pymavlink ground station listening on the vehicle's GCS port. Both processes
are always stopped when the block exits.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from t3link import protocol as P
from pymavlink import mavutil

from t3link.link import read_flight_log
from test_link import FakeVehicle, free_udp_port

mavlink = mavutil.mavlink
BIN = Path(sys.executable).parent


def _exe(name: str) -> str:
    path = BIN / name
    return str(path) if path.exists() else name


class GroundStation:
    """A pymavlink ``udpin`` listener on the vehicle's GCS port, in a thread."""

    def __init__(self, port: int):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        self.messages: list = []
        self.vehicle_time_ms = 0  # latest time_boot_ms heard from the vehicle
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None or m.get_type() == "BAD_DATA":
                continue
            self.messages.append(m)
            if (m.get_srcSystem(), m.get_srcComponent()) == (1, 1) and hasattr(m, "time_boot_ms"):
                self.vehicle_time_ms = max(self.vehicle_time_ms, m.time_boot_ms)

    def of(self, kind: str, source=None) -> list:
        return [m for m in list(self.messages) if m.get_type() == kind and
                (source is None or (m.get_srcSystem(), m.get_srcComponent()) == source)]

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.conn.close()


@dataclass
class Pair:
    """The running pair: processes, ports, log paths, the ground station."""
    vehicle: subprocess.Popen
    companion: subprocess.Popen
    gcs: GroundStation
    companion_port: int
    gcs_port: int
    truth: Path
    companion_log: Path
    dir: Path
    outputs: dict = field(default_factory=dict)

    def wait_vehicle_time(self, t: float, timeout: float) -> bool:
        """Block until the GCS hears vehicle time ≥ ``t`` s (False on timeout or a dead process)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.gcs.vehicle_time_ms >= t * 1000:
                return True
            if self.companion.poll() is not None or self.vehicle.poll() is not None:
                return False
            time.sleep(0.05)
        return False

    def companion_stderr(self) -> str:
        return (self.dir / "t3link.err").read_text(errors="replace")

    def vehicle_stderr(self) -> str:
        return (self.dir / "sim.err").read_text(errors="replace")


def _stop(proc: subprocess.Popen, sig=signal.SIGTERM, wait: float = 10.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


@contextlib.contextmanager
def sitl_pair(workdir: Path, *, airframe: str = "inverted", lockstep: bool = True, seed: int = 0,
              sim_args=(), t3link_args=(), sim_duration: float = 120.0):
    """Start ``t3link`` and ``sim-vehicle`` on free ports; yield a :class:`Pair`; stop both.

    ``t3link_args`` go after ``--connect/--airframe/--log`` (e.g. ``["--hold", "0,0,-1.5",
    "--duration", "5"]``), ``sim_args`` after the ports (e.g. ``["--fail", "motor2@26"]``).
    The vehicle writes ``truth.csv`` (sim_vehicle.truth_log), the companion
    ``companion.jsonl`` (t3link.link.flightlog) in ``workdir``.
    """
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    cport, gport = free_udp_port(), free_udp_port()
    truth, clog = workdir / "truth.csv", workdir / "companion.jsonl"
    gcs = GroundStation(gport)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    lock = ["--lockstep"] if lockstep else []
    comp_cmd = [_exe("t3link"), "--connect", f"udpin:127.0.0.1:{cport}", "--airframe", airframe,
                "--log", str(clog), "--timeout", "30", *lock, *t3link_args]
    sim_cmd = [_exe("sim-vehicle"), "--airframe", airframe, "--gcs", f"127.0.0.1:{gport}",
               "--companion", f"127.0.0.1:{cport}", "--seed", str(seed), "--log", str(truth),
               "--duration", str(sim_duration), *lock, *sim_args]
    procs = []
    try:
        with open(workdir / "t3link.err", "wb") as cerr, open(workdir / "sim.err", "wb") as serr:
            comp = subprocess.Popen(comp_cmd, stdout=subprocess.DEVNULL, stderr=cerr, env=env)
            procs.append(comp)
            time.sleep(0.3)  # let it bind its port before the vehicle's first sample
            veh = subprocess.Popen(sim_cmd, stdout=subprocess.DEVNULL, stderr=serr, env=env)
            procs.append(veh)
            yield Pair(veh, comp, gcs, cport, gport, truth, clog, workdir)
    finally:
        for p in procs:  # the companion first: it must not see the vehicle die mid-flight
            _stop(p)
        gcs.close()


def _run_t3link(*args, timeout=30.0) -> subprocess.CompletedProcess:
    return subprocess.run([_exe("t3link"), *args], capture_output=True, text=True, timeout=timeout)


# ----------------------------------------------------------------- errors
def test_bad_url_is_a_clear_error():
    r = _run_t3link("--connect", "udpin:nowhere")
    assert r.returncode == 2 and "bad connection URL" in r.stderr and "Traceback" not in r.stderr


def test_bad_hold_point_and_airframe_are_clear_errors():
    r = _run_t3link("--hold", "0,0,2")
    assert r.returncode == 2 and "not above the ground" in r.stderr
    r = _run_t3link("--hold", "0,0")
    assert r.returncode == 2 and "x,y,z" in r.stderr
    r = _run_t3link("--airframe", "no-such-frame")
    assert r.returncode == 2 and "airframe file not found" in r.stderr


def test_no_vehicle_within_the_timeout():
    port = free_udp_port()
    r = _run_t3link("--connect", f"udpin:127.0.0.1:{port}", "--timeout", "0.5")
    assert r.returncode == 3 and "no vehicle heartbeat" in r.stderr and "Traceback" not in r.stderr


def test_missing_controller_is_a_clear_error():
    r = _run_t3link("--controller", "t3link.no_such_module:Nope", "--timeout", "0.2")
    assert r.returncode == 5 and "not available" in r.stderr


def test_arm_denied_is_a_clear_error():
    port = free_udp_port()
    v = FakeVehicle(port, results={mavlink.MAV_CMD_COMPONENT_ARM_DISARM: mavlink.MAV_RESULT_DENIED},
                    lockstep=True).start()
    try:
        r = _run_t3link("--connect", f"udpin:127.0.0.1:{port}", "--lockstep", "--timeout", "5")
    finally:
        v.close()
    assert r.returncode == 4 and "ARM denied" in r.stderr, r.stderr
    # it never flew: only the motors-off answer went out
    assert v.overrides and all(max(o.controls[:4]) == 0.0 for o in v.overrides)


# ------------------------------------------------------------ end to end
def _truth(path: Path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True)


def test_takeoff_hold_and_land_on_sigterm_against_the_real_vehicle(tmp_path):
    """sim-vehicle --lockstep and t3link --lockstep, both real processes: take off to
    -1.5 m, hold, SIGTERM -> land, disarm, exit 0; the truth holds within 0.1 m."""
    args = ["--hold", "0,0,-1.5", "--climb-speed", "0.75", "--land-speed", "0.5"]
    with sitl_pair(tmp_path, t3link_args=args) as pair:
        ok = pair.wait_vehicle_time(5.5, timeout=60)
        assert ok, pair.companion_stderr()[-2000:] + pair.vehicle_stderr()[-2000:]
        pair.companion.send_signal(signal.SIGTERM)
        rc = pair.companion.wait(60)
        err = pair.companion_stderr()
        assert rc == 0, err[-3000:]
        gcs = pair.gcs
        time.sleep(0.3)
        # what a ground station sees of the companion (the vehicle routes it)
        hb = gcs.of("HEARTBEAT", (1, 191))
        texts = [m.text for m in gcs.of("STATUSTEXT", (1, 191))]
        modes = gcs.of("NAMED_VALUE_INT", (1, 191))
    truth = _truth(pair.truth)
    hold = (truth["t"] >= 3.0) & (truth["t"] <= 5.5)
    err_hold = np.sqrt(truth["x"][hold] ** 2 + truth["y"][hold] ** 2 + (truth["z"][hold] + 1.5) ** 2)
    assert hold.sum() > 100 and err_hold.max() < 0.1, err_hold.max()
    assert not truth["crashed"].any()
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0  # down and disarmed
    kinds = [row.split(",")[1] for row in pair.truth.with_name("truth.events.csv").read_text().splitlines()[1:]]
    assert kinds.index("arm") < kinds.index("takeoff") < kinds.index("landed") < kinds.index("disarm")
    samples, events = read_flight_log(pair.companion_log)
    said = [e["text"] for e in events]
    assert "T3 hold" in said and "T3 land" in said and "T3 landed, disarmed" in said
    assert samples["phase"][-1] == "landed"
    # every answered sample is one IMU sample: strictly increasing vehicle times, 2 ms apart
    dt = np.diff(samples["t"])
    assert np.all(dt > 0) and np.median(dt) == pytest.approx(0.002, abs=1e-6)
    assert hb and hb[0].type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert any("T3 takeoff" in t for t in texts) and any("T3 landed" in t for t in texts)
    assert any(m.name == P.STATUS_MODE and m.value == 0 for m in modes)
