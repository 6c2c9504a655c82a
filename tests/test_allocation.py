"""Signal converter: ranks, exact inversion over the envelope, signs against the simulator."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sim_vehicle import dynamics as dyn
from t3link.airframe import G, load_airframe
from t3link.allocation import (COL_D1, COL_D2, AllocationError, a_aug, allocate, configuration_for)
from t3link.geometry import alpha_for_cog, cog_offset, reaction_ratio

AIRFRAMES = ("inverted", "upright")
SINGLE = [{1}, {2}, {3}, {4}]
ADJACENT = [{1, 2}, {2, 3}, {3, 4}, {1, 4}]
OPPOSITE = [{1, 3}, {2, 4}]


@pytest.fixture(scope="module", params=AIRFRAMES)
def af(request):
    return load_airframe(request.param)


def _matrix(af, failed, F_T=12.0):
    return a_aug(af, F_T)[:, list(configuration_for(failed).columns)]


def test_nominal_matrix_is_paper_A0(af):
    l, bk = af.l, af.b_over_k
    A0 = np.array([[0, l, 0, -l], [l, 0, -l, 0], [bk, -bk, bk, -bk], [1, 1, 1, 1]])
    np.testing.assert_allclose(_matrix(af, set()), A0)


@pytest.mark.parametrize("failed", SINGLE + ADJACENT)
def test_rank_four_for_single_and_adjacent(af, failed):
    assert np.linalg.matrix_rank(_matrix(af, failed)) == 4


@pytest.mark.parametrize("failed", OPPOSITE)
def test_opposite_pairs_are_rank_three_and_refused(af, failed):
    A = a_aug(af, 12.0)
    cols = [m - 1 for m in (1, 2, 3, 4) if m not in failed] + [COL_D1, COL_D2]
    assert np.linalg.matrix_rank(A[:, cols]) == 3
    with pytest.raises(AllocationError, match="opposite"):
        configuration_for(failed)


def test_mode_numbers_follow_the_paper():
    assert [configuration_for({k}).mode for k in (1, 2, 3, 4)] == [2, 1, 2, 1]
    assert configuration_for({2}).cog_columns == (COL_D2,)
    assert configuration_for({1}).cog_columns == (COL_D1,)


def test_eq20_closed_form_for_motor_2(af):
    """Paper Eq. 20 (with the arm in the τ_3 term of row 4, SPEC §3)."""
    u = np.array([0.05, -0.03, 0.02, 12.0])
    res = allocate(af, u, configuration_for({2}))
    t1, t2, t3, FT = u
    l, kb = af.l, 1 / af.b_over_k
    expect_F = [t2 / (2 * l) + kb * t3 / 4 + FT / 4, 0.0, -t2 / (2 * l) + kb * t3 / 4 + FT / 4, -kb * t3 / 2 + FT / 2]
    expect_d2 = t1 / FT - l * kb * t3 / (2 * FT) + l / 2
    np.testing.assert_allclose(res.thrust, expect_F, atol=1e-12)
    assert res.cog[1] == pytest.approx(expect_d2, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(failed=st.sampled_from([set()] + SINGLE + ADJACENT),
       tau=st.tuples(*[st.floats(-0.3, 0.3)] * 2), yaw=st.floats(-0.05, 0.05),
       thrust=st.floats(0.7, 1.3), airframe=st.sampled_from(AIRFRAMES))
def test_inverse_reproduces_u_over_the_envelope(failed, tau, yaw, thrust, airframe):
    af = load_airframe(airframe)
    u = np.array([tau[0], tau[1], yaw, thrust * af.M * G])
    res = allocate(af, u, configuration_for(failed))
    if not res.yielded:  # inside the thrust envelope the inverse is exact
        np.testing.assert_allclose(res.achieved, u, atol=1e-9)
    assert np.all(res.thrust >= 0) and np.all(res.thrust <= af.F_max)
    for k in failed:
        assert res.thrust[k - 1] == 0.0


def test_saturation_never_negative_and_yaw_yields_first(af):
    u = np.array([0.0, 0.0, 2.0, af.M * G])  # a yaw demand no rotor set can give
    res = allocate(af, u, configuration_for(set()))
    assert np.all(res.thrust >= 0)
    assert res.yielded[0] == "yaw"
    np.testing.assert_allclose(res.achieved[[0, 1, 3]], u[[0, 1, 3]], atol=1e-6)


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_fail_safe_equilibrium_signs_against_the_simulator(af, motor):
    """The allocator's hover solution for motor k dead, put into the full plant, is an equilibrium."""
    cfg = configuration_for({motor})
    res = allocate(af, np.array([0.0, 0.0, 0.0, af.M * G]), cfg)
    ar, ap = alpha_for_cog(af, *res.cog)
    np.testing.assert_allclose(cog_offset(af, ar, ap)[:2], res.cog, atol=1e-12)
    p = dyn.params_from_airframe(af, joint_effects=False)
    x = dyn.rest_state((0, 0, -10), alpha=(ar, ap))
    l = af.l
    tau = np.array([-l * (res.thrust[1] - res.thrust[3]), -l * (res.thrust[0] - res.thrust[2])])
    xd = dyn.derivative(x, res.thrust, tau, p)
    assert np.abs(xd).max() < 1e-9
    np.testing.assert_allclose(dyn.cog_in_tp(x, p)[:2], res.cog, atol=1e-12)
    if motor == 2:  # SPEC §3: the sign of α flips between the layouts
        assert np.sign(ar) == (-1 if af.layout == "inverted" else 1)
        assert abs(ar) == pytest.approx(0.53, abs=0.01)


def test_reaction_ratio_matches_the_plant(af):
    """κ: with no external torque a small servo swing turns the TP by κ·Δα."""
    p = dyn.params_from_airframe(af, joint_effects=False, gravity=0.0)
    x = dyn.rest_state((0, 0, -10))
    for _ in range(100):
        x = dyn.rk4_step(x, np.zeros(4), np.array([-0.02, 0.0]), p, 1e-3)
    kappa_sim = dyn.quat_to_euler(x[3:7])[0] / x[13]
    assert kappa_sim == pytest.approx(reaction_ratio(af, 0.0), rel=0.03)
