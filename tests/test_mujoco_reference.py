"""Independent engine: open-loop replay against the same airframe built in MuJoCo.

Both engines integrate the same ideal-actuator T³ (tests/mujoco_t3.py for
MuJoCo's model and its sign conventions) with physically valid inertias
(MuJoCo refuses Table II's). Agreement is required within 1 mm and 1 mrad;
both are RK4 and converged at these steps, so they agree far better than that
(the test also checks MuJoCo's convergence in its step).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("mujoco")

from t3link.airframe import G, load_airframe  # noqa: E402
from sim_vehicle.replay import replay  # noqa: E402
from mujoco_t3 import simulate, validation_airframe  # noqa: E402

POS_TOL = 1e-3  # m
ANG_TOL = 1e-3  # rad
MJ_DT = 1e-4  # s; the convergence test shows 1e-4 and 1e-5 agree to < 1e-9
REPLAY_DT = 1e-4  # s


def _af(name):
    return validation_airframe(load_airframe(name))


def _sequences(af):
    h = af.M * G / 4
    return {
        # one rotor up, the opposite one down: pitch torque and a yaw torque
        "asymmetric_thrust": np.array([[0, h, h, h, h, 0, 0], [0.1, h + 0.3, h, h - 0.2, h, 0, 0],
                                       [0.5, 0, 0, 0, 0, 0, 0]]),
        # servo torque steps on both joints, then reversed; thrust holds hover
        "servo_steps": np.array([[0, h, h, h, h, 0, 0], [0.05, h, h, h, h, 0.15, 0],
                                 [0.2, h, h, h, h, -0.1, -0.08], [0.35, h, h, h, h, 0.05, 0.1],
                                 [0.5, 0, 0, 0, 0, 0, 0]]),
        # everything at once: roll and yaw thrust imbalance, climb, servo steps
        "combined": np.array([[0, h, h, h, h, 0, 0], [0.1, h + 0.3, h, h - 0.1, h, 0, 0],
                              [0.25, h + 0.2, h + 0.4, h + 0.2, h, 0.2, -0.1], [0.5, 0, 0, 0, 0, 0, 0]]),
        # a dead rotor with no compensation: the vehicle tumbles
        "motor3_cut": np.array([[0, h, h, h, h, 0, 0], [0.05, h, h, 0.0, h, 0.0, 0.05],
                                [0.5, 0, 0, 0, 0, 0, 0]]),
    }


def _errors(a, b):
    assert a.shape == b.shape
    np.testing.assert_allclose(a[:, 0], b[:, 0], atol=1e-12)
    pos = np.abs(a[:, 1:4] - b[:, 1:4]).max()
    d = a[:, 4:9] - b[:, 4:9]
    d[:, 0:3] = (d[:, 0:3] + math.pi) % (2 * math.pi) - math.pi  # Euler angles wrap
    return pos, np.abs(d).max()


@pytest.mark.parametrize("name", ["inverted", "upright"])
@pytest.mark.parametrize("seq", ["asymmetric_thrust", "servo_steps", "combined", "motor3_cut"])
def test_replay_agrees_with_mujoco_over_half_a_second(name, seq):
    af = _af(name)
    inputs = _sequences(af)[seq]
    ours = replay(inputs, af, dt=REPLAY_DT, rate=100.0)
    ref = simulate(af, inputs, rate=100.0, timestep=MJ_DT)
    pos, ang = _errors(ours, ref)
    motion = np.abs(ours[-1, 1:9] - ours[0, 1:9]).max()
    assert motion > 0.05  # the sequence really moves the vehicle
    assert pos < POS_TOL and ang < ANG_TOL, f"{seq}: {pos:.3g} m, {ang:.3g} rad"


@pytest.mark.parametrize("name", ["inverted", "upright"])
def test_dead_motor_equilibrium_agrees_over_2s(name):
    af = _af(name)
    M = af.M
    alpha_r = math.asin(af.l * M / (2.0 * af.m_F * af.fp_sign * af.d_F))  # CoG at y = l/2
    f4 = M * G / 2
    inputs = np.array([[0, M * G / 4, 0.0, M * G / 4, f4, af.l * f4, 0.0], [2.0, 0, 0, 0, 0, 0, 0]])
    init = {"alpha_r": alpha_r, "alpha_p": 0.0}
    ours = replay(inputs, af, dt=REPLAY_DT, rate=50.0, init=init)
    ref = simulate(af, inputs, rate=50.0, timestep=MJ_DT, init=init)
    pos, ang = _errors(ours, ref)
    assert pos < POS_TOL and ang < ANG_TOL
    # and it is an equilibrium in MuJoCo too (m_C sits at O_c, on the roll axis: no CoG shift)
    assert np.abs(ref[:, 7] - alpha_r).max() < 1e-9 and np.abs(ref[:, 4:7]).max() < 1e-9
    assert np.abs(ref[:, 1:4] - [0.0, 0.0, -10.0]).max() < 1e-9


def test_mujoco_converged_in_its_step():
    af = _af("inverted")
    inputs = _sequences(af)["combined"]
    coarse = simulate(af, inputs, rate=100.0, timestep=MJ_DT)
    fine = simulate(af, inputs, rate=100.0, timestep=MJ_DT / 10)
    pos, ang = _errors(coarse, fine)
    assert pos < 1e-7 and ang < 1e-7
