"""Scenarios: what one mission flies, read from TOML.

A scenario file (SI units; see ``docs/mission.md`` and the shipped files in
``mission/scenarios/``)::

    name = "paper-flight-1"
    description = "..."
    airframe = "inverted"          # shipped name or path to an airframe TOML
    duration = 40.0                # s of vehicle time
    seed = 1                       # every noise source of the vehicle
    mode = "lockstep"              # lockstep | realtime

    [initial]
    position = [0.0, 0.0, 0.0]     # m, NED, TP CoG at the start
    yaw = 0.0                      # rad
    airborne = false               # true: start hovering in the air, armed

    [[reference]]                  # t3link.trajectory segments: hold | step | ramp
    kind = "ramp"
    axis = "z"
    t = 1.0
    to = -1.5
    duration = 3.0

    [[failures]]
    motor = 2                      # 1..4, 0 = all
    time = 26.0                    # s of vehicle time
    type = "OFF"                   # OFF | OK (OK restores)

A wrong file is one :class:`ScenarioError` whose message names the file and
the field (``failures[0].motor: ...``).
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from t3link.airframe import SHIPPED_AIRFRAMES
from t3link.trajectory import Trajectory, TrajectoryError

__all__ = ["Scenario", "Failure", "ScenarioError", "load_scenario", "scenario_from_dict",
           "list_scenarios", "scenario_path", "SCENARIO_DIR", "MODES", "FAILURE_TYPES"]

SCENARIO_DIR = Path(__file__).parent / "scenarios"
MODES = ("lockstep", "realtime")
FAILURE_TYPES = ("OFF", "OK")
_TOP_KEYS = {"name", "description", "airframe", "duration", "seed", "mode", "initial",
             "reference", "failures"}


class ScenarioError(ValueError):
    """The scenario file is missing or wrong; the message names the field."""


@dataclass(frozen=True)
class Failure:
    """One scheduled failure event: ``motor`` 1..4 (0 = all) at ``time`` s,
    ``type`` OFF (stops) or OK (restores)."""
    motor: int
    time: float
    type: str = "OFF"


@dataclass(frozen=True)
class Scenario:
    name: str
    airframe: str  # shipped airframe name or a path
    duration: float  # s
    trajectory: Trajectory
    failures: tuple[Failure, ...] = ()
    description: str = ""
    seed: int = 0
    mode: str = "lockstep"
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, NED, start
    yaw: float = 0.0  # rad, start
    airborne: bool = False
    source: str = ""  # file it came from, for messages
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def first_failure_time(self) -> float | None:
        """Vehicle time (s) of the first OFF event, None if nothing fails."""
        offs = [f.time for f in self.failures if f.type == "OFF"]
        return min(offs) if offs else None

    def with_overrides(self, duration: float | None = None, fail_at: float | None = None,
                       seed: int | None = None, mode: str | None = None) -> "Scenario":
        """A copy with a shorter/longer run, the failures moved so the first one
        is at ``fail_at`` (the others keep their spacing), another seed or mode.
        The reference is unchanged; a failure past the end is refused."""
        sc = self
        if fail_at is not None:
            first = self.first_failure_time
            if first is None:
                raise ScenarioError(f"{self.name}: --fail-at given but the scenario has no failure")
            # `not x >= 0` is also true for NaN: a NaN failure time would never fire
            if isinstance(fail_at, bool) or not math.isfinite(fail_at) or not fail_at >= 0:
                raise ScenarioError(f"fail_at: must be a finite number >= 0 s, got {fail_at}")
            shift = fail_at - first
            sc = dataclasses.replace(sc, failures=tuple(
                dataclasses.replace(f, time=f.time + shift) for f in sc.failures))
        if duration is not None:
            if isinstance(duration, bool) or not math.isfinite(duration) or not duration > 0:
                raise ScenarioError(f"duration: must be a finite number > 0 s, got {duration}")
            sc = dataclasses.replace(sc, duration=float(duration))
        if seed is not None:
            if isinstance(seed, bool) or int(seed) != seed or seed < 0:
                raise ScenarioError(f"seed: must be an integer >= 0, got {seed}")
            sc = dataclasses.replace(sc, seed=int(seed))
        if mode is not None:
            if mode not in MODES:
                raise ScenarioError(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
            sc = dataclasses.replace(sc, mode=mode)
        late = [f for f in sc.failures if f.time >= sc.duration]
        if late:
            raise ScenarioError(f"failures: motor {late[0].motor} at {late[0].time:g} s is not "
                                f"before the end of the run ({sc.duration:g} s)")
        return sc


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ScenarioError(f"{where}: expected a finite number, got {v!r}")
    return float(v)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>") -> Scenario:
    """Validate and build a :class:`Scenario`; errors name ``source`` and the field."""
    def err(msg: str) -> ScenarioError:
        return ScenarioError(f"{source}: {msg}")

    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise err(f"{unknown[0]}: unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
    for key in ("name", "airframe", "duration"):
        if key not in data:
            raise err(f"{key}: missing")
    name = data["name"]
    if not isinstance(name, str) or not name or any(c in name for c in "/\\ "):
        raise err(f"name: expected a non-empty string without spaces or slashes, got {name!r}")
    airframe = data["airframe"]
    if not isinstance(airframe, str) or not airframe:
        raise err(f"airframe: expected {' | '.join(SHIPPED_AIRFRAMES)} or a path, got {airframe!r}")
    if airframe not in SHIPPED_AIRFRAMES:
        p = Path(airframe)
        if not p.is_absolute() and source not in ("<dict>", ""):
            p = Path(source).parent / p
        if not p.is_file():
            raise err(f"airframe: {airframe!r} is neither a shipped airframe "
                      f"({', '.join(SHIPPED_AIRFRAMES)}) nor an existing file")
        airframe = str(p)
    try:
        duration = _num(data["duration"], "duration")
    except ScenarioError as exc:
        raise err(str(exc)) from None
    if duration <= 0:
        raise err(f"duration: must be > 0 s, got {duration:g}")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise err(f"seed: expected a non-negative integer, got {seed!r}")
    mode = data.get("mode", "lockstep")
    if mode not in MODES:
        raise err(f"mode: must be one of {', '.join(MODES)}, got {mode!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise err(f"description: expected a string, got {description!r}")

    initial = data.get("initial", {})
    if not isinstance(initial, Mapping):
        raise err("initial: expected a table with position, yaw, airborne")
    bad = sorted(set(initial) - {"position", "yaw", "airborne"})
    if bad:
        raise err(f"initial.{bad[0]}: unknown key (allowed: airborne, position, yaw)")
    pos = initial.get("position", [0.0, 0.0, 0.0])
    if not isinstance(pos, list) or len(pos) != 3:
        raise err(f"initial.position: expected [x, y, z] in m (NED), got {pos!r}")
    try:
        position = tuple(_num(v, f"initial.position[{i}]") for i, v in enumerate(pos))
        yaw = _num(initial.get("yaw", 0.0), "initial.yaw")
    except ScenarioError as exc:
        raise err(str(exc)) from None
    airborne = initial.get("airborne", False)
    if not isinstance(airborne, bool):
        raise err(f"initial.airborne: expected true or false, got {airborne!r}")
    if not airborne and abs(position[2]) > 1e-9:
        raise err(f"initial.position[2]: a vehicle on the ground starts at z = 0, got "
                  f"{position[2]:g} (set initial.airborne = true to start in the air)")
    if airborne and position[2] >= 0:
        raise err(f"initial.position[2]: an airborne start needs z < 0 (NED, up is negative), "
                  f"got {position[2]:g}")

    ref = data.get("reference", [])
    if not isinstance(ref, list):
        raise err("reference: expected a list of [[reference]] segments")
    try:
        traj = Trajectory.from_dict({"start": {"x": position[0], "y": position[1],
                                               "z": position[2], "yaw": yaw},
                                     "segment": ref})
    except TrajectoryError as exc:
        raise err(str(exc).replace("segment[", "reference[")) from None
    for i, seg in enumerate(ref):
        if isinstance(seg, Mapping) and isinstance(seg.get("t"), (int, float)) and seg["t"] > duration:
            raise err(f"reference[{i}].t: starts at {seg['t']:g} s, after the end ({duration:g} s)")

    fl = data.get("failures", [])
    if not isinstance(fl, list):
        raise err("failures: expected a list of [[failures]] tables")
    failures = []
    for i, f in enumerate(fl):
        w = f"failures[{i}]"
        if not isinstance(f, Mapping):
            raise err(f"{w}: expected a table with motor, time, type")
        bad = sorted(set(f) - {"motor", "time", "type"})
        if bad:
            raise err(f"{w}.{bad[0]}: unknown key (allowed: motor, time, type)")
        motor = f.get("motor")
        if isinstance(motor, bool) or not isinstance(motor, int) or motor not in range(0, 5):
            raise err(f"{w}.motor: expected 1..4 (0 = all), got {motor!r}")
        if "time" not in f:
            raise err(f"{w}.time: missing (vehicle time, s)")
        try:
            t = _num(f["time"], f"{w}.time")
        except ScenarioError as exc:
            raise err(str(exc)) from None
        if not 0 <= t < duration:
            raise err(f"{w}.time: must be in [0, duration = {duration:g}) s, got {t:g}")
        typ = f.get("type", "OFF")
        if not isinstance(typ, str) or typ.upper() not in FAILURE_TYPES:
            raise err(f"{w}.type: must be OFF or OK, got {typ!r}")
        failures.append(Failure(motor, t, typ.upper()))
    failures.sort(key=lambda f: f.time)
    return Scenario(name=name, airframe=airframe, duration=duration, trajectory=traj,
                    failures=tuple(failures), description=description, seed=seed, mode=mode,
                    position=position, yaw=yaw, airborne=airborne, source=source, raw=dict(data))


def scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario's file (``paper-flight-1``) or the given path."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or len(p.parts) > 1:
        return p
    return SCENARIO_DIR / f"{name_or_path}.toml"


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name or any scenario file by path."""
    p = scenario_path(name_or_path)
    if not p.is_file():
        shipped = ", ".join(list_scenarios())
        raise ScenarioError(f"scenario not found: {name_or_path} (no file {p}; shipped: {shipped})")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{p}: not valid TOML: {exc}") from None
    return scenario_from_dict(data, source=str(p))


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios, sorted."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
