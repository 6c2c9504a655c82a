"""The paper's Flight #1 over MAVLink: both processes real, lockstep, motor 2 stops in hover.

The failure is scheduled on the vehicle (``--fail motor2@T``), the companion
finds it on its own from telemetry; the SPEC §7 metrics are computed on the
vehicle's ground truth.
"""
import numpy as np
import pytest

from mission.metrics import compute_metrics, load_events, load_truth
from sim_vehicle.truth_log import events_path
from t3link.trajectory import Trajectory
from test_companion_cli import sitl_pair

HOLD_Z = -1.5


def _fly(tmp_path, t_fail: float, t_end: float):
    with sitl_pair(tmp_path, seed=4, sim_args=["--fail", f"motor2@{t_fail}"],
                   t3link_args=["--hold", f"0,0,{HOLD_Z}", "--duration", str(t_end + 5)]) as pair:
        assert pair.wait_vehicle_time(t_end, timeout=240), "the lockstep pair stalled"
    truth = load_truth(pair.truth)
    # judge from the end of the take-off ramp on: hold reference at the hold point
    keep = (truth["t"] >= t_fail - 3.0) & (truth["t"] <= t_end)  # before the landing starts
    truth = {k: v[keep] for k, v in truth.items()}
    m = compute_metrics(truth, Trajectory({"x": 0.0, "y": 0.0, "z": HOLD_Z, "yaw": 0.0}),
                        load_events(events_path(pair.truth)))
    return truth, m


def _assert_survives_and_reconverges(truth, m, t_fail):
    assert m["survived"], m
    assert m["recovery_time"] is not None and m["recovery_time"] < 10.0, m  # paper: within 10 s
    tail = truth["t"] > truth["t"][-1] - 1.0
    err = np.sqrt(truth["x"][tail] ** 2 + truth["y"][tail] ** 2 + (truth["z"][tail] - HOLD_Z) ** 2)
    assert err.max() < 0.1


def test_flight1_short_hover_over_mavlink(tmp_path):
    truth, m = _fly(tmp_path, t_fail=9.0, t_end=16.0)
    _assert_survives_and_reconverges(truth, m, 9.0)


@pytest.mark.slow
def test_flight1_as_the_paper_over_mavlink(tmp_path):
    truth, m = _fly(tmp_path, t_fail=26.0, t_end=36.0)
    _assert_survives_and_reconverges(truth, m, 26.0)
