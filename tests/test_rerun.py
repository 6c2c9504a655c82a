"""The rerun recording: written from a real truth log, opened with rerun's own reader
(rerun.chunk.RrdReader), holds the expected entity paths, the vehicle_time timeline and a
blueprint; a bad --rerun mode is refused."""
from __future__ import annotations

import numpy as np
import pytest
import rerun.chunk as rc

from mission.telemetry_rerun import ENTITY_PATHS, TIMELINE, RerunTelemetry, frames_from_truth, parse_rerun_mode
from t3link.airframe import load_airframe
from t3link.trajectory import Trajectory
from conftest import open_loop_truth
from conftest import monitor_against_vehicle


def rrd_entities(path) -> dict[str, set[str]]:
    """entity path -> timelines, read back with rerun's reader."""
    store = rc.RrdReader(str(path)).store()
    out: dict[str, set[str]] = {}
    for line in str(store.summary()).splitlines():
        ent, _, rest = line.partition(" rows=")
        tl = rest.split("timelines=[")[1].split("]")[0] if "timelines=[" in rest else ""
        out.setdefault(ent.strip(), set()).update(x.strip(" '") for x in tl.split(",") if x.strip())
    return out


@pytest.fixture(scope="module")
def rrd(tmp_path_factory):
    d = tmp_path_factory.mktemp("rrd")
    af = load_airframe("inverted")
    open_loop_truth(d / "truth.csv", 1.0, 0.5, seed=2)
    from mission.metrics import load_truth
    truth = load_truth(d / "truth.csv")
    rt = RerunTelemetry(af, files=[d / "telemetry.rrd"], rate=50)
    n = sum(rt.log(f) for f in frames_from_truth(truth, Trajectory({"z": -1.5})))
    rt.event(0.5, "motor 2 failure injected", "WARN")
    rt.close()
    return d / "telemetry.rrd", n


def test_rrd_opens_and_holds_entities(rrd):
    path, n = rrd
    assert 45 <= n <= 55  # 1 s of truth at 50 Hz
    reader = rc.RrdReader(str(path))
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) >= 1  # the layout travels with the file
    ents = rrd_entities(path)
    for e in ENTITY_PATHS:
        assert "/" + e in ents, e
    assert TIMELINE in ents["/world/vehicle/tp"]
    assert TIMELINE in ents["/plots/motors/m2"]


def test_dead_motor_marked(rrd):
    """After the failure the rotor points label motor 2 DEAD and colour it red; before, none."""
    path, _ = rrd
    chunks = [c for c in rc.RrdReader(str(path)).store().stream().to_chunks()
              if str(c.entity_path) == "/world/vehicle/tp/rotors"]
    labels, colors = [], []
    for c in chunks:
        rb = c.to_record_batch()
        labels += rb.column("Points3D:labels").to_pylist()
        colors += rb.column("Points3D:colors").to_pylist()
    assert labels[0] == ["M1", "M2", "M3", "M4"]
    assert labels[-1] == ["M1", "M2 DEAD", "M3", "M4"]
    last = [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in colors[-1]]
    assert last[1][0] > 200 and last[1][2] < 80  # red
    assert last[0][2] > 150  # the others blue


def test_parse_mode():
    assert parse_rerun_mode("spawn") == ("spawn", None)
    assert parse_rerun_mode("save:/tmp/x.rrd") == ("save", "/tmp/x.rrd")
    with pytest.raises(ValueError, match="spawn, serve or save:FILE"):
        parse_rerun_mode("save:")
    with pytest.raises(ValueError):
        parse_rerun_mode("browser")


def test_monitor_attaches_to_a_running_vehicle(tmp_path):
    """`t3-mission monitor` listens as a GCS; a real sim-vehicle (real time, on the ground)
    sends to it; the saved recording holds the vehicle pose."""
    rrd = tmp_path / "live.rrd"
    code, out, err = monitor_against_vehicle(["--rerun", f"save:{rrd}", "--duration", "6",
                                              "--tlog", str(tmp_path / "m.tlog")])
    assert code == 0, err
    assert "disarmed" in out  # its status line
    ents = rrd_entities(rrd)
    assert "/world/vehicle/tp" in ents and "/plots/position/z/track" in ents
    assert (tmp_path / "m.tlog").stat().st_size > 1000


def test_spawn_without_display_is_one_clear_error(monkeypatch):
    """No DISPLAY / WAYLAND_DISPLAY: spawn is refused up front with a hint, nothing starts."""
    from mission.telemetry_rerun import RerunUnavailable, check_rerun_mode, spawn_problem
    for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(k, raising=False)
    assert "use --rerun serve" in spawn_problem()
    assert spawn_problem({"DISPLAY": ":0"}) is None
    with pytest.raises(RerunUnavailable, match="needs a display"):
        check_rerun_mode("spawn")
    assert check_rerun_mode("serve") == ("serve", None)
    with pytest.raises(RerunUnavailable, match="needs a display"):
        RerunTelemetry(load_airframe("inverted"), mode="spawn")


def test_spawn_with_a_viewer_that_dies_never_hangs(monkeypatch, tmp_path, capfd):
    """A display that does not exist (DISPLAY=:97): the viewer rerun spawns for our recording
    exits at once; the telemetry warns once, keeps writing its file and closes in bounded
    time (before the fix close() blocked in flush or raised)."""
    import socket
    import time

    from mission.telemetry_rerun import Frame
    monkeypatch.setenv("DISPLAY", ":97")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rrd = tmp_path / "t.rrd"
    rt = RerunTelemetry(load_airframe("inverted"), mode="spawn", files=[rrd], grpc_port=port)
    for i in range(200):
        rt.log(Frame(t=i * 0.02, position=np.array([0.0, 0.0, -1.0]),
                     quaternion=np.array([1.0, 0.0, 0.0, 0.0])))
    t0 = time.monotonic()
    rt.close()
    assert time.monotonic() - t0 < 12.0
    assert "warning: rerun:" in capfd.readouterr().err
    assert "/plots/position/z/track" in rrd_entities(rrd)
