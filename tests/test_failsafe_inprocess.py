"""The controller in process against the full plant, with sensor noise (SPEC §7 metrics)."""
import numpy as np
import pytest

from mission.inprocess import Failure, fly_and_measure
from t3link.airframe import load_airframe
from t3link.controller import T3Controller
from t3link.trajectory import Segment, Trajectory

HOLD = (0.0, 0.0, -1.5)


def _hold():
    return Trajectory({"x": HOLD[0], "y": HOLD[1], "z": HOLD[2], "yaw": 0.0})


@pytest.fixture(scope="module")
def inverted():
    return load_airframe("inverted")


def test_hover_holds_within_2cm(inverted):
    res, m = fly_and_measure(inverted, T3Controller(inverted), _hold(), 6.0, seed=11, airborne_at=HOLD)
    err = np.linalg.norm(res.trace[:, 1:4] - res.trace[:, 13:16], axis=1)
    assert not res.crashed
    assert err[res.column("t") > 1.0].max() < 0.02
    assert m["false_alarms"] == 0
    # nominal flight: the servos hold α = 0 (the CoG stays on the thrust axis)
    assert np.abs(res.trace[:, 7:9]).max() < 0.02


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_each_single_failure_is_survived_and_recovers(inverted, motor):
    rng = np.random.default_rng(100 + motor)
    t_f = float(rng.uniform(1.5, 3.5))
    ctl = T3Controller(inverted)
    res, m = fly_and_measure(inverted, ctl, _hold(), t_f + 10.0, failures=[Failure(t_f, motor)],
                             seed=motor, airborne_at=HOLD)
    assert m["survived"], m
    assert ctl.status.faulty == (motor,)  # isolated the right motor
    assert m["detection_latency"] is not None and m["detection_latency"] < 0.03
    assert m["recovery_time"] is not None and m["recovery_time"] < 10.0  # the paper's result
    assert m["false_alarms"] == 0
    # fail-safe flight: the CoG coordinate in use sits at its equilibrium, the other is held at 0
    used = 0 if motor in (2, 4) else 1
    alpha_fs = ctl.joints[used].target
    tail = res.column("t") > res.column("t")[-1] - 1.0
    alpha = res.trace[tail, 7:9]
    assert abs(alpha_fs) == pytest.approx(0.53, abs=0.01)
    assert np.abs(alpha[:, used] - alpha_fs).max() < 0.05
    assert np.abs(alpha[:, 1 - used]).max() < 0.03


def test_upright_survives_motor_2(inverted):
    af = load_airframe("upright")
    res, m = fly_and_measure(af, T3Controller(af), _hold(), 10.0, failures=[Failure(2.0, 2)],
                             seed=5, airborne_at=HOLD)
    assert m["survived"] and m["recovery_time"] is not None


@pytest.mark.parametrize("first,second,t2", [(2, 3, 5.0), (1, 2, 6.3), (4, 1, 5.5), (3, 4, 5.0)])
def test_two_adjacent_failures_a_few_seconds_apart(inverted, first, second, t2):
    ctl = T3Controller(inverted)
    res, m = fly_and_measure(inverted, ctl, _hold(), t2 + 12.0,
                             failures=[Failure(2.0, first), Failure(t2, second)],
                             seed=first + 10 * second, airborne_at=HOLD)
    assert m["survived"], m
    assert ctl.status.faulty == tuple(sorted((first, second))) and ctl.status.mode == 3
    tail = res.column("t") > res.column("t")[-1] - 2.0
    err = np.linalg.norm(res.trace[tail, 1:4] - res.trace[tail, 13:16], axis=1)
    assert err.max() < 0.2  # back near the hold point on two rotors


def test_no_false_alarm_in_aggressive_nominal_flight(inverted):
    """60 s of fast position steps and fast yaw turns, IMU noise on: no mode switch."""
    rng = np.random.default_rng(42)
    segs = []
    t = 1.0
    while t < 58.0:
        axis = rng.choice(["x", "y", "z", "yaw"])
        lim = {"x": 1.5, "y": 1.5, "z": 0.8, "yaw": 3.0}[axis]
        to = float(rng.uniform(-lim, lim)) + (HOLD[2] if axis == "z" else 0.0)
        segs.append(Segment(str(axis), t, to, 0.0 if axis != "yaw" else 0.5))
        t += float(rng.uniform(1.0, 2.5))
    traj = Trajectory({"x": 0.0, "y": 0.0, "z": HOLD[2], "yaw": 0.0}, segs)
    ctl = T3Controller(inverted)
    res, m = fly_and_measure(inverted, ctl, traj, 60.0, seed=3, airborne_at=HOLD)
    assert not res.crashed
    assert ctl.status.mode == 0 and ctl.status.faulty == ()
    assert m["false_alarms"] == 0
    tilt = np.hypot(res.column("roll"), res.column("pitch"))
    assert tilt.max() > np.radians(15)  # the flight really was aggressive
