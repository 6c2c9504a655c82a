"""Physics performance: plant RK4 steps/s, Vehicle.step steps/s, real-time factors.

    python bench/bench_physics.py [--seconds 2] [--lockstep-seconds 10] [--no-write]

Prints one table and writes it, dated, into bench/BENCHMARKS.md (the section
between the ``bench_physics`` markers is replaced). Rows:

- plant, fast scalar form (``dynamics.rk4_steps``: compiled loop, no allocation);
- plant, one ``dynamics.rk4_step`` call per step (adds Python→numba dispatch);
- plant, the matrix form as it was before the rewrite (``_derivative_matrix_form``
  in the same RK4, compiled) — the side-by-side "before";
- MuJoCo 1 kHz RK4 step of the same airframe (tests/mujoco_t3.py), for scale;
- ``Vehicle.step(1000)`` (actuators, ground/crash check, sensor history) through
  the compiled kernel and through the plain Python path (``_use_fast = False``);
- ``Vehicle.step_sample()`` + ``imu()`` per IMU sample (what the endpoint does);
- lockstep over real UDP: ``sim-vehicle --lockstep --airborne`` as a process,
  answered by a trivial open-loop responder (hover thrust, no controller) that
  echoes each HIGHRES_IMU's time_usec in SET_ACTUATOR_CONTROL_TARGET.

The real-time factor at 1 kHz physics is steps/s ÷ 1000. Single process, one
core each; the machine may be shared, so numbers are a lower bound.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import os
import re
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from t3link import protocol as proto  # noqa: E402  (MAVLINK20 before pymavlink)
from t3link.airframe import G, load_airframe  # noqa: E402
from sim_vehicle import dynamics as dyn  # noqa: E402
from sim_vehicle.vehicle import Vehicle  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

__all__ = ["main"]

DT = 1e-3  # s, physics step (1 kHz)
MARK_BEGIN = "<!-- bench_physics:begin -->"
MARK_END = "<!-- bench_physics:end -->"


@njit(cache=True)
def _rk4_matrix_form(x, F, tau, p, dt, n):
    """The pre-rewrite plant step: RK4 over the allocating matrix-form derivative."""
    for _ in range(n):
        k1 = dyn._derivative_matrix_form(x, F, tau, p)
        k2 = dyn._derivative_matrix_form(x + 0.5 * dt * k1, F, tau, p)
        k3 = dyn._derivative_matrix_form(x + 0.5 * dt * k2, F, tau, p)
        k4 = dyn._derivative_matrix_form(x + dt * k3, F, tau, p)
        x = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        x[3:7] /= np.sqrt(np.sum(x[3:7] ** 2))
    return x


def _rate(fn, n_per_call: int, seconds: float) -> float:
    """Calls ``fn`` until ``seconds`` have passed (after one warm-up call); steps/s."""
    fn()
    calls, t0 = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        el = time.perf_counter() - t0
        if el >= seconds:
            return calls * n_per_call / el


def _plant_inputs():
    af = load_airframe("inverted")
    p = dyn.params_from_airframe(af)
    x = dyn.rest_state((0, 0, -10), alpha=(0.05, -0.03))
    h = af.M * G / 4
    return af, p, x, np.array([h + 0.01, h, h - 0.01, h]), np.array([0.01, -0.01])


def bench_plant(seconds: float) -> list[tuple[str, float]]:
    af, p, x, F, tau = _plant_inputs()
    rows = [("plant RK4, fast scalar form, compiled loop (rk4_steps)",
             _rate(lambda: dyn.rk4_steps(x, F, tau, p, DT, 1000), 1000, seconds))]

    def per_call():
        y = x
        for _ in range(1000):
            y = dyn.rk4_step(y, F, tau, p, DT)
    rows.append(("plant RK4, one rk4_step call per step", _rate(per_call, 1000, seconds)))
    rows.append(("plant RK4, BEFORE: matrix form (allocating), compiled loop",
                 _rate(lambda: _rk4_matrix_form(x.copy(), F, tau, p, DT, 200), 200, seconds)))
    try:
        import mujoco
        from mujoco_t3 import build_model, validation_airframe
        model = build_model(validation_airframe(af), timestep=DT)
        data = mujoco.MjData(model)
        data.qpos[0:3] = (0, 0, -10)
        data.ctrl[:] = [*F, *tau]
        rows.append((f"MuJoCo {mujoco.__version__} RK4 step, same airframe (mj_step nstep=1000)",
                     _rate(lambda: mujoco.mj_step(model, data, nstep=1000), 1000, seconds)))
    except Exception as exc:  # MuJoCo is a test extra; the bench still runs without it
        rows.append((f"MuJoCo: not measured ({type(exc).__name__})", float("nan")))
    return rows


def _hover_vehicle(fast: bool) -> Vehicle:
    af = load_airframe("inverted")
    v = Vehicle(af, airborne=True, position=(0, 0, -50), command_timeout=1e9)
    v._use_fast = fast
    v.set_command(np.full(4, af.hover_thrust / af.F_max), [0.0, 0.0])
    return v


def bench_vehicle(seconds: float) -> list[tuple[str, float]]:
    rows = []
    for fast, label in ((True, "compiled kernel"), (False, "plain Python per-step path (_use_fast = False)")):
        v = _hover_vehicle(fast)
        rows.append((f"Vehicle.step(1000), {label}", _rate(lambda: v.step(1000), 1000, seconds)))
    v = _hover_vehicle(True)

    def per_sample():
        for _ in range(100):
            v.step_sample()
            v.imu()
    rows.append((f"Vehicle.step_sample() + imu(), {v.steps_per_sample} steps/sample",
                 _rate(per_sample, 100 * v.steps_per_sample, seconds)))
    return rows


def bench_lockstep(vehicle_seconds: float) -> tuple[str, float, str]:
    """Real-time factor of ``sim-vehicle --lockstep`` against a trivial responder over UDP."""
    from pymavlink.dialects.v20 import common as mav
    af = load_airframe("inverted")
    comp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    comp.bind(("127.0.0.1", 0))
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # absorbs the GCS stream
    gcs.bind(("127.0.0.1", 0))
    cmd = [sys.executable, "-m", "sim_vehicle", "--lockstep", "--airborne", "--start", "0,0,-20",
           "--duration", str(vehicle_seconds), "--quiet",
           "--gcs", f"127.0.0.1:{gcs.getsockname()[1]}", "--companion", f"127.0.0.1:{comp.getsockname()[1]}"]
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    link = mav.MAVLink(None, proto.VEHICLE_SYSID, proto.COMPANION_COMPID)
    parser = mav.MAVLink(None, 0, 0)
    hover = [af.hover_thrust / af.F_max] * 4 + [0.0, 0.0, 0.0, 0.0]
    comp.settimeout(0.5)
    answered, t_first, t_last, last_usec = 0, None, None, 0
    try:
        while proc.poll() is None:
            try:
                data, addr = comp.recvfrom(65535)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_msgId() != mav.MAVLINK_MSG_ID_HIGHRES_IMU:
                    continue
                if t_first is None:
                    t_first = time.perf_counter()
                out = mav.MAVLink_set_actuator_control_target_message(m.time_usec, 0, 1, 1, hover)
                comp.sendto(out.pack(link), addr)
                answered += 1
                last_usec = m.time_usec
                t_last = time.perf_counter()
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        comp.close()
        gcs.close()
    if t_first is None or answered < 10:
        return ("lockstep over UDP: no samples answered", float("nan"),
                (proc.stderr.read() or b"").decode(errors="replace")[-300:])
    sim_t = (last_usec / 1e6) if last_usec else vehicle_seconds
    wall = t_last - t_first
    return (f"lockstep over UDP, sim-vehicle process + trivial responder ({answered} samples)",
            sim_t / wall, "")


def _table(rows, lock) -> str:
    lines = ["| path | steps/s | real-time factor at 1 kHz |", "|---|---:|---:|"]
    for name, rate in rows:
        lines.append(f"| {name} | {rate:,.0f} | {rate / 1000:,.0f}× |" if np.isfinite(rate)
                     else f"| {name} | — | — |")
    name, rtf, err = lock
    lines.append(f"| {name} | {rtf * 1000:,.0f} | {rtf:,.1f}× |" if np.isfinite(rtf)
                 else f"| {name} | — | — ({err.strip()[:120]}) |")
    return "\n".join(lines)


def _write(md: Path, section: str) -> None:
    text = md.read_text(encoding="utf-8") if md.exists() else "# Benchmarks\n"
    block = f"{MARK_BEGIN}\n{section}\n{MARK_END}"
    if MARK_BEGIN in text and MARK_END in text:
        text = re.sub(re.escape(MARK_BEGIN) + ".*?" + re.escape(MARK_END), lambda _: block, text, flags=re.S)
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    md.write_text(text, encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="wall time per in-process row, s")
    ap.add_argument("--lockstep-seconds", type=float, default=10.0, help="vehicle time of the lockstep run, s")
    ap.add_argument("--no-write", action="store_true", help="print only, do not touch BENCHMARKS.md")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    rows = bench_plant(args.seconds) + bench_vehicle(args.seconds)
    lock = bench_lockstep(args.lockstep_seconds)
    date = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    section = (f"## Physics ({date}, `python bench/bench_physics.py`)\n\n"
               f"Machine: {describe()}. Physics step 1 ms (RK4); in-process rows single-threaded.\n\n"
               + _table(rows, lock))
    print(section)
    if not args.no_write:
        _write(ROOT / "bench" / "BENCHMARKS.md", section)
    return 0


if __name__ == "__main__":
    sys.exit(main())
