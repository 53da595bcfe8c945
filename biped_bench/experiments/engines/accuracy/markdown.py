"""accuracy.md: the grid's headline numbers in Markdown."""

from __future__ import annotations

from collections.abc import Sequence


def fmt(r: dict | None, key: str, spec: str = ".2e", scale: float = 1.0) -> str:
    """Row ``r``'s ``key`` times ``scale`` in format ``spec``; "diverged" for a diverged row, "-"
    for no row or no value (accuracy.md's cells and the command's table)."""
    if r is None or r.get("diverged"):
        return "diverged" if r is not None else "-"
    v = r.get(key, "")
    return "-" if v in ("", None) else format(float(v) * scale, spec)


def summary_markdown(rows: Sequence[dict], reference: dict, command: str) -> str:
    """accuracy.md: the grid's headline numbers per engine and solver at each dt."""
    index = {(r["engine"], r["solver"], r["dt_s"], r["test"]): r for r in rows}
    order = list(dict.fromkeys((r["engine"], r["solver"]) for r in rows))  # engines and options as run
    keys = sorted({(r["engine"], r["solver"], r["dt_s"]) for r in rows}, key=lambda k: (order.index(k[:2]), k[2]))
    lines = [
        "# Physics accuracy", "",
        f"Made by `{command}` (every figure and number here; accuracy.csv has every column).", "",
        f"The contact-free reference: DOP853 at rtol {reference['reference_rtol']:g}, M and h from "
        f"{reference['reference_engine']}; it moves by {reference['reference_change_rtol_1e-8_rad']:.1e} rad "
        f"at rtol 1e-8. The legs swing {', '.join(f'{v:.2f}' for v in reference['motion_leg_range_rad'])} rad "
        f"and stay {reference['motion_limit_margin_rad']:.2f} rad from every limit.", "",
        "| engine | solver | dt (ms) | motion RMS (rad) | energy drift, g off (rel.) | "
        "energy drift, g on (J; predicted) | penetration (mm) | rebound (mm) | settling (s) | "
        "limit excursion (rad) | stop dist. error | "
        "creep below (mm) | steps/s | time vs default 1 ms |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for e, s, dt in keys:
        g = lambda t: index.get((e, s, dt, t))  # noqa: E731
        on = g("energy_gravity_on")
        on_text = "-" if on is None or on.get("diverged") else \
            f"{float(on['energy_drift_J']):+.3g} ({float(on['energy_pred_J']):+.3g})"
        drop, slide, slope = g("contact_drop"), g("friction_slide"), g("friction_slope")
        lines.append(
            f"| {e} | {s} | {dt * 1000:g} | {fmt(g('motion'), 'rms_error_rad')} | "
            f"{fmt(g('energy_gravity_off'), 'energy_drift_rel')} | {on_text} | "
            f"{fmt(drop, 'penetration_m', '.3g', 1000)} | {fmt(drop, 'rebound_m', '.3g', 1000)} | "
            f"{fmt(drop, 'settling_s', '.3g')} | {fmt(g('joint_limit'), 'limit_violation_max_rad', '.2g')} | "
            f"{fmt(slide, 'stop_distance_error_rel', '+.2%')} | {fmt(slope, 'creep_below_m', '.3g', 1000)} | "
            f"{fmt(g('speed'), 'steps_per_s', ',.0f')} | {fmt(g('speed'), 'time_ratio_to_default_1ms', '.2f')} |")
    lines += ["", "Figures: tradeoff.png (error against speed), energy.png, contacts.png, friction.png.", ""]
    return "\n".join(lines)
