"""Live telemetry and recordings in rerun (rerun-sdk 0.41).

:class:`RerunTelemetry` takes one :class:`Frame` at a time — from MAVLink
telemetry (runner, monitor) or from truth rows (in process, or replaying a
finished run) — and logs it with a blueprint that opens laid out:

- left: a 3D view in the world frame (NED, ``ViewCoordinates.RIGHT_HAND_Z_DOWN``)
  with the TP (arms and rotors), one thrust arrow per rotor (length ∝ thrust,
  pointing along the thrust, i.e. −z_TP), a dead motor drawn red, the FP at its
  true relative attitude (R_TF = R_x(−α_r) R_y(−α_p), SPEC §2), the whole-
  vehicle CoG, the flown path and the reference point; under it the event log;
- right: time-series panels like the paper's figures: TP roll/pitch/yaw and
  x/y/z (reference red, tracking blue), the four motor thrusts, α_r and α_p,
  and the companion's mode.

Entity paths (tests check them): ``world/vehicle/tp``, ``world/vehicle/tp/arms``,
``world/vehicle/tp/rotors``, ``world/vehicle/tp/thrust``, ``world/vehicle/tp/fp``,
``world/vehicle/tp/fp/body``, ``world/vehicle/tp/cog``, ``world/path``,
``world/reference``, ``plots/attitude/{roll,pitch,yaw}/track``, ``plots/attitude/yaw/ref``,
``plots/position/{x,y,z}/{ref,track}``, ``plots/motors/m{1..4}``,
``plots/alpha/{alpha_r,alpha_p}``, ``plots/mode``, ``events``.
Timeline: ``vehicle_time`` (a duration, s of vehicle time).

Sinks: ``spawn`` (a native viewer), ``serve`` (gRPC server + web viewer; the
URL is printed), ``save:FILE`` (an .rrd), and any number of extra files
(the runner always writes ``telemetry.rrd`` into the run folder).
"""
from __future__ import annotations

import math
import os
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from t3link.airframe import Airframe
from t3link.rotations import euler_to_quat, quat_to_euler

__all__ = ["Frame", "RerunTelemetry", "RerunUnavailable", "blueprint", "parse_rerun_mode",
           "check_rerun_mode", "spawn_problem", "frames_from_truth", "ENTITY_PATHS", "TIMELINE",
           "FLUSH_TIMEOUT"]

TIMELINE = "vehicle_time"
FLUSH_TIMEOUT = 3.0  # s: the longest close() waits for a sink (a dead live viewer must not hang a run)
RED = (220, 40, 40)
BLUE = (40, 80, 200)
GREY = (120, 120, 120)
GREEN = (40, 170, 60)
ENTITY_PATHS = (
    "world/vehicle/tp", "world/vehicle/tp/arms", "world/vehicle/tp/rotors",
    "world/vehicle/tp/thrust", "world/vehicle/tp/fp", "world/vehicle/tp/fp/body",
    "world/vehicle/tp/cog", "world/path", "world/reference",
    "plots/attitude/roll/track", "plots/attitude/pitch/track",
    "plots/attitude/yaw/ref", "plots/attitude/yaw/track",
    *(f"plots/position/{a}/{k}" for a in "xyz" for k in ("ref", "track")),
    *(f"plots/motors/m{i}" for i in range(1, 5)),
    "plots/alpha/alpha_r", "plots/alpha/alpha_p", "plots/mode", "events",
)


@dataclass
class Frame:
    """One moment of the vehicle, SI units, NED / FRD."""
    t: float  # s, vehicle time
    position: np.ndarray  # m, TP CoG
    quaternion: np.ndarray  # TP attitude, w, x, y, z
    alpha: np.ndarray = field(default_factory=lambda: np.zeros(2))  # rad, α_r, α_p
    thrust: np.ndarray = field(default_factory=lambda: np.zeros(4))  # N per rotor, as produced
    motor_ok: np.ndarray = field(default_factory=lambda: np.ones(4, dtype=bool))
    reference: np.ndarray | None = None  # x, y, z (m), yaw (rad)
    mode: int | None = None  # companion mode (0 nominal)


def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _quat_of_matrix(R: np.ndarray) -> np.ndarray:
    """x, y, z, w (rerun's order) of a rotation matrix."""
    tr = np.trace(R)
    if tr > 0:
        s = 2 * math.sqrt(tr + 1)
        w, x, y, z = s / 4, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2 * math.sqrt(1 + R[i, i] - R[j, j] - R[k, k])
        v = np.zeros(3)
        v[i] = s / 4
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        w = (R[k, j] - R[j, k]) / s
        x, y, z = v
    return np.array([x, y, z, w])


def parse_rerun_mode(mode: str) -> tuple[str, str | None]:
    """``spawn`` | ``serve`` | ``save:FILE`` -> (kind, file). ValueError otherwise."""
    if mode in ("spawn", "serve"):
        return mode, None
    if mode.startswith("save:") and len(mode) > 5:
        return "save", mode[5:]
    raise ValueError(f"--rerun: expected spawn, serve or save:FILE, got {mode!r}")


class RerunUnavailable(ValueError):
    """The requested live sink cannot work here (e.g. ``spawn`` without a display)."""


def spawn_problem(env: Mapping[str, str] | None = None) -> str | None:
    """Why ``--rerun spawn`` cannot open a window here, or None. On Linux the
    native viewer (winit) needs X11 (DISPLAY) or Wayland (WAYLAND_DISPLAY /
    WAYLAND_SOCKET); without them it starts and exits at once."""
    env = os.environ if env is None else env
    if sys.platform.startswith("linux") and not any(
            env.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return ("--rerun spawn needs a display (DISPLAY / WAYLAND_DISPLAY is not set); "
                "use --rerun serve (web viewer) or --rerun save:FILE")
    return None


def _listening(port: int, host: str = "127.0.0.1") -> bool:
    """A TCP server accepts on ``host:port`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex((host, port)) == 0


def check_rerun_mode(mode: str) -> tuple[str, str | None]:
    """:func:`parse_rerun_mode` plus the checks that can be done before anything
    starts (a display for ``spawn``). Raises ValueError with one clear line."""
    kind, path = parse_rerun_mode(mode)
    if kind == "spawn":
        problem = spawn_problem()
        if problem:
            raise RerunUnavailable(problem)
    return kind, path


def blueprint() -> rrb.Blueprint:
    """The layout the viewer opens with: 3D view + event log | paper-like plots."""
    def ts(name: str, origin: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin=origin)

    plots = rrb.Grid(
        ts("TP roll [deg]", "plots/attitude/roll"), ts("TP pitch [deg]", "plots/attitude/pitch"),
        ts("TP yaw [deg]", "plots/attitude/yaw"),
        ts("x [m]", "plots/position/x"), ts("y [m]", "plots/position/y"),
        ts("z [m] (NED)", "plots/position/z"),
        ts("motor thrust [N]", "plots/motors"), ts("relative attitude α [deg]", "plots/alpha"),
        ts("companion mode", "plots/mode"),
        grid_columns=3, name="Like the paper's figures")
    left = rrb.Vertical(
        rrb.Spatial3DView(name="T³ vehicle (NED)", origin="world"),
        rrb.TextLogView(name="events", origin="events"),
        row_shares=[4, 1])
    return rrb.Blueprint(rrb.Horizontal(left, plots, column_shares=[2, 3]), collapse_panels=True)


class RerunTelemetry:
    """Logs :class:`Frame` s of one vehicle to rerun.

    ``mode``: None (files only), ``spawn``, ``serve`` or ``save:FILE``;
    ``files``: more .rrd files to write at the same time; ``rate``: Hz of
    vehicle time at which frames are logged (the rest are dropped: the viewer
    needs no more, the file stays small); ``path_rate``: Hz of path redraws.
    """

    def __init__(self, airframe: Airframe, mode: str | None = None,
                 files: Sequence[str | Path] = (), rate: float = 50.0, path_rate: float = 2.0,
                 name: str = "t3link", grpc_port: int | None = None, web_port: int | None = None):
        self.af = airframe
        self.rate = rate
        self.path_rate = path_rate
        self.url: str | None = None  # gRPC URL when serving
        self.viewer_url: str | None = None  # web viewer page when serving
        self._next_t = -1e9
        self._next_path_t = -1e9
        self._path: list[np.ndarray] = []
        self._dead_logged: set[int] = set()
        self._warned: set[str] = set()
        self.rec = rr.RecordingStream("t3link", make_default=False)
        self.rec.send_recording_name(name)
        sinks = [rr.FileSink(str(f)) for f in files]
        for f in files:
            Path(f).parent.mkdir(parents=True, exist_ok=True)
        kind, path = parse_rerun_mode(mode) if mode else (None, None)
        if kind == "save":
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(path))
        elif kind == "spawn":
            problem = spawn_problem()
            if problem:
                raise RerunUnavailable(problem)
            # start a native viewer (detached) for *this* recording: the module-level rr.spawn
            # without recording= looks at the global recording, which nobody rr.init'ed, and
            # silently does nothing. The viewer listens on `port`; our GrpcSink streams to it
            # (set_sinks below replaces any sink spawn(connect=True) would have added).
            port = grpc_port or 9876
            exe = Path(sys.executable).with_name("rerun")
            rr.spawn(port=port, connect=False, recording=self.rec,
                     executable_path=str(exe) if exe.exists() else None)
            # spawn() waits (a few s) for the viewer to listen; one that died at once (no usable
            # display, no GPU) is reported here, and the run goes on with its files only
            if _listening(port):
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
            else:
                self._warn(f"rerun: the spawned viewer is not listening on port {port} (it could "
                           "not open a window?); going on without a live viewer, the files are "
                           "written")
        elif kind == "serve":
            port = grpc_port or 9876
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=port))
            self.url = f"rerun+http://127.0.0.1:{port}/proxy"
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        if kind == "serve":
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=self.url)
            self.viewer_url = f"http://127.0.0.1:{web_port or 9090}/?url={quote(self.url, safe='')}"
        self._log_static()

    # ---------------------------------------------------------------- setup
    def _fp_cog_local(self) -> np.ndarray:
        """FP CoG in the FP frame, from the joint centre O_c (m)."""
        sign = -1.0 if self.af.layout == "inverted" else 1.0
        return np.array([0.0, 0.0, sign * self.af.d_F])

    def _log_static(self) -> None:
        af, rec = self.af, self.rec
        l = af.l
        self._rotors = np.array([[l, 0, 0], [0, -l, 0], [-l, 0, 0], [0, l, 0]], dtype=float)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        rec.log("world/vehicle/tp/arms",
                rr.LineStrips3D([[self._rotors[0], self._rotors[2]], [self._rotors[1], self._rotors[3]]],
                                radii=0.008, colors=[GREY]), static=True)
        rec.log("world/vehicle/tp/joint", rr.Points3D([[0, 0, af.d_T]], radii=0.012, colors=[GREY]),
                static=True)
        c = self._fp_cog_local()
        rec.log("world/vehicle/tp/fp/body",
                rr.Boxes3D(centers=[c], half_sizes=[[0.035, 0.03, 0.05]],
                           colors=[(200, 160, 60)], fill_mode="solid"), static=True)
        rec.log("world/vehicle/tp/fp/link", rr.LineStrips3D([[[0, 0, 0], c]], radii=0.005,
                                                             colors=[GREY]), static=True)
        # series styles: red reference, blue tracking, as in the paper
        for group, names in (("attitude", ("roll", "pitch", "yaw")), ("position", "xyz")):
            for a in names:
                if group == "position" or a == "yaw":  # the TP roll/pitch target is the companion's
                    rec.log(f"plots/{group}/{a}/ref", rr.SeriesLines(colors=[RED], names=["reference"]),
                            static=True)
                rec.log(f"plots/{group}/{a}/track", rr.SeriesLines(colors=[BLUE], names=["tracking"]),
                        static=True)
        colors = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189)]
        for i in range(4):
            rec.log(f"plots/motors/m{i + 1}", rr.SeriesLines(colors=[colors[i]], names=[f"motor {i + 1}"]),
                    static=True)
        rec.log("plots/alpha/alpha_r", rr.SeriesLines(colors=[BLUE], names=["α_r"]), static=True)
        rec.log("plots/alpha/alpha_p", rr.SeriesLines(colors=[(255, 127, 14)], names=["α_p"]), static=True)
        rec.log("plots/mode", rr.SeriesLines(colors=[GREEN], names=["mode"]), static=True)

    # ------------------------------------------------------------- logging
    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """A line in the event log (failure injected, mode switch, crash, ...)."""
        self.rec.set_time(TIMELINE, duration=float(t))
        self.rec.log("events", rr.TextLog(text, level=level))

    def log(self, f: Frame, force: bool = False) -> bool:
        """Log one frame if it is due (``rate``); True if it was logged."""
        if not force and f.t < self._next_t:
            return False
        self._next_t = f.t + 1.0 / self.rate
        rec = self.rec
        rec.set_time(TIMELINE, duration=float(f.t))
        q = np.asarray(f.quaternion, dtype=float)
        q = q / np.linalg.norm(q)
        pos = np.asarray(f.position, dtype=float)
        rec.log("world/vehicle/tp", rr.Transform3D(translation=pos,
                                                   quaternion=rr.Quaternion(xyzw=[q[1], q[2], q[3], q[0]])))
        ok = np.asarray(f.motor_ok, dtype=bool)
        colors = [BLUE if o else RED for o in ok]
        rec.log("world/vehicle/tp/rotors",
                rr.Points3D(self._rotors, radii=[0.03 if o else 0.04 for o in ok], colors=colors,
                            labels=[f"M{i + 1}" + ("" if o else " DEAD") for i, o in enumerate(ok)],
                            show_labels=True))
        thrust = np.asarray(f.thrust, dtype=float)
        vec = np.zeros((4, 3))
        vec[:, 2] = -0.4 * thrust / self.af.F_max  # along −z_TP; 0.4 m at F_max
        rec.log("world/vehicle/tp/thrust", rr.Arrows3D(vectors=vec, origins=self._rotors,
                                                       colors=[GREEN if o else RED for o in ok],
                                                       radii=0.008))
        a_r, a_p = (float(v) for v in f.alpha)
        R_TF = _rot_x(-a_r) @ _rot_y(-a_p)  # FP relative to TP (SPEC §2)
        rec.log("world/vehicle/tp/fp", rr.Transform3D(translation=[0.0, 0.0, self.af.d_T],
                                                      quaternion=rr.Quaternion(xyzw=_quat_of_matrix(R_TF))))
        # whole CoG in the TP frame (CM lumped): m_F at O_c + R_TF c_F, m_T at the origin
        fp = np.array([0.0, 0.0, self.af.d_T]) + R_TF @ self._fp_cog_local()
        m_c = getattr(self.af, "m_C", 0.0) or 0.0
        cog = (self.af.m_F * fp + m_c * np.array([0.0, 0.0, self.af.d_T])) / (self.af.m_T + self.af.m_F + m_c)
        rec.log("world/vehicle/tp/cog", rr.Points3D([cog], radii=0.02, colors=[(250, 0, 250)],
                                                    labels=["CoG"], show_labels=False))
        roll, pitch, yaw = quat_to_euler(q)
        deg = 180.0 / math.pi
        ref = f.reference
        if ref is not None:
            rec.log("world/reference", rr.Points3D([ref[:3]], radii=0.025, colors=[RED]))
            # yaw near its reference (no ±180° jumps in the plot)
            yaw_plot = ref[3] + (yaw - ref[3] + math.pi) % (2 * math.pi) - math.pi
            for a, v in zip(("x", "y", "z"), ref[:3]):
                rec.log(f"plots/position/{a}/ref", rr.Scalars(float(v)))
            rec.log("plots/attitude/yaw/ref", rr.Scalars(float(ref[3]) * deg))
        else:
            yaw_plot = yaw
        for a, v in (("roll", roll), ("pitch", pitch), ("yaw", yaw_plot)):
            rec.log(f"plots/attitude/{a}/track", rr.Scalars(v * deg))
        for a, v in zip(("x", "y", "z"), pos):
            rec.log(f"plots/position/{a}/track", rr.Scalars(float(v)))
        for i in range(4):
            rec.log(f"plots/motors/m{i + 1}", rr.Scalars(float(thrust[i])))
        rec.log("plots/alpha/alpha_r", rr.Scalars(a_r * deg))
        rec.log("plots/alpha/alpha_p", rr.Scalars(a_p * deg))
        if f.mode is not None:
            rec.log("plots/mode", rr.Scalars(float(f.mode)))
        for i, o in enumerate(ok):
            if not o and i not in self._dead_logged:
                self._dead_logged.add(i)
                self.event(f.t, f"motor {i + 1} reads dead", "WARN")
        if f.t >= self._next_path_t or force:
            self._next_path_t = f.t + 1.0 / self.path_rate
            self._path.append(pos.copy())
            rec.set_time(TIMELINE, duration=float(f.t))
            rec.log("world/path", rr.LineStrips3D([np.array(self._path)], radii=0.004, colors=[BLUE]))
        return True

    def flush(self, timeout: float = FLUSH_TIMEOUT) -> None:
        """Flush at most ``timeout`` s; a sink that cannot take the data (a live
        viewer that died or never started) is reported once, never waited on."""
        try:
            self.rec.flush(timeout_sec=timeout)
        except Exception as exc:  # rerun raises RuntimeError on a timeout or a dead gRPC peer
            self._warn(f"rerun: the live viewer did not take the data ({exc}); "
                       "the files are written anyway")

    def close(self, timeout: float = FLUSH_TIMEOUT) -> None:
        """Flush (bounded by ``timeout`` s) and close every sink (files get their
        footer). Never blocks for ever and never raises for a dead live viewer."""
        try:
            self.flush(timeout)
        finally:
            try:
                self.rec.disconnect()  # gives a gRPC sink that never connected ~5 s, then drops it
            except Exception as exc:
                self._warn(f"rerun: closing the sinks failed: {exc}")

    def _warn(self, msg: str) -> None:
        if msg not in self._warned:
            self._warned.add(msg)
            print(f"warning: {msg}", file=sys.stderr, flush=True)


def frames_from_truth(truth: Mapping[str, np.ndarray], traj=None,
                      switches: Iterable = ()) -> Iterable[Frame]:
    """Frames from the truth table (``truth.csv`` columns), with the reference
    of ``traj`` and the mode from the companion's ``switches`` if given."""
    t = np.asarray(truth["t"])
    ref = traj.sample(t) if traj is not None else None
    sw = sorted(switches, key=lambda s: s.t)
    k, mode = 0, 0 if sw or traj is not None else None
    ok_col = np.asarray(truth.get("motor_ok", np.full(t.size, 15)), dtype=int)
    for i in range(t.size):
        while k < len(sw) and sw[k].t <= t[i]:
            mode = sw[k].mode
            k += 1
        yield Frame(
            t=float(t[i]),
            position=np.array([truth["x"][i], truth["y"][i], truth["z"][i]]),
            quaternion=euler_to_quat(truth["roll"][i], truth["pitch"][i], truth["yaw"][i]),
            alpha=np.array([truth["alpha_r"][i], truth["alpha_p"][i]]),
            thrust=np.array([truth[f"F{j}"][i] for j in range(1, 5)]),
            motor_ok=np.array([(ok_col[i] >> j) & 1 == 1 for j in range(4)]),
            reference=None if ref is None else ref[i],
            mode=mode)
