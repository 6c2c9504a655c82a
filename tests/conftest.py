"""Shared fixtures: free UDP ports, a real `sim-vehicle` subprocess, pymavlink udpin clients.

- ``free_udp_port()`` (plain function) and the ``udp_port`` fixture (the same
  function): a port that was free a moment ago. Bind it right away.
- ``mav_client(port, source_system=255, source_component=190)``: a pymavlink
  ``udpin:127.0.0.1:PORT`` connection (a GCS or a companion), closed at teardown.
- ``sim_vehicle(*args, gcs=PORT, companion=PORT, quiet=True)``: starts
  ``python -m sim_vehicle`` with the given extra arguments as a real process;
  killed (SIGTERM, then SIGKILL) at teardown. Returns a :class:`SimVehicleProcess`.
- ``wait_msg(conn, type, cond=None, timeout=5)``: the first message of that
  type (a name or a list of names) for which ``cond(msg)`` holds, else None.

Start the clients first, then the vehicle pointed at their ports.
"""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

import t3link.protocol  # noqa: F401  (MAVLINK20=1 before pymavlink loads)
from pymavlink import mavutil

__all__ = ["free_udp_port", "wait_msg", "SimVehicleProcess"]

REPO = Path(__file__).resolve().parents[1]


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that the kernel just handed out (free at that moment)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_msg(conn, mtype, cond=None, timeout: float = 5.0):
    """First message of ``mtype`` (name or list of names) satisfying ``cond``, or None after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return None
        m = conn.recv_match(type=mtype, blocking=True, timeout=min(left, 0.5))
        if m is not None and (cond is None or cond(m)):
            return m


class SimVehicleProcess:
    """A running ``python -m sim_vehicle``; ``gcs`` and ``companion`` are the ports it sends to."""

    def __init__(self, proc: subprocess.Popen, args: list[str], gcs: int, companion: int, log_dir: Path):
        self.proc = proc
        self.args = args
        self.gcs = gcs
        self.companion = companion
        self.log_dir = log_dir

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self) -> str:
        """What the process printed so far (stdout and stderr), for assertions and diagnostics."""
        parts = []
        for name in ("stdout.txt", "stderr.txt"):
            p = self.log_dir / name
            if p.exists():
                parts.append(p.read_text(errors="replace"))
        return "".join(parts)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> int:
        """Send ``sig``, wait for the exit (SIGKILL after ``timeout`` s), return the exit code."""
        if self.alive:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode


@pytest.fixture
def udp_port():
    return free_udp_port


@pytest.fixture
def mav_client():
    conns = []

    def make(port: int, source_system: int = 255, source_component: int = 190):
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                       source_component=source_component, dialect="common")
        # 500 Hz streams fill the default 208 KiB buffer in ~0.2 s of not reading; a bigger one
        # (rmem_max permitting) keeps a slow test from dropping the ACK it waits for
        c.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        conns.append(c)
        return c
    yield make
    for c in conns:
        try:
            c.close()
        except OSError:
            pass


@pytest.fixture
def sim_vehicle(tmp_path_factory):
    procs: list[SimVehicleProcess] = []

    def start(*args: str, gcs: int | None = None, companion: int | None = None,
              quiet: bool = True) -> SimVehicleProcess:
        gcs = gcs or free_udp_port()
        companion = companion or free_udp_port()
        log_dir = tmp_path_factory.mktemp("sim_vehicle")
        argv = [sys.executable, "-m", "sim_vehicle", "--gcs", f"127.0.0.1:{gcs}",
                "--companion", f"127.0.0.1:{companion}", *(["--quiet"] if quiet else []), *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(log_dir / "stdout.txt", "wb") as out, open(log_dir / "stderr.txt", "wb") as err:
            proc = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                                    cwd=REPO, env=env)
        p = SimVehicleProcess(proc, argv, gcs, companion, log_dir)
        procs.append(p)
        return p
    yield start
    for p in procs:
        p.stop(signal.SIGTERM, timeout=5)


def open_loop_truth(path: Path, seconds: float, fail_at: float, seed: int = 0, cut_command: bool = False):
    """Fly the Table II vehicle open loop at hover thrust from (0, 0, −1.5) m, stop motor 2 at
    ``fail_at`` s and write the ground truth to ``path`` (truth.csv + events). Synthetic data
    for the metrics, report and rerun tests: the open-loop vehicle tips over after the failure.
    ``cut_command`` also zeroes motor 2's command 20 ms later, as a detector would."""
    import numpy as np

    from sim_vehicle.truth_log import TruthLog
    from sim_vehicle.vehicle import Vehicle
    from t3link.airframe import load_airframe

    af = load_airframe("inverted")
    v = Vehicle(af, seed=seed, position=(0, 0, -1.5), airborne=True)
    log = TruthLog(path, rate=250)
    hover = np.full(4, af.hover_thrust / af.F_max)
    for k in range(int(seconds * af.imu.rate_hz)):
        if k == int(fail_at * af.imu.rate_hz):
            v.inject_failure(2)
        cmd = hover.copy()
        if cut_command and v.t > fail_at + 0.02:
            cmd[1] = 0.0
        v.set_command(cmd, [0.0, 0.0])
        v.step_sample()
        log.update(v)
    log.close()
    return path


def monitor_against_vehicle(monitor_args, timeout: float = 60.0):
    """Run ``t3-mission monitor --connect udpin:127.0.0.1:PORT *monitor_args`` against a real
    ``sim-vehicle`` whose ground-station stream goes to PORT; stop both on every path.
    Returns (exit code, stdout, stderr) of the monitor."""
    port = free_udp_port()
    mon = subprocess.Popen([sys.executable, "-m", "mission", "monitor", "--connect",
                            f"udpin:127.0.0.1:{port}", *monitor_args],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           start_new_session=True)
    veh = subprocess.Popen([sys.executable, "-m", "sim_vehicle", "--gcs", f"127.0.0.1:{port}",
                            "--companion", f"127.0.0.1:{free_udp_port()}", "--quiet"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        out, err = mon.communicate(timeout=timeout)
    finally:
        for p in (veh, mon):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
                p.wait(timeout=10)
    return mon.returncode, out, err
