"""Open-loop replay (sim_vehicle.replay): semantics, file format, errors, CLI process."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from t3link.airframe import G, load_airframe
from sim_vehicle.replay import OUTPUT_COLUMNS, ReplayError, main, parse_init, read_inputs, replay

HEADER = "t,F1,F2,F3,F4,tau_r,tau_p\n"


@pytest.fixture(scope="module")
def af():
    return load_airframe("inverted")


def _write(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def test_switch_between_grid_points_is_exact(af):
    """Climb at net −g for 0.1234 s, then free fall: the switch lies between
    1 ms grid points and RK4 is exact for constant acceleration, so z matches
    the closed form to rounding."""
    up = af.M * G / 2  # per rotor: total 2Mg, net acceleration g upwards
    T1, T = 0.1234, 0.5
    inputs = np.array([[0.0, up, up, up, up, 0, 0], [T1, 0, 0, 0, 0, 0, 0], [T, 9, 9, 9, 9, 5, 5]])
    out = replay(inputs, af, dt=1e-3, rate=100.0)
    t = out[:, 0]
    v1, z1 = -G * T1, -10.0 - 0.5 * G * T1 ** 2
    z = np.where(t <= T1, -10.0 - 0.5 * G * t ** 2, z1 + v1 * (t - T1) + 0.5 * G * (t - T1) ** 2)
    np.testing.assert_allclose(out[:, 3], z, atol=1e-11)
    np.testing.assert_allclose(out[:, [1, 2, 4, 5, 6, 7, 8]], 0.0, atol=1e-12)  # last row not applied


def test_samples_rate_and_init(af):
    h = af.M * G / 4
    inputs = np.array([[0.0, h, h, h, h, 0, 0], [0.255, h, h, h, h, 0, 0]])
    out = replay(inputs, af, dt=1e-3, rate=200.0, init={"alpha_r": 0.1, "alpha_p": -0.2})
    assert out.shape == (52, len(OUTPUT_COLUMNS))
    np.testing.assert_allclose(out[:, 0], np.arange(52) / 200.0, atol=1e-12)
    np.testing.assert_allclose(out[0, 1:], [0, 0, -10, 0, 0, 0, 0.1, -0.2], atol=1e-15)
    assert np.abs(out[-1, 7:9] - [0.1, -0.2]).max() > 1e-4  # a bent joint in thrust moves


def test_step_size_converges(af):
    h = af.M * G / 4
    inputs = np.array([[0, h, h, h, h, 0, 0], [0.1, h + 0.3, h, h - 0.2, h, 0.1, 0.05], [0.5, 0, 0, 0, 0, 0, 0]])
    coarse = replay(inputs, af, dt=1e-3)
    fine = replay(inputs, af, dt=1e-4)
    assert np.abs(coarse - fine).max() < 1e-6


@pytest.mark.parametrize("bad,match", [
    (np.array([[0, 1, 1, 1, 1, 0, 0], [0.1, 1, 1, 1, 1, 0, 0], [0.1, 1, 1, 1, 1, 0, 0]]), "increase strictly"),
    (np.array([[0, 1, 1, 1, 1, 0, 0], [0.1, 1, np.nan, 1, 1, 0, 0]]), "column 'F2'"),
    (np.zeros((2, 6)), r"\(N, 7\)"),
])
def test_bad_arrays(af, bad, match):
    with pytest.raises(ReplayError, match=match):
        replay(bad, af)


def test_bad_options(af):
    ok = np.array([[0, 1, 1, 1, 1, 0, 0], [0.1, 1, 1, 1, 1, 0, 0]])
    with pytest.raises(ReplayError, match="dt"):
        replay(ok, af, dt=0.0)
    with pytest.raises(ReplayError, match="rate"):
        replay(ok, af, rate=-1)
    with pytest.raises(ReplayError, match="alpha_q"):
        parse_init("alpha_q=1")
    with pytest.raises(ReplayError, match="number"):
        parse_init("alpha_r=abc")
    assert parse_init(" alpha_r=-0.5, alpha_p=0.25 ") == {"alpha_r": -0.5, "alpha_p": 0.25}


def test_read_inputs_any_column_order(tmp_path):
    p = _write(tmp_path / "in.csv", "tau_p,t,F4,F3,F2,F1,tau_r,note\n0.5,0,4,3,2,1,0.25,x\n0,1,0,0,0,0,0,y\n")
    np.testing.assert_array_equal(read_inputs(p), [[0, 1, 2, 3, 4, 0.25, 0.5], [1, 0, 0, 0, 0, 0, 0]])


@pytest.mark.parametrize("text,match", [
    (None, "not found"),
    ("", "empty file"),
    ("t,F1,F2,F3\n0,1,1,1\n", "missing column.*F4, tau_r, tau_p"),
    (HEADER + "0,1,1,1,1,0,0\n0.2,1,1,1,1,0,0\n0.1,1,1,1,1,0,0\n", "increase strictly"),
    (HEADER + "0,1,1,1,1,0,0\n0.2,1,1,nan,1,0,0\n", "column 'F3'.*NaN"),
    (HEADER + "0,1,1,1,1,0,zero\n", "not a number"),
    (HEADER, "no data rows"),
])
def test_cli_errors_are_clear_and_lose_nothing(tmp_path, capsys, text, match):
    src = tmp_path / "in.csv"
    if text is not None:
        _write(src, text)
    out = _write(tmp_path / "states.csv", "previous good result\n")
    rc = main([str(src), "--airframe", "inverted", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("sim-vehicle replay: error:")
    import re
    assert re.search(match, err), err
    assert out.read_text() == "previous good result\n"  # the old output is untouched


def test_cli_bad_airframe(tmp_path, capsys):
    src = _write(tmp_path / "in.csv", HEADER + "0,1,1,1,1,0,0\n0.1,1,1,1,1,0,0\n")
    rc = main([str(src), "--airframe", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o.csv")])
    assert rc == 2 and "airframe file not found" in capsys.readouterr().err
    assert not (tmp_path / "o.csv").exists()


def test_module_cli_end_to_end(tmp_path, af):
    """`python -m sim_vehicle.replay` in a real process writes the documented CSV."""
    h = af.M * G / 4
    src = _write(tmp_path / "in.csv", HEADER + f"0,{h},{h},{h},{h},0,0\n0.1,{h + 0.2},{h},{h},{h},0.05,0\n0.3,0,0,0,0,0,0\n")
    out = tmp_path / "states.csv"
    proc = subprocess.run([sys.executable, "-m", "sim_vehicle.replay", str(src), "--airframe", "upright",
                           "--out", str(out), "--rate", "50", "--dt", "0.0005", "--init", "alpha_r=0.1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(OUTPUT_COLUMNS)
    data = np.loadtxt(out, delimiter=",", skiprows=1)
    assert data.shape == (16, 9)
    expected = replay(read_inputs(src), load_airframe("upright"), dt=5e-4, rate=50.0, init={"alpha_r": 0.1})
    np.testing.assert_allclose(data, expected, rtol=1e-10, atol=1e-11)
