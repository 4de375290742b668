"""Optional parts of navfuse: what needs an extra, and the one line that says how to get it.

Open3D (ray casting on the terrain mesh) is the ``vision`` extra: the
rendering front end, the overlay's terrain occlusion, the simulator's frames
and the render benchmarks use it. Replay, the EKF, the orthophoto front end,
report, exports and the live feed without frames do not, so a ground-station
laptop that only replays and reports installs ``pip install navfuse`` (about a
third of the size; docs/BENCHMARKS.md) and ``pip install 'navfuse[vision]'``
when it needs the rest.
"""
from __future__ import annotations

import importlib
import importlib.util
import sys

INSTALL = {"open3d": "pip install 'navfuse[vision]'", "ray": "pip install 'navfuse[campaign]'",
           "pyarrow": "pip install 'navfuse[campaign]'", "duckdb": "pip install 'navfuse[campaign]'"}


class ExtraMissing(RuntimeError):
    """An optional package is not installed; the text names what needs it and how to install it."""


def have(module: str) -> bool:
    """Whether ``module`` can be imported (without importing it). False also when it is blocked (None in
    ``sys.modules``)."""
    if module in sys.modules:
        return sys.modules[module] is not None
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def missing_reason(module: str, what: str) -> str:
    return f"{what} needs {module}, which is not installed ({INSTALL.get(module, 'pip install ' + module)})"


def require(module: str, what: str):
    """``module`` imported, or ExtraMissing saying that ``what`` needs it and how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ExtraMissing(missing_reason(module, what)) from None
