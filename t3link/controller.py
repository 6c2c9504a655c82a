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

The transition (SPEC §3a): the light TP takes almost all of a servo swing
(κ ≈ 0.96, ``geometry.reaction_ratio``), so moving the CoG means rotating the
*whole* vehicle, and only the external torque F_T·d_C − l·F_k' can do that.
Two things follow, and both are built in for every failure case:

- the crippled channel's Λ^FS feeds back the whole-vehicle attitude
  θ_w = q_T − κ(α − α_fs) (the TP attitude as it will be once α sits at its
  fail-safe value α_fs), which servo torques cannot move; the fast, wrong-way
  reaction of the TP to a servo swing is not in that loop;
- the CoG column is commanded only where the CoG can deliver: while the
  requested offset is more than ``cog_window`` from the measured one, the
  allocator takes the *measured* CoG as given and makes roll with the rotors,
  and yaw — the lowest priority — yields. α_d moves at most ``alpha_rate_max``
  (the planned slew), through the Bessel filter Λ_B. As the CoG arrives, the
  allocation blends into the paper's Mode i (A_k with the CoG column free).
"""
from __future__ import annotations

import math

from dataclasses import dataclass, replace

import numpy as np

from t3link.airframe import G, Airframe
from t3link.allocation import COL_D1, COL_D2, Configuration, allocate, configuration_for, AllocationError
from t3link.detector import DetectorConfig, FaultyMotorDetector
from t3link.flight_controller import AttitudeController, Gains, PositionController
from t3link.geometry import alpha_for_cog, cog_offset, reaction_ratio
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
    servo_pid: tuple[float, float, float] = (20.0, 2.0, 0.6)  # Λ_SC: N m/rad, N m/(rad s), N m s/rad
    alpha_rate_max: float = 16.0  # rad/s, planned slew rate of α_d
    cog_window: float = 0.01  # m, CoG request beyond this from the measured CoG: take the CoG as given
    alpha_margin: float = 0.1  # rad, |α_d − α_fs| at most: a swing past α_fs only tilts the TP (κ ≈ 1)
    dual_alpha_margin: float = 0.3  # rad, the same margin with two motors out (both CoG coordinates move)
    yaw_weight: float = 0.05  # yaw's row weight while the CoG is taken as given (roll, pitch, thrust: 1)
    compensate_reaction: bool = True  # False: the paper's Λ^FS on the raw TP attitude (for comparison)
    yaw_torque_limit_fs: float = 0.15  # N m, yaw demand in fail-safe flight (yaw acts through the CoG)


@dataclass
class _Joint:
    """State of one servo joint's CoG coordinate."""
    phase: str = "hold"  # hold (α = 0, CoG column unused) | active (CoG column in use)
    target: float = 0.0  # rad, fail-safe α (the equilibrium of the configuration)
    alpha_d: float = 0.0  # rad, rate-limited request
    kappa: float = 0.0  # TP share of a swing of this joint at its fail-safe α (reaction_ratio)
    bessel: BesselFilter | None = None
    servo: ServoController | None = None


class T3Controller:
    """The paper's controller for one airframe. See the module docstring."""

    def __init__(self, af: Airframe, config: ControllerConfig = ControllerConfig()):
        self.af, self.cfg = af, config
        self.dt = 1.0 / config.rate_hz
        self.J = whole_vehicle_inertia(af)
        self.position = PositionController(af, config.gains)
        self.attitude = AttitudeController(self.J, config.gains)
        kappa = (reaction_ratio(af, 0.0, axis=0), reaction_ratio(af, 0.0, axis=1))
        self.detector = FaultyMotorDetector(af, self.J, self.dt, config.detector, kappa)
        self.configuration: Configuration = configuration_for(())
        kp, ki, kd = config.servo_pid
        self.joints = [_Joint(servo=ServoController(kp, ki, kd),
                              bessel=BesselFilter(config.bessel_hz, config.rate_hz)) for _ in range(2)]
        self.status = ControllerStatus()
        self._announce: list[tuple[float, str]] = []
        self._last_F = np.full(4, af.hover_thrust)
        self._tau_d = np.zeros(3)
        self._t_last: float | None = None
        self._yaw_yielding = False  # the last allocation took the CoG as given (yaw yielded)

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
            found = self.detector.update(t, state.gyro, self._last_F, state.motor_thrust, blind,
                                         first_failure_seen=bool(self.status.faulty),
                                         alpha_rate=state.alpha_rate)
            if found:
                self._on_failure(t, state, found)
        else:
            self.detector.reset_filters()
        att_d, F_T = self.position(state, reference, dt if flying else 0.0)
        if not flying and -reference.position[2] < 0.05:
            F_T = 0.0
        # while the CoG is taken as given, yaw yields by design: its integrator must not wind up
        tau = self.attitude(self._whole_vehicle_view(state), att_d, dt if flying else 0.0,
                            hold_integral=(2,) if self._yaw_yielding else ())
        if self.configuration.mode:
            tau[2] = float(np.clip(tau[2], -cfg.yaw_torque_limit_fs, cfg.yaw_torque_limit_fs))
        self._tau_d = tau
        u_d = np.array([tau[0], tau[1], tau[2], F_T])
        alloc = self._allocate(u_d, F_T, state)
        F = alloc.thrust if F_T > 0 else np.zeros(4)
        servo = self._servo_torques(state, F, alloc.cog, dt)
        self._last_F = F
        return ActuatorCommand(thrust=F / af.F_max,
                               servo=np.clip(servo / af.servo.torque_max, -1.0, 1.0))

    # ----------------------------------------------------------- internals
    def _whole_vehicle_view(self, state: VehicleState) -> VehicleState:
        """The state with the attitude of the vehicle as a whole, θ_w = q_T − κ(α − α_fs) per
        active joint, along that joint's axis in the TP frame: x for α_r; for α_p the CM's y
        axis, R_x(−α_r)·y = (0, cos α_r, −sin α_r), so with two motors out (α_r ≈ −0.6) a pitch
        swing also turns the TP in yaw and the yaw loop must not see it either."""
        active = [ji for ji, j in enumerate(self.joints) if j.phase == "active"]
        if not active or not self.cfg.compensate_reaction:
            return state
        euler, gyro = state.euler.copy(), state.gyro.copy()
        ar = float(state.alpha[0])
        axes = (np.array([1.0, 0.0, 0.0]), np.array([0.0, math.cos(ar), -math.sin(ar)]))
        for ji in active:
            j = self.joints[ji]
            euler -= j.kappa * (state.alpha[ji] - j.target) * axes[ji]
            gyro -= j.kappa * state.alpha_rate[ji] * axes[ji]
        return replace(state, euler=euler, gyro=gyro)

    def _allocate(self, u_d: np.ndarray, F_T: float, state: VehicleState):
        """Signal converter with the CoG column taken as given where it cannot deliver yet."""
        af = self.af
        F_T_a = max(F_T, 0.5 * af.M * G)
        free = allocate(af, u_d, self.configuration, F_T=F_T_a)
        cols = self.configuration.cog_columns
        if not cols:
            return free
        d_meas = cog_offset(af, state.alpha[0], state.alpha[1])
        given, w = {}, 0.0
        for c in cols:
            gap = abs(free.cog[c - COL_D1] - d_meas[c - COL_D1])
            w = max(w, min(1.0, max(0.0, (gap - 0.5 * self.cfg.cog_window) / (0.5 * self.cfg.cog_window))))
            given[c] = float(d_meas[c - COL_D1])
        self._yaw_yielding = w > 0.0
        if w <= 0.0:
            return free
        held = allocate(af, u_d, self.configuration, F_T=F_T_a, cog_given=given, yaw_weight=self.cfg.yaw_weight)
        # the CoG still goes where the free solution wants it; only the rotors use what is there
        held.thrust = w * held.thrust + (1 - w) * free.thrust
        held.cog = free.cog
        return held

    def _on_failure(self, t: float, state: VehicleState, found: list[int]) -> None:
        faulty = set(self.status.faulty) | set(found)
        try:
            config = configuration_for(faulty)
        except AllocationError as exc:
            self._announce.append((t, f"T3: motors {sorted(faulty)} failed: {exc}"))
            self.status = ControllerStatus(self.status.mode, tuple(sorted(faulty)), t)
            return
        view_before = self._whole_vehicle_view(state)
        self.configuration = config
        # fail-safe α for the new configuration: the CoG that balances u = (0, 0, 0, Mg)
        hover = allocate(self.af, np.array([0.0, 0.0, 0.0, self.af.M * G]), config)
        a_fs = alpha_for_cog(self.af, hover.cog[0], hover.cog[1], limit=self.af.servo.joint_limit)
        for col in config.cog_columns:
            ji = JOINT_OF_COLUMN[col]
            j = self.joints[ji]
            j.target = a_fs[ji]
            j.kappa = reaction_ratio(self.af, j.target, axis=ji)
            if j.phase == "hold":
                j.phase = "active"
                j.alpha_d = float(state.alpha[ji])
                j.bessel.reset(j.alpha_d)
                axis = AXIS_OF_COLUMN[col]
                att_d = view_before.euler  # bumpless: continue from the torque it was giving
                self.attitude.switch(axis, True, self._whole_vehicle_view(state), att_d, self._tau_d[axis])
        if config.mode == 3:
            self.attitude.use_dual_gains()
        self.status = ControllerStatus(config.mode, tuple(sorted(faulty)), t)
        names = {1: "Mode 1 (roll through the CoG)", 2: "Mode 2 (pitch through the CoG)",
                 3: "dual-failure mode (roll and pitch through the CoG)"}
        self._announce.append((t, f"T3: motor {','.join(map(str, sorted(found)))} failed at "
                                  f"t={t:.3f}s -> {names[config.mode]}"))

    def _servo_torques(self, state: VehicleState, F: np.ndarray, cog_d: np.ndarray, dt: float) -> np.ndarray:
        l = self.af.l
        thrust_torque = np.array([l * (F[1] - F[3]), l * (F[0] - F[2])])  # on the TP, roll / pitch
        alpha_block1 = alpha_for_cog(self.af, cog_d[0], cog_d[1], limit=self.af.servo.joint_limit)
        out = np.zeros(2)
        bessel_steps = max(1, int(round(dt * self.cfg.rate_hz)))  # samples since the last call
        step = self.cfg.alpha_rate_max * dt
        margin = self.cfg.dual_alpha_margin if self.configuration.mode == 3 else self.cfg.alpha_margin
        for ji, j in enumerate(self.joints):
            if j.phase == "hold":
                alpha_d, ff = 0.0, 0.0
            else:
                want = float(np.clip(alpha_block1[ji], j.target - margin, j.target + margin))
                j.alpha_d += float(np.clip(want - j.alpha_d, -step, step))
                alpha_d, ff = j.bessel(j.alpha_d, bessel_steps), -thrust_torque[ji]
            out[ji] = j.servo(alpha_d, state.alpha[ji], state.alpha_rate[ji], dt, 0.0, ff)
        return out
