"""Gait analysis of evaluation trajectories: phase, frequencies, strides, and figures.

Trajectory format (the project's ``trajectory.csv``): one row per 50 Hz control step,
with at least the columns in :data:`TRAJECTORY_COLUMNS`. ``episode`` is an integer,
contacts are 0/1, hip angle positive = leg swung backward, knee angle positive = flexed,
``x_m`` is the forward waist position (m). Several episodes may share a file; a string
``backend`` column and other extra columns are allowed (numeric extras are kept as float,
others as strings).

Reference-gait format (e.g. human motion capture, read by :func:`read_reference`), a CSV
with a header row and one row per sample, angles in the walker's sign convention
(hip + = thigh behind the vertical, knee + = flexed), in radians:

    t_s,hip_rad,knee_rad[,hipL_rad,kneeL_rad]

or, for one normalised gait cycle,

    gait_phase,hip_rad,knee_rad[,hipL_rad,kneeL_rad]

``hip_rad``/``knee_rad`` are one leg (drawn as the right leg); ``hipL_rad``/``kneeL_rad``
are the optional other leg. ``t_s`` is time in seconds, increasing; ``gait_phase`` runs over
[0, 1] with 0 = touchdown (heel strike) of that leg, increasing. A phase-normalised
reference is drawn time-scaled to the walker's stride time and repeated, its phase 0
aligned with touchdowns of the walker's right foot; a timed reference is drawn once, as
recorded (no time scaling), its first sample at the first right touchdown in the window,
so it should start at a heel strike of its leg. Lines starting with ``#`` are comments.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager as ContextManager, nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from biped_bench.analysis.style import REFERENCE_COLOR, STYLE_RC, engine_color

if TYPE_CHECKING:  # the experiment's types; this module is imported by every train process for its columns
    from rich.table import Table

    from biped_bench.experiments.comparison.common import Result


def _detrend(x: np.ndarray, type: str = "linear") -> np.ndarray:
    """scipy.signal.detrend, imported here: scipy.signal takes seconds to import, and every
    train and eval process imports this module for its column names."""
    from scipy import signal

    return signal.detrend(x, type=type)

TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "episode", "t_s", "x_m", "z_m", "vx_mps", "vz_mps",
    "q_hipR_rad", "q_hipL_rad", "q_kneeR_rad", "q_kneeL_rad",
    "qd_hipR_radps", "qd_hipL_radps", "qd_kneeR_radps", "qd_kneeL_radps",
    "contact_footR", "contact_footL",
    "tau_hipR_nm", "tau_hipL_nm", "tau_kneeR_nm", "tau_kneeL_nm",
)  # fmt: skip

# Frequencies below this are drift or a slow lean, not stepping.
MIN_GAIT_FREQ_HZ = 0.2
# Contact runs shorter than this many samples are chatter at touchdown, not steps.
DEBOUNCE_SAMPLES = 3
# Stride quantities need at least this many complete right-foot cycles.
MIN_CYCLES = 2
# The paper's gait: hips roughly in antiphase, knees at twice the hip frequency.
PAPER_PHASE_DEG = 180.0
PAPER_PHASE_TOL_DEG = 45.0
PAPER_RATIO = 2.0
PAPER_RATIO_TOL = 0.35
# Zero padding of the FFT; with parabolic interpolation on top it makes the peak estimate
# far finer than the 1/T bin spacing of a few-second window.
_FFT_PAD = 8
# Fewest samples for which a spectrum is worth computing.
_MIN_SPECTRUM_SAMPLES = 16
# A frequency is only trusted when the window holds at least this many of its periods;
# a walker that fell early leaves too little signal for a spectrum to mean anything.
MIN_PERIODS = 2.0


# --------------------------------------------------------------------------- reading


def _read_commented_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and data rows of a reference CSV, skipping '#' comments and blank lines (which
    :func:`biped_bench.store.io.read_csv`, the trajectories' reader, does not)."""
    try:
        with path.open(newline="") as fh:
            lines = [ln for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read ({exc})") from exc
    if not lines:
        raise ValueError(f"{path}: empty file, expected a header row and data rows")
    rows = list(csv.reader(lines))
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        raise ValueError(f"{path}: duplicate column names in header {header}")
    data = rows[1:]
    if not data:
        raise ValueError(f"{path}: header only, no data rows")
    for i, row in enumerate(data):
        if len(row) != len(header):
            raise ValueError(
                f"{path}: data row {i + 1} has {len(row)} fields, header has {len(header)}"
            )
    return header, data


def _parse_float_column(path: Path, name: str, raw: list[str]) -> np.ndarray:
    """Column as floats; empty fields become NaN (a value that was not logged)."""
    out = np.empty(len(raw))
    for i, s in enumerate(raw):
        s = s.strip()
        try:
            out[i] = float(s) if s else math.nan
        except ValueError:
            raise ValueError(
                f"{path}: column {name!r}, data row {i + 1}: {s!r} is not a number"
            ) from None
    return out


def _columns(header: list[str], data: list[list[str]]) -> dict[str, list[str]]:
    """Raw string fields by column name."""
    return {name: [row[j] for row in data] for j, name in enumerate(header)}


def read_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``trajectory.csv`` into column arrays (SI units as named in the columns).

    ``episode`` comes back as int, required columns as float (an empty field as NaN: a value
    that was not logged), extra columns as float when numeric and as strings otherwise.
    ValueError (naming the file) if the file is empty, corrupt, or lacks required columns (all
    missing ones are named). The file is read by :func:`biped_bench.store.io.read_csv`.
    """
    from biped_bench.store.io import read_csv

    path = Path(path)
    if path.is_file() and path.stat().st_size == 0:  # else read_csv would name every column missing
        raise ValueError(f"{path}: empty file, expected a header row and data rows")
    rows = read_csv(path, TRAJECTORY_COLUMNS)
    if not rows:
        raise ValueError(f"{path}: header only, no data rows")
    traj: dict[str, np.ndarray] = {}
    for name in rows[0]:
        raw = [r[name] for r in rows]
        if name in TRAJECTORY_COLUMNS:
            traj[name] = _parse_float_column(path, name, raw)
        else:
            try:
                traj[name] = np.array([float(s) for s in raw])
            except ValueError:
                traj[name] = np.array([s.strip() for s in raw], dtype=str)
    ep = traj["episode"]
    if not np.all(np.isfinite(ep)) or np.any(ep != np.round(ep)):
        raise ValueError(f"{path}: column 'episode' must hold integers")
    traj["episode"] = ep.astype(int)
    if not np.all(np.isfinite(traj["t_s"])):
        raise ValueError(f"{path}: column 't_s' holds missing or non-finite times")
    return traj


def read_reference(path: str | Path) -> dict[str, np.ndarray]:
    """Read a reference-gait CSV (format in the module docstring) into column arrays.

    Returns "hip_rad", "knee_rad", optionally "hipL_rad", "kneeL_rad", and exactly one of
    "t_s" (s) or "gait_phase" (0..1). ValueError naming the file if it is malformed.
    """
    path = Path(path)
    header, data = _read_commented_csv(path)
    has_t, has_phase = "t_s" in header, "gait_phase" in header
    if has_t == has_phase:
        raise ValueError(
            f"{path}: a reference gait needs exactly one time axis column, "
            f"'t_s' or 'gait_phase' (found header {header})"
        )
    missing = [c for c in ("hip_rad", "knee_rad") if c not in header]
    if missing:
        raise ValueError(f"{path}: missing required column(s): {', '.join(missing)}")
    raw = _columns(header, data)
    time_col = "t_s" if has_t else "gait_phase"
    ref: dict[str, np.ndarray] = {}
    for name in (time_col, "hip_rad", "knee_rad", "hipL_rad", "kneeL_rad"):
        if name in raw:
            col = _parse_float_column(path, name, raw[name])
            if not np.all(np.isfinite(col)):
                raise ValueError(f"{path}: column {name!r} holds missing or non-finite values")
            ref[name] = col
    tcol = ref[time_col]
    if tcol.size < 2 or np.any(np.diff(tcol) <= 0):
        raise ValueError(f"{path}: column {time_col!r} must be strictly increasing (>= 2 rows)")
    if has_phase and (tcol[0] < 0.0 or tcol[-1] > 1.0):
        raise ValueError(f"{path}: column 'gait_phase' must lie within [0, 1]")
    return ref


# --------------------------------------------------------------------------- episodes


def episodes(traj: dict[str, np.ndarray]) -> list[int]:
    """Episode numbers in the order they first appear in the trajectory."""
    ep = np.asarray(traj["episode"]).astype(int)
    _, first = np.unique(ep, return_index=True)
    return [int(ep[i]) for i in np.sort(first)]


def select_episode(traj: dict[str, np.ndarray], episode: int | None = None) -> dict[str, np.ndarray]:
    """Rows of one episode (the first in the file when ``episode`` is None)."""
    eps = episodes(traj)
    if not eps:
        raise ValueError("trajectory holds no rows")
    if episode is None:
        episode = eps[0]
    if episode not in eps:
        raise ValueError(f"episode {episode} not in trajectory (episodes: {eps})")
    mask = np.asarray(traj["episode"]).astype(int) == episode
    return {k: np.asarray(v)[mask] for k, v in traj.items()}


# --------------------------------------------------------------------------- signal tools


def debounce_contact(contact: np.ndarray, min_samples: int = DEBOUNCE_SAMPLES) -> np.ndarray:
    """Boolean contact with runs shorter than ``min_samples`` merged into the run before.

    Removes both brief lift-offs during stance and brief touches during swing; a short run
    at the very start is kept because there is nothing before it to merge into.
    """
    c = np.asarray(contact).astype(float) > 0.5
    if c.size == 0 or min_samples <= 1:
        return c.copy()
    out = c.copy()
    # Run boundaries of the raw signal; a flicker is judged on its own length.
    edges = np.flatnonzero(np.diff(c.astype(np.int8))) + 1
    starts = np.concatenate(([0], edges))
    ends = np.concatenate((edges, [c.size]))
    for s, e in zip(starts[1:], ends[1:]):
        if e - s < min_samples:
            out[s:e] = out[s - 1]
    return out


def rising_edges(contact: np.ndarray) -> np.ndarray:
    """Sample indices where a boolean series goes from False to True (touchdowns)."""
    c = np.asarray(contact, dtype=bool)
    return np.flatnonzero(~c[:-1] & c[1:]) + 1


def _spectrum(x: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Frequencies (Hz) and magnitudes of the detrended, Hann-windowed, zero-padded signal."""
    y = _detrend(x, type="linear") * np.hanning(x.size)
    n_fft = _FFT_PAD * int(2 ** math.ceil(math.log2(x.size)))
    return np.fft.rfftfreq(n_fft, dt_s), np.abs(np.fft.rfft(y, n_fft))


def dominant_frequency(x: np.ndarray, dt_s: float, min_freq_hz: float = MIN_GAIT_FREQ_HZ) -> float:
    """Dominant frequency (Hz) of a uniformly sampled signal, ignoring those < min_freq_hz.

    FFT of the detrended, Hann-windowed signal, peak refined by a parabola through the
    log-magnitudes of the peak bin and its neighbours (near-exact for a Hann peak).
    NaN if the signal is flat or not finite, or holds fewer than MIN_PERIODS periods.
    """
    x = np.asarray(x, dtype=float)
    if x.size < _MIN_SPECTRUM_SAMPLES or not np.all(np.isfinite(x)) or np.ptp(x) < 1e-9:
        return math.nan
    freqs, mag = _spectrum(x, dt_s)
    valid = np.flatnonzero(freqs >= min_freq_hz)
    if valid.size == 0:
        return math.nan
    k = int(valid[np.argmax(mag[valid])])
    if mag[k] <= 0.0:
        return math.nan
    df = freqs[1] - freqs[0]
    f_hz = float(freqs[k])
    if 0 < k < mag.size - 1:
        a, b, c = np.log(np.maximum(mag[k - 1 : k + 2], 1e-300))
        denom = a - 2 * b + c
        f_hz += 0.5 * (a - c) / denom * df if denom < 0 else 0.0
    if f_hz * x.size * dt_s < MIN_PERIODS:
        return math.nan
    return float(f_hz)


def phase_difference_deg(x_ref: np.ndarray, x: np.ndarray, dt_s: float, freq_hz: float) -> float:
    """Phase (deg, in [0, 360)) of ``x`` relative to ``x_ref`` at ``freq_hz``.

    From the cross-spectrum X(f) conj(X_ref(f)) of the detrended, Hann-windowed signals,
    evaluated exactly at freq_hz (a single-frequency DFT, no bin rounding). If
    x_ref = sin(w t) and x = sin(w t + phi), the result is phi.
    """
    if not math.isfinite(freq_hz) or x.size != x_ref.size or x.size < _MIN_SPECTRUM_SAMPLES:
        return math.nan
    w = np.hanning(x.size)
    basis = np.exp(-2j * np.pi * freq_hz * dt_s * np.arange(x.size))
    spec_ref = np.sum(_detrend(x_ref, type="linear") * w * basis)
    spec = np.sum(_detrend(x, type="linear") * w * basis)
    cross = spec * np.conj(spec_ref)
    if abs(cross) == 0.0:
        return math.nan
    return float(np.degrees(np.angle(cross)) % 360.0)


# --------------------------------------------------------------------------- features


@dataclass(frozen=True)
class GaitFeatures:
    """Gait of one episode over its analysed window; NaN where a quantity is undefined."""

    episode: int
    analysed_s: float  # length of the analysed window (s)
    hip_phase_diff_deg: float  # left hip phase relative to the right, [0, 360); 180 = antiphase
    hip_freq_hz: float  # dominant frequency of the right hip angle
    knee_freq_hz: float  # dominant frequency of the right knee angle
    knee_to_hip_freq_ratio: float
    n_cycles: int  # complete right-foot cycles (touchdown to touchdown)
    stride_length_m: float  # mean forward advance per right-foot cycle
    stride_time_s: float  # mean duration of a right-foot cycle
    cadence_spm: float  # steps per minute, two steps per stride
    duty_factor: float  # mean of right and left duty factors, fraction of cycle in contact
    duty_factor_right: float
    duty_factor_left: float
    speed_mps: float  # mean forward waist speed over the window, delta x / delta t
    paper_like: bool  # hips in antiphase and knees at twice the hip frequency

    def as_row(self) -> dict[str, Any]:
        """Fields as a flat dict of plain Python values, for ``csv.DictWriter``."""
        row = asdict(self)
        for k, v in row.items():
            if isinstance(v, np.generic):
                row[k] = v.item()
        return row


def _cycles(contact: np.ndarray, t_s: np.ndarray, x_m: np.ndarray) -> dict[str, float]:
    """Stride statistics of one foot from its (debounced) contact in the analysed window."""
    td = rising_edges(contact)
    n_cycles = max(td.size - 1, 0)
    out = {"n_cycles": n_cycles, "stride_length_m": math.nan, "stride_time_s": math.nan,
           "duty_factor": math.nan}  # fmt: skip
    if n_cycles < MIN_CYCLES:
        return out
    out["stride_length_m"] = float(np.mean(np.diff(x_m[td])))
    out["stride_time_s"] = float(np.mean(np.diff(t_s[td])))
    # Sample counts, not times, so each cycle's duty factor is exactly stance/cycle samples.
    out["duty_factor"] = float(np.mean([contact[a:b].mean() for a, b in zip(td[:-1], td[1:])]))
    return out


def _is_paper_like(phase_deg: float, ratio: float) -> bool:
    if not (math.isfinite(phase_deg) and math.isfinite(ratio)):
        return False
    phase_err = abs((phase_deg - PAPER_PHASE_DEG + 180.0) % 360.0 - 180.0)
    return bool(phase_err <= PAPER_PHASE_TOL_DEG and abs(ratio - PAPER_RATIO) <= PAPER_RATIO_TOL)


def gait_features(
    traj: dict[str, np.ndarray], episode: int | None = None, skip_s: float = 1.0
) -> GaitFeatures:
    """Gait features of one episode (the first by default), skipping its first ``skip_s`` s.

    Frequencies come from the joint angles' spectra, strides from the right foot's
    touchdowns (debounced rising edges of contact_footR). Stride quantities are NaN with
    fewer than MIN_CYCLES complete cycles; everything is NaN for a window too short to
    analyse (e.g. a walker that fell during the start transient).
    """
    ep = select_episode(traj, episode)
    ep_id = int(np.asarray(ep["episode"])[0])
    t_all = np.asarray(ep["t_s"], dtype=float)
    # Debounce over the whole episode so that flickers are judged independently of the cut.
    cR_all = debounce_contact(ep["contact_footR"])
    cL_all = debounce_contact(ep["contact_footL"])
    keep = t_all >= t_all[0] + skip_s
    t = t_all[keep]
    nan = math.nan
    if t.size < 2:
        return GaitFeatures(ep_id, 0.0, nan, nan, nan, nan, 0, nan, nan, nan, nan, nan, nan,
                            nan, False)  # fmt: skip
    dt_s = float(np.median(np.diff(t)))
    x = np.asarray(ep["x_m"], dtype=float)[keep]
    hipR = np.asarray(ep["q_hipR_rad"], dtype=float)[keep]
    hipL = np.asarray(ep["q_hipL_rad"], dtype=float)[keep]
    kneeR = np.asarray(ep["q_kneeR_rad"], dtype=float)[keep]

    hip_f = dominant_frequency(hipR, dt_s)
    knee_f = dominant_frequency(kneeR, dt_s)
    ratio = knee_f / hip_f if hip_f > 0 else nan
    phase = phase_difference_deg(hipR, hipL, dt_s, hip_f)

    right = _cycles(cR_all[keep], t, x)
    left = _cycles(cL_all[keep], t, x)
    duties = [d for d in (right["duty_factor"], left["duty_factor"]) if math.isfinite(d)]
    stride_t = right["stride_time_s"]
    return GaitFeatures(
        episode=ep_id,
        analysed_s=float(t[-1] - t[0]),
        hip_phase_diff_deg=phase,
        hip_freq_hz=hip_f,
        knee_freq_hz=knee_f,
        knee_to_hip_freq_ratio=ratio,
        n_cycles=int(right["n_cycles"]),
        stride_length_m=right["stride_length_m"],
        stride_time_s=stride_t,
        cadence_spm=2.0 * 60.0 / stride_t if stride_t > 0 else nan,
        duty_factor=float(np.mean(duties)) if duties else nan,
        duty_factor_right=right["duty_factor"],
        duty_factor_left=left["duty_factor"],
        speed_mps=float((x[-1] - x[0]) / (t[-1] - t[0])) if t[-1] > t[0] else nan,
        paper_like=_is_paper_like(phase, ratio),
    )


# --------------------------------------------------------------------------- figure


def _reference_times(
    ref: dict[str, np.ndarray], anchor_s: float, stride_s: float, t_end_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Times (s) at which to draw the reference, and the index of each into its columns."""
    if "gait_phase" in ref:
        phase = ref["gait_phase"]
        n_rep = max(int(math.ceil((t_end_s - anchor_s) / stride_s)) + 1, 1)
        k = np.repeat(np.arange(n_rep), phase.size)
        idx = np.tile(np.arange(phase.size), n_rep)
        return anchor_s + (k + phase[idx]) * stride_s, idx
    t = ref["t_s"]
    return anchor_s + (t - t[0]), np.arange(t.size)


def _draw_reference(ax: Any, ref: dict[str, np.ndarray], joint: str, anchor_s: float,
                    stride_s: float, t0: float, t1: float) -> bool:  # fmt: skip
    """Overlay the reference's joint curves on ax; True if anything was drawn."""
    times, idx = _reference_times(ref, anchor_s, stride_s, t1)
    inside = (times >= t0) & (times <= t1)
    drawn = False
    for col, style in ((f"{joint}_rad", "-"), (f"{joint}L_rad", "--")):
        if col in ref and np.any(inside):
            y = np.where(inside, ref[col][idx], np.nan)
            ax.plot(times, y, style, color=REFERENCE_COLOR, lw=1.2, alpha=0.45, zorder=2)
            drawn = True
    return drawn


def _anchor_s(t: np.ndarray, contact_r: np.ndarray, t0: float, timed_reference: bool) -> float:
    """Where (s) to anchor the reference: at a right touchdown. A repeated (phase) reference at
    the last one before the window so it fills it, a timed one at the first one inside the
    window so the whole recording is seen."""
    td_t = t[rising_edges(contact_r)]
    before, inside = td_t[td_t <= t0], td_t[td_t >= t0]
    if timed_reference and inside.size:
        return float(inside[0])
    if before.size:
        return float(before[-1])
    return float(td_t[0]) if td_t.size else t0


def _stride_s(feats: GaitFeatures) -> float:
    """The stride time (s) a reference is scaled to: the measured one, else one hip period."""
    stride = feats.stride_time_s
    if not (math.isfinite(stride) and stride > 0):
        stride = 1.0 / feats.hip_freq_hz if feats.hip_freq_hz > 0 else math.nan
    return stride


def _draw_joint(ax: Any, ep: dict[str, np.ndarray], t: np.ndarray, joint: str, contact_r: np.ndarray,
                color: str, t0: float, t1: float) -> None:
    """One panel's own curves: right leg solid, left dashed, right-foot stance shaded; or a note
    where the episode ended before the window."""
    in_win = (t >= t0) & (t <= t1)
    if np.any(in_win):
        ax.fill_between(t, 0, 1, where=contact_r & in_win, step="mid", lw=0,
                        transform=ax.get_xaxis_transform(), color=color, alpha=0.08)
        for side, ls in (("R", "-"), ("L", "--")):
            q = np.where(in_win, np.asarray(ep[f"q_{joint}{side}_rad"], float), np.nan)
            ax.plot(t, q, ls, color=color, zorder=3)
    else:
        ax.text(0.5, 0.5, f"episode ended at {t[-1]:.2f} s,\nbefore this window",
                ha="center", va="center", transform=ax.transAxes, color="#666666",
                bbox={"facecolor": "white", "edgecolor": "none", "pad": 4})  # fmt: skip


def _subtitle(feats: GaitFeatures) -> str:
    """The measured gait under a column's title."""
    if not math.isfinite(feats.hip_phase_diff_deg):
        return "gait not measurable"
    sub = (f"hip L-R phase {feats.hip_phase_diff_deg:.0f}°, "
           f"knee/hip freq {feats.knee_to_hip_freq_ratio:.2f}")  # fmt: skip
    if math.isfinite(feats.stride_length_m):
        sub += f", stride {feats.stride_length_m:.2f} m"
    return sub


def _draw_column(axes: Any, col: int, label: str, traj: dict[str, np.ndarray],
                 reference: dict[str, np.ndarray] | None, t0: float, t1: float) -> bool:
    """Column ``col`` of the figure: hip (top) and knee (bottom) of the trajectory's first
    episode, the reference overlaid; True if a reference was drawn."""
    ep = select_episode(traj)
    t = np.asarray(ep["t_s"], dtype=float)
    t = t - t[0]
    color = engine_color(label)
    feats = gait_features(traj)
    contact_r = debounce_contact(ep["contact_footR"])
    anchor = _anchor_s(t, contact_r, t0, reference is not None and "t_s" in reference)
    stride = _stride_s(feats)
    drawn = False
    for row, joint in enumerate(("hip", "knee")):
        ax = axes[row, col]
        _draw_joint(ax, ep, t, joint, contact_r, color, t0, t1)
        if reference is not None and math.isfinite(stride):
            drawn |= _draw_reference(ax, reference, joint, anchor, stride, t0, t1)
        ax.set_xlim(t0, t1)
        if col == 0:
            ax.set_ylabel(
                "hip angle (rad)\n+ = leg swung backward" if joint == "hip"
                else "knee angle (rad)\n+ = flexed"
            )  # fmt: skip
        if row == 1:
            ax.set_xlabel("time (s)")
    axes[0, col].set_title(f"{label}\n", color=color)
    axes[0, col].text(0.5, 1.03, _subtitle(feats), transform=axes[0, col].transAxes, ha="center",
                      va="bottom", fontsize=9, color="#555555")  # fmt: skip
    return drawn


def _legend(fig: Any, reference: dict[str, np.ndarray] | None, any_reference: bool) -> None:
    """One legend for the whole figure: line styles mean the same in every panel and the colour
    of each column is named by its title."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    key = "#333333"
    handles = [
        Line2D([], [], color=key, ls="-", label="right leg"),
        Line2D([], [], color=key, ls="--", label="left leg"),
        Patch(color=key, alpha=0.12, lw=0, label="right-foot stance"),
    ]
    if any_reference:
        handles.append(Line2D([], [], color=REFERENCE_COLOR, alpha=0.45, lw=1.2,
                              label="reference (dashed: its other leg)"
                              if "hipL_rad" in reference else "reference"))  # fmt: skip
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles))


def plot_gait(
    trajectories: dict[str, dict[str, np.ndarray]],
    out_png: str | Path,
    reference: dict[str, np.ndarray] | None = None,
    window_s: tuple[float, float] = (2.0, 6.0),
) -> Path:
    """Hip (top row, as the paper's Fig. 5) and knee (bottom row, Fig. 7) angles over time.

    One column per label (usually the engine), first episode of each trajectory, time in
    seconds from the episode start limited to ``window_s``; right leg solid, left dashed,
    in the engine's colour; right-foot stance shaded. ``reference`` (from read_reference)
    is overlaid in grey. Writes a PNG at 120 dpi and returns its path.
    """
    # A bare Figure renders through Agg on savefig without pyplot, so no backend or display
    # is needed and the caller's pyplot state is left alone.
    import matplotlib
    from matplotlib.figure import Figure

    if not trajectories:
        raise ValueError("plot_gait needs at least one trajectory")
    t0, t1 = float(window_s[0]), float(window_s[1])
    if not t1 > t0:
        raise ValueError(f"window_s must be (start, end) with end > start, got {window_s}")
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    n_col = len(trajectories)

    with matplotlib.rc_context(STYLE_RC):
        fig = Figure(figsize=(max(4.2 * n_col, 6.0), 6.4), layout="constrained")
        # Room between columns so that one panel's last tick label does not run into the next.
        fig.get_layout_engine().set(wspace=0.06)
        axes = fig.subplots(2, n_col, sharex=True, sharey="row", squeeze=False)
        any_reference = False
        for col, (label, traj) in enumerate(trajectories.items()):
            any_reference |= _draw_column(axes, col, label, traj, reference, t0, t1)
        _legend(fig, reference, any_reference)
        fig.suptitle("Hip (top) and knee (bottom) angles while walking",
                     fontsize=13, fontweight="bold")  # fmt: skip
        fig.savefig(out_png, dpi=120)
    return out_png


# --------------------------------------------------------------------------- the experiment


def runs_of(paths: Sequence[Path]) -> dict[Path, Any]:
    """The run folders under ``paths`` and their configs; InputError naming a bad one, and for a
    run of a robot other than the walker (the gait analysis is the walker's)."""
    from biped_bench.experiments.comparison.common import InputError
    from biped_bench.store.runs import find_runs, read_config

    try:
        configs = {run: read_config(run) for run in find_runs(list(paths))}
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    others = [f"{run} ({c.robot})" for run, c in configs.items() if not c.is_walker]
    if others:  # the analysis reads the walker's hips, knees and two feet, against the paper's gait
        raise InputError(f"gait is the walker's analysis (left/right hip phase, knee-to-hip frequency ratio, "
                         f"strides of its two feet, against the paper's gait); these runs are of another robot: "
                         f"{', '.join(others)}. Compare other robots with 'biped-bench curves', 'transfer' "
                         "or 'robustness'")
    return configs


def parse_changes(physics: Sequence[str] = (), perturb: Sequence[str] = ()) -> dict[str, Any]:
    """The episode's changes of ``--physics`` and ``--perturb`` texts; InputError naming a bad one."""
    from biped_bench.experiments.comparison.common import InputError
    from biped_bench.experiments.training.evaluate import parse_perturb, parse_physics

    try:
        return {**parse_physics(list(physics)), **parse_perturb(list(perturb))}
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def reference_of(path: Path | None) -> dict[str, np.ndarray] | None:
    """:func:`read_reference` of ``path`` (None for none); InputError naming a malformed one."""
    from biped_bench.experiments.comparison.common import InputError

    try:
        return read_reference(path) if path else None
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def labels(configs: dict[Path, Any]) -> dict[Path, str]:
    """Each run's label in the table and figure: its engine, and its seed where several runs
    share the engine ("mujoco s2")."""
    engines = [c.backend for c in configs.values()]
    return {run: c.backend if engines.count(c.backend) == 1 else f"{c.backend} s{c.seed}"
            for run, c in configs.items()}


def run(paths: Sequence[Path], reference: Path | dict[str, np.ndarray] | None = None, seed: int = 0, *,
        out: Path | None = None, overwrite: bool = False, changes: dict[str, Any] | None = None,
        trust: bool = False, status: Callable[[str], ContextManager] | None = None,
        note: Callable[[str], None] | None = None, command: str | None = None) -> Result:
    """The gait of one deterministic evaluation episode (reset seed ``seed``, with ``changes``)
    of each run under ``paths`` on its own engine, made now where there is none, into ``out``:
    gait.csv (one row per run: the Result's rows), gait.png (with ``reference`` overlaid), the
    manifest last. ``status(text)`` is the context each evaluation runs in (the command: a
    spinner); ``note`` gets each run's walker note. InputError for bad input; ValueError for a run
    that cannot be evaluated (nothing written then)."""
    from biped_bench.experiments.comparison.common import Result, prepare, to_stderr
    from biped_bench.experiments.training import evaluate as ev
    from biped_bench.store.io import finish_out_dir, write_csv
    from biped_bench.store.paths import command_line, default_out

    configs = runs_of(paths)
    ref = reference if isinstance(reference, dict) or reference is None else reference_of(reference)
    out = prepare(default_out("gait") if out is None else out, overwrite)
    changes = dict(changes or {})
    trajectories = _evaluate_runs(configs, seed, changes, trust, status or (lambda _: nullcontext()),
                                  note or to_stderr)
    rows = [{"label": label, "backend": configs[run].backend, "run": run.name, **gait_features(traj).as_row()}
            for (run, label), traj in zip(labels(configs).items(), trajectories.values())]
    columns = ["label", "backend", "run", *[k for k in rows[0] if k not in ("label", "backend", "run")]]
    files = [write_csv(out / "gait.csv", rows, columns), plot_gait(trajectories, out / "gait.png", reference=ref)]
    physics_changes, perturb_changes = ev.split_changes(changes)
    finish_out_dir(out, command or command_line(), files, {**({"physics": physics_changes} if physics_changes else {}),
                                                           **({"perturb": perturb_changes} if perturb_changes else {})})
    return Result(rows, files, {"changes": changes})


def _evaluate_runs(configs: dict[Path, Any], seed: int, changes: dict[str, Any], trust: bool,
                   status: Callable[[str], ContextManager], note: Callable[[str], None]) -> dict[str, dict]:
    """Each run's trajectory (:func:`read_trajectory` of its evaluation), by label; its walker
    note said first."""
    from biped_bench.experiments.training.evaluate import evaluation_dir
    from biped_bench.model.versions import replay_note
    from biped_bench.store.runs import read_config_json

    trajectories = {}
    for run, label in labels(configs).items():
        if (text := replay_note(read_config_json(run), run.name)) is not None:
            note(text)
        with status(f"evaluating {run.name}"):
            folder = evaluation_dir(run, configs[run].backend, 1, seed, changes, trust=trust)
        trajectories[label] = read_trajectory(folder / "trajectory.csv")
    return trajectories


def table(result: Result) -> Table:
    """The gait of each run against the paper's, as the command prints it."""
    from rich.table import Table

    from biped_bench.experiments.training.evaluate import physics_tag

    out = Table(title="Learned gait vs the paper's (hips about 180 deg apart, knees at 2x the hip frequency)"
                      + physics_tag(result.summary["changes"]))
    for col in ("", "hip phase (deg)", "knee/hip freq", "stride (m)", "cadence (steps/min)", "duty factor",
                "speed (m/s)", "paper-like"):
        out.add_column(col, justify="right")
    out.add_row("paper", "~180", "~2", "", "", "", "0.83 (run)", "")
    for r in result.rows:
        out.add_row(r["label"], f"{r['hip_phase_diff_deg']:.0f}", f"{r['knee_to_hip_freq_ratio']:.2f}",
                    f"{r['stride_length_m']:.3f}", f"{r['cadence_spm']:.0f}", f"{r['duty_factor']:.2f}",
                    f"{r['speed_mps']:.3f}", "yes" if r["paper_like"] else "no")
    return out
