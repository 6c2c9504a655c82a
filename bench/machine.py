"""One line that says which machine a benchmark ran on (every table in bench/ states it)."""
from __future__ import annotations

import os
import platform
from pathlib import Path

import numpy as np

__all__ = ["describe"]


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def describe() -> str:
    """Cores, CPU model, Python / numpy / numba versions, OS."""
    try:
        import numba
        nb = f", numba {numba.__version__}"
    except ImportError:
        nb = ""
    return (f"{os.cpu_count()} cores ({_cpu_model()}); Python {platform.python_version()}, "
            f"numpy {np.__version__}{nb}; {platform.system()} {platform.release()}")
