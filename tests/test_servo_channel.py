"""Λ_B and Λ_SC: the discrete Bessel filter is the scipy design, run sample by sample."""
import numpy as np
import pytest
from scipy import signal

from t3link.servo_channel import BesselFilter, ServoController


def test_bessel_matches_scipy_and_has_unit_dc_gain():
    f = BesselFilter(40.0, 500.0)
    rng = np.random.default_rng(0)
    x = rng.normal(size=400) + 1.0
    ours = np.array([f(v) for v in x])
    np.testing.assert_allclose(ours, signal.sosfilt(f.sos, x), atol=1e-12)
    g = BesselFilter(40.0, 500.0)
    step = [g(1.0) for _ in range(200)]
    assert step[-1] == pytest.approx(1.0, abs=1e-9)
    assert max(step) < 1.01  # a Bessel step barely overshoots: no ringing handed to the servo


def test_reset_is_bumpless_and_held_steps_equal_repeated_calls():
    f = BesselFilter(40.0, 500.0)
    f.reset(-0.53)
    assert f(-0.53) == pytest.approx(-0.53, abs=1e-12)
    a, b = BesselFilter(40.0, 500.0), BesselFilter(40.0, 500.0)
    for _ in range(3):
        ya = a(0.2)
    yb = b(0.2, steps=3)
    assert yb == pytest.approx(ya, abs=1e-15)


def test_bad_cutoff_is_refused():
    with pytest.raises(ValueError, match="Nyquist"):
        BesselFilter(300.0, 500.0)


def test_servo_controller_feedforward_and_integral():
    sc = ServoController(20.0, 2.0, 0.6)
    assert sc(0.0, 0.0, 0.0, 0.002, feedforward=0.96) == pytest.approx(0.96)
    out = [sc(0.1, 0.0, 0.0, 0.002) for _ in range(100)]
    assert out[-1] > out[0]  # the integral grows with a standing error
    assert sc.integral == pytest.approx(2.0 * 0.1 * 0.002 * 100, rel=1e-9)
