"""The servo channel: Bessel low-pass Λ_B and the servo controller Λ_SC (Block 2).

Λ_B is designed with ``scipy.signal.bessel`` (maximally flat group delay, so it
adds no phase distortion the outer loop would have to fight) and run here as a
discrete biquad cascade, one sample at a time, with a bumpless reset to a
steady value. Λ_SC is a PID on the relative-attitude error with a torque
feed-forward: the paper's idle bias τ_rs^idle, generalised to "whatever the
thrusters do to the TP about that joint axis" (−τ_thrust), which equals
M g l / 2 at the Mode 1 equilibrium (paper Eq. 27) and stays right while the
thrusts change.
"""
from __future__ import annotations

import numpy as np
from scipy import signal

__all__ = ["BesselFilter", "ServoController"]


class BesselFilter:
    """Discrete Bessel low-pass (order ``order``, cut-off ``cutoff_hz``) at ``rate_hz``."""

    def __init__(self, cutoff_hz: float, rate_hz: float, order: int = 2):
        if not 0 < cutoff_hz < rate_hz / 2:
            raise ValueError(f"cut-off {cutoff_hz} Hz must be between 0 and Nyquist ({rate_hz / 2} Hz)")
        self.sos = signal.bessel(order, cutoff_hz, btype="low", output="sos", fs=rate_hz, norm="phase")
        self._zi_unit = signal.sosfilt_zi(self.sos)  # state for a unit steady input
        self._z = np.zeros_like(self._zi_unit)

    def reset(self, value: float) -> None:
        """Put the filter in steady state at ``value`` (no transient on the next sample)."""
        self._z = self._zi_unit * value

    def __call__(self, x: float, steps: int = 1) -> float:
        """Filter one input held for ``steps`` filter periods (samples that were skipped
        still pass through the filter, so its time constant stays the designed one)."""
        z = self._z
        u = x
        for _ in range(max(1, steps)):
            x = u
            for i, (b0, b1, b2, _a0, a1, a2) in enumerate(self.sos):
                # transposed direct form II, one section
                y = b0 * x + z[i, 0]
                z[i, 0] = b1 * x - a1 * y + z[i, 1]
                z[i, 1] = b2 * x - a2 * y
                x = y
        return float(x)


class ServoController:
    """Λ_SC: torque (N m) = ff + K_p e + K_i ∫e + K_d (α̇_d − α̇) for one joint."""

    def __init__(self, kp: float, ki: float, kd: float, i_limit: float = 0.5):
        self.kp, self.ki, self.kd, self.i_limit = kp, ki, kd, i_limit
        self.integral = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def __call__(self, alpha_d: float, alpha: float, alpha_rate: float, dt: float,
                 alpha_rate_d: float = 0.0, feedforward: float = 0.0) -> float:
        """Torque (N m) for this sample; ``dt`` (s) is the time since the last one."""
        e = alpha_d - alpha
        self.integral = float(np.clip(self.integral + self.ki * e * dt, -self.i_limit, self.i_limit))
        return feedforward + self.kp * e + self.integral + self.kd * (alpha_rate_d - alpha_rate)
