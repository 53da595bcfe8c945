"""The accuracy grid's figures: tradeoff.png, energy.png, contacts.png and friction.png."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

LINESTYLES = ("-", "--", ":", "-.")
SOLVER_MARKERS = ("o", "s", "^", "D")
DT_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
FLOOR = 1e-15  # the trade-off's log axis: an error of 0 is drawn here


def _series(rows: Sequence[dict], test: str) -> dict[tuple[str, str], list[dict]]:
    """Rows of one test grouped by (engine, solver), each group sorted by dt."""
    out: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        if r["test"] == test:
            out.setdefault((r["engine"], r["solver"]), []).append(r)
    return {k: sorted(v, key=lambda r: r["dt_s"]) for k, v in out.items()}


def _style(rows: Sequence[dict]) -> dict[tuple[str, str], dict]:
    """Colour per engine, line style and marker per solver option (in the engine's order)."""
    from biped_bench.analysis.style import engine_color

    styles, seen = {}, {}
    for r in rows:
        key = (r["engine"], r["solver"])
        if key in styles:
            continue
        i = seen.setdefault(r["engine"], 0)
        seen[r["engine"]] = i + 1
        styles[key] = {"color": engine_color(r["engine"]), "linestyle": LINESTYLES[i % len(LINESTYLES)],
                       "marker": SOLVER_MARKERS[i % len(SOLVER_MARKERS)],
                       "label": f"{r['engine']} {r['solver'] or 'default'}"}  # None: an engine with no options
    return styles


def _figure(figsize: tuple[float, float]):
    """A new figure (inches) in the project's style."""
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style

    apply_style()
    return matplotlib.figure.Figure(figsize=figsize)


def _save(fig, out_png: Path) -> Path:
    """The figure laid out tight and written to ``out_png``; returns the path."""
    from biped_bench.store.io import save_figure

    fig.tight_layout()
    return save_figure(fig, out_png)


def _value(r: dict, key: str) -> float:
    v = r.get(key, "")
    return float("nan") if v in ("", None) else float(v)


def plot_tradeoff(rows: Sequence[dict], out_png: Path) -> Path:
    """Error of contact-free motion against control steps per second, log-log: a line per engine
    and solver option through its time steps, each dt its own marker (Erez, Tassa & Todorov 2015).
    Left every setting; right a close-up of the first-order integrators, which crowd together."""
    from matplotlib.lines import Line2D

    motion, speed = _series(rows, "motion"), _series(rows, "speed")
    styles = _style(rows)
    dts = sorted({r["dt_s"] for r in rows})
    dt_marker = {dt: DT_MARKERS[i % len(DT_MARKERS)] for i, dt in enumerate(dts)}
    curves = {}
    for key, mrows in motion.items():
        rate = {r["dt_s"]: _value(r, "steps_per_s") for r in speed.get(key, [])}
        pts = [(rate.get(r["dt_s"], float("nan")), max(_value(r, "rms_error_rad"), FLOOR), r["dt_s"]) for r in mrows]
        pts = [p for p in pts if np.isfinite(p[0]) and np.isfinite(p[1])]
        if pts:
            curves[key] = pts
    fig = _figure((16, 6.4))
    full, zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.0, 1.0]})
    first_order = [y for key, pts in curves.items() if key[1] != "rk4" for _, y, _ in pts]
    for ax in (full, zoom):
        for key, pts in curves.items():
            if ax is zoom and key[1] == "rk4":
                continue
            st = styles[key]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], color=st["color"], linestyle=st["linestyle"],
                    linewidth=1.5, alpha=0.9)
            for x, y, dt in pts:
                ax.plot(x, y, marker=dt_marker[dt], color=st["color"], markersize=7, markeredgecolor="black",
                        markeredgewidth=0.5, linestyle="none")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("control steps per second (50 Hz control, raw engine loop, one core; log)")
    full.set_ylabel("RMS leg-angle error against the reference (rad; log)")
    full.set_title("Speed against accuracy: 1 s of contact-free motion")
    zoom.set_title("Close-up: the first-order integrators")
    if first_order:
        zoom.set_ylim(min(first_order) / 1.4, max(first_order) * 1.4)
    full.text(0.99, 0.62, "Lower right is better: accurate and fast.\nBelow about 1e-12 rad (RK4) the reference's own\n"
              "error and round-off are what is left.", transform=full.transAxes, fontsize=8.5, color="#444444",
              ha="right", va="bottom")
    zoom.text(0.01, 0.99, "PyBullet, DART, Drake and MuJoCo's euler and implicitfast step the same\nsemi-implicit Euler: "
              "at one dt their errors agree; they differ in cost.", transform=zoom.transAxes, fontsize=8.5,
              color="#444444", va="top")
    lines = [Line2D([], [], color=st["color"], linestyle=st["linestyle"], linewidth=1.8, label=st["label"])
             for st in styles.values()]
    marks = [Line2D([], [], marker=dt_marker[dt], color="#555555", markeredgecolor="black", linestyle="none",
                    markersize=7, label=f"dt {dt * 1000:g} ms") for dt in dts]
    # One legend per axes (a second one added to an axes is cut off by the tight bounding box).
    zoom.legend(handles=lines, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="engine, solver", title_fontsize=9)
    full.legend(handles=marks, loc="upper left", bbox_to_anchor=(0.0, 0.8), title="physics step", title_fontsize=9)
    return _save(fig, out_png)


def _per_dt_panel(ax, rows: Sequence[dict], test: str, key: str, styles: dict, *, log: bool = True,
                  absolute: bool = False, scale: float = 1.0, floor: float | None = None) -> None:
    """One quantity against dt, a line per engine and solver. On a log axis a value at or below
    ``floor`` (0 included) is drawn on the floor line, which is marked as such."""
    low = floor
    for skey, srows in _series(rows, test).items():
        xs = [r["dt_s"] * 1000 for r in srows]
        ys = [_value(r, key) * scale for r in srows]
        if absolute:
            ys = [abs(y) for y in ys]
        if log and floor is not None:
            ys = [max(y, floor) if np.isfinite(y) else y for y in ys]
        st = styles[skey]
        ax.plot(xs, ys, color=st["color"], linestyle=st["linestyle"], marker=st["marker"], markersize=5,
                label=st["label"], alpha=0.9)
    ax.set_xscale("log")
    if log:
        ax.set_yscale("log")
        if low is not None:
            ax.axhline(low, color="#999999", linewidth=0.8, linestyle=(0, (2, 2)), zorder=0)
            ax.text(0.99, low, f"{low:g} or less (0 included)", transform=ax.get_yaxis_transform(),
                    ha="right", va="bottom", fontsize=7.5, color="#777777")
            ax.set_ylim(bottom=low / 4)
    ax.set_xlabel("physics step dt (ms; log)")


def _dt_ticks(ax, rows: Sequence[dict]) -> None:
    from matplotlib.ticker import FixedLocator, NullLocator

    dts = sorted({r["dt_s"] * 1000 for r in rows})
    ax.xaxis.set_major_locator(FixedLocator(dts))
    ax.xaxis.set_minor_locator(NullLocator())
    ax.set_xticklabels([f"{d:g}" for d in dts])


def plot_energy(rows: Sequence[dict], out_png: Path) -> Path:
    """Energy drift over 10 s: relative, gravity off; measured against predicted, gravity on."""
    styles = _style(rows)
    fig = _figure((13, 5.2))
    a, b = fig.subplots(1, 2)
    _per_dt_panel(a, rows, "energy_gravity_off", "energy_drift_rel", styles, floor=1e-15)
    a.set_ylabel("max |E(t) - E(0)| / E(0) over 10 s (log)")
    a.set_title("Gravity off: kinetic energy should stay constant")
    _per_dt_panel(b, rows, "energy_gravity_on", "energy_drift_J", styles, absolute=True, floor=1e-13)
    pred = _series(rows, "energy_gravity_on")
    one = next((v for k, v in pred.items() if k[1] != "rk4"), None)
    if one:
        b.plot([r["dt_s"] * 1000 for r in one], [abs(_value(r, "energy_pred_J")) for r in one], color="black",
               linewidth=6, alpha=0.15, label="predicted, first order: m g^2 T dt / 2", zorder=0)
    b.set_ylabel("|E(10 s) - E(0)| in free fall (J; log)")
    b.set_title("Gravity on (free fall, 2,948 J of kinetic energy at 10 s)")
    for ax in (a, b):
        _dt_ticks(ax, rows)
    b.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.text(0.5, -0.04, "Zero torque, no damping, legs swinging from 3-5 rad/s. PyBullet, DART, Drake and MuJoCo's euler and "
             "implicitfast step the same semi-implicit Euler: their lines lie on one another.\nRK4 (MuJoCo) is exact "
             "for the parabola: what is left is its O(dt^4) error and round-off.", ha="center", fontsize=9,
             color="#444444")
    return _save(fig, out_png)


def plot_contacts(rows: Sequence[dict], out_png: Path) -> Path:
    """Drop (penetration, rebound, settling) and the joint limit under full torque, against dt."""
    styles = _style(rows)
    fig = _figure((13, 9))
    axes = fig.subplots(2, 2).ravel()
    _per_dt_panel(axes[0], rows, "contact_drop", "penetration_m", styles, scale=1000, log=False)
    axes[0].set_yscale("symlog", linthresh=1e-4)
    axes[0].set_ylabel("penetration at rest (mm; symmetric log, linear below 1e-4)")
    axes[0].set_title("Drop from 5 cm: how far the feet sink at rest")
    _per_dt_panel(axes[1], rows, "contact_drop", "rebound_m", styles, scale=1000, floor=1e-6)
    axes[1].set_ylabel("rebound after the first touch (mm; log)")
    axes[1].set_title("Drop: rebound (0 for inelastic contacts)")
    _per_dt_panel(axes[2], rows, "contact_drop", "settling_s", styles, log=False)
    axes[2].set_ylabel("settling time (s; 2 s: never)")
    axes[2].set_title("Drop: time until the waist stays within 0.1 mm")
    _per_dt_panel(axes[3], rows, "joint_limit", "limit_violation_max_rad", styles, floor=1e-12)
    axes[3].set_ylabel("worst excursion past the limit (rad; log)")
    axes[3].set_title("Joint limit under 30 N m: worst excursion")
    for ax in axes:
        _dt_ticks(ax, rows)
    axes[1].legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.text(0.5, -0.01, "Read at every physics step; the drop is the walker with locked legs onto its sphere feet "
             "(negative penetration: resting above the ground). The held excursion (last 0.5 s) is in accuracy.csv.",
             ha="center", fontsize=9, color="#444444")
    return _save(fig, out_png)


def plot_friction(rows: Sequence[dict], out_png: Path) -> Path:
    """Stopping distance against v0^2 m_x / (2 mu g m_z); creep below and slip above the slope threshold."""
    styles = _style(rows)
    fig = _figure((16, 5.2))
    a, b, c = fig.subplots(1, 3)
    _per_dt_panel(a, rows, "friction_slide", "stop_distance_error_rel", styles, absolute=True, scale=100, floor=1e-4)
    a.set_ylabel("|stopping distance error| (% of analytic; log)")
    ref = next((r for r in rows if r["test"] == "friction_slide" and r.get("stop_distance_ref_m") not in ("", None)), None)
    a.set_title(f"Sliding from 2 m/s, mu 0.5 (analytic {float(ref['stop_distance_ref_m']):.4f} m)" if ref
                else "Sliding from 2 m/s, mu 0.5")
    _per_dt_panel(b, rows, "friction_slope", "creep_below_m", styles, scale=1000, floor=1e-9)
    b.set_ylabel("feet's creep in 0.5 s (mm; log)")
    b.set_title("Slope at 0.8x the stick threshold: should stick")
    for skey, srows in _series(rows, "friction_slope").items():
        xs = [r["dt_s"] * 1000 for r in srows]
        ys = [_value(r, "slip_accel_mps2") / _value(r, "slip_accel_ref_mps2") for r in srows]
        st = styles[skey]
        c.plot(xs, ys, color=st["color"], linestyle=st["linestyle"], marker=st["marker"], markersize=5,
               label=st["label"], alpha=0.9)
    c.axhline(1.0, color="black", linewidth=0.8)
    c.set_xscale("log")
    c.set_xlabel("physics step dt (ms; log)")
    c.set_ylabel("measured / analytic acceleration")
    c.set_title("Slope at 1.25x the threshold: should slide")
    for ax in (a, b, c):
        _dt_ticks(ax, rows)
    c.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.text(0.5, -0.02, "The walker with its legs locked (limits 1 mrad either side of one pose), sliding on its "
             "two sphere feet; a slope is gravity tilted over flat ground.", ha="center", fontsize=9, color="#444444")
    return _save(fig, out_png)
