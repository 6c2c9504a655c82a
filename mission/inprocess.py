"""In-process runner: a controller against sim_vehicle's physics, no MAVLink.

The plain simulate loop (RotorPy style) for tests and campaigns. The transport
is the only difference from a flight over MAVLink: the controller receives a
:class:`VehicleState` built by the same :class:`t3link.state.StateAssembler`
from the same sensor samples, at the same rate and in the same order (attitude,
actuator report, motion capture when due, then the IMU sample that triggers the
control step), and its command is applied exactly as the endpoint applies an
override. Failures are injected at their scheduled vehicle time.

    result = run_inprocess(load_airframe("inverted"), T3Controller(af),
                           hold((0, 0, -1.5)), duration=10, airborne_at=(0, 0, -1.5),
                           failures=[Failure(5.0, 2)])
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from sim_vehicle.truth_log import TruthLog
from sim_vehicle.vehicle import Event, Vehicle
from t3link.airframe import Airframe
from t3link.state import StateAssembler
from t3link.types import Controller, Reference

__all__ = ["Failure", "InprocessResult", "run_inprocess", "fly_and_measure", "hold", "TRACE_COLUMNS"]

TRACE_COLUMNS = ("t", "x", "y", "z", "roll", "pitch", "yaw", "alpha_r", "alpha_p",
                 "F1", "F2", "F3", "F4", "x_ref", "y_ref", "z_ref", "yaw_ref", "mode", "crashed")


@dataclass(frozen=True)
class Failure:
    t: float  # s, vehicle time
    motor: int  # 1..4, 0 = all
    ok: bool = False  # True restores the motor


@dataclass
class InprocessResult:
    trace: np.ndarray  # rows of TRACE_COLUMNS at the IMU rate
    events: list[Event]
    announcements: list[tuple[float, str]]
    detections: list[tuple[float, int, str]]  # (t, motor, channel) from the detector, if it has one
    crashed: bool
    switch_times: list[float] = field(default_factory=list)  # s, controller mode switches

    def column(self, name: str) -> np.ndarray:
        return self.trace[:, TRACE_COLUMNS.index(name)]


def hold(position, yaw: float = 0.0) -> Callable[[float], Reference]:
    """A reference that holds one point and heading."""
    ref = Reference(position=np.asarray(position, float), yaw=yaw)
    return lambda t: ref


def _feed(asm: StateAssembler, v: Vehicle, mocap_due: bool):
    """Give the assembler one sample, in the order the MAVLink endpoint sends it."""
    asm.on_attitude(v.attitude_estimate())
    enc = v.encoders()
    asm.on_actuators(v.act.thrust, enc[0:2], enc[2:4], v.motor_ok)
    if mocap_due:
        m = v.mocap()
        asm.on_position(m.t, m.position, m.velocity)
    asm.on_flags(armed=v.armed, landed=v.landed)
    imu = v.imu()
    return asm.on_imu(imu.t, imu.gyro, imu.accel)


def run_inprocess(af: Airframe, controller: Controller, reference: Callable[[float], Reference],
                  duration: float, seed: int = 0, failures=(), airborne_at=None, yaw: float = 0.0,
                  truth_log: str | Path | None = None, ideal_sensors: bool = False,
                  stop_on_crash: bool = True) -> InprocessResult:
    """Fly ``controller`` for ``duration`` s of vehicle time. See the module docstring.

    ``airborne_at`` (m, NED) starts hovering there, armed; otherwise the vehicle
    starts on the ground at the origin and is armed at t = 0.
    """
    vehicle = Vehicle(af, seed=seed, position=airborne_at if airborne_at is not None else (0, 0, 0),
                      yaw=yaw, airborne=airborne_at is not None, ideal_sensors=ideal_sensors)
    vehicle.arm(True)
    asm = StateAssembler()
    log = TruthLog(truth_log) if truth_log else None
    pending = sorted(failures, key=lambda f: f.t)
    mocap_every = max(1, int(round(af.imu.rate_hz / af.mocap.rate_hz)))
    n = int(round(duration * af.imu.rate_hz))
    rows = np.zeros((n, len(TRACE_COLUMNS)))
    announcements: list[tuple[float, str]] = []
    switch_times: list[float] = []
    last_mode = getattr(controller.status, "mode", 0)
    try:
        for k in range(n):
            while pending and pending[0].t <= vehicle.t + 1e-9:
                f = pending.pop(0)
                vehicle.inject_failure(f.motor, ok=f.ok)
            state = _feed(asm, vehicle, k % mocap_every == 0)
            ref = reference(vehicle.t)
            cmd = controller.update(state.t, state, ref)
            announcements += controller.drain_announcements()
            mode = controller.status.mode
            if mode != last_mode:
                switch_times.append(state.t)
                last_mode = mode
            e = vehicle.euler
            rows[k] = (vehicle.t, *vehicle.x[0:3], *e, *vehicle.x[13:15], *vehicle.act.thrust,
                       *ref.position, ref.yaw, mode, vehicle.crashed)
            vehicle.set_command(cmd.thrust, cmd.servo)
            vehicle.step_sample()
            if log:
                log.update(vehicle)
            if vehicle.crashed and stop_on_crash:
                rows = rows[:k + 1]
                break
    finally:
        if log:
            log.close()
    detections = list(getattr(getattr(controller, "detector", None), "detections", []))
    return InprocessResult(rows, list(vehicle.events), announcements, detections, vehicle.crashed, switch_times)


def fly_and_measure(af: Airframe, controller: Controller, trajectory, duration: float,
                    failures=(), seed: int = 0, airborne_at=None, workdir: str | Path | None = None):
    """Fly in process along a :class:`t3link.trajectory.Trajectory` and return
    ``(result, metrics)`` with the SPEC §7 metrics computed on the ground truth
    (``mission.metrics``). The truth log goes to ``workdir`` (a temporary
    folder by default)."""
    import tempfile

    from mission.metrics import ModeSwitch, compute_metrics, load_events, load_truth
    from sim_vehicle.truth_log import events_path

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(workdir or tmp) / "truth.csv"
        result = run_inprocess(af, controller, trajectory.at, duration, seed=seed, failures=failures,
                               airborne_at=airborne_at, truth_log=path)
        switches = [ModeSwitch(t, 1) for t in result.switch_times]
        metrics = compute_metrics(load_truth(path), trajectory, load_events(events_path(path)), switches)
    return result, metrics
