"""Command-line arguments of `sim-vehicle`, `sim-vehicle replay` and `t3link`.

What a newcomer meets first: every numeric option is checked by argparse (exit 2,
the option named, no traceback), --help says what exists and the defaults, error
messages give plain numbers and count file lines one way, and the airframe's
physical doubt (Table II's inertias) is said once, in one line.
Real processes (`python -m sim_vehicle`, the `t3link` script) where the behaviour
is the process's; in process where it is a function's.
"""
from __future__ import annotations

import io
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import free_udp_port
from t3link.airframe import AirframeWarning, load_airframe
from sim_vehicle.messages import Origin, geodetic
from sim_vehicle.replay import ReplayError, main as replay_main, read_inputs, replay

HEADER = "t,F1,F2,F3,F4,tau_r,tau_p\n"
ROW = ",1,1,1,1,0,0\n"


def _run(argv, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def _sim(*args, timeout=60) -> subprocess.CompletedProcess:
    """`python -m sim_vehicle` on free ports for a short real-time run; ``args`` come last
    (argparse: the last value wins, so a case's --duration overrides the 0.05 s here)."""
    ports = ["--gcs", f"127.0.0.1:{free_udp_port()}", "--companion", f"127.0.0.1:{free_udp_port()}"]
    return _run([sys.executable, "-m", "sim_vehicle", *ports, "--duration", "0.05", *args], timeout)


def _t3link(*args, timeout=30) -> subprocess.CompletedProcess:
    """`t3link` listening on a free port where no vehicle is, giving up after 0.3 s."""
    exe = Path(sys.executable).with_name("t3link")
    return _run([str(exe), "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "0.3", *args],
                timeout)


# ------------------------------------------------------------ sim-vehicle options
@pytest.mark.parametrize("args, name", [
    (["--yaw", "nan"], "--yaw"),
    (["--yaw", "inf"], "--yaw"),
    (["--yaw", "-inf"], "--yaw"),
    (["--yaw", "north"], "--yaw"),
    (["--origin", "91,8.5,488"], "--origin"),
    (["--origin", "-90.5,8.5,488"], "--origin"),
    (["--origin", "47.4,181,488"], "--origin"),
    (["--origin", "47.4,-180.5,488"], "--origin"),
    (["--origin", "47.4,8.5,nan"], "--origin"),
    (["--origin", "nan,8.5,488"], "--origin"),
    (["--duration", "0"], "--duration"),
    (["--duration", "-5"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--duration", "inf"], "--duration"),
    (["--log-rate", "0"], "--log-rate"),
    (["--log-rate", "nan"], "--log-rate"),
    (["--log-rate", "inf"], "--log-rate"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "1.5"], "--seed"),
    (["--fail", "motor2@1e999"], "--fail"),
    (["--fail", "motor2@-1"], "--fail"),
    (["--fail", "motor2@nan"], "--fail"),
    (["--fail", "motor2@inf"], "--fail"),
    (["--param", "COM_OVR_TIMEOUT=nan"], "--param"),
    (["--param", "COM_OVR_TIMEOUT=inf"], "--param"),
    (["--param", "COM_OVR_TIMEOUT=1e999"], "--param"),
])
def test_sim_vehicle_numeric_options_are_checked_by_argparse(args, name):
    r = _sim(*args)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    assert f"argument {name}" in r.stderr and "Traceback" not in r.stderr, r.stderr[-800:]


@pytest.mark.parametrize("args", [
    ["--yaw", "-725.5", "--origin=-33.9,151.2,0", "--fail", "motor2@0.01", "--param", "COM_OVR_TIMEOUT=0.5",
     "--seed", "12345678901234567890"],
    ["--origin", "90,180,0"],     # the edges of the ranges are accepted and fly:
    ["--origin=-90,-180,-20"],  # at a pole every longitude is the same place
])
def test_sim_vehicle_valid_extremes_run_and_exit_0(args):
    r = _sim("--quiet", "--duration", "0.1", *args)
    assert r.returncode == 0, r.stderr[-800:]
    assert r.stderr == "", r.stderr[-800:]


@pytest.mark.parametrize("origin, east", [(Origin(90.0, 180.0, 0.0), 0.001), (Origin(-90.0, -180.0, 0.0), -0.02),
                                          (Origin(47.0, 179.99999, 0.0), 5.0), (Origin(0.0, -180.0, 0.0), -5.0)])
def test_geodetic_longitude_stays_in_range(origin, east):
    """Near a pole or the antimeridian the flat-earth longitude is wrapped to [−180, 180):
    GLOBAL_POSITION_INT's int32 lon (degE7) cannot overflow whatever the origin."""
    lat, lon = geodetic(0.0, east, origin)
    assert -180.0 <= lon < 180.0 and abs(lat) <= 90.0
    assert abs(round(lon * 1e7)) < 2 ** 31


def test_geodetic_unchanged_away_from_the_edges():
    lat, lon = geodetic(100.0, -50.0, Origin())
    assert lat == pytest.approx(47.397742 + 100.0 / 6_378_137.0 * 180 / np.pi)
    assert 8.5 < lon < 8.545594


# ------------------------------------------------------------ sim-vehicle --help
def test_sim_vehicle_help_shows_the_replay_subcommand():
    r = _run([sys.executable, "-m", "sim_vehicle", "--help"])
    assert r.returncode == 0
    usage = r.stdout.split("\n\n", 1)[0]
    assert usage.startswith("usage: sim-vehicle [options]"), usage
    assert "sim-vehicle replay INPUTS.csv" in usage, usage
    description = r.stdout.split("\n\n", 1)[1].split("\noptions:\n", 1)[0]
    assert "sim-vehicle replay --help" in description, description


# ------------------------------------------------------------ replay messages
def _replay_error(tmp_path, capsys, text: str) -> str:
    src = tmp_path / "in.csv"
    src.write_text(text, encoding="utf-8")
    rc = replay_main([str(src), "--out", str(tmp_path / "out.csv")])
    err = capsys.readouterr().err
    assert rc == 2 and not (tmp_path / "out.csv").exists()
    assert "np.float64" not in err and "data row" not in err and "Traceback" not in err, err
    return err.strip()


def test_replay_time_order_error_has_plain_numbers_and_file_lines(tmp_path, capsys):
    # line 1 header, line 2 t=0, line 3 blank (skipped but counted), line 4 t=1, line 5 t=0.5
    err = _replay_error(tmp_path, capsys, HEADER + "0" + ROW + "\n1" + ROW + "0.5" + ROW)
    assert err == (f"sim-vehicle replay: error: line 5 of {tmp_path / 'in.csv'}: t must increase strictly; "
                   "t = 0.5 comes after t = 1.0 (line 4)"), err


@pytest.mark.parametrize("text, expected", [
    (HEADER + "0" + ROW + "0.2,1,1,nan,1,0,0\n", "line 3 of {src}, column 'F3': nan (NaN or infinite)"),
    (HEADER + "0" + ROW + "0.1,1,inf,1,1,0,0\n", "line 3 of {src}, column 'F2': inf (NaN or infinite)"),
    (HEADER + "0,1,1,1,1,0,zero\n", "line 2 of {src}, column 'tau_p': not a number: 'zero'"),
    (HEADER + "0" + ROW + "0.1,1,1\n", "line 3 of {src}: 3 fields, the header has 7"),
])
def test_replay_file_errors_count_lines_one_way(tmp_path, capsys, text, expected):
    err = _replay_error(tmp_path, capsys, text)
    assert err == "sim-vehicle replay: error: " + expected.format(src=tmp_path / "in.csv"), err


def test_replay_array_errors_have_plain_numbers():
    af = load_airframe("inverted")
    bad = np.array([[0, 1, 1, 1, 1, 0, 0], [0.25, 1, 1, 1, 1, 0, 0], [0.125, 1, 1, 1, 1, 0, 0]])
    with pytest.raises(ReplayError) as exc:
        replay(bad, af)
    assert str(exc.value) == "row 3 of inputs: t must increase strictly; t = 0.125 comes after t = 0.25 (row 2)"
    bad[1, 4] = np.nan
    with pytest.raises(ReplayError, match=r"^row 2 of inputs, column 'F4': nan \(NaN or infinite\)$"):
        replay(bad, af)


def test_replay_reads_good_files_with_blank_lines(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text(HEADER + "\n0" + ROW + "\n\n0.5" + ROW, encoding="utf-8")
    np.testing.assert_array_equal(read_inputs(src)[:, 0], [0.0, 0.5])


# ------------------------------------------------------------ t3link options
@pytest.mark.parametrize("args, name", [
    (["--timeout", "-1"], "--timeout"),
    (["--timeout", "0"], "--timeout"),
    (["--timeout", "nan"], "--timeout"),
    (["--timeout", "inf"], "--timeout"),
    (["--duration", "-5"], "--duration"),
    (["--duration", "0"], "--duration"),
    (["--duration", "nan"], "--duration"),
    (["--climb-speed", "0"], "--climb-speed"),
    (["--climb-speed", "inf"], "--climb-speed"),
    (["--land-speed", "-0.3"], "--land-speed"),
    (["--land-speed", "nan"], "--land-speed"),
    (["--yaw", "nan"], "--yaw"),
])
def test_t3link_numeric_options_are_checked_by_argparse(args, name):
    r = _t3link(*args)
    assert r.returncode == 2, (r.returncode, r.stderr[-800:])
    assert f"argument {name}" in r.stderr and "Traceback" not in r.stderr, r.stderr[-800:]


def test_t3link_help_shows_the_speed_defaults():
    from t3link.cli import build_parser
    text = " ".join(build_parser().format_help().split())  # unwrap argparse's line breaks
    assert "mean take-off speed, m/s (default 0.5)" in text, text
    assert "mean landing speed, m/s (default 0.3)" in text, text


# ------------------------------------------------------------ the airframe warning
def test_format_airframe_warnings_says_the_doubt_once_in_one_line():
    from t3link.airframe import format_airframe_warnings
    buf = io.StringIO()
    with warnings.catch_warnings(record=True) as escaped:
        warnings.simplefilter("always")
        with format_airframe_warnings("prog", stream=buf):
            af = load_airframe("inverted")
            warnings.warn("something else", DeprecationWarning)
    assert af.name == "T3-Inverted"
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1, lines
    line = lines[0]
    assert line.startswith("prog: warning: ") and "inverted.toml" in line, line
    assert "J_T = [0.002, 0.002, 0.01] and J_F = [0.014, 0.014, 0.04]" in line, line
    assert line.count("triangle inequality") == 1, line
    # the airframe's doubt is not also raised as a Python warning; other warnings pass through
    assert [w.category for w in escaped] == [DeprecationWarning]


def test_format_airframe_warnings_quiet_and_silent_cases():
    from t3link.airframe import format_airframe_warnings
    buf = io.StringIO()
    with format_airframe_warnings("prog", stream=buf, show=False):
        load_airframe("upright")
    with format_airframe_warnings("prog", stream=buf):
        warnings.warn("one doubt", AirframeWarning)
        warnings.warn("one doubt", AirframeWarning)  # the same doubt twice is said once
    assert buf.getvalue() == "prog: warning: one doubt\n"


def _warning_lines(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if "triangle inequality" in ln]


def test_sim_vehicle_says_the_airframe_warning_once():
    r = _sim()
    assert r.returncode == 0, r.stderr[-800:]
    lines = _warning_lines(r.stdout + r.stderr)
    assert len(lines) == 1 and lines[0].startswith("sim-vehicle: warning: "), lines
    assert _warning_lines(_sim("--quiet").stderr) == []  # --quiet: nothing but errors


def test_replay_says_the_airframe_warning_once_without_python_source(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text(HEADER + "0" + ROW + "0.05" + ROW, encoding="utf-8")
    r = _run([sys.executable, "-m", "sim_vehicle", "replay", str(src), "--out", str(tmp_path / "o.csv")])
    assert r.returncode == 0, r.stderr
    lines = _warning_lines(r.stdout + r.stderr)
    assert len(lines) == 1 and lines[0].startswith("sim-vehicle replay: warning: "), lines
    assert "replay.py" not in r.stderr and "load_airframe" not in r.stderr, r.stderr


def test_t3link_says_the_airframe_warning_once():
    r = _t3link()
    assert r.returncode == 3, r.stderr[-800:]  # no vehicle: it started, loaded the airframe, gave up
    lines = _warning_lines(r.stderr)
    assert len(lines) == 1 and lines[0].startswith("t3link: warning: "), r.stderr
