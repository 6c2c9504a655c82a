"""The rerun web viewer page loads in a real headless Chromium (Debian's, via Playwright)
and shows a recording written by mission.telemetry_rerun: a non-blank screenshot and the
viewer's canvas. The rerun server (a wrapper with a child) is stopped by process group."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path
from urllib.parse import quote

import numpy as np
import pytest

from mission.telemetry_rerun import RerunTelemetry, frames_from_truth
from t3link.airframe import load_airframe
from t3link.trajectory import Trajectory

CHROMIUM = "/usr/bin/chromium"
pytestmark = pytest.mark.skipif(not Path(CHROMIUM).exists() or shutil.which("rerun") is None,
                                reason="needs Debian's chromium and the rerun CLI")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.2)
    return False


def _synthetic_truth(n=400, dt=0.01):
    t = np.arange(n) * dt
    z = -1.5 + 0.1 * np.sin(t)
    cols = {"t": t, "x": 0.2 * np.sin(t), "y": 0.1 * np.cos(t), "z": z, "roll": 0.1 * np.sin(3 * t),
            "pitch": 0.05 * np.cos(2 * t), "yaw": 0.2 * t, "alpha_r": -0.5 * np.clip(t - 2, 0, 1),
            "alpha_p": 0.0 * t, "motor_ok": np.where(t < 2, 15, 13)}
    for i in range(1, 5):
        cols[f"F{i}"] = np.where((i == 2) & (t >= 2), 0.0, 3.2)
    return cols


def test_web_viewer_shows_recording(tmp_path):
    from playwright.sync_api import sync_playwright

    rrd = tmp_path / "telemetry.rrd"
    rt = RerunTelemetry(load_airframe("inverted"), files=[rrd])
    for f in frames_from_truth(_synthetic_truth(), Trajectory({"z": -1.5})):
        rt.log(f)
    rt.close()
    grpc, web = _free_port(), _free_port()
    proc = subprocess.Popen(["rerun", "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc),
                             "--web-viewer-port", str(web), str(rrd)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        assert _wait_port(web, 30) and _wait_port(grpc, 30), "rerun server did not come up"
        url = f"http://127.0.0.1:{web}/?url={quote(f'rerun+http://127.0.0.1:{grpc}/proxy', safe='')}"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"], headless=True)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(url, timeout=60_000)
                page.wait_for_selector("canvas", timeout=60_000)
                time.sleep(10)  # NOTES.md: the viewer needs ~10 s to load the bundle and render
                shot = tmp_path / "viewer.png"
                page.screenshot(path=str(shot))
                n_canvas = page.evaluate("document.querySelectorAll('canvas').length")
                box = page.evaluate("(() => { const c = document.querySelector('canvas');"
                                    " return [c.width, c.height]; })()")
            finally:
                browser.close()
        assert n_canvas >= 1
        assert box[0] > 300 and box[1] > 300
        import matplotlib.image as mpimg
        img = mpimg.imread(shot)[..., :3]
        assert img.std() > 0.03, "screenshot is blank"
        colours = np.unique((img[::7, ::7].reshape(-1, 3) * 255).astype(int) // 8, axis=0)
        assert len(colours) > 40, f"screenshot has only {len(colours)} colour bins: nothing drawn"
        os.replace(shot, Path(os.environ.get("T3_VIEWER_SHOT", str(shot))))
    finally:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)
        # the wrapper's child is in the same group: give it 5 s to go, then kill it
        left = _group_members(proc.pid)
        end = time.monotonic() + 5
        while left and time.monotonic() < end:
            time.sleep(0.2)
            left = _group_members(proc.pid)
        if left:
            os.killpg(proc.pid, signal.SIGKILL)
            time.sleep(0.5)
            left = _group_members(proc.pid)
        assert not left, f"rerun processes left behind: {left}"


def _group_members(pgid: int) -> list[str]:
    out = subprocess.run(["ps", "-e", "-o", "pid=,pgid=,stat="], capture_output=True, text=True).stdout
    return [ln.split()[0] for ln in out.splitlines()
            if len(ln.split()) == 3 and ln.split()[1] == str(pgid) and not ln.split()[2].startswith("Z")]
