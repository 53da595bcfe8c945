"""Analysis of benchmark results: seed statistics, gait features, and figure style.

Imports only numpy, scipy, matplotlib and the standard library, so results can be analysed
on a machine without any physics engine installed.
"""

from biped_bench.analysis.gait import (
    GaitFeatures,
    gait_features,
    plot_gait,
    read_reference,
    read_trajectory,
)
from biped_bench.analysis.stats import aggregate_curves, bootstrap_ci, first_crossing, iqm
from biped_bench.analysis.style import ENGINE_COLORS, apply_style, engine_color

__all__ = [
    "ENGINE_COLORS",
    "GaitFeatures",
    "aggregate_curves",
    "apply_style",
    "bootstrap_ci",
    "engine_color",
    "first_crossing",
    "gait_features",
    "iqm",
    "plot_gait",
    "read_reference",
    "read_trajectory",
]
