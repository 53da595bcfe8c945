"""Analysis of benchmark results: seed statistics and figure style (the gait analysis is
:mod:`biped_bench.experiments.comparison.gait`).

Imports only numpy, scipy, matplotlib and the standard library, so results can be analysed
on a machine without any physics engine installed.
"""

from biped_bench.analysis.stats import aggregate_curves, bootstrap_ci, first_crossing, iqm
from biped_bench.analysis.style import ENGINE_COLORS, apply_style, engine_color

__all__ = [
    "ENGINE_COLORS",
    "aggregate_curves",
    "apply_style",
    "bootstrap_ci",
    "engine_color",
    "first_crossing",
    "iqm",
]
