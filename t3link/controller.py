"""The whole companion controller: FMD → FC → SC (paper Fig. "control scheme" A).

``T3Controller.update(t, state, reference) -> ActuatorCommand`` is pure: no I/O,
no clock; the same object flies in process and behind MAVLink.

Per sample:
1. the faulty-motor detector (``t3link.detector``) looks at the last command
   and the new gyro sample; a newly found motor changes the configuration;
2. the flight controller (``t3link.flight_controller``) turns the reference
   into I_X,d and then into the torque and thrust demand u_d;
3. the signal converter (``t3link.allocation``) solves A(F_T) c = u_d for the
   columns of the configuration (A_0, A_k, A_jk);
4. the servo channel (``t3link.servo_channel``): each joint either holds
   α = 0 (its CoG coordinate unused), follows the planned slew towards its
   fail-safe position, or tracks Block 1's α_d = arcsin(…d_C,d…) through the
   Bessel filter Λ_B with Λ_SC and the torque feed-forward.

The transition (SPEC §3a) is planned: when motor k is found, the CoG
coordinate that takes over its torque is not commanded at once (the servo
would throw the light TP over); instead α follows a minimum-jerk path to its
fail-safe value over ``slew_time`` while the allocator uses the CoG *as it is
measured* and solves roll, pitch and thrust with the remaining rotors — yaw is
the axis that yields meanwhile. When α arrives, the crippled attitude channel
switches to its Λ^FS with its integrator seeded to the torque it was giving
(bumpless), and the CoG coordinate becomes a commanded column (paper Mode i).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from t3link.airframe import G, Airframe
from t3link.allocation import COL_D1, COL_D2, Configuration, allocate, configuration_for, AllocationError
from t3link.detector import DetectorConfig, FaultyMotorDetector
from t3link.flight_controller import AttitudeController, Gains, PositionController
from t3link.geometry import alpha_for_cog, cog_offset
from t3link.servo_channel import BesselFilter, ServoController
from t3link.types import ActuatorCommand, ControllerStatus, Reference, VehicleState

__all__ = ["T3Controller", "ControllerConfig", "whole_vehicle_inertia"]

JOINT_OF_COLUMN = {COL_D2: 0, COL_D1: 1}  # d_2 is moved by α_r, d_1 by α_p
AXIS_OF_COLUMN = {COL_D2: 0, COL_D1: 1}  # d_2 gives roll torque, d_1 pitch torque


def whole_vehicle_inertia(af: Airframe) -> np.ndarray:
    """Roll, pitch, yaw inertia of the vehicle as one rigid body at α = 0, about its CoG (kg m²)."""
    z_T, z_C, z_F = 0.0, af.d_T, af.d_T + af.fp_sign * af.d_F
    zc = (af.m_C * z_C + af.m_F * z_F) / af.M
    par = af.m_T * (z_T - zc) ** 2 + af.m_C * (z_C - zc) ** 2 + af.m_F * (z_F - zc) ** 2
    J = np.array(af.J_T) + np.array(af.J_F) + np.array(af.J_C)
    return J + np.array([par, par, 0.0])


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = 500.0  # control rate = IMU rate
    gains: Gains = Gains()
    detector: DetectorConfig = DetectorConfig()
    bessel_hz: float = 40.0  # Λ_B cut-off (paper Table II)
    servo_pid: tuple[float, float, float] = (12.0, 2.0, 0.45)  # Λ_SC: N m/rad, N m/(rad s), N m s/rad
    slew_time: float = 0.35  # s, planned CoG slew to the fail-safe position
    arrive_tol: float = 0.08  # rad, |α − α_fs| at which the CoG becomes a commanded column
    yaw_torque_limit_fs: float = 0.15  # N m, yaw demand in fail-safe flight (yaw acts through the CoG)


@dataclass
class _Joint:
    """State of one servo joint's CoG coordinate."""
    phase: str = "hold"  # hold | slew | active
    start: float = 0.0  # rad, α at the start of the slew
    target: float = 0.0  # rad, fail-safe α
    t0: float = 0.0
    bessel: BesselFilter | None = None
    servo: ServoController | None = None


def _min_jerk(s: float) -> tuple[float, float, float]:
    """Position, velocity and acceleration of the 0→1 minimum-jerk profile at s ∈ [0, 1]."""
    s = min(max(s, 0.0), 1.0)
    return (10 * s**3 - 15 * s**4 + 6 * s**5, 30 * s**2 - 60 * s**3 + 30 * s**4,
            60 * s - 180 * s**2 + 120 * s**3)


class T3Controller:
    """The paper's controller for one airframe. See the module docstring."""

    def __init__(self, af: Airframe, config: ControllerConfig = ControllerConfig()):
        self.af, self.cfg = af, config
        self.dt = 1.0 / config.rate_hz
        self.J = whole_vehicle_inertia(af)
        self.position = PositionController(af, config.gains)
        self.attitude = AttitudeController(self.J, config.gains)
        self.detector = FaultyMotorDetector(af, self.J[:2], self.dt, config.detector)
        self.configuration: Configuration = configuration_for(())
        kp, ki, kd = config.servo_pid
        self.joints = [_Joint(servo=ServoController(kp, ki, kd, self.dt),
                              bessel=BesselFilter(config.bessel_hz, config.rate_hz)) for _ in range(2)]
        self.status = ControllerStatus()
        self._announce: list[tuple[float, str]] = []
        self._last_F = np.full(4, af.hover_thrust)
        self._tau_d = np.zeros(3)
        self._t_last: float | None = None
        self.last_u = np.zeros(4)
        self.last_alpha_d = np.zeros(2)
        self.refused: str | None = None

    # ------------------------------------------------------------ interface
    def drain_announcements(self) -> list[tuple[float, str]]:
        out, self._announce = self._announce, []
        return out

    def update(self, t: float, state: VehicleState, reference: Reference) -> ActuatorCommand:
        af, cfg = self.af, self.cfg
        dt = self.dt if self._t_last is None else min(max(t - self._t_last, 1e-4), 0.05)
        self._t_last = t
        flying = state.armed and not state.landed
        if flying:
            blind = tuple(AXIS_OF_COLUMN[c] for c in self.configuration.cog_columns)
            found = self.detector.update(t, state.gyro, self._last_F, state.motor_thrust, blind)
            if found:
                self._on_failure(t, state, found)
        else:
            self.detector.reset_filters()
        att_d, F_T = self.position(state, reference, dt if flying else 0.0)
        if not flying and -reference.position[2] < 0.05:
            F_T = 0.0
        self._advance_slews(t, state, att_d)
        tau = self.attitude(state, att_d, dt if flying else 0.0)
        if self.configuration.mode and not any(j.phase == "slew" for j in self.joints):
            tau[2] = float(np.clip(tau[2], -cfg.yaw_torque_limit_fs, cfg.yaw_torque_limit_fs))
        self._tau_d = tau
        u_d = np.array([tau[0], tau[1], tau[2], F_T])
        d_meas = cog_offset(af, state.alpha[0], state.alpha[1])
        given = {c: float(d_meas[c - COL_D1]) for c in self.configuration.cog_columns
                 if self.joints[JOINT_OF_COLUMN[c]].phase == "slew"}
        alloc = allocate(af, u_d, self.configuration, F_T=max(F_T, 0.5 * af.M * G), cog_given=given)
        F = alloc.thrust if F_T > 0 else np.zeros(4)
        self.last_u = u_d
        servo = self._servo_torques(t, state, F, alloc.cog)
        self._last_F = F
        return ActuatorCommand(thrust=F / af.F_max,
                               servo=np.clip(servo / af.servo.torque_max, -1.0, 1.0))

    # ----------------------------------------------------------- internals
    def _on_failure(self, t: float, state: VehicleState, found: list[int]) -> None:
        faulty = set(self.status.faulty) | set(found)
        try:
            config = configuration_for(faulty)
        except AllocationError as exc:
            self.refused = str(exc)
            self._announce.append((t, f"T3: motors {sorted(faulty)} failed: {exc}"))
            self.status = ControllerStatus(self.status.mode, tuple(sorted(faulty)), t)
            return
        self.configuration = config
        # fail-safe α for the new configuration: the CoG that balances u = (0, 0, 0, Mg)
        hover = allocate(self.af, np.array([0.0, 0.0, 0.0, self.af.M * G]), config)
        a_fs = alpha_for_cog(self.af, hover.cog[0], hover.cog[1], limit=self.af.servo.joint_limit)
        for col in config.cog_columns:
            j = self.joints[JOINT_OF_COLUMN[col]]
            if j.phase == "hold":
                j.phase, j.t0 = "slew", t
                j.start = float(state.alpha[JOINT_OF_COLUMN[col]])
            j.target = a_fs[JOINT_OF_COLUMN[col]]
        self.status = ControllerStatus(config.mode, tuple(sorted(faulty)), t)
        names = {1: "Mode 1 (roll through the CoG)", 2: "Mode 2 (pitch through the CoG)",
                 3: "dual-failure mode (roll and pitch through the CoG)"}
        self._announce.append((t, f"T3: motor {','.join(map(str, sorted(found)))} failed at "
                                  f"t={t:.3f}s -> {names[config.mode]}"))

    def _advance_slews(self, t: float, state: VehicleState, att_d: np.ndarray) -> None:
        for col in self.configuration.cog_columns:
            ji = JOINT_OF_COLUMN[col]
            j = self.joints[ji]
            if j.phase != "slew":
                continue
            done = t - j.t0 >= self.cfg.slew_time
            if done and abs(state.alpha[ji] - j.target) < self.cfg.arrive_tol:
                j.phase = "active"
                axis = AXIS_OF_COLUMN[col]
                self.attitude.switch(axis, True, state, att_d, self._tau_d[axis])
                j.bessel.reset(float(state.alpha[ji]))
                self._announce.append((t, f"T3: CoG at its fail-safe position (alpha={state.alpha[ji]:+.2f} rad); "
                                          f"{'roll' if axis == 0 else 'pitch'} now flies through the CoG"))

    def _servo_torques(self, t: float, state: VehicleState, F: np.ndarray, cog_d: np.ndarray) -> np.ndarray:
        l = self.af.l
        thrust_torque = np.array([l * (F[1] - F[3]), l * (F[0] - F[2])])  # on the TP, roll / pitch
        alpha_block1 = alpha_for_cog(self.af, cog_d[0], cog_d[1], limit=self.af.servo.joint_limit)
        out = np.zeros(2)
        for ji, j in enumerate(self.joints):
            a, ad = state.alpha[ji], state.alpha_rate[ji]
            if j.phase == "hold":
                alpha_d, rate_d, ff = 0.0, 0.0, 0.0
            elif j.phase == "slew":
                s, sd, _ = _min_jerk((t - j.t0) / self.cfg.slew_time)
                span = j.target - j.start
                alpha_d, rate_d = j.start + span * s, span * sd / self.cfg.slew_time
                ff = -thrust_torque[ji]
            else:
                alpha_d, rate_d = j.bessel(alpha_block1[ji]), 0.0
                ff = -thrust_torque[ji]
            self.last_alpha_d[ji] = alpha_d
            out[ji] = j.servo(alpha_d, a, ad, rate_d, ff)
        return out
