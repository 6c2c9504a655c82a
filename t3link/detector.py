"""Faulty-motor detector (FMD), paper §IV-A and Table I, with a confirmation stage.

Angular acceleration: the gyro is low-passed (first order, ``gyro_cutoff_hz``),
differenced, and the difference low-passed again (``accel_cutoff_hz``): a
filtered derivative s·ω_c²/(s + ω_c)² that keeps the IMU noise (σ 0.003 rad/s
per sample becomes ≈ 2 rad/s² in a raw difference at 500 Hz) well under β.

Table I on its own would trip on any aggressive manoeuvre, since it compares
the raw angular acceleration with β (Eq. 34). So the detector applies Table I
to a *residual*: measured minus the angular acceleration the controller itself
commanded (its last allocated torque through the rotor lag, divided by the
vehicle's roll/pitch inertia about the CoG). The measured side is the
acceleration of the vehicle *as a whole*, ω_T − κ·α̇ (κ from
``geometry.reaction_ratio``): the light TP alone jerks whenever the servo
joint flexes, the whole vehicle only answers external torques, which is what
the rotor model predicts. A healthy vehicle's residual is noise; a stopped
motor k leaves l·F_k unexplained with the sign of Table I.
The residual has to stay beyond β for ``confirm_samples`` samples in a row.

Where the vehicle reports per-motor thrust (ACTUATOR_OUTPUT_STATUS, ESC
telemetry), a second, independent channel compares it with the commanded
thrust through the same rotor model; a motor that produces less than
``esc_ratio`` of its modelled thrust for ``confirm_samples`` samples is
isolated directly. Either channel latches the motor as faulty.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from t3link.airframe import G, Airframe

__all__ = ["DetectorConfig", "FaultyMotorDetector", "beta_threshold", "table1"]


@dataclass(frozen=True)
class DetectorConfig:
    gamma: float = 0.3  # paper's heuristic factor in β (Eq. 34)
    gyro_cutoff_hz: float = 60.0
    accel_cutoff_hz: float = 40.0
    confirm_samples: int = 3
    use_imu: bool = True
    use_esc: bool = True  # use reported motor thrust where the vehicle provides it
    esc_ratio: float = 0.8  # reported / modelled thrust below this = not producing
    esc_min_thrust: float = 0.5  # N: below this modelled thrust, the ESC channel cannot judge


def beta_threshold(af: Airframe, gamma: float) -> np.ndarray:
    """β for the roll and pitch axes, rad/s² (paper Eq. 34)."""
    lMg = 0.25 * af.l * af.M * G
    return np.array([gamma * lMg / (af.J_T[0] + af.J_F[0]), gamma * lMg / (af.J_T[1] + af.J_F[1])])


def table1(qdd: np.ndarray, beta: np.ndarray) -> int | None:
    """Paper Table I: the faulty motor from roll/pitch angular acceleration, or None."""
    r, p = qdd[0] / beta[0], qdd[1] / beta[1]
    if max(abs(r), abs(p)) < 1.0:
        return None
    if abs(r) >= abs(p):
        return 4 if r > 0 else 2
    return 3 if p > 0 else 1


class FaultyMotorDetector:
    """Latched detector. ``update`` once per IMU sample; ``faulty`` is the set found."""

    def __init__(self, af: Airframe, inertia: np.ndarray, dt: float, cfg: DetectorConfig = DetectorConfig(),
                 kappa=(0.0, 0.0)):
        self.af, self.cfg, self.dt = af, cfg, dt
        self.inertia = np.asarray(inertia, float)  # roll, pitch, yaw inertia about the CoG, kg m²
        self.beta = beta_threshold(af, cfg.gamma)
        self.kappa = np.asarray(kappa, float)  # TP share of a servo swing, roll / pitch joint
        self._set_step(dt)
        self.faulty: set[int] = set()
        self.detections: list[tuple[float, int, str]] = []  # (t, motor, channel)
        self.reset_filters()

    def _set_step(self, h: float) -> None:
        """Filter and rotor-model coefficients for a step of ``h`` s (exact discretisation of
        the first-order lags, so a skipped or late sample is one longer step, not a wrong one)."""
        cfg = self.cfg
        self._h = h
        self._a_gyro = 1.0 - math.exp(-2 * math.pi * cfg.gyro_cutoff_hz * h)
        self._a_acc = 1.0 - math.exp(-2 * math.pi * cfg.accel_cutoff_hz * h)
        self._a_rotor = 1.0 - math.exp(-h / self.af.rotor.tau)

    def _step_from(self, t: float) -> float:
        """The real spacing (s) since the previous sample, from the samples' own timestamps.

        In real time the companion skips samples when it is behind (newest wins) and samples
        arrive late: the nominal ``dt`` would scale the gyro difference by the number of
        skipped samples (a 30 ms gap read as 2 ms is a 15× too large acceleration: a false
        alarm). The first sample, and a timestamp that does not advance, use ``dt``."""
        # rounded to 0.1 µs: vehicle times are whole µs, so a regular 2 ms grid gives exactly
        # the nominal coefficients (lockstep runs stay bit-identical to a fixed-dt detector)
        h = self.dt if self._t_prev is None else round(t - self._t_prev, 7)
        self._t_prev = t
        if not h > 0.0 or not math.isfinite(h):
            h = self.dt
        if h != self._h:
            self._set_step(h)
        return h

    def reset_filters(self) -> None:
        self._t_prev: float | None = None
        self._w = None
        self.qdd = np.zeros(2)  # filtered angular acceleration, rad/s²
        self.residual = np.zeros(2)
        self._model_F = None  # modelled rotor thrusts, N
        self._imu_count = 0
        self._imu_candidate = None
        self._esc_count = np.zeros(4, int)
        self._exp_f = None  # expected acceleration through the same two filters
        self._exp_f2 = None

    def update(self, t: float, gyro: np.ndarray, commanded_F: np.ndarray,
               reported_F: np.ndarray | None = None, blind_axes: tuple[int, ...] = (),
               first_failure_seen: bool = False, alpha_rate=(0.0, 0.0)) -> list[int]:
        """Feed one sample; returns motors newly found faulty (latched).

        ``commanded_F`` (N) is what the controller asked for at the previous
        sample; ``blind_axes`` (0 roll, 1 pitch) are axes whose residual is not
        trusted (the CoG acts there). After a first failure the vehicle flies
        far from the residual's rigid-body model, so the IMU channel asks for
        twice β and twice the confirmation there.
        """
        cfg = self.cfg
        h = self._step_from(t)
        if self._model_F is None:
            self._model_F = np.array(commanded_F, float)
        self._model_F += (np.asarray(commanded_F, float) - self._model_F) * self._a_rotor
        w = np.asarray(gyro[:2], float) - self.kappa * np.asarray(alpha_rate, float)
        if self._w is None:
            self._w = w.copy()
            self._w_prev = w.copy()
        self._w_prev = self._w.copy()
        self._w += (w - self._w) * self._a_gyro
        raw = (self._w - self._w_prev) / h
        self.qdd += (raw - self.qdd) * self._a_acc
        F = self._model_F
        l = self.af.l
        J = self.inertia
        p, q, r = (float(v) for v in gyro)
        # Euler's equations: the gyroscopic terms are not a fault
        expected = np.array([l * (F[1] - F[3]) + (J[1] - J[2]) * q * r,
                             l * (F[0] - F[2]) + (J[2] - J[0]) * p * r]) / J[:2]
        # the filtered measurement lags the model by the derivative filter; compare like with like
        if self._exp_f is None:
            self._exp_f = expected.copy()
            self._exp_f2 = expected.copy()
        self._exp_f += (expected - self._exp_f) * self._a_gyro
        self._exp_f2 += (self._exp_f - self._exp_f2) * self._a_acc
        self.residual = self.qdd - self._exp_f2
        found: list[int] = []
        if cfg.use_imu:
            res = self.residual.copy()
            for ax in blind_axes:
                res[ax] = 0.0
            scale, need = (2.0, 2 * cfg.confirm_samples) if first_failure_seen else (1.0, cfg.confirm_samples)
            k = table1(res, scale * self.beta)
            if k is not None and k not in self.faulty and F[k - 1] > cfg.esc_min_thrust:
                self._imu_count = self._imu_count + 1 if k == self._imu_candidate else 1
                self._imu_candidate = k
                if self._imu_count >= need:
                    found.append(k)
                    self.detections.append((t, k, "imu"))
            else:
                self._imu_count, self._imu_candidate = 0, None
        if cfg.use_esc and reported_F is not None:
            rep = np.asarray(reported_F, float)
            bad = (F > cfg.esc_min_thrust) & (rep < cfg.esc_ratio * F)
            self._esc_count = np.where(bad, self._esc_count + 1, 0)
            for i in np.flatnonzero(self._esc_count >= cfg.confirm_samples):
                k = int(i) + 1
                if k not in self.faulty and k not in found:
                    found.append(k)
                    self.detections.append((t, k, "esc"))
        self.faulty.update(found)
        return found
