"""Airframe parameters of a T³-Multirotor, read from TOML (SI units).

Both the simulator and the companion read the same file (SPEC §4), so this
module is the one place that knows the keys. A bad file is one
:class:`AirframeError` that names the key; a physically doubtful but usable
value (an inertia that violates the triangle inequality, as the paper's Table II
does) is a :class:`AirframeWarning`.

``load_airframe("inverted")`` and ``load_airframe("upright")`` load the shipped
files; any other argument is a path.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "Airframe", "RotorParams", "ServoParams", "ImuParams", "MocapParams",
    "AirframeError", "AirframeWarning", "load_airframe", "airframe_from_dict",
    "SHIPPED_AIRFRAMES", "airframe_path", "format_airframe_warnings",
]

AIRFRAME_DIR = Path(__file__).parent / "airframes"
SHIPPED_AIRFRAMES = ("inverted", "upright")
G = 9.81  # m/s², SPEC §2


class AirframeError(ValueError):
    """The airframe file is missing, malformed or physically impossible."""


class AirframeWarning(UserWarning):
    """The airframe is usable but physically doubtful."""


@dataclass(frozen=True)
class RotorParams:
    tau: float = 0.02  # s, first-order thrust time constant


@dataclass(frozen=True)
class ServoParams:
    torque_max: float = 4.0  # N m
    bandwidth_hz: float = 50.0  # Hz, first-order torque lag
    joint_limit: float = 0.9  # rad, symmetric hard stop on α_r and α_p
    viscous: float = 0.005  # N m s / rad
    coulomb: float = 0.01  # N m
    limit_stiffness: float = 200.0  # N m / rad
    limit_damping: float = 2.0  # N m s / rad


@dataclass(frozen=True)
class ImuParams:
    rate_hz: float = 500.0  # Hz
    gyro_noise: float = 0.003  # rad/s 1σ per sample
    gyro_bias: float = 0.002  # rad/s 1σ turn-on bias
    accel_noise: float = 0.05  # m/s² 1σ per sample
    accel_bias: float = 0.02  # m/s² 1σ turn-on bias


@dataclass(frozen=True)
class MocapParams:
    rate_hz: float = 100.0  # Hz
    latency: float = 0.01  # s
    pos_noise: float = 0.001  # m
    vel_noise: float = 0.01  # m/s
    att_noise: float = 0.002  # rad


@dataclass(frozen=True)
class Airframe:
    """Geometry, masses and actuator/sensor limits of one airframe.

    Frames as SPEC §2: rotors in plus layout at distance ``l`` from the TP CoG,
    joint centre O_c at ``d_T``·z_TP, FP CoG at ∓``d_F``·z_FP from O_c
    (``-`` for ``layout == "inverted"``, ``+`` for ``"upright"``).
    """

    name: str
    layout: str  # "inverted" | "upright"
    m_T: float  # kg
    m_F: float  # kg
    d_T: float  # m
    d_F: float  # m
    l: float  # m
    F_max: float  # N per rotor
    b_over_k: float  # m
    J_T: tuple[float, float, float]  # kg m² (diagonal, TP CoG)
    J_F: tuple[float, float, float]  # kg m² (diagonal, FP CoG)
    m_C: float = 0.0  # kg, cross member at O_c
    J_C: tuple[float, float, float] = (0.0, 0.0, 0.0)  # kg m²
    rotor: RotorParams = RotorParams()
    servo: ServoParams = ServoParams()
    imu: ImuParams = ImuParams()
    mocap: MocapParams = MocapParams()

    @property
    def M(self) -> float:
        """Whole mass, kg."""
        return self.m_T + self.m_F + self.m_C

    @property
    def fp_sign(self) -> float:
        """z_FP coordinate sign of the FP CoG seen from O_c: -1 inverted, +1 upright."""
        return -1.0 if self.layout == "inverted" else 1.0

    @property
    def hover_thrust(self) -> float:
        """Thrust per rotor in a level hover with all four rotors, N."""
        return self.M * G / 4.0

    def replace(self, **changes: Any) -> "Airframe":
        """A copy with some fields changed (validated again)."""
        return airframe_from_dict({**_as_dict(self), **changes}, source=self.name)


_REQUIRED = {
    "layout": str, "m_T": float, "m_F": float, "d_T": float, "d_F": float,
    "l": float, "F_max": float, "b_over_k": float, "J_T": list, "J_F": list,
}
_POSITIVE = ("m_T", "m_F", "d_F", "l", "F_max", "b_over_k")
_SECTIONS = {"rotor": RotorParams, "servo": ServoParams, "imu": ImuParams, "mocap": MocapParams}


def airframe_path(name_or_path: str | Path) -> Path:
    """The file for a shipped airframe name, or the path itself."""
    if str(name_or_path) in SHIPPED_AIRFRAMES:
        return AIRFRAME_DIR / f"{name_or_path}.toml"
    return Path(name_or_path)


def load_airframe(name_or_path: str | Path) -> Airframe:
    """Read and validate an airframe: a shipped name or a TOML path."""
    path = airframe_path(name_or_path)
    if not path.is_file():
        raise AirframeError(
            f"airframe file not found: {path} (shipped airframes: {', '.join(SHIPPED_AIRFRAMES)})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise AirframeError(f"{path}: not valid TOML: {exc}") from None
    return airframe_from_dict(data, source=str(path))


def _number(value: Any, key: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise AirframeError(f"{source}: key '{key}' must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise AirframeError(f"{source}: key '{key}' must be finite, got {value}")
    return float(value)


def _vector3(value: Any, key: str, source: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise AirframeError(f"{source}: key '{key}' must be a list of 3 numbers (a diagonal)")
    vec = tuple(_number(v, f"{key}[{i}]", source) for i, v in enumerate(value))
    if any(v < 0 for v in vec):
        raise AirframeError(f"{source}: key '{key}' must not be negative, got {list(vec)}")
    return vec  # type: ignore[return-value]


def _check_triangle(J: tuple[float, float, float], key: str, source: str, required: bool) -> None:
    a, b, c = J
    if not (a + b >= c and a + c >= b and b + c >= a):
        if required:
            warnings.warn(
                f"{source}: inertia '{key}' = {list(J)} violates the triangle inequality "
                "(no rigid body has it); the simulator accepts it, other engines will not",
                AirframeWarning, stacklevel=4)


def _section(data: dict, name: str, cls: type, source: str):
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise AirframeError(f"{source}: '{name}' must be a table")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = set(raw) - fields
    if unknown:
        raise AirframeError(f"{source}: unknown key(s) in [{name}]: {', '.join(sorted(unknown))}")
    values = {k: _number(v, f"{name}.{k}", source) for k, v in raw.items()}
    for k, v in values.items():
        if v <= 0 and k not in ("viscous", "coulomb", "gyro_noise", "gyro_bias", "accel_noise",
                                "accel_bias", "latency", "pos_noise", "vel_noise", "att_noise"):
            raise AirframeError(f"{source}: key '{name}.{k}' must be positive, got {v}")
        if v < 0:
            raise AirframeError(f"{source}: key '{name}.{k}' must not be negative, got {v}")
    return cls(**values)


def airframe_from_dict(data: dict, source: str = "airframe") -> Airframe:
    """Validate a parsed TOML table (or a dict of fields) into an :class:`Airframe`."""
    for key, kind in _REQUIRED.items():
        if key not in data:
            raise AirframeError(f"{source}: missing key '{key}'")
    known = set(_REQUIRED) | set(_SECTIONS) | {"name", "cross_member", "m_C", "J_C"}
    unknown = sorted(set(data) - known)
    if unknown:  # a typo must not silently leave a default in place
        raise AirframeError(f"{source}: unknown key(s): {', '.join(unknown)} "
                            f"(known: {', '.join(sorted(known))})")
    layout = data["layout"]
    if layout not in ("inverted", "upright"):
        raise AirframeError(f"{source}: key 'layout' must be \"inverted\" or \"upright\", got {layout!r}")
    scalars = {k: _number(data[k], k, source) for k in _REQUIRED if _REQUIRED[k] is float}
    for key in _POSITIVE:
        if scalars[key] <= 0:
            raise AirframeError(f"{source}: key '{key}' must be positive, got {scalars[key]}")
    if scalars["d_T"] < 0:
        raise AirframeError(f"{source}: key 'd_T' must not be negative, got {scalars['d_T']}")
    J_T = _vector3(data["J_T"], "J_T", source)
    J_F = _vector3(data["J_F"], "J_F", source)
    for key, J in (("J_T", J_T), ("J_F", J_F)):
        if min(J) <= 0:
            raise AirframeError(f"{source}: key '{key}' must be positive, got {list(J)}")
        _check_triangle(J, key, source, required=True)
    cm = data.get("cross_member", {})
    if not isinstance(cm, dict):
        raise AirframeError(f"{source}: 'cross_member' must be a table")
    m_C = _number(cm.get("m_C", data.get("m_C", 0.0)), "cross_member.m_C", source)
    if m_C < 0:
        raise AirframeError(f"{source}: key 'cross_member.m_C' must not be negative, got {m_C}")
    J_C = _vector3(cm.get("J_C", data.get("J_C", [0.0, 0.0, 0.0])), "cross_member.J_C", source)
    sections = {}
    for name, cls in _SECTIONS.items():
        value = data.get(name, {})
        sections[name] = value if isinstance(value, cls) else _section(data, name, cls, source)
    af = Airframe(name=str(data.get("name", Path(source).stem)), layout=layout, J_T=J_T, J_F=J_F,
                  m_C=m_C, J_C=J_C, **scalars, **sections)
    if 4 * af.F_max <= af.M * G:
        raise AirframeError(f"{source}: key 'F_max' = {af.F_max} N cannot lift the vehicle "
                            f"(4·F_max must exceed M·g = {af.M * G:.2f} N)")
    return af


def _as_dict(af: Airframe) -> dict:
    return {f.name: getattr(af, f.name) for f in dataclasses.fields(af)}


def format_airframe_warnings(prog: str, stream=None, show: bool = True):
    """Context manager for a command's airframe load: the :class:`AirframeWarning` doubts raised
    inside are said once, as ONE line ``"{prog}: warning: …"`` on ``stream`` (default stderr)
    when the block ends, instead of Python's per-warning lines quoting the source line.
    Table II's J_T and J_F doubts merge into one sentence; a repeated doubt is said once.
    ``show=False`` (a ``--quiet`` command) drops them. Other warnings pass through unchanged.
    """
    import contextlib
    import re
    import sys

    triangle = re.compile(r"^(?P<src>.*): inertia '(?P<key>[^']+)' = (?P<val>\[[^\]]*\]) "
                          r"violates the triangle inequality")

    def one_line(texts: list[str]) -> str:
        found = [triangle.match(t) for t in texts]
        ms = [m for m in found if m]
        if len(ms) > 1 and len({m["src"] for m in ms}) == 1:  # one file, several inertias
            merged = (f"{ms[0]['src']}: inertias "
                      + " and ".join(f"{m['key']} = {m['val']}" for m in ms)
                      + " violate the triangle inequality (no rigid body has them); "
                        "the simulator accepts them, other engines will not")
            texts = [merged] + [t for t, m in zip(texts, found) if not m]
        return "; ".join(texts)

    @contextlib.contextmanager
    def collect():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", AirframeWarning)
            yield
        texts = []
        for w in caught:
            if issubclass(w.category, AirframeWarning):
                if str(w.message) not in texts:
                    texts.append(str(w.message))
            else:  # not ours: hand it back to whatever the filters say
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
        if texts and show:
            print(f"{prog}: warning: {one_line(texts)}", file=stream or sys.stderr, flush=True)

    return collect()
