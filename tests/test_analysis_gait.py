"""Known-answer tests of biped_bench.experiments.comparison.gait on synthetic walking trajectories."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from biped_bench.experiments.comparison.gait import (
    TRAJECTORY_COLUMNS,
    GaitFeatures,
    debounce_contact,
    gait_features,
    plot_gait,
    read_reference,
    read_trajectory,
)

RATE_HZ = 50.0


def synthetic_walk(
    freq_hz: float = 0.9,
    speed_mps: float = 1.2,
    duty: float = 0.6,
    duration_s: float = 10.0,
    hip_phase_rad: float = math.pi,
    knee_phase_rad: float = 0.4,
    episode: int = 0,
) -> dict[str, np.ndarray]:
    """A walker with a known gait: sinusoidal joints, periodic contacts, constant speed."""
    t = np.arange(0.0, duration_s, 1.0 / RATE_HZ)
    w = 2 * np.pi * freq_hz
    cycle_phase = (freq_hz * t) % 1.0  # 0 = right touchdown
    traj = {name: np.zeros_like(t) for name in TRAJECTORY_COLUMNS}
    traj.update(
        episode=np.full(t.size, episode, dtype=int),
        t_s=t,
        x_m=speed_mps * t,
        z_m=np.full_like(t, 0.9),
        vx_mps=np.full_like(t, speed_mps),
        q_hipR_rad=0.3 * np.sin(w * t),
        q_hipL_rad=0.3 * np.sin(w * t + hip_phase_rad),
        q_kneeR_rad=0.4 + 0.3 * np.sin(2 * w * t + knee_phase_rad),
        q_kneeL_rad=0.4 + 0.3 * np.sin(2 * w * t + knee_phase_rad + 2 * hip_phase_rad),
        contact_footR=(cycle_phase < duty).astype(float),
        contact_footL=(((cycle_phase + 0.5) % 1.0) < duty).astype(float),
    )
    return traj


def write_trajectory_csv(path: Path, traj: dict[str, np.ndarray], extra: dict | None = None) -> None:
    cols = dict(traj)
    n = len(cols["t_s"])
    if extra:
        cols.update({k: [v] * n for k, v in extra.items()})
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        for i in range(n):
            w.writerow([cols[k][i] for k in cols])


@pytest.fixture(scope="module")
def walk() -> dict[str, np.ndarray]:
    return synthetic_walk()


# ------------------------------------------------------------------ features


def test_features_of_paper_like_gait(walk):
    f = 0.9
    feats = gait_features(walk)
    assert isinstance(feats, GaitFeatures)
    assert feats.hip_phase_diff_deg == pytest.approx(180.0, abs=3.0)
    assert feats.hip_freq_hz == pytest.approx(f, rel=0.01)
    assert feats.knee_freq_hz == pytest.approx(2 * f, rel=0.01)
    assert feats.knee_to_hip_freq_ratio == pytest.approx(2.0, abs=0.05)
    assert feats.stride_length_m == pytest.approx(1.2 / f, rel=0.02)
    assert feats.stride_time_s == pytest.approx(1 / f, rel=0.02)
    assert feats.cadence_spm == pytest.approx(2 * 60 * f, rel=0.02)
    assert feats.duty_factor == pytest.approx(0.6, abs=0.03)
    assert feats.duty_factor_right == pytest.approx(0.6, abs=0.03)
    assert feats.duty_factor_left == pytest.approx(0.6, abs=0.03)
    assert feats.speed_mps == pytest.approx(1.2, rel=1e-6)
    # Right touchdowns at k / 0.9 s within [1, 9.98] s: k = 1..8, so 7 complete cycles.
    assert feats.n_cycles == 7
    assert feats.analysed_s == pytest.approx(8.98)
    assert feats.paper_like is True


def test_phase_is_measured_not_assumed():
    # Left hip lagging by a quarter cycle: sin(wt - pi/2) is +270 deg in [0, 360).
    feats = gait_features(synthetic_walk(hip_phase_rad=-math.pi / 2))
    assert feats.hip_phase_diff_deg == pytest.approx(270.0, abs=3.0)
    assert feats.paper_like is False


def test_hips_in_phase_are_not_paper_like():
    feats = gait_features(synthetic_walk(hip_phase_rad=0.0))
    phase_err = min(feats.hip_phase_diff_deg, 360.0 - feats.hip_phase_diff_deg)
    assert phase_err < 3.0
    assert feats.knee_to_hip_freq_ratio == pytest.approx(2.0, abs=0.05)
    assert feats.paper_like is False


def test_knee_at_hip_frequency_is_not_paper_like():
    walk = synthetic_walk(freq_hz=1.1)
    walk["q_kneeR_rad"] = 0.4 + 0.3 * np.sin(2 * np.pi * 1.1 * walk["t_s"])
    feats = gait_features(walk)
    assert feats.knee_to_hip_freq_ratio == pytest.approx(1.0, abs=0.05)
    assert feats.hip_phase_diff_deg == pytest.approx(180.0, abs=3.0)
    assert feats.paper_like is False


def test_contact_flickers_are_debounced():
    walk = synthetic_walk()
    clean = gait_features(walk)
    c = walk["contact_footR"].copy()
    t = walk["t_s"]
    cycle_phase = (0.9 * t) % 1.0
    mid_stance = np.flatnonzero((t > 3.0) & (np.abs(cycle_phase - 0.3) < 0.01))[0]
    mid_swing = np.flatnonzero((t > 5.0) & (np.abs(cycle_phase - 0.8) < 0.01))[0]
    assert c[mid_stance] == 1 and c[mid_swing] == 0 and c[mid_swing + 1] == 0
    c[mid_stance] = 0  # 1-sample lift-off in mid-stance
    c[mid_swing : mid_swing + 2] = 1  # 2-sample touch in mid-swing
    assert np.sum(np.diff(c) != 0) == np.sum(np.diff(walk["contact_footR"]) != 0) + 4
    walk["contact_footR"] = c
    noisy = gait_features(walk)
    assert noisy.n_cycles == clean.n_cycles
    assert noisy.stride_time_s == pytest.approx(clean.stride_time_s)
    assert noisy.duty_factor_right == pytest.approx(clean.duty_factor_right, abs=1e-9)


def test_debounce_contact_known_answer():
    raw = np.array([0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1, 0, 1, 1, 1, 0, 0, 0, 0])
    want = np.array([0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0], dtype=bool)
    np.testing.assert_array_equal(debounce_contact(raw), want)


def test_episode_selection_and_too_few_cycles():
    a = synthetic_walk(freq_hz=0.9, episode=3)
    b = synthetic_walk(freq_hz=1.3, episode=5)
    both = {k: np.concatenate([a[k], b[k]]) for k in a}
    assert gait_features(both).episode == 3  # first in file by default
    assert gait_features(both).hip_freq_hz == pytest.approx(0.9, rel=0.01)
    assert gait_features(both, episode=5).hip_freq_hz == pytest.approx(1.3, rel=0.01)
    with pytest.raises(ValueError, match="episode 7"):
        gait_features(both, episode=7)
    # [1, 2.98] s at 0.9 Hz holds right touchdowns at 1.11 and 2.22 s: one cycle, too few.
    short = synthetic_walk(duration_s=3.0)
    feats = gait_features(short)
    assert feats.n_cycles == 1
    assert math.isnan(feats.stride_length_m) and math.isnan(feats.cadence_spm)
    assert math.isnan(feats.duty_factor_right)
    assert feats.speed_mps == pytest.approx(1.2)


def test_walker_that_fell_early_has_no_gait():
    # 80 samples = 1.6 s: the 0.58 s left after the skip is under two gait periods.
    fell = {k: v[:80] for k, v in synthetic_walk(freq_hz=0.8).items()}
    feats = gait_features(fell)
    assert math.isnan(feats.hip_freq_hz) and math.isnan(feats.hip_phase_diff_deg)
    assert feats.n_cycles == 0 and math.isnan(feats.stride_length_m)
    assert feats.paper_like is False
    # Fell during the start transient itself: nothing is left to analyse.
    gone = gait_features({k: v[:40] for k, v in synthetic_walk().items()})
    assert gone.analysed_s == 0.0 and math.isnan(gone.speed_mps) and gone.paper_like is False


def test_as_row_is_flat_and_complete(walk):
    row = gait_features(walk).as_row()
    assert set(row) >= {"hip_phase_diff_deg", "hip_freq_hz", "knee_freq_hz",
                        "knee_to_hip_freq_ratio", "n_cycles", "stride_length_m",
                        "stride_time_s", "cadence_spm", "duty_factor", "speed_mps",
                        "paper_like"}  # fmt: skip
    assert all(type(v) in (int, float, bool) for v in row.values())  # no numpy scalars
    assert row["paper_like"] is True


# ------------------------------------------------------------------ reading


def test_read_trajectory_round_trip(tmp_path, walk):
    path = tmp_path / "trajectory.csv"
    write_trajectory_csv(path, walk, extra={"backend": "mujoco", "reward": 0.5})
    traj = read_trajectory(path)
    assert traj["episode"].dtype.kind == "i"
    for name in TRAJECTORY_COLUMNS:
        np.testing.assert_allclose(traj[name], walk[name], err_msg=name)
    assert traj["backend"][0] == "mujoco"
    np.testing.assert_allclose(traj["reward"], 0.5)
    assert gait_features(traj) == gait_features(walk)


def test_read_trajectory_missing_column_names_it_and_file(tmp_path, walk):
    path = tmp_path / "broken_traj.csv"
    partial = {k: v for k, v in walk.items() if k not in ("contact_footL", "tau_kneeR_nm")}
    write_trajectory_csv(path, partial)
    with pytest.raises(ValueError) as err:
        read_trajectory(path)
    msg = str(err.value)
    assert "broken_traj.csv" in msg and "contact_footL" in msg and "tau_kneeR_nm" in msg


def test_read_trajectory_empty_and_corrupt(tmp_path, walk):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(ValueError, match="empty.csv.*empty"):
        read_trajectory(empty)
    header_only = tmp_path / "header.csv"
    header_only.write_text(",".join(TRAJECTORY_COLUMNS) + "\n")
    with pytest.raises(ValueError, match="no data rows"):
        read_trajectory(header_only)
    corrupt = tmp_path / "corrupt.csv"
    write_trajectory_csv(corrupt, {k: v[:5] for k, v in walk.items()})
    lines = corrupt.read_text().splitlines()
    lines[3] = lines[3].replace(",", ",oops,", 1)  # a stray field shifts the row
    corrupt.write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match="corrupt.csv.*row 4 has the wrong number of fields"):  # line 4 (header: 1)
        read_trajectory(corrupt)
    bad_number = tmp_path / "bad_number.csv"
    write_trajectory_csv(bad_number, {**{k: v[:3] for k, v in walk.items()},
                                      "x_m": ["0.0", "abc", "0.1"]})  # fmt: skip
    with pytest.raises(ValueError, match="bad_number.csv.*'x_m'.*abc"):
        read_trajectory(bad_number)


def test_read_reference_timed_and_phase(tmp_path):
    timed = tmp_path / "ref_timed.csv"
    timed.write_text("# human walk, one leg\nt_s,hip_rad,knee_rad\n0.0,0.1,0.2\n0.5,-0.1,0.6\n1.0,0.1,0.2\n")
    ref = read_reference(timed)
    assert set(ref) == {"t_s", "hip_rad", "knee_rad"}
    np.testing.assert_allclose(ref["knee_rad"], [0.2, 0.6, 0.2])

    phased = tmp_path / "ref_phase.csv"
    phased.write_text("gait_phase,hip_rad,knee_rad,hipL_rad,kneeL_rad\n"
                      "0.0,0.3,0.1,-0.3,0.5\n0.5,-0.3,0.5,0.3,0.1\n1.0,0.3,0.1,-0.3,0.5\n")  # fmt: skip
    ref = read_reference(phased)
    assert set(ref) == {"gait_phase", "hip_rad", "knee_rad", "hipL_rad", "kneeL_rad"}
    np.testing.assert_allclose(ref["gait_phase"], [0.0, 0.5, 1.0])
    np.testing.assert_allclose(ref["hipL_rad"], [-0.3, 0.3, -0.3])


@pytest.mark.parametrize(
    "text, match",
    [
        ("hip_rad,knee_rad\n0.1,0.2\n0.2,0.3\n", "'t_s' or 'gait_phase'"),
        ("t_s,gait_phase,hip_rad,knee_rad\n0,0,0,0\n1,1,0,0\n", "exactly one"),
        ("t_s,hip_rad\n0,0.1\n1,0.2\n", "knee_rad"),
        ("gait_phase,hip_rad,knee_rad\n0,0,0\n1.5,0,0\n", r"\[0, 1\]"),
        ("t_s,hip_rad,knee_rad\n1,0,0\n0,0,0\n", "increasing"),
        ("t_s,hip_rad,knee_rad\n0,0,0\n1,x,0\n", "not a number"),
    ],
)
def test_read_reference_malformed(tmp_path, text, match):
    path = tmp_path / "bad_ref.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        read_reference(path)
    assert "bad_ref.csv" in str(err.value)


# ------------------------------------------------------------------ figure


def test_plot_gait_writes_png(tmp_path, walk):
    ref_path = tmp_path / "ref.csv"
    phase = np.linspace(0.0, 1.0, 51)
    with ref_path.open("w") as fh:
        fh.write("gait_phase,hip_rad,knee_rad\n")
        for p in phase:
            fh.write(f"{p},{-0.35 * np.cos(2 * np.pi * p)},{0.5 - 0.4 * np.cos(4 * np.pi * p)}\n")
    trajectories = {
        "pybullet": walk,
        "mujoco": synthetic_walk(freq_hz=1.0),
        "dart": synthetic_walk(freq_hz=0.8, hip_phase_rad=0.0),
    }
    out = plot_gait(trajectories, tmp_path / "figs" / "gait.png", reference=read_reference(ref_path))
    data = Path(out).read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000  # three columns of curves, not a blank canvas
    # Three 4.2-inch columns at 120 dpi: the PNG's width (bytes 16-20 of the IHDR) is ~1500 px.
    assert 1200 < int.from_bytes(data[16:20], "big") < 1800


def test_plot_gait_survives_episode_that_ended_early(tmp_path):
    fell = {k: v[:80] for k, v in synthetic_walk().items()}
    out = plot_gait({"dart": fell, "custom": synthetic_walk()}, tmp_path / "g.png")
    assert out.stat().st_size > 10_000
