"""SPEC §7 metrics on ground truth: synthetic tables with known answers, and a real truth
log written by sim_vehicle (an uncontrolled vehicle losing motor 2 must not 'survive')."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mission.metrics import ModeSwitch, compute_metrics, load_events, load_truth, wrap_angle
from sim_vehicle.truth_log import events_path
from t3link.trajectory import Trajectory
from conftest import open_loop_truth

HOVER = Trajectory({"z": -1.5})


def _truth(t, x=None, z=None, yaw=None, crashed=None):
    n = t.size
    zero = np.zeros(n)
    return {"t": t, "x": zero if x is None else x, "y": zero.copy(),
            "z": np.full(n, -1.5) if z is None else z, "yaw": zero if yaw is None else yaw,
            "roll": zero.copy(), "pitch": zero.copy(),
            "crashed": zero if crashed is None else crashed}


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle([0.0, 2 * math.pi, 3 * math.pi / 2, -3 * math.pi / 2]),
                               [0.0, 0.0, -math.pi / 2, math.pi / 2], atol=1e-12)


def test_known_deviation_recovery_and_latency():
    t = np.arange(0, 20, 0.01)
    tf = 10.0
    # after tf: x error that decays as a triangle 0 -> 0.5 m at 11 s -> 0 at 13 s
    x = np.where(t < tf, 0.0, np.interp(t, [10, 11, 13, 20], [0, 0.5, 0, 0]))
    z = np.where((t >= 10) & (t < 12), -1.5 + 0.2 * np.sin(np.pi * (t - 10) / 2), -1.5)
    # yaw crosses ±π: true error is small (0.1 rad), a naive difference would say ~2π
    yaw = np.where((t >= 10.5) & (t < 11), math.pi - 0.05, 0.0)
    traj = Trajectory({"z": -1.5, "yaw": 0.0})
    traj_yaw = Trajectory({"z": -1.5, "yaw": -math.pi + 0.05})
    ev = [{"t": tf, "kind": "failure", "instance": 2, "detail": ""}]
    sw = [ModeSwitch(3.0, 1, (4,)), ModeSwitch(3.5, 0, ()), ModeSwitch(10.02, 1, (2,))]
    m = compute_metrics(_truth(t, x=x, z=z, yaw=yaw), traj, ev, sw)
    assert m["survived"] is True and m["crashed"] is False
    assert m["failure_time"] == tf
    assert m["peak_deviation"] == pytest.approx(math.hypot(0.5, 0.2 * math.sin(np.pi / 2)), abs=0.02)
    assert m["altitude_loss"] == pytest.approx(0.2, abs=1e-3)
    # x error below 0.1 m from 13 - 0.1*2/0.5 = 12.6 s
    assert m["recovery_time"] == pytest.approx(2.6, abs=0.02)
    assert m["detection_latency"] == pytest.approx(0.02)
    assert m["false_alarms"] == 1
    assert m["detections"][0]["motor"] == 2 and m["detections"][0]["latency"] == pytest.approx(0.02)
    assert m["identified_motors"] == [2]
    assert m["nominal"]["pos_max"] == pytest.approx(0.0)
    # wrap: yaw ≈ π − 0.05 against a reference of −π + 0.05 is a 0.1 rad error, not 2π − 0.1
    m2 = compute_metrics(_truth(t, yaw=np.full(t.size, math.pi - 0.05)), traj_yaw, ev, sw)
    assert m2["yaw_hold"] == pytest.approx(0.1, abs=1e-9)
    assert m2["yaw_hold_deg"] == pytest.approx(math.degrees(0.1))


def test_not_recovered_and_lost():
    t = np.arange(0, 10, 0.01)
    x = np.where(t < 5, 0.0, (t - 5) * 0.5)  # drifts away: 2.5 m at the end
    ev = [{"t": 5.0, "kind": "failure", "instance": 1, "detail": ""}]
    m = compute_metrics(_truth(t, x=x), HOVER, ev, [])
    assert m["survived"] is False  # beyond 2 m
    assert m["recovery_time"] is None
    assert m["detection_latency"] is None
    assert m["detections"][0]["t_detect"] is None


def test_no_failure_counts_every_switch_as_false_alarm():
    t = np.arange(0, 10, 0.01)
    m = compute_metrics(_truth(t), HOVER, [], [ModeSwitch(4.0, 2, (1,))])
    assert m["false_alarms"] == 1
    assert m["failure_time"] is None and m["peak_deviation"] is None
    assert m["survived"] is True


def test_on_real_truth_log(tmp_path):
    """An uncontrolled vehicle hovering open loop loses motor 2: it tilts past 80° and crashes;
    the metrics read that from the files sim_vehicle writes."""
    open_loop_truth(tmp_path / "truth.csv", 3.0, 1.0, seed=3)
    truth = load_truth(tmp_path / "truth.csv")
    events = load_events(events_path(tmp_path / "truth.csv"))
    assert any(e["kind"] == "failure" and e["instance"] == 2 for e in events)
    m = compute_metrics(truth, HOVER, events, [])
    assert m["failure_time"] == pytest.approx(1.0, abs=0.01)
    assert m["crashed"] is True and m["survived"] is False
    assert m["crash_time"] > 1.0
    assert m["nominal"] is None or m["nominal"]["pos_max"] < 1e-3  # open-loop hover is at rest


def test_truth_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_truth(tmp_path / "missing.csv")
    (tmp_path / "e.csv").write_text("t,x\n")
    with pytest.raises(ValueError, match="no rows"):
        load_truth(tmp_path / "e.csv")
