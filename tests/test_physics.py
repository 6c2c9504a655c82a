"""Physics facts of the multibody plant (sim_vehicle.dynamics) and the Vehicle fast path.

Each test checks a law the model must obey whatever its implementation:
free fall, exact hover, conservation laws without gravity, the motor-2-dead
equilibrium derived from geometry, the stability of the α mode, and the sign of
the angular acceleration right after a motor stops (what the detector sees).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from t3link.airframe import G, load_airframe
from sim_vehicle import dynamics as dyn
from sim_vehicle.vehicle import Vehicle

AIRFRAMES = ("inverted", "upright")
DT = 1e-3


def _ideal(name, **changes):
    af = load_airframe(name)
    if changes:
        af = af.replace(**changes)
    return af, dyn.params_from_airframe(af, joint_effects=False)


def motor2_dead_equilibrium(af):
    """(α_r, F, τ) of the level motor-2-dead hover, from geometry alone.

    Thrust F1 = F3 = Mg/4, F2 = 0, F4 = Mg/2 acts at y = l/2 (TP frame), so the
    whole CoG must sit there too: m_F·r_f,y = M·l/2 with r_f,y = sin α_r·(∓d_F)
    (FP CoG at ∓d_F·z_FP, R_TF = R_x(−α_r)). The TP's moment balance about O_c,
    τ_r + Σ y_i·(−F_i) = 0, gives τ_r = l·(F4 − F2) = l·F4.
    """
    M = af.M
    s = af.l * M / (2.0 * af.m_F * af.fp_sign * af.d_F)
    alpha_r = math.asin(s)
    F = np.array([M * G / 4, 0.0, M * G / 4, M * G / 2])
    tau = np.array([af.l * F[3], 0.0])
    return alpha_r, F, tau


def test_scalar_form_matches_matrix_form():
    """The fast allocation-free derivative equals the Jacobian transcription of Kane's equations."""
    rng = np.random.default_rng(7)
    for name in AIRFRAMES:
        af = load_airframe(name).replace(m_C=0.05, J_C=(1e-4, 2e-4, 3e-4))
        for joint_effects in (True, False):
            p = dyn.params_from_airframe(af, joint_effects=joint_effects)
            for _ in range(100):
                x = rng.normal(size=dyn.NX)
                x[3:7] /= np.linalg.norm(x[3:7])
                x[13:15] = rng.uniform(-1.2, 1.2, 2)  # beyond the hard stop too
                F, tau = rng.uniform(0, 12, 4), rng.normal(size=2)
                a = dyn.derivative(x, F, tau, p)
                b = dyn._derivative_matrix_form(x, F, tau, p)
                np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-11 * (1 + np.abs(b).max()))


def test_rk4_steps_equals_repeated_rk4_step():
    af, p = _ideal("inverted")
    x0 = dyn.rest_state((0, 0, -10), alpha=(0.2, -0.1))
    F, tau = np.array([3.0, 3.5, 3.2, 2.9]), np.array([0.1, -0.05])
    x = x0.copy()
    for _ in range(50):
        x = dyn.rk4_step(x, F, tau, p, DT)
    np.testing.assert_array_equal(dyn.rk4_steps(x0, F, tau, p, DT, 50), x)
    assert np.all(x0 == dyn.rest_state((0, 0, -10), alpha=(0.2, -0.1)))  # input untouched


@pytest.mark.parametrize("name", AIRFRAMES)
def test_free_fall_gives_g(name):
    """No thrust: every part falls at g, joints bent or not, and nothing rotates."""
    af, p = _ideal(name)
    x = dyn.rest_state((0, 0, -10), alpha=(0.3, -0.2))
    xd = dyn.derivative(x, np.zeros(4), np.zeros(2), p)
    np.testing.assert_allclose(xd[7:10], [0, 0, G], atol=1e-12)
    np.testing.assert_allclose(xd[10:13], 0, atol=1e-12)
    np.testing.assert_allclose(xd[15:17], 0, atol=1e-12)
    x1 = dyn.rk4_steps(x, np.zeros(4), np.zeros(2), p, DT, 1000)
    assert x1[2] - x[2] == pytest.approx(G / 2, abs=1e-9)
    assert x1[9] == pytest.approx(G, abs=1e-9)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_hover_drift_below_1e_6_m(name):
    af, p = _ideal(name)
    x0 = dyn.rest_state((0, 0, -10))
    x = dyn.rk4_steps(x0, np.full(4, af.M * G / 4), np.zeros(2), p, DT, 1000)
    assert np.linalg.norm(x[0:3] - x0[0:3]) < 1e-6
    assert np.abs(x[13:15]).max() < 1e-9


def _free_state(rng):
    x = dyn.rest_state((0.3, -0.2, -10), yaw=0.4, alpha=(0.2, -0.3))
    x[7:10] = [0.5, -0.2, 0.1]
    x[10:13] = rng.normal(0, 1.0, 3)
    x[15:17] = [1.5, -2.0]
    return x


@pytest.mark.parametrize("name", AIRFRAMES)
def test_momentum_conserved_while_servos_exchange_torque(name):
    """Zero gravity, no thrust: servo torques are internal, so p and L stay put."""
    af, p = _ideal(name, J_T=(0.002, 0.002, 0.0035), J_F=(0.014, 0.014, 0.02))
    p = dyn.params_from_airframe(af, joint_effects=False, gravity=0.0)
    x = _free_state(np.random.default_rng(1))
    lin0, ang0 = dyn.momentum(x, p)
    for k in range(1000):
        t = k * DT
        tau = np.array([0.3 * math.sin(2 * math.pi * 3 * t), 0.2 * math.cos(2 * math.pi * 5 * t)])
        x = dyn.rk4_step(x, np.zeros(4), tau, p, DT)
    lin1, ang1 = dyn.momentum(x, p)
    assert np.abs(x[13:15] - [0.2, -0.3]).max() > 0.1  # the joints really moved
    np.testing.assert_allclose(lin1, lin0, atol=1e-10)
    np.testing.assert_allclose(ang1, ang0, atol=1e-9)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_energy_conserved_with_free_joints(name):
    af, p = _ideal(name)
    p = dyn.params_from_airframe(af, joint_effects=False, gravity=0.0)
    x = _free_state(np.random.default_rng(2))
    e0 = dyn.energy(x, p)
    x1 = dyn.rk4_steps(x, np.zeros(4), np.zeros(2), p, DT, 1000)
    assert e0 > 0.1
    assert abs(dyn.energy(x1, p) - e0) < 1e-8 * e0


@pytest.mark.parametrize("name,sign", [("inverted", -1.0), ("upright", +1.0)])
def test_motor2_dead_equilibrium_holds_2s(name, sign):
    af, p = _ideal(name)
    alpha_r, F, tau = motor2_dead_equilibrium(af)
    assert math.copysign(1.0, alpha_r) == sign  # SPEC §3: Inverted needs α_r < 0, Upright > 0
    assert abs(alpha_r) == pytest.approx(0.533, abs=0.002)
    x0 = dyn.rest_state((0, 0, -10), alpha=(alpha_r, 0.0))
    assert dyn.cog_in_tp(x0, p)[1] == pytest.approx(af.l / 2, abs=1e-12)
    xd = dyn.derivative(x0, F, tau, p)
    assert np.abs(xd[7:]).max() < 1e-12
    x = dyn.rk4_steps(x0, F, tau, p, DT, 2000)
    assert np.linalg.norm(x[0:3] - x0[0:3]) < 1e-6
    assert abs(x[13] - alpha_r) < 1e-6 and abs(x[14]) < 1e-6
    assert np.abs(dyn.quat_to_euler(x[3:7])).max() < 1e-6


def alpha_mode_jacobian(af, p, h=1e-6):
    """Central-difference Jacobian of (ω, α, α̇) ↦ (ω̇, α̇, α̈) at the motor-2-dead hover.

    Position, velocity and attitude are left out: uniform gravity and a
    body-fixed thrust make the internal and rotational dynamics independent of
    them, and keeping them would add long zero-eigenvalue Jordan chains that
    finite differences split into spurious ±ε^(1/k) roots.
    """
    alpha_r, F, tau = motor2_dead_equilibrium(af)
    x0 = dyn.rest_state((0, 0, -10), alpha=(alpha_r, 0.0))
    idx = [10, 11, 12, 13, 14, 15, 16]
    A = np.empty((7, 7))
    for j, i in enumerate(idx):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        A[:, j] = (dyn.derivative(xp, F, tau, p)[idx] - dyn.derivative(xm, F, tau, p)[idx]) / (2 * h)
    return A


def test_alpha_mode_unstable_on_inverted_stable_on_upright():
    af_i, p_i = _ideal("inverted")
    ev_i = np.linalg.eigvals(alpha_mode_jacobian(af_i, p_i))
    pole = ev_i.real.max()
    assert pole > 1.0  # an inverted pendulum in the thrust field
    paper = math.sqrt(af_i.m_F * af_i.d_F * G / af_i.J_F[0])  # Eq. 28–29
    assert pole < paper  # the paper drops the parallel-axis terms (docs/physics.md)

    af_u, p_u = _ideal("upright")
    ev_u = np.linalg.eigvals(alpha_mode_jacobian(af_u, p_u))
    assert ev_u.real.max() < 1e-6
    assert np.abs(ev_u.imag).max() > 1.0  # the hanging FP swings


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_angular_acceleration_right_after_motor_stops(k):
    """Table I of the paper: the lost motor's torque shows as ω̇ of opposite sign."""
    af, p = _ideal("inverted")
    F = np.full(4, af.M * G / 4)
    F[k - 1] = 0.0
    wd = dyn.derivative(dyn.rest_state((0, 0, -10)), F, np.zeros(2), p)[10:13]
    lost = {1: (0, -1, -1), 2: (-1, 0, 1), 3: (0, 1, -1), 4: (1, 0, 1)}[k]  # sign of −∂τ_b/∂F_k (SPEC §2)
    for axis in range(3):
        if lost[axis] == 0:
            assert abs(wd[axis]) < 1e-9
        else:
            assert math.copysign(1.0, wd[axis]) == lost[axis] and abs(wd[axis]) > 0.1


def _scripted_flight(fast: bool, seed: int):
    af = load_airframe("inverted")
    v = Vehicle(af, seed=seed)
    v._use_fast = fast
    rng = np.random.default_rng(seed)
    rows = []
    v.step(50)
    v.arm(True)
    for i in range(1500):
        if i < 1200 and i % 5 == 0:
            bias = 0.05 if i < 300 else -0.02
            v.set_command(np.clip(0.25 + bias + 0.02 * rng.normal(size=4), 0, 1), 0.3 * rng.normal(size=2))
        if i == 700:
            v.inject_failure(2)
        v.step_sample()
        rows.append(np.concatenate([v.x, v.act.thrust, v.act.torque, v.imu().accel,
                                    v.mocap().position, [v.t, v.landed, v.crashed]]))
    return np.array(rows), [(e.t, e.kind, e.detail) for e in v.events]


def test_vehicle_fast_path_equals_python_path():
    """The compiled step kernel gives the same flight, bit for bit, as the plain
    Python step: take-off, touchdown, crash, failure, override timeout, sensors."""
    fast, ev_fast = _scripted_flight(True, 3)
    slow, ev_slow = _scripted_flight(False, 3)
    kinds = {e[1] for e in ev_fast}
    assert {"takeoff", "landed", "crash", "failure", "override_timeout"} <= kinds
    assert ev_fast == ev_slow
    np.testing.assert_array_equal(fast, slow)


@pytest.mark.parametrize("name", AIRFRAMES)
def test_alpha_pole_at_level_hover_matches_two_body_closed_form(name):
    """Planar two-body linearisation (docs/physics.md): with μ = m_T m_F / (m_T + m_F),
    a = J_T + μ z_c², b = μ z_c z_f, c = J_F + μ z_f² (z_c = d_T, z_f = ∓d_F),
    λ² = −m_F z_f g (a + b) / (a c − b²). The paper's Eq. 28 is its μ → 0 limit."""
    af, p = _ideal(name)
    x0 = dyn.rest_state((0, 0, -10))
    F = np.full(4, af.M * G / 4)
    idx = [10, 11, 12, 13, 14, 15, 16]
    A = np.empty((7, 7))
    for j, i in enumerate(idx):
        xp, xm = x0.copy(), x0.copy()
        xp[i] += 1e-6
        xm[i] -= 1e-6
        A[:, j] = (dyn.derivative(xp, F, np.zeros(2), p)[idx] - dyn.derivative(xm, F, np.zeros(2), p)[idx]) / 2e-6
    ev = np.linalg.eigvals(A)
    mu = af.m_T * af.m_F / (af.m_T + af.m_F)
    zc, zf = af.d_T, af.fp_sign * af.d_F
    a, b, c = af.J_T[0] + mu * zc ** 2, mu * zc * zf, af.J_F[0] + mu * zf ** 2
    lam2 = -af.m_F * zf * G * (a + b) / (a * c - b * b)
    if name == "inverted":
        assert lam2 > 0 and ev.real.max() == pytest.approx(math.sqrt(lam2), rel=1e-5)
    else:
        assert lam2 < 0 and np.abs(ev.imag).max() == pytest.approx(math.sqrt(-lam2), rel=1e-5)
