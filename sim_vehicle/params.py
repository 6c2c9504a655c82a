"""The simulated vehicle's parameters (MAVLink PARAM protocol).

A small table of named values with bounds. The endpoint answers
PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET from it; setting a
parameter calls its ``on_set`` hook so the vehicle follows at once.

Encoding on the wire: every value travels as a float in ``param_value``
converted by C cast (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST``, as
ArduPilot and MAVProxy do). Integer parameters are reported with
``MAV_PARAM_TYPE_INT32``. A PX4-style client that packs an INT32 bytewise
is understood too: an integer-typed PARAM_SET whose float is not integral
(e.g. 1.4e-45, the bytes of int 1) is read back as the int32 in its bytes.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Callable

__all__ = ["Param", "ParamTable", "ParamError", "PARAM_TYPE_INT32", "PARAM_TYPE_REAL32",
           "decode_param_value"]

PARAM_TYPE_INT32 = 6  # MAV_PARAM_TYPE_INT32
PARAM_TYPE_REAL32 = 9  # MAV_PARAM_TYPE_REAL32
_INT_TYPES = {1, 2, 3, 4, 5, 6, 7, 8}  # MAV_PARAM_TYPE_UINT8 .. INT64
_NAME_LEN = 16  # PARAM_VALUE.param_id is char[16]


class ParamError(ValueError):
    """Unknown parameter name or a value it does not accept (the table is unchanged)."""


@dataclass
class Param:
    name: str  # ≤ 16 characters
    default: float
    lo: float  # inclusive bounds
    hi: float
    integer: bool = False
    doc: str = ""  # one line with the unit, for docs and --help
    on_set: Callable[[float], None] | None = field(default=None, repr=False)
    value: float = field(default=math.nan)

    def __post_init__(self) -> None:
        if len(self.name) > _NAME_LEN:
            raise ValueError(f"parameter name {self.name!r} is longer than {_NAME_LEN} characters")
        if math.isnan(self.value):
            self.value = float(self.default)

    @property
    def mav_type(self) -> int:
        return PARAM_TYPE_INT32 if self.integer else PARAM_TYPE_REAL32


def decode_param_value(value: float, param_type: int) -> float:
    """The number a PARAM_SET means (see the module docstring for the two encodings)."""
    if param_type in _INT_TYPES and math.isfinite(value) and value != int(value):
        # bytewise encoding: the float's four bytes are an int32
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


class ParamTable:
    """Ordered parameters; index order is insertion order (stable for PARAM_VALUE.param_index)."""

    def __init__(self, params: list[Param] | None = None):
        self._params: dict[str, Param] = {}
        for p in params or []:
            self.add(p)

    def add(self, param: Param) -> None:
        if param.name in self._params:
            raise ValueError(f"duplicate parameter {param.name}")
        self._params[param.name] = param

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def names(self) -> list[str]:
        return list(self._params)

    def get(self, name: str) -> Param:
        try:
            return self._params[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def by_index(self, index: int) -> Param:
        if not 0 <= index < len(self._params):
            raise ParamError(f"parameter index {index} out of range 0..{len(self._params) - 1}")
        return list(self._params.values())[index]

    def index(self, name: str) -> int:
        return self.names().index(self.get(name).name)

    def value(self, name: str) -> float:
        return self.get(name).value

    def set(self, name: str, value: float) -> Param:
        """Validate and set; calls the hook. Raises :class:`ParamError` and changes nothing on bad input."""
        p = self.get(name)
        if not math.isfinite(value):
            raise ParamError(f"{name}: value must be finite, got {value}")
        if p.integer and value != round(value):
            raise ParamError(f"{name}: value must be an integer, got {value:g}")
        if not p.lo <= value <= p.hi:
            raise ParamError(f"{name}: value {value:g} out of range [{p.lo:g}, {p.hi:g}]")
        if p.on_set is not None:
            p.on_set(float(value))  # may raise ParamError itself; then nothing is stored
        p.value = float(value)
        return p

    def set_quiet(self, name: str, value: float) -> None:
        """Store a value without calling the hook (the owner changed it another way)."""
        self.get(name).value = float(value)
