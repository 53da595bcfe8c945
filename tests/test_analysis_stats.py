"""Known-answer tests of biped_bench.analysis.stats and .style."""

from __future__ import annotations

import numpy as np
import pytest

from biped_bench.analysis.stats import aggregate_curves, bootstrap_ci, first_crossing, iqm
from biped_bench.analysis.style import ENGINE_COLORS, FALLBACK_COLOR, apply_style, engine_color


# ------------------------------------------------------------------ iqm


def test_iqm_is_mean_of_middle_half():
    # 8 values: trimming 25 % each side drops {1, 2} and {90, 100}; middle = 3, 4, 5, 6.
    assert iqm([100, 1, 5, 3, 90, 2, 6, 4]) == pytest.approx(4.5)


def test_iqm_ignores_outliers_unlike_mean():
    values = [10.0] * 6 + [1e6, -1e6]
    assert iqm(values) == pytest.approx(10.0)


def test_iqm_empty_raises():
    with pytest.raises(ValueError, match="empty"):
        iqm([])


# ------------------------------------------------------------------ bootstrap_ci


def test_bootstrap_is_repeatable_and_seed_dependent():
    x = np.random.default_rng(1).normal(3.0, 1.0, size=25)
    a = bootstrap_ci(x, seed=7)
    b = bootstrap_ci(x, seed=7)
    c = bootstrap_ci(x, seed=8)
    assert a == b
    assert a[1:] != c[1:]
    point, low, high = a
    assert point == pytest.approx(x.mean())
    assert low < point < high


def test_bootstrap_interval_width_matches_standard_error():
    # For the mean of n normal samples the 95 % interval is about +- 1.96 s / sqrt(n).
    x = np.random.default_rng(2).normal(0.0, 2.0, size=400)
    _, low, high = bootstrap_ci(x, n_boot=4000, seed=0)
    expected_half = 1.96 * x.std(ddof=1) / np.sqrt(x.size)
    assert (high - low) / 2 == pytest.approx(expected_half, rel=0.1)


def test_bootstrap_covers_true_mean_about_95_percent():
    rng = np.random.default_rng(123)
    true_mean = 5.0
    n_trials = 300
    covered = 0
    for trial in range(n_trials):
        x = rng.normal(true_mean, 2.0, size=30)
        _, low, high = bootstrap_ci(x, n_boot=500, seed=trial)
        covered += low <= true_mean <= high
    assert 0.90 <= covered / n_trials <= 0.99


def test_bootstrap_with_non_vectorised_statistic():
    # iqm takes no axis argument: the loop fallback must give a sensible interval.
    x = np.arange(20, dtype=float)
    point, low, high = bootstrap_ci(x, statistic=iqm, n_boot=300, seed=0)
    assert point == pytest.approx(9.5)
    assert low < 9.5 < high


def test_bootstrap_single_value_collapses():
    assert bootstrap_ci([4.2]) == (4.2, 4.2, 4.2)


def test_bootstrap_empty_raises_clear_message():
    with pytest.raises(ValueError, match="empty"):
        bootstrap_ci([])


def test_bootstrap_rejects_bad_confidence():
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_ci([1.0, 2.0], confidence=95)


# ------------------------------------------------------------------ aggregate_curves


def test_aggregate_curves_uses_common_range_and_interpolates():
    # Three seeds y = x + offset on different x supports; common range is [10, 80].
    curves = [
        (np.array([0.0, 50.0, 100.0]), np.array([0.0, 50.0, 100.0]) + 1.0),
        (np.array([10.0, 40.0, 80.0]), np.array([10.0, 40.0, 80.0]) + 2.0),
        (np.array([5.0, 90.0]), np.array([5.0, 90.0]) + 3.0),
    ]
    out = aggregate_curves(curves, n_points=8, n_boot=500, seed=0)
    assert out["n"] == 3
    assert out["x"][0] == 10.0 and out["x"][-1] == 80.0 and out["x"].size == 8
    np.testing.assert_allclose(out["mean"], out["x"] + 2.0)
    np.testing.assert_allclose(out["y"][1], out["x"] + 2.0)
    # Band of the mean of {1, 2, 3} offsets: between the smallest and largest offset.
    assert np.all(out["low"] <= out["mean"]) and np.all(out["mean"] <= out["high"])
    assert np.all(out["low"] >= out["x"] + 1.0 - 1e-12)
    assert np.all(out["high"] <= out["x"] + 3.0 + 1e-12)
    assert np.all(out["high"] - out["low"] > 0)


def test_aggregate_curves_band_matches_scalar_bootstrap_scale():
    rng = np.random.default_rng(5)
    offsets = rng.normal(0.0, 1.0, size=12)
    x = np.linspace(0.0, 1.0, 11)
    curves = [(x, np.full_like(x, o)) for o in offsets]
    out = aggregate_curves(curves, n_boot=2000, seed=3)
    _, low, high = bootstrap_ci(offsets, n_boot=2000, seed=3)
    # Same data at every grid point, so the band is flat and close to the scalar interval.
    assert np.ptp(out["low"]) < 1e-12 and np.ptp(out["high"]) < 1e-12
    assert out["low"][0] == pytest.approx(low, abs=0.1)
    assert out["high"][0] == pytest.approx(high, abs=0.1)


def test_aggregate_curves_repeatable():
    x = np.linspace(0, 1, 5)
    curves = [(x, x * k) for k in range(1, 6)]
    a = aggregate_curves(curves, seed=4)
    b = aggregate_curves(curves, seed=4)
    np.testing.assert_array_equal(a["low"], b["low"])
    np.testing.assert_array_equal(a["high"], b["high"])


def test_aggregate_curves_given_grid_clipped_to_coverage():
    curves = [(np.array([0.0, 10.0]), np.array([0.0, 10.0])),
              (np.array([2.0, 8.0]), np.array([2.0, 8.0]))]  # fmt: skip
    out = aggregate_curves(curves, grid=np.arange(0.0, 11.0, 1.0))
    np.testing.assert_array_equal(out["x"], np.arange(2.0, 9.0, 1.0))
    np.testing.assert_allclose(out["mean"], out["x"])


def test_aggregate_single_curve_band_collapses():
    x = np.array([0.0, 1.0, 2.0])
    out = aggregate_curves([(x, np.array([1.0, 3.0, 2.0]))], n_points=5)
    np.testing.assert_allclose(out["mean"], [1.0, 2.0, 3.0, 2.5, 2.0])
    np.testing.assert_array_equal(out["low"], out["mean"])
    np.testing.assert_array_equal(out["high"], out["mean"])
    assert out["n"] == 1


def test_aggregate_curves_errors():
    with pytest.raises(ValueError, match="at least one"):
        aggregate_curves([])
    with pytest.raises(ValueError, match="common x range"):
        aggregate_curves([(np.array([0.0, 1.0]), np.zeros(2)), (np.array([2.0, 3.0]), np.zeros(2))])
    with pytest.raises(ValueError, match="increasing"):
        aggregate_curves([(np.array([0.0, 2.0, 1.0]), np.zeros(3))])


# ------------------------------------------------------------------ first_crossing


def test_first_crossing():
    steps = [1000, 2000, 3000, 4000]
    assert first_crossing(steps, [False, False, True, True]) == 3000.0
    assert first_crossing(steps, [0, 1, 0, 1]) == 2000.0
    assert first_crossing(steps, [False] * 4) is None
    with pytest.raises(ValueError, match="length"):
        first_crossing([1, 2], [True])


# ------------------------------------------------------------------ style


def test_engine_colors():
    assert ENGINE_COLORS == {"pybullet": "#E69F00", "mujoco": "#0072B2", "dart": "#009E73"}
    assert engine_color("MuJoCo") == "#0072B2"
    assert engine_color("bullet-ablation") == FALLBACK_COLOR
    assert len(set(ENGINE_COLORS.values()) | {FALLBACK_COLOR}) == 4


def test_apply_style_sets_agg_and_clean_axes():
    import matplotlib

    apply_style()
    assert matplotlib.get_backend().lower() == "agg"
    assert matplotlib.rcParams["axes.grid"] is True
    assert matplotlib.rcParams["axes.spines.top"] is False
    assert matplotlib.rcParams["axes.spines.right"] is False


def test_analysis_imports_no_physics_engine_or_torch():
    # Results must be analysable on a machine without any engine installed.
    import subprocess
    import sys

    code = (
        "import sys, biped_bench.analysis\n"
        "bad = [m for m in ('pybullet', 'mujoco', 'dartpy', 'torch') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_hierarchical_bootstrap_known_answers():
    from biped_bench.analysis.stats import hierarchical_bootstrap_ci

    # Identical values everywhere: no uncertainty at all.
    assert hierarchical_bootstrap_ci([[1.0, 1.0], [1.0, 1.0, 1.0]]) == (1.0, 1.0, 1.0)
    # Mean of group means, not of all values: (0 + 1) / 2 with unequal group sizes.
    point, low, high = hierarchical_bootstrap_ci([[0.0], [1.0, 1.0, 1.0, 1.0]], seed=3)
    assert point == 0.5 and low == 0.0 and high == 1.0
    # Repeatable, and the interval covers the truth for a plain case.
    rng = np.random.default_rng(0)
    groups = [rng.normal(2.0, 1.0, 20) for _ in range(6)]
    a = hierarchical_bootstrap_ci(groups, n_boot=500, seed=1)
    assert a == hierarchical_bootstrap_ci(groups, n_boot=500, seed=1)
    assert a[1] < 2.0 < a[2] and a[1] < a[0] < a[2]


# -- rliable's aggregates on scipy's bootstrap --------------------------------------------------

def test_improvement_is_mann_whitney_u_over_pairs():
    from scipy.stats import mannwhitneyu

    from biped_bench.analysis.stats import improvement

    assert improvement([3, 4], [1, 2, 3.5]) == pytest.approx(5 / 6)  # 3 beats 1 and 2, 4 beats all three
    assert improvement([1, 2], [1, 2]) == 0.5  # ties count half
    assert improvement([np.inf], [1e9]) == 1.0 and improvement([-np.inf], [-np.inf]) == 0.5
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 5, 30), rng.integers(1, 6, 20)  # many ties
    assert improvement(x, y) == pytest.approx(mannwhitneyu(x, y).statistic / (30 * 20))


def test_probability_of_improvement_known_answers():
    from biped_bench.analysis.stats import probability_of_improvement

    assert probability_of_improvement([[1, 2, 3]], [[0, 0, 0]]) == (1.0, 1.0, 1.0)
    # X always wins task 1 and always loses task 2: 0.5 in every stratified resample. A bootstrap
    # that pooled the tasks would move.
    assert probability_of_improvement([[1, 1, 1], [0, 0]], [[0, 0], [1, 1, 1]]) == (0.5, 0.5, 0.5)
    rng = np.random.default_rng(1)
    same = [probability_of_improvement([rng.normal(size=10)], [rng.normal(size=10)], n_boot=500, seed=k)
            for k in range(40)]
    assert np.mean([lo <= 0.5 <= hi for _, lo, hi in same]) >= 0.85  # one distribution: 0.5 inside
    shifted = probability_of_improvement([rng.normal(2, 1, 10)], [rng.normal(0, 1, 10)], n_boot=500)
    assert shifted[1] > 0.5 and shifted[0] > 0.8  # two sigma apart: settled


def test_stratified_bootstrap_covers_the_mean_and_repeats():
    from biped_bench.analysis.stats import iqm_of, stratified_bootstrap_ci

    rng = np.random.default_rng(2)
    hits = [lo <= 0.0 <= hi for _, lo, hi in (stratified_bootstrap_ci([rng.normal(size=20)], np.mean, n_boot=400, seed=k)
                                               for k in range(150))]
    assert 0.86 <= np.mean(hits) <= 0.99  # a 95 % interval, near 95 % of the time
    data = [rng.normal(size=8), rng.normal(5, 1, size=8)]
    assert stratified_bootstrap_ci(data, iqm_of, seed=3) == stratified_bootstrap_ci(data, iqm_of, seed=3)
    point, low, high = stratified_bootstrap_ci(data, iqm_of, seed=3)
    assert point == pytest.approx(iqm(np.concatenate(data))) and low < point < high
    assert stratified_bootstrap_ci([[4.0]], np.mean) == (4.0, 4.0, 4.0)
    with pytest.raises(ValueError, match="empty"):
        stratified_bootstrap_ci([], np.mean)


def test_performance_profile_fractions_and_band():
    from biped_bench.analysis.stats import performance_profile

    prof = performance_profile([[0.1, 0.5, 0.9], [1.0, 1.0]], [0.0, 0.5, 0.95], n_boot=300)
    # averaged over the two tasks: (3/3 + 2/2)/2, (1/3 + 1)/2, (0 + 1)/2
    np.testing.assert_allclose(prof["fraction"], [1.0, 2 / 3, 0.5])
    assert np.all(prof["low"] <= prof["fraction"]) and np.all(prof["fraction"] <= prof["high"])
    assert prof["low"][0] == prof["high"][0] == 1.0  # every resample is above 0


def test_seeds_for_width_is_the_normal_approximation_and_holds():
    from biped_bench.analysis.stats import bootstrap_ci, seeds_for_width

    values = [0.0, 1.0] * 10  # seeds that walk or do not, half and half: s = 0.513
    n = seeds_for_width(values, 0.3)
    assert n == int(np.ceil((2 * 1.959964 * np.std(values, ddof=1) / 0.3) ** 2)) == 45
    assert seeds_for_width(values, 0.6) == 12  # half the width: a quarter of the seeds
    rng = np.random.default_rng(4)
    widths = [np.subtract(*bootstrap_ci(rng.integers(0, 2, n), n_boot=500, seed=k)[2:0:-1]) for k in range(30)]
    assert 0.24 <= np.mean(widths) <= 0.32  # the seeds it asks for give about the width asked for
    with pytest.raises(ValueError, match="two values"):
        seeds_for_width([1.0], 0.3)
