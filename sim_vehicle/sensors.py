"""Seeded sensor models: TP IMU, motion capture, attitude estimate, joint encoders.

Every noise source draws from one ``numpy.random.Generator`` seeded by the
vehicle seed, in a fixed order, so a seed fixes every sample of a flight.
``ideal=True`` turns noise, bias and latency off (tests of the controller's
structure on perfect state).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from t3link.airframe import G, Airframe
from sim_vehicle import dynamics as dyn

__all__ = ["Sensors", "ImuSample", "MocapSample"]


@dataclass(frozen=True)
class ImuSample:
    t: float  # s, vehicle time of the sample
    gyro: np.ndarray  # rad/s, TP body FRD
    accel: np.ndarray  # m/s², specific force at the TP CoG, TP body FRD


@dataclass(frozen=True)
class MocapSample:
    t: float  # s, time the pose was true (now − latency)
    position: np.ndarray  # m, NED, TP CoG
    velocity: np.ndarray  # m/s, NED
    quaternion: np.ndarray  # w,x,y,z world-from-TP


def _small_rotation(q: np.ndarray, dtheta: np.ndarray) -> np.ndarray:
    """Quaternion q perturbed by a small body rotation vector (rad)."""
    dq = np.array([1.0, *(0.5 * dtheta)])
    w1, x1, y1, z1 = q
    w2, x2, y2, z2 = dq
    out = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                    w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
    return out / np.linalg.norm(out)


class Sensors:
    def __init__(self, af: Airframe, seed: int, ideal: bool = False):
        self.af = af
        self.ideal = ideal
        self.rng = np.random.default_rng(seed)
        imu = af.imu
        self.gyro_bias = np.zeros(3) if ideal else self.rng.normal(0.0, imu.gyro_bias, 3)
        self.accel_bias = np.zeros(3) if ideal else self.rng.normal(0.0, imu.accel_bias, 3)
        self.latency = 0.0 if ideal else af.mocap.latency
        self._history: deque = deque()  # (t, p, v, q) true states, for the latency
        self._encoder_lsb = 2 * np.pi / 4096  # 12-bit magnetic encoder

    def _noise(self, sigma: float, n: int = 3) -> np.ndarray:
        if self.ideal:
            return np.zeros(n)
        return self.rng.normal(0.0, sigma, n)

    def record(self, t: float, x: np.ndarray) -> None:
        """Remember the true pose at ``t`` for the delayed motion capture."""
        self._history.append((t, x[0:3].copy(), x[7:10].copy(), x[3:7].copy()))
        while len(self._history) > 2 and self._history[1][0] <= t - self.latency - 1e-9:
            self._history.popleft()

    def imu(self, t: float, x: np.ndarray, xdot: np.ndarray) -> ImuSample:
        R = dyn.quat_to_rot(x[3:7])
        f = R.T @ (xdot[7:10] - np.array([0.0, 0.0, G]))
        imu = self.af.imu
        return ImuSample(t, x[10:13] + self.gyro_bias + self._noise(imu.gyro_noise),
                         f + self.accel_bias + self._noise(imu.accel_noise))

    def mocap(self, t: float) -> MocapSample:
        ts, p, v, q = self._history[0]
        m = self.af.mocap
        return MocapSample(ts, p + self._noise(m.pos_noise), v + self._noise(m.vel_noise),
                           _small_rotation(q, self._noise(m.att_noise)))

    def attitude(self, x: np.ndarray) -> np.ndarray:
        return _small_rotation(x[3:7], self._noise(self.af.mocap.att_noise))

    def encoders(self, x: np.ndarray) -> np.ndarray:
        a = x[13:15]
        if not self.ideal:
            a = np.round(a / self._encoder_lsb) * self._encoder_lsb
        return np.concatenate((a, x[15:17]))
