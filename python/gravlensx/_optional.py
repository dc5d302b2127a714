"""The modules loaded on first use, each loaded here and nowhere else.

They are slow to load or need packages the API does not: ``gravlensx.neural``
loads torch (``import gravlensx`` and a classical render never do),
matplotlib draws the benchmark plots and flip_evaluator scores FLIP
(``gravlensx[bench]``). Every other module of the package imports what it
needs at its top. A missing package raises ImportError when first used.
"""

from __future__ import annotations

from importlib import import_module
from types import ModuleType


def neural() -> ModuleType:
    """``gravlensx.neural`` (it needs torch and the gravlensx_neural module)."""
    return import_module("gravlensx.neural")


def pyplot() -> ModuleType:
    """``matplotlib.pyplot``, drawing off screen (the Agg backend)."""
    import_module("matplotlib").use("Agg")
    return import_module("matplotlib.pyplot")


def flip_evaluator() -> ModuleType:
    """NVIDIA's FLIP (the flip-evaluator package)."""
    return import_module("flip_evaluator")
