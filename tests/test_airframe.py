"""Airframe files: the shipped ones load; a bad file is one clear error naming the key."""
import warnings

import pytest

from t3link.airframe import (SHIPPED_AIRFRAMES, AirframeError, AirframeWarning, airframe_path,
                             load_airframe)


def _write(tmp_path, text: str):
    p = tmp_path / "af.toml"
    p.write_text(text)
    return p


BASE = airframe_path("inverted").read_text()


@pytest.mark.parametrize("name", SHIPPED_AIRFRAMES)
def test_shipped_airframes_load_with_table_ii_values(name):
    with pytest.warns(AirframeWarning, match="triangle inequality"):
        af = load_airframe(name)
    assert af.layout == name
    assert (af.m_T, af.m_F, af.d_T, af.d_F, af.l, af.F_max) == (0.389, 0.921, 0.02, 0.21, 0.15, 12.9)
    assert af.M == pytest.approx(1.31)
    assert af.servo.joint_limit > 0.53  # the fail-safe equilibria need |α| ≈ 0.53 rad


def test_missing_key_is_named(tmp_path):
    text = "\n".join(line for line in BASE.splitlines() if not line.startswith("d_F"))
    with pytest.raises(AirframeError, match="missing key 'd_F'"):
        load_airframe(_write(tmp_path, text))


def test_wrong_type_is_named(tmp_path):
    with pytest.raises(AirframeError, match="'m_T' must be a number"):
        load_airframe(_write(tmp_path, BASE.replace("m_T = 0.389", 'm_T = "heavy"')))


@pytest.mark.parametrize("old,new,key", [("m_F = 0.921", "m_F = -0.921", "m_F"),
                                          ("l = 0.15", "l = 0.0", "'l'"),
                                          ("tau = 0.02", "tau = 0.0", "rotor.tau"),
                                          ("J_T = [0.002, 0.002, 0.01]", "J_T = [0.002, 0.002]", "J_T")])
def test_non_physical_values_are_refused(tmp_path, old, new, key):
    assert old in BASE
    with pytest.raises(AirframeError, match=key):
        load_airframe(_write(tmp_path, BASE.replace(old, new)))


def test_unknown_key_in_a_table_is_refused(tmp_path):
    with pytest.raises(AirframeError, match="unknown key.*torqe_max"):
        load_airframe(_write(tmp_path, BASE.replace("torque_max = 4.0", "torqe_max = 4.0")))


def test_physically_valid_inertia_gives_no_warning(tmp_path):
    text = BASE.replace("J_T = [0.002, 0.002, 0.01]", "J_T = [0.002, 0.002, 0.0035]") \
               .replace("J_F = [0.014, 0.014, 0.04]", "J_F = [0.014, 0.014, 0.02]")
    with warnings.catch_warnings():
        warnings.simplefilter("error", AirframeWarning)
        af = load_airframe(_write(tmp_path, text))
    assert af.J_T == (0.002, 0.002, 0.0035)


def test_missing_file_and_bad_toml_are_clear(tmp_path):
    with pytest.raises(AirframeError, match="not found.*shipped airframes"):
        load_airframe(tmp_path / "nope.toml")
    with pytest.raises(AirframeError, match="not valid TOML"):
        load_airframe(_write(tmp_path, "m_T = = 1"))


def test_too_weak_rotors_are_refused(tmp_path):
    with pytest.raises(AirframeError, match="F_max"):
        load_airframe(_write(tmp_path, BASE.replace("F_max = 12.9", "F_max = 3.0")))


def test_unknown_top_level_key_is_refused(tmp_path):
    with pytest.raises(AirframeError, match="unknown key.*F_mx"):
        load_airframe(_write(tmp_path, BASE.replace("F_max = 12.9", "F_max = 12.9\nF_mx = 3")))
