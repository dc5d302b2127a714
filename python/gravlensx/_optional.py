"""The modules loaded on first use, each imported here and nowhere else.

They are slow to load or need packages the API does not: ``gravlensx.neural``
loads torch (``import gravlensx`` and a classical render never do),
matplotlib draws the benchmark plots and flip_evaluator scores FLIP
(``gravlensx[bench]``). Every other import of the package is at the top of
its module. A missing package raises ImportError when first used.
"""

from __future__ import annotations

from types import ModuleType


def neural() -> ModuleType:
    """``gravlensx.neural`` (it needs torch and the gravlensx_neural module)."""
    from . import neural as module  # deferred: loads libtorch, which a classical render never needs

    return module


def pyplot() -> ModuleType:
    """``matplotlib.pyplot``, drawing off screen (the Agg backend)."""
    import matplotlib  # deferred: only plots need it (gravlensx[bench]), and it is slow to load

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # deferred: after the backend is chosen

    return plt


def flip_evaluator() -> ModuleType:
    """NVIDIA's FLIP (the flip-evaluator package)."""
    import flip_evaluator  # deferred: only the neural benchmark scores FLIP (gravlensx[bench])

    return flip_evaluator
