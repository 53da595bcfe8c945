"""One look for every figure of the benchmark: engine colours and matplotlib settings.

Colours are from the Okabe-Ito palette, which stays distinguishable under the common
forms of colour blindness, and are fixed per engine so that an engine has the same colour
in every figure of the report.
"""

from __future__ import annotations

from typing import Any

import matplotlib

ENGINE_COLORS: dict[str, str] = {
    "pybullet": "#E69F00",  # Okabe-Ito orange
    "mujoco": "#0072B2",  # Okabe-Ito blue
    "dart": "#009E73",  # Okabe-Ito bluish green
}

# For labels that are not one of the three engines (e.g. an ablation or a reference).
FALLBACK_COLOR = "#7F7F7F"
REFERENCE_COLOR = "#222222"

# rcParams of the house style; plot functions use them through matplotlib.rc_context so that
# drawing a figure does not change the caller's global settings.
STYLE_RC: dict[str, Any] = {
    "figure.facecolor": "white",
    "axes.facecolor": "white",
    "axes.grid": True,
    "grid.color": "#DDDDDD",
    "grid.linewidth": 0.6,
    "grid.alpha": 1.0,
    "axes.axisbelow": True,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "axes.edgecolor": "#444444",
    "axes.linewidth": 0.8,
    "axes.titlesize": 12,
    "axes.titleweight": "bold",
    "axes.labelsize": 11,
    "xtick.labelsize": 9.5,
    "ytick.labelsize": 9.5,
    "xtick.color": "#444444",
    "ytick.color": "#444444",
    "legend.fontsize": 9,
    "legend.frameon": False,
    "font.size": 10.5,
    "lines.linewidth": 1.8,
    "savefig.dpi": 120,
    "savefig.bbox": "tight",
    "savefig.facecolor": "white",
}


def engine_color(name: str) -> str:
    """Hex colour of an engine ("pybullet", "mujoco", "dart"; case-insensitive), grey otherwise."""
    return ENGINE_COLORS.get(str(name).strip().lower(), FALLBACK_COLOR)


def matrix_axes(ax, rows: list[str], cols: list[str]) -> None:
    """Label a trained-on x evaluated-on matrix: engine names on both axes, each in its colour."""
    ax.set_xticks(range(len(cols)), cols)
    ax.set_yticks(range(len(rows)), rows)
    for lbl in ax.get_xticklabels() + ax.get_yticklabels():
        lbl.set_color(engine_color(lbl.get_text()))
    ax.set_xlabel("evaluated on")
    ax.set_ylabel("trained on")
    ax.grid(False)


def apply_style() -> None:
    """Select the non-interactive Agg backend and set the house style globally.

    Agg is forced because the benchmark runs on machines without a display.
    """
    matplotlib.use("Agg", force=True)
    matplotlib.rcParams.update(STYLE_RC)


def value_and_interval(ax, x: float, y: float, value: str, interval: str, size: float, **style) -> None:
    """A matrix cell's text: ``value`` above, ``interval`` below in a smaller face, so that an
    interval as wide as "[100%, 100%]" fits the cell (``style``: matplotlib text keywords)."""
    ax.text(x, y - 0.13, value, fontsize=size, ha="center", va="center", **style)
    ax.text(x, y + 0.2, interval, fontsize=max(size - 2.5, 7.0), ha="center", va="center", **style)
