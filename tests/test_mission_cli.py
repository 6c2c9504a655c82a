"""`t3-mission` arguments and messages: a bad value is one line naming the option and the
rule, exit 2, before anything starts (no process, no folder); --rerun spawn without a
display is refused up front; the monitor's port in use and its status line; help texts;
the airframe warning as one line. Real processes and sockets, each test a few seconds."""
from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from mission.cli import build_parser, main
from conftest import monitor_against_vehicle

T3M = [sys.executable, "-m", "mission"]


def _env(**kw) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    env.update(kw)
    return env


def _t3m(args, timeout=60, **env):
    return subprocess.run(T3M + args, capture_output=True, text=True, timeout=timeout, env=_env(**env))


def _one_line(err: str) -> str:
    # the airframe's known triangle-inequality warnings are one "warning: …" line each
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("warning: ")]
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("args,needle", [
    (["--fail-at", "nan"], "--fail-at: must be a finite number >= 0 s, got 'nan'"),
    (["--fail-at", "-1"], "--fail-at: must be a finite number >= 0"),
    (["--duration", "inf"], "--duration: must be a finite number > 0 s"),
    (["--duration", "0"], "--duration: must be a finite number > 0 s"),
    (["--seed", "-3"], "--seed: must be an integer >= 0, got '-3'"),
    (["--seed", "1.5"], "--seed: expected an integer >= 0"),
])
def test_run_bad_override_is_one_line_exit_2_and_nothing_starts(tmp_path, capsys, args, needle):
    with pytest.raises(SystemExit) as exc:
        main(["run", "motor3", "--runs-dir", str(tmp_path)] + args)
    assert exc.value.code == 2
    assert needle in _one_line(capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args,needle", [
    (["--after", "-1"], "--after: must be a finite number > 0 s, got '-1'"),
    (["--after", "nan"], "--after: must be a finite number > 0 s, got 'nan'"),
    (["--per-motor", "0"], "--per-motor: must be an integer >= 1"),
    (["--seed", "-1"], "--seed: must be an integer >= 0"),
    (["--motors", "1,7"], "--motors: each must be 1..4"),
    (["--window", "5,2"], "--window: need finite 0 < T0 < T1"),
    (["--airframe", "nope"], "nope"),
])
def test_campaign_bad_option_is_one_line_exit_2_no_folder(tmp_path, capsys, args, needle):
    try:
        code = main(["campaign", "--out", str(tmp_path), "--per-motor", "1"] + args)
    except SystemExit as exc:  # argparse's type checks
        code = exc.code
    assert code == 2
    line = _one_line(capsys.readouterr().err)
    assert needle in line and "Traceback" not in line
    assert list(tmp_path.iterdir()) == []


def test_run_spawn_without_display_is_refused_up_front(tmp_path):
    """No display: exit 2 with one clear line within seconds, no run folder, no process."""
    t0 = time.monotonic()
    p = _t3m(["run", "motor3", "--duration", "10", "--fail-at", "8", "--rerun", "spawn",
              "--runs-dir", str(tmp_path)], timeout=60)
    assert p.returncode == 2, p.stderr
    assert "--rerun spawn needs a display" in _one_line(p.stderr)
    assert time.monotonic() - t0 < 30
    assert list(tmp_path.iterdir()) == []


def test_monitor_spawn_without_display_is_refused(tmp_path):
    p = _t3m(["monitor", "--connect", "udpin:127.0.0.1:0", "--duration", "2"], timeout=60)
    assert p.returncode == 2, p.stderr
    assert "needs a display; use --rerun serve" in _one_line(p.stderr).replace(
        " (DISPLAY / WAYLAND_DISPLAY is not set)", "")


def test_monitor_with_dead_viewer_stops_on_ctrl_c(tmp_path):
    """A display that does not exist: the spawned viewer dies, the monitor goes on, and one
    Ctrl-C stops it within a few seconds (before the fix close() never returned)."""
    from mission.runner import free_udp_port
    port = free_udp_port()
    mon = subprocess.Popen(T3M + ["monitor", "--connect", f"udpin:127.0.0.1:{port}", "--rerun", "spawn"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                           env=_env(DISPLAY=":97"), start_new_session=True)
    try:
        deadline = time.monotonic() + 40
        line = mon.stdout.readline()  # "listening on ..." once the sinks are set up
        assert "listening on" in line, line
        time.sleep(0.5)
        mon.send_signal(signal.SIGINT)
        out, err = mon.communicate(timeout=max(1.0, min(20.0, deadline - time.monotonic())))
    finally:
        if mon.poll() is None:
            os.killpg(mon.pid, signal.SIGKILL)
            mon.wait(timeout=10)
    assert mon.returncode == 3, err  # stopped, no vehicle heard
    assert "no vehicle heard" in err and "Traceback" not in err


def test_monitor_port_in_use_is_one_line_exit_2():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        p = _t3m(["monitor", "--connect", f"udpin:127.0.0.1:{port}", "--rerun", "save:/dev/null",
                  "--duration", "1"], timeout=60)
    assert p.returncode == 2, p.stderr
    line = _one_line(p.stderr)
    assert f"cannot listen on udpin:127.0.0.1:{port}: Address already in use" in line


def test_run_dir_that_cannot_be_made_is_one_line_exit_2(capsys):
    code = main(["run", "motor3", "--duration", "14", "--run-dir", "/proc/x/run", "--quiet"])
    assert code == 2
    assert "cannot create the run folder /proc/x/run" in _one_line(capsys.readouterr().err)


def test_monitor_status_line_without_companion_and_not_a_tty(tmp_path):
    """A vehicle alone: the status says the companion is not heard (no made-up 'mode
    nominal'); piped stdout gets newline-terminated lines, no carriage returns."""
    code, out, err = monitor_against_vehicle(["--rerun", f"save:{tmp_path / 'm.rrd'}", "--duration", "4"])
    assert code == 0, err
    assert "\r" not in out
    status = [ln for ln in out.splitlines() if ln.startswith("t ")]
    assert len(status) >= 2, out
    assert all("companion: not heard" in ln and "mode " not in ln for ln in status), status
    assert "disarmed" in status[-1] and "on the ground" in status[-1]
    # the airframe warning: at most one line each, never Python's source-line dump
    assert "warnings.warn" not in err and "AirframeWarning" not in err


def test_status_text_crash_and_mode():
    import numpy as np

    from mission.monitor import TelemetryState, status_text
    st = TelemetryState(armed=True, landed=False)
    assert "companion: not heard" in status_text(st) and "in the air" in status_text(st)
    st.mode_seen, st.mode = True, 1
    assert "mode mode1" in status_text(st)
    st.crashed, st.crash_text = True, "CRASH: tilt 85 deg (t=9.1 s)"
    st.motor_ok = np.array([True, True, False, True])
    assert "CRASHED (CRASH: tilt 85 deg (t=9.1 s))" in status_text(st) and "ooXo" in status_text(st)


def test_progress_line_tty_and_pipe():
    import io

    from mission.progress import ProgressLine
    buf = io.StringIO()
    pl = ProgressLine(buf)  # StringIO is not a TTY
    pl.update("a")
    pl.update("b")
    assert buf.getvalue() == "a\nb\n"
    buf = io.StringIO()
    pl = ProgressLine(buf, tty=True)
    pl.update("long line")
    pl.update("short")
    pl.end()
    assert buf.getvalue() == "\rlong line\rshort    \n"


def test_help_texts():
    p = build_parser()
    sub = p._subparsers._group_actions[0].choices
    for name in ("campaign", "monitor", "run", "list"):
        assert sub[name].description, name
    ch = sub["campaign"].format_help().split("options:")[1]
    assert "(default: 0)" in ch.split("--seed N")[1].split("--")[0]
    assert "inverted | upright" in ch.split("--airframe AIRFRAME")[1].split("--")[0]
    assert "(default: inverted)" in sub["monitor"].format_help()


def test_airframe_warning_is_one_line(capsys):
    import warnings

    from mission.cli import install_warning_format
    from t3link.airframe import AirframeWarning
    with warnings.catch_warnings():
        install_warning_format()
        for _ in range(3):
            warnings.warn("inverted.toml: inertia 'J_T' breaks the triangle inequality", AirframeWarning)
    err = capsys.readouterr().err
    assert err == "warning: inverted.toml: inertia 'J_T' breaks the triangle inequality\n"


def test_airframe_warnings_of_one_file_are_one_line(tmp_path):
    p = _t3m(["run", "motor3", "--seed", "-1"], timeout=60)  # argparse: before any load
    assert p.returncode == 2 and "warning" not in p.stderr
    p = _t3m(["campaign", "--after", "nan", "--out", str(tmp_path)], timeout=60)
    assert p.returncode == 2 and "warning" not in p.stderr
    p = _t3m(["campaign", "--window", "5,2", "--airframe", "inverted", "--out", str(tmp_path)])
    assert p.returncode == 2
    p = _t3m(["monitor", "--connect", "udpin:127.0.0.1:0", "--rerun", "save:/dev/null",
              "--duration", "0.5"])
    warn = [ln for ln in p.stderr.splitlines() if "triangle" in ln]
    assert len(warn) == 1 and warn[0].startswith("warning: ") and "J_T" in warn[0] and "J_F" in warn[0], p.stderr
