"""Interop: MAVProxy (a real ground station) connects to a real sim-vehicle process.

MAVProxy runs headless as NOTES.md describes: it waits for the heartbeat,
prints the status, writes a tlog and exits by itself. The tlog is read back
with pymavlink: it must hold the vehicle's HEARTBEAT and ATTITUDE, and the
vehicle must have answered MAVProxy's own commands.
"""
from __future__ import annotations

import shutil
import subprocess
from collections import Counter

import t3link.protocol  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink import mavutil

from conftest import free_udp_port


def test_mavproxy_sees_heartbeat_and_attitude(sim_vehicle, tmp_path):
    exe = shutil.which("mavproxy.py")
    assert exe, "mavproxy.py not found: install the test extras (pip install -e '.[test]')"
    gcs_port = free_udp_port()
    veh = sim_vehicle(gcs=gcs_port, companion=free_udp_port())
    tlog = tmp_path / "gcs.tlog"
    proc = subprocess.run(
        [exe, f"--master=udpin:127.0.0.1:{gcs_port}", "--daemon", "--non-interactive",
         f"--state-basedir={tmp_path}", f"--logfile={tlog}",
         "--cmd=set requireexit 1; set flushlogs 1; repeat add 2 status; repeat add 4 exit"],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, cwd=tmp_path,
        timeout=60, text=True)
    out = proc.stdout
    assert veh.alive, veh.output()
    assert "Detected vehicle 1:1" in out, out[-3000:]
    counts: Counter = Counter()
    log = mavutil.mavlink_connection(str(tlog), dialect="common")
    attitude = None
    while True:
        m = log.recv_match()
        if m is None:
            break
        counts[(m.get_type(), m.get_srcSystem(), m.get_srcComponent())] += 1
        if m.get_type() == "ATTITUDE" and m.get_srcSystem() == 1:
            attitude = m
    assert counts[("HEARTBEAT", 1, 1)] >= 2, counts
    assert counts[("ATTITUDE", 1, 1)] > 100, counts
    assert attitude is not None and abs(attitude.roll) < 0.05 and abs(attitude.pitch) < 0.05  # on the ground
    # MAVProxy sent its own commands (e.g. a request for AUTOPILOT_VERSION) and got answers
    assert counts[("COMMAND_ACK", 1, 1)] >= 1, counts
