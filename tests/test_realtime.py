"""Real time (no --lockstep): the detector's step, the vehicle's pacing, and real flights.

- The detector differentiates the gyro over the samples' real spacing: with
  skipped and late samples a constant angular acceleration still reads as itself
  (with the nominal dt it read k times too large for k skipped samples: the
  false alarms of the first real-time flights).
- A stalled vehicle loop moves its sample grid (vehicle time pauses) instead of
  bursting the missed samples back to back on one stale command.
- Both processes real, real time: an 8 s hover holds within 0.1 m after
  take-off with no false alarm (the companion's own status, heard by a GCS),
  and motor 2 dying at t = 6 s is detected as motor 2 alone and survived.
"""
from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest

from t3link import protocol as P
from t3link.airframe import load_airframe
from t3link.controller import whole_vehicle_inertia
from t3link.detector import FaultyMotorDetector
from t3link.link import read_flight_log

from test_companion_cli import sitl_pair


@pytest.fixture(scope="module")
def af():
    return load_airframe("inverted")


# --------------------------------------------------------------- detector
def test_detector_step_is_the_real_sample_spacing(af):
    """Gyro ramp of 2 rad/s² on roll, samples 2 ms apart with gaps of 4, 10 and 30 ms: the
    filtered derivative stays within 25 % of 2 rad/s² whatever the gap (the filters' transient
    after a gap), and nothing is flagged. With the nominal 2 ms step a 30 ms gap read as
    30 rad/s², over 3 β: a false alarm."""
    det = FaultyMotorDetector(af, whole_vehicle_inertia(af), 0.002)
    a = 2.0
    assert 15 * a > 2 * det.beta.max()  # the old reading would have been far beyond β
    rng = np.random.default_rng(1)
    steps = rng.choice([2, 2, 2, 4, 10, 30], size=600)  # ms
    t, seen = 0.0, []
    F = np.full(4, af.hover_thrust)
    for ms in steps:
        t = round(t + ms * 1e-3, 6)
        det.update(t, np.array([a * t, 0.0, 0.0]), F)
        if t > 0.3:
            seen.append(det.qdd[0])
    seen = np.array(seen)
    assert len(seen) > 300
    assert np.all(np.abs(seen - a) < 0.25 * a), (seen.min(), seen.max())
    assert not det.faulty


def test_detector_regular_grid_keeps_the_nominal_coefficients(af):
    """On the exact 2 ms grid (lockstep) the step is exactly dt: same numbers as a fixed-dt filter."""
    det = FaultyMotorDetector(af, whole_vehicle_inertia(af), 0.002)
    a0 = (det._a_gyro, det._a_acc, det._a_rotor)
    F = np.full(4, af.hover_thrust)
    for k in range(1, 200):
        det.update(k * 2000 * 1e-6, np.zeros(3), F)
        assert (det._a_gyro, det._a_acc, det._a_rotor) == a0


# ------------------------------------------------------- vehicle pacing
def test_stalled_vehicle_loop_pauses_instead_of_bursting(af):
    """A 60 ms stall inside the real-time loop: no burst of samples afterwards (at most the
    one allowed catch-up sample within 1 ms), and vehicle time falls behind by the stall."""
    from sim_vehicle.mavlink_endpoint import VehicleEndpoint
    from sim_vehicle.vehicle import Vehicle

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)

    class Stalling(VehicleEndpoint):
        stalled = False

        def _advance(self):
            if not self.stalled and self.vehicle.t >= 0.3:
                self.stalled = True
                time.sleep(0.06)  # the process preempted by another job
            super()._advance()

    ep = Stalling(Vehicle(af, seed=0), [rx.getsockname()], priority=False)
    arrivals = []

    def listen():
        while True:
            try:
                data = rx.recv(65535)
            except OSError:
                return
            arrivals.append(time.monotonic())
            if not data:
                return

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    w0 = time.monotonic()
    try:
        ep.run(duration=0.6)
    finally:
        wall = time.monotonic() - w0
        ep.close()
        rx.close()
        th.join(2)
    assert ep.resyncs >= 1 and ep.time_lost >= 0.05
    assert wall >= 0.6 + 0.05  # vehicle time paused for the stall
    gaps = np.diff(np.array(arrivals))
    # the sample right after the stall may come at once (catch-up of one); never a run of them
    assert np.sum(gaps < 0.001) <= 0.1 * len(gaps) + 2


# ----------------------------------------------------- real-time flights
def _hold_error(truth, t0, t1, hold):
    sel = (truth["t"] >= t0) & (truth["t"] <= t1)
    e = np.sqrt((truth["x"][sel] - hold[0]) ** 2 + (truth["y"][sel] - hold[1]) ** 2 +
                (truth["z"][sel] - hold[2]) ** 2)
    return sel.sum(), float(e.max())


def _companion_status(gcs):
    ints = gcs.of("NAMED_VALUE_INT", (P.VEHICLE_SYSID, P.COMPANION_COMPID))
    name = lambda m: m.name if isinstance(m.name, str) else m.name.decode()
    modes = [m.value for m in ints if name(m).rstrip("\x00") == P.STATUS_MODE]
    faults = [m.value for m in ints if name(m).rstrip("\x00") == P.STATUS_FAULTS]
    return modes, faults


def _fly(tmp_path, duration, sim_args=()):
    hold = (0.0, 0.0, -1.0)
    args = ["--hold", ",".join(map(str, hold)), "--climb-speed", "0.75", "--land-speed", "0.6",
            "--duration", str(duration)]
    with sitl_pair(tmp_path, lockstep=False, sim_args=list(sim_args), t3link_args=args,
                   sim_duration=duration + 30) as pair:
        rc = pair.companion.wait(duration + 40)
        time.sleep(0.2)
        modes, faults = _companion_status(pair.gcs)
        err = pair.companion_stderr()
    assert rc == 0, err[-3000:]
    truth = np.genfromtxt(pair.truth, delimiter=",", names=True)
    samples, events = read_flight_log(pair.companion_log)
    return hold, truth, samples, events, modes, faults


def test_realtime_hover_holds_without_false_alarm(tmp_path):
    """sim-vehicle and t3link, both real, no --lockstep: 8 s, hold within 0.1 m from t = 3 s."""
    hold, truth, samples, events, modes, faults = _fly(tmp_path, 8.0)
    n, e = _hold_error(truth, 3.0, 8.0, hold)
    assert n > 500 and e < 0.1, e
    assert not truth["crashed"].any()
    assert truth["landed"][-1] == 1 and truth["armed"][-1] == 0
    # no false alarm: the companion's status as a ground station hears it, and its log
    assert len(modes) > 50 and set(modes) == {0} and set(faults) == {0}
    assert not [e for e in events if e["source"] == "controller"], events
    assert np.all(samples["mode"] == 0)
    # real time: the answered samples are the vehicle's, in order, on its 2 ms grid
    t = samples["t"]
    assert np.all(np.diff(t) > 0)
    assert np.allclose(np.round(np.diff(t) / 0.002), np.diff(t) / 0.002, atol=1e-3)
    assert samples["cyc"].shape == (len(t), 6)


def test_realtime_motor2_failure_is_survived(tmp_path):
    """Motor 2 off at t = 6 s (sim-vehicle --fail), real time: detected as motor 2 alone, no
    crash, position error < 2 m to the end (SPEC §7 survival)."""
    hold, truth, samples, events, modes, faults = _fly(tmp_path, 11.0, ["--fail", "motor2@6"])
    assert not truth["crashed"].any()
    fly = truth["t"] <= 11.0
    e = np.sqrt(truth["x"][fly] ** 2 + truth["y"][fly] ** 2 + (truth["z"][fly] - hold[2]) ** 2)
    after = truth["t"][fly] >= 3.0
    assert e[after].max() < 2.0
    det = [e for e in events if e["source"] == "controller"]
    assert len(det) == 1 and "motor 2 failed" in det[0]["text"], det
    assert 6.0 <= det[0]["t"] < 6.1
    assert set(faults) <= {0, 0b10} and faults[-1] == 0b10
    assert set(modes) <= {0, 1} and modes[-1] == 1
    assert not any(math.isnan(v) for v in samples["thrust"].ravel())
