"""`t3-mission run` end to end: real sim-vehicle and t3link processes over real UDP, the
mission runner as the ground station. A shortened paper-flight-1 (take-off, hover, motor 2
dies at 8 s, 12 s in all) writes every file; killing the companion mid-run is a clear error
and leaves no process behind."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from t3link import protocol as P  # noqa: F401  (MAVLINK20 before pymavlink)
from pymavlink import mavutil

from mission.metrics import METRIC_FIELDS

T3M = [sys.executable, "-m", "mission"]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def png_is_not_blank(path) -> bool:
    import matplotlib.image as mpimg
    rgb = mpimg.imread(path)[..., :3].reshape(-1, 3)
    return rgb.std() > 0.02 and len(np.unique((rgb[::97] * 255).astype(int), axis=0)) > 20


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    rd = tmp_path_factory.mktemp("e2e") / "run"
    proc = subprocess.run(T3M + ["run", "paper-flight-1", "--duration", "12", "--fail-at", "8",
                                 "--run-dir", str(rd)],
                          capture_output=True, text=True, timeout=240)
    return rd, proc


def test_run_writes_every_file(run):
    rd, proc = run
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for name in ("truth.csv", "truth.events.csv", "companion.jsonl", "gcs.tlog", "telemetry.rrd",
                 "metrics.json", "report.md", "flight.png", "transition.png", "trajectory.json"):
        assert (rd / name).is_file() and (rd / name).stat().st_size > 0, name
    # the summary table at the end and a progress line on the way
    assert "SURVIVED" in proc.stdout and "detection latency" in proc.stdout
    assert re.search(r"t +\d+\.\d/12 s", proc.stdout)


def test_metrics_json_has_spec_fields(run):
    rd, _ = run
    m = json.loads((rd / "metrics.json").read_text())
    for k in METRIC_FIELDS:
        assert k in m, k
    assert m["failed_motors"] == [2]
    assert 8.0 <= m["failure_time"] < 8.5  # injected over MAVLink when the vehicle time reached 8 s
    assert m["injections"][0]["result"] == "MAV_RESULT_ACCEPTED"
    assert m["survived"] is True and m["false_alarms"] == 0
    assert m["detection_latency"] is not None and 0 <= m["detection_latency"] < 0.5
    assert m["identified_motors"] == [2]


def test_tlog_holds_failure_command_and_ack(run):
    rd, _ = run
    log = mavutil.mavlink_connection(str(rd / "gcs.tlog"))
    cmds, acks, types = [], [], set()
    while (msg := log.recv_match()) is not None:
        types.add(msg.get_type())
        if msg.get_type() == "COMMAND_LONG" and msg.command == 420:
            cmds.append(msg)
        elif msg.get_type() == "COMMAND_ACK" and msg.command == 420:
            acks.append(msg)
    assert len(cmds) >= 1 and (cmds[0].param1, cmds[0].param2, cmds[0].param3) == (101, 1, 2)
    assert acks and acks[0].result == mavutil.mavlink.MAV_RESULT_ACCEPTED
    assert {"HEARTBEAT", "ATTITUDE_QUATERNION", "ACTUATOR_OUTPUT_STATUS", "NAMED_VALUE_INT"} <= types
    # and pymavlink's own mavlogdump reads it
    dump = subprocess.run([sys.executable, str(Path(sys.executable).with_name("mavlogdump.py")),
                           "--types", "COMMAND_ACK", str(rd / "gcs.tlog")],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0 and "COMMAND_ACK" in dump.stdout


def test_rrd_and_pngs(run):
    rd, _ = run
    import rerun.chunk as rc
    store = rc.RrdReader(str(rd / "telemetry.rrd")).store()
    text = str(store.summary())
    for e in ("/world/vehicle/tp", "/world/vehicle/tp/thrust", "/world/vehicle/tp/fp",
              "/plots/position/x/track", "/plots/motors/m2", "/events"):
        assert e + " " in text, e
    for name in ("flight.png", "transition.png"):
        assert png_is_not_blank(rd / name), name
    assert "![Whole flight](flight.png)" in (rd / "report.md").read_text()


def test_killed_companion_is_a_clear_error_and_leaves_nothing(tmp_path):
    rd = tmp_path / "run"
    proc = subprocess.Popen(T3M + ["run", "paper-flight-1", "--duration", "30", "--run-dir", str(rd)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    vpid = cpid = None
    try:
        deadline = time.monotonic() + 120
        for line in proc.stdout:
            m = re.search(r"vehicle pid (\d+), companion pid (\d+)", line)
            if m:
                vpid, cpid = int(m[1]), int(m[2])
            m = re.search(r"t +(\d+\.\d)/30 s", line)
            if m and float(m[1]) > 2.0:
                break
            assert time.monotonic() < deadline, "the run did not get going"
        assert cpid and _alive(cpid) and _alive(vpid)
        os.kill(cpid, signal.SIGKILL)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 3
    assert "t3link (companion) exited with code -9" in err
    assert "run folder" in err and (rd / "error.txt").is_file()
    time.sleep(0.5)
    assert not _alive(vpid), "sim-vehicle left running"
    assert not _alive(cpid)


def test_campaign_in_process(tmp_path):
    """Two seeded cases in process: reproducible failure times, a table, files per case."""
    import io

    from mission.campaign import draw_cases, run_campaign
    assert draw_cases([2, 4], 2, (3.0, 5.0), 9) == draw_cases([2, 4], 2, (3.0, 5.0), 9)
    buf = io.StringIO()
    res = run_campaign([2, 4], 1, (2.0, 3.0), after=3.0, seed=9, out=tmp_path, airborne=True,
                       stream=buf)
    assert [r["motor"] for r in res] == [2, 4]
    for r in res:
        assert 2.0 <= r["t_f"] <= 3.0
        assert r["metrics"]["failed_motors"] == [r["motor"]], r["metrics"]
        assert r["metrics"]["detection_latency"] is not None
    (cdir,) = tmp_path.glob("campaign-*")
    data = json.loads((cdir / "campaign.json").read_text())
    assert data["aggregate"]["cases"] == 2
    assert "| run |" in (cdir / "campaign.md").read_text()
    assert "survival" in buf.getvalue()


def test_campaign_progress_is_per_case_and_latency_in_ms(tmp_path):
    """Each progress line gives that case's own seconds (not the running total), and the
    aggregate table gives the detection latency in ms like the case table."""
    import io

    from mission.campaign import run_campaign
    buf = io.StringIO()
    t0 = time.monotonic()
    run_campaign([1, 3, 4], 1, (2.0, 2.5), after=2.0, seed=3, out=tmp_path, airborne=True, stream=buf)
    total = time.monotonic() - t0
    secs = [float(m) for m in re.findall(r"\((\d+\.\d) s\)\s*$", buf.getvalue(), re.M)]
    assert len(secs) == 3, buf.getvalue()
    # per-case times add up to at most the whole; running totals (a, a+b, a+b+c) add up to more
    assert sum(secs) <= total + 0.3, (secs, total)
    (cdir,) = tmp_path.glob("campaign-*")
    md = (cdir / "campaign.md").read_text()
    row = next(ln for ln in md.splitlines() if ln.startswith("| detection latency [ms]"))
    assert "| 30 |" in row  # the goal, 0.030 s, in ms
    med = float(row.split("|")[2])
    assert 1.0 <= med <= 100.0, row  # ms, not 0.01 s
