"""Real-time latency and jitter of the pair sim-vehicle + t3link (no --lockstep), both real processes.

    python bench/bench_realtime.py [--duration 20] [--out bench/REALTIME.md]

What it measures, in one hover at -1 m (take-off, hold, landing):

- vehicle side (this file's ``--vehicle-side`` mode runs the real ``VehicleEndpoint`` with a
  recorder subclass; the physics, sockets and pacing are the shipped ones):
  * sample → command latency: wall time from sending a sample to receiving the override that
    echoes its ``time_usec``;
  * command age at each physics step: how many samples old the applied override's sample is
    (1 = it answers the sample just before: the newest possible in real time);
  * pacing: send time minus the wall-clock grid; grid moves (resyncs) and wall time lost;
- companion side (its JSONL log, ``cyc`` column, t3link.companion.CycleTiming): rx (read and
  parse), controller.update, send, latency from reading the sample to the override's sendto,
  skipped samples; the dt the controller sees (vehicle-time spacing of answered samples).

Writes a Markdown table with the machine, load average and date. Performance numbers go here,
never into tests.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------ vehicle side
def vehicle_side(gcs: int, companion: int, duration: float, out: str, truth: str) -> None:
    """Run the real endpoint with a recorder; dump the timings to ``out`` (npz) at exit."""
    import signal

    from t3link import protocol as P
    from t3link.airframe import load_airframe
    from sim_vehicle.mavlink_endpoint import VehicleEndpoint
    from sim_vehicle.truth_log import TruthLog
    from sim_vehicle.vehicle import Vehicle
    from pymavlink.dialects.v20 import common as mav

    class Recorder(VehicleEndpoint):
        def __init__(self, *a, **kw):
            super().__init__(*a, **kw)
            self.sent: dict[int, float] = {}  # time_usec -> monotonic send
            self.send_wall: list[float] = []
            self.latency: list[float] = []
            self.age: list[int] = []
            self._applied_usec = None

        def _take_sample(self):
            super()._take_sample()
            now = time.monotonic()
            self.sent[self._snapshot.time_usec] = now
            self.send_wall.append(now)

        def _advance(self):
            if self._applied_usec is not None and self._snapshot is not None:
                self.age.append(round((self._snapshot.time_usec - self._applied_usec) / 2000) + 1)
            super()._advance()

        def _on_override_timed(self, m, addr):
            sent = self.sent.pop(m.time_usec, None)
            if sent is not None:
                self.latency.append(time.monotonic() - sent)
                for k in [k for k in self.sent if k < m.time_usec]:
                    del self.sent[k]  # never answered (the companion took a newer one)
            if self.vehicle.armed:
                self._applied_usec = m.time_usec
            VehicleEndpoint._on_override(self, m, addr)

        _HANDLERS = {**VehicleEndpoint._HANDLERS,
                     mav.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: _on_override_timed}

    af = load_airframe("inverted")
    ep = Recorder(Vehicle(af, seed=0), [("127.0.0.1", gcs), ("127.0.0.1", companion)],
                  truth_log=TruthLog(truth))
    signal.signal(signal.SIGTERM, lambda *_: ep.stop())
    try:
        ep.run(duration)
    finally:
        ep.close()
        np.savez(out, latency=np.array(ep.latency), age=np.array(ep.age),
                 send_wall=np.array(ep.send_wall), dt=ep.sample_dt, resyncs=ep.resyncs,
                 time_lost=ep.time_lost, t=ep.vehicle.t)
    del P


# ------------------------------------------------------------------- bench
def _free_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(a, qs=(50, 90, 99, 99.9)) -> list[float]:
    a = np.asarray(a, float)
    return [float(np.percentile(a, q)) for q in qs] + [float(a.max())] if a.size else [float("nan")] * (len(qs) + 1)


def run(duration: float) -> dict:
    work = Path(tempfile.mkdtemp(prefix="bench_rt_"))
    cport, gport = _free_port(), _free_port()
    bin_ = Path(sys.executable).parent
    t3 = str(bin_ / "t3link") if (bin_ / "t3link").exists() else "t3link"
    clog = work / "companion.jsonl"
    load0 = os.getloadavg()
    comp = subprocess.Popen([t3, "--connect", f"udpin:127.0.0.1:{cport}", "--hold", "0,0,-1",
                             "--climb-speed", "0.75", "--land-speed", "0.6", "--duration", str(duration),
                             "--log", str(clog), "--timeout", "30"],
                            stdout=subprocess.DEVNULL, stderr=open(work / "t3link.err", "wb"))
    time.sleep(0.3)
    veh = subprocess.Popen([sys.executable, __file__, "--vehicle-side", str(gport), str(cport),
                            str(duration + 30), str(work / "vehicle.npz"), str(work / "truth.csv")],
                           stdout=subprocess.DEVNULL, stderr=open(work / "sim.err", "wb"))
    try:
        rc = comp.wait(duration + 60)
    finally:
        for p in (comp, veh):
            if p.poll() is None:
                p.terminate()
                p.wait(10)
    load1 = os.getloadavg()
    if rc != 0:
        raise SystemExit(f"t3link exited {rc}: {(work / 't3link.err').read_text()[-2000:]}")
    v = np.load(work / "vehicle.npz")
    from t3link.link import read_flight_log
    s, events = read_flight_log(clog)
    cyc = s["cyc"]
    fly = np.isin(s["phase"], ["takeoff", "hold", "land"])
    t = s["t"][fly]
    pace = np.diff(v["send_wall"])
    truth = np.genfromtxt(work / "truth.csv", delimiter=",", names=True)
    hold = (truth["t"] >= 3.0) & (truth["t"] <= duration)
    hold_err = np.sqrt(truth["x"][hold] ** 2 + truth["y"][hold] ** 2 + (truth["z"][hold] + 1) ** 2)
    alarms = [e["text"] for e in events if e["source"] == "controller"]
    return {
        "work": str(work), "load": (load0, load1), "duration": duration,
        "latency_ms": _pct(v["latency"] * 1e3), "answered": len(v["latency"]),
        "samples": len(v["send_wall"]), "age": np.bincount(np.clip(v["age"].astype(int), 0, 5)).tolist(),
        "pace_ms": _pct(np.abs(pace - float(v["dt"])) * 1e3), "resyncs": int(v["resyncs"]),
        "time_lost": float(v["time_lost"]), "vehicle_t": float(v["t"]),
        "rx_us": _pct(cyc[fly, 0]), "update_us": _pct(cyc[fly, 1]), "send_us": _pct(cyc[fly, 2]),
        "clat_ms": _pct(cyc[fly, 3] / 1e3), "log_us": _pct(cyc[fly, 4]),
        "skipped": int(cyc[fly, 5].sum()), "ctrl_dt_ms": _pct(np.diff(t) * 1e3),
        "hold_err_m": float(hold_err.max()), "crashed": bool(truth["crashed"].any()), "alarms": alarms,
    }


def table(r: dict) -> str:
    f = lambda xs, d=2: " | ".join(f"{x:.{d}f}" for x in xs)
    age = r["age"]
    n_age = max(1, sum(age))
    lines = [
        "# Real-time latency and jitter (sim-vehicle + t3link, real processes, no --lockstep)",
        "",
        f"Measured {_dt.datetime.now().strftime('%Y-%m-%d %H:%M')} on {describe()}; load average "
        f"{r['load'][0][0]:.2f} before, {r['load'][1][0]:.2f} after (other jobs were running). "
        f"`python bench/bench_realtime.py --duration {r['duration']:g}`: take-off to -1 m, hold, land; "
        f"{r['samples']} samples sent at 500 Hz, {r['answered']} answered.",
        "",
        "| quantity | p50 | p90 | p99 | p99.9 | max |",
        "|---|---|---|---|---|---|",
        f"| sample → command latency seen by the vehicle (ms) | {f(r['latency_ms'])} |",
        f"| companion: read sample → override sent (ms) | {f(r['clat_ms'])} |",
        f"| companion: rx, read + parse telemetry per cycle (µs) | {f(r['rx_us'], 0)} |",
        f"| companion: controller.update (µs) | {f(r['update_us'], 0)} |",
        f"| companion: pack + sendto the override (µs) | {f(r['send_us'], 0)} |",
        f"| companion: write the log line (µs) | {f(r['log_us'], 0)} |",
        f"| dt the controller sees (ms, vehicle time) | {f(r['ctrl_dt_ms'])} |",
        f"| vehicle pacing: \\|send interval − 2 ms\\| (ms) | {f(r['pace_ms'])} |",
        "",
        "- Command age at each physics step (samples; 1 = answers the sample just before, the newest "
        "possible in real time): " + ", ".join(f"{k}: {100 * c / n_age:.1f} %" for k, c in enumerate(age) if c)
        + " (5 = 5 or more).",
        f"- Samples the companion skipped (newest wins when behind): {r['skipped']}.",
        f"- Vehicle grid moves (loop late by more than one sample): {r['resyncs']}, wall time lost "
        f"{r['time_lost']:.3f} s over {r['vehicle_t']:.1f} s of vehicle time.",
        f"- Flight: hold error max {r['hold_err_m'] * 100:.1f} cm (t ≥ 3 s, truth), crashed: {r['crashed']}, "
        f"controller announcements (false alarms): {r['alarms'] or 'none'}.",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "--vehicle-side":
        g, c, d, out, truth = argv[1:6]
        vehicle_side(int(g), int(c), float(d), out, truth)
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="s of flight before landing")
    ap.add_argument("--out", default=str(REPO / "bench" / "REALTIME.md"))
    args = ap.parse_args(argv)
    r = run(args.duration)
    text = table(r)
    print(text)
    print(json.dumps({k: v for k, v in r.items() if k != "alarms"}, default=float)[:2000])
    Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
