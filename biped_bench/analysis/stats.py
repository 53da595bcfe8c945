"""Aggregate statistics over seeds, the rliable way: robust point estimates with seeded,
repeatable percentile-bootstrap confidence intervals (scipy.stats.bootstrap; the learning-curve
bands and the two-level seeds-then-episodes interval, which scipy has no form of, are written
out here).

Every random draw goes through a ``numpy.random.Generator`` built from an explicit seed,
so the same inputs and seed always give the same interval.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

ArrayLike = Sequence[float] | np.ndarray


def _as_1d(values: ArrayLike, what: str = "values") -> np.ndarray:
    """Values as a flat float array; ValueError when there are none."""
    x = np.asarray(values, dtype=float).ravel()
    if x.size == 0:
        raise ValueError(f"{what} is empty: need at least one value")
    return x


def _check_confidence(confidence: float) -> None:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")


def iqm(values: ArrayLike) -> float:
    """Interquartile mean: mean of the middle 50 % of the values (25 % trimmed each side).

    Same semantics as ``scipy.stats.trim_mean(x, 0.25)``; robust to a few outlier seeds
    while using more of the data than the median.
    """
    from scipy import stats as _sps  # here: scipy.stats is slow to import, and few commands need it

    return float(_sps.trim_mean(_as_1d(values), 0.25))


def share_ci(k: int, n: int, confidence: float = 0.95) -> tuple[float, float, float]:
    """(k / n, low, high): a share of ``k`` successes in ``n`` trials (say seeds that reach a
    robust walk) with its exact (Clopper-Pearson) interval, which holds at any n, where a
    bootstrap of 10 seeds all of which succeeded would collapse to [1, 1]."""
    from scipy import stats as _sps

    _check_confidence(confidence)
    if not 0 <= k <= n or n < 1:
        raise ValueError(f"need 0 <= k <= n and n >= 1, got k={k}, n={n}")
    ci = _sps.binomtest(int(k), int(n)).proportion_ci(confidence_level=confidence, method="exact")
    return k / n, float(ci.low), float(ci.high)


def bootstrap_ci(
    values: ArrayLike,
    statistic: Callable[..., Any] = np.mean,
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """Percentile-bootstrap confidence interval of ``statistic`` of the values, by
    ``scipy.stats.bootstrap`` (one stratum of :func:`stratified_bootstrap_ci`).

    Returns (point, low, high) in the units of the values; ``point`` is the statistic of the
    data itself. A single value gives a collapsed interval (v, v, v).
    """
    return stratified_bootstrap_ci([values], statistic, n_boot=n_boot, confidence=confidence, seed=seed)


def aggregate_curves(
    curves: list[tuple[np.ndarray, np.ndarray]],
    grid: np.ndarray | None = None,
    n_points: int = 100,
    n_boot: int = 1000,
    confidence: float = 0.95,
    seed: int = 0,
) -> dict[str, Any]:
    """Mean learning curve over seeds with a per-point percentile-bootstrap band.

    Each curve is (x, y) for one seed, x strictly increasing (env steps, wall seconds, ...).
    Curves are linearly interpolated onto ``grid``, by default ``n_points`` points spanning
    only the x range that every curve covers (no extrapolation). Points of a given grid
    outside that common range are dropped, so the returned "x" may be shorter than ``grid``.

    Returns {"x", "mean", "low", "high": arrays over the grid, "y": (n, len(x)) interpolated
    curves, "n": number of curves, "confidence"}. With one curve the band collapses to it.
    """
    if len(curves) == 0:
        raise ValueError("aggregate_curves needs at least one (x, y) curve")
    _check_confidence(confidence)
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    xs, ys = _checked_curves(curves)
    grid_x = _common_grid(xs, grid, n_points)
    y = np.vstack([np.interp(grid_x, cx, cy) for cx, cy in zip(xs, ys)])
    mean = y.mean(axis=0)
    low, high = _band(y, n_boot, confidence, seed)
    return {
        "x": grid_x,
        "mean": mean,
        "low": low,
        "high": high,
        "y": y,
        "n": y.shape[0],
        "confidence": confidence,
    }


def _checked_curves(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Each curve's x and y as flat float arrays; ValueError naming a curve that is empty, of
    unequal lengths or not strictly increasing in x."""
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []
    for k, (cx, cy) in enumerate(curves):
        cx = np.asarray(cx, dtype=float).ravel()
        cy = np.asarray(cy, dtype=float).ravel()
        if cx.size == 0 or cx.size != cy.size:
            raise ValueError(
                f"curve {k}: x and y must be non-empty and of equal length "
                f"(got {cx.size} and {cy.size})"
            )
        if cx.size > 1 and np.any(np.diff(cx) <= 0):
            raise ValueError(f"curve {k}: x must be strictly increasing")
        xs.append(cx)
        ys.append(cy)
    return xs, ys


def _common_grid(xs: list[np.ndarray], grid: np.ndarray | None, n_points: int) -> np.ndarray:
    """The points of ``grid`` (by default ``n_points`` evenly spaced) within the x range every
    curve covers; ValueError when there are none."""
    x_lo = max(cx[0] for cx in xs)
    x_hi = min(cx[-1] for cx in xs)
    if x_lo > x_hi:
        raise ValueError(
            f"the curves share no common x range (latest start {x_lo:g} > earliest end {x_hi:g})"
        )
    if grid is None:
        if n_points < 1:
            raise ValueError(f"n_points must be >= 1, got {n_points}")
        # A single shared point (x_lo == x_hi) still gives a valid one-point grid.
        return np.linspace(x_lo, x_hi, n_points) if x_hi > x_lo else np.array([x_lo])
    grid_x = np.asarray(grid, dtype=float).ravel()
    grid_x = grid_x[(grid_x >= x_lo) & (grid_x <= x_hi)]
    if grid_x.size == 0:
        raise ValueError(
            f"no point of the given grid lies in the common x range [{x_lo:g}, {x_hi:g}]"
        )
    return grid_x


def _band(y: np.ndarray, n_boot: int, confidence: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-point percentile-bootstrap band of the mean over the rows (seeds) of ``y``; the mean
    itself for one row."""
    n = y.shape[0]
    if n == 1:
        mean = y.mean(axis=0)
        return mean.copy(), mean.copy()
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_boot, n))
    # Resampled means as (how often each seed was drawn) @ curves: one matmul instead
    # of an (n_boot, n, n_grid) array, so long grids stay cheap in memory.
    counts = (idx[:, :, None] == np.arange(n)[None, None, :]).sum(axis=1)
    boot_means = counts @ y / n
    alpha = 1.0 - confidence
    low, high = np.percentile(boot_means, [100 * alpha / 2, 100 * (1 - alpha / 2)], axis=0)
    return low, high


def first_crossing(x: ArrayLike, success: ArrayLike) -> float | None:
    """First x (same units as x) at which ``success`` is true, None if it never is.

    E.g. the env steps of the first evaluation whose walker reached the goal.
    """
    xa = np.asarray(x, dtype=float).ravel()
    sa = np.asarray(success, dtype=bool).ravel()
    if xa.size != sa.size:
        raise ValueError(f"x and success differ in length ({xa.size} vs {sa.size})")
    hits = np.flatnonzero(sa)
    return float(xa[hits[0]]) if hits.size else None


def hierarchical_bootstrap_ci(groups: Sequence[ArrayLike], n_boot: int = 2000, confidence: float = 0.95,
                              seed: int = 0) -> tuple[float, float, float]:
    """(point, low, high) of the mean over groups of each group's mean, with a two-level
    percentile bootstrap: resample the groups (seeds), then the values (episodes) within
    each drawn group. The interval thus covers both sources of variation.
    """
    _check_confidence(confidence)
    arrays = [_as_1d(g, "a group") for g in groups]
    if not arrays:
        raise ValueError("groups is empty: need at least one group")
    point = float(np.mean([a.mean() for a in arrays]))
    rng = np.random.default_rng(seed)
    n = len(arrays)
    means = np.empty(n_boot)
    for b in range(n_boot):
        picks = rng.integers(0, n, n)
        means[b] = np.mean([arrays[i][rng.integers(0, arrays[i].size, arrays[i].size)].mean() for i in picks])
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return point, float(low), float(high)


# -- rliable's aggregates (Agarwal et al. 2021), on scipy's bootstrap ------------------------------
# A stratum is one task (an engine, a transfer cell): its runs are resampled within it and never
# mixed with another's, which is what rliable calls the stratified bootstrap. scipy.stats.bootstrap
# does exactly that for several samples with paired=False: each sample is resampled on its own.

def stratified_bootstrap_ci(strata: Sequence[ArrayLike], statistic: Callable[..., float], n_boot: int = 2000,
                            confidence: float = 0.95, seed: int = 0,
                            vectorized: bool = False) -> tuple[float, float, float]:
    """(point, low, high) of ``statistic(*strata)`` with a percentile interval from
    ``scipy.stats.bootstrap``, each stratum resampled within itself (seeded: repeatable).

    ``statistic`` takes one 1-D array per stratum (``vectorized``: arrays of resamples along
    their last axis, and an ``axis`` keyword, as scipy's), one that a stratum's values
    repeated leave unchanged (a stratum of one value is resampled as two copies of it). Strata
    that are all single values give a collapsed interval.
    """
    _check_confidence(confidence)
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    data = tuple(_as_1d(s, "a stratum") for s in strata)
    if not data:
        raise ValueError("strata is empty: need at least one stratum")
    point = float(statistic(*data))
    if all(d.size == 1 for d in data):
        return point, point, point
    # scipy resamples only samples of two or more; a single run resamples to itself, and two
    # copies of it do the same for every statistic here (means, IQMs, proportions of pairs).
    data = tuple(np.repeat(d, 2) if d.size == 1 else d for d in data)
    from scipy import stats as _sps

    with np.errstate(invalid="ignore"):  # a stratum of equal values: a degenerate, valid distribution
        res = _sps.bootstrap(data, statistic if vectorized else (lambda *s: float(statistic(*s))),
                             n_resamples=n_boot, vectorized=vectorized, paired=False, confidence_level=confidence,
                             method="percentile", rng=np.random.default_rng(seed))
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    # Rounding in the percentile of a constant distribution can leave the point a hair outside.
    return point, min(low, point), max(high, point)


def iqm_of(*strata: np.ndarray) -> float:
    """IQM of all the strata's values together (rliable's aggregate IQM over runs and tasks)."""
    return iqm(np.concatenate(strata))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over the last axes of ``x`` (..., n) and ``y`` (..., m), batched
    over the axes before (the bootstrap's resamples)."""
    x, y = x[..., :, None], y[..., None, :]
    return np.mean((x > y) + 0.5 * (x == y), axis=(-2, -1))


def improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(X > Y) + P(X = Y) / 2 for one draw from each sample: the Mann-Whitney U statistic of x
    over len(x) len(y) (rliable's probability of improvement for one task). Dimensionless, in
    [0, 1]; 0.5 when neither tends to be larger. Infinite values compare as numbers do."""
    return float(_improvement(_as_1d(x, "x"), _as_1d(y, "y")))


def probability_of_improvement(xs: Sequence[ArrayLike], ys: Sequence[ArrayLike], n_boot: int = 2000,
                               confidence: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """(point, low, high) of the probability that X improves on Y, averaged over tasks:
    ``xs[t]`` and ``ys[t]`` are the two algorithms' scores (one per run) on task ``t``. The
    interval is a stratified bootstrap over all 2T samples (rliable's ``probability_of_improvement``
    with its interval estimates)."""
    if len(xs) != len(ys) or not xs:
        raise ValueError(f"need the same number (>= 1) of tasks for X and Y, got {len(xs)} and {len(ys)}")
    k = len(xs)

    def statistic(*s: np.ndarray, axis: int = -1) -> np.ndarray:  # resamples along the last axis
        return np.mean([_improvement(s[t], s[k + t]) for t in range(k)], axis=0)

    return stratified_bootstrap_ci([*xs, *ys], statistic, n_boot=n_boot, confidence=confidence, seed=seed,
                                   vectorized=True)


def performance_profile(strata: Sequence[ArrayLike], taus: ArrayLike, n_boot: int = 1000, confidence: float = 0.95,
                        seed: int = 0, inclusive: bool = False) -> dict[str, np.ndarray]:
    """rliable's performance profile: for each threshold tau, the fraction of runs scoring above
    tau (``inclusive``: at least tau), averaged over the strata (tasks), with a
    stratified-bootstrap band.

    Returns {"tau", "fraction", "low", "high"} (arrays over ``taus``)."""
    taus = np.asarray(taus, dtype=float).ravel()
    out = {"tau": taus, "fraction": np.empty(taus.size), "low": np.empty(taus.size), "high": np.empty(taus.size)}
    above = np.greater_equal if inclusive else np.greater
    for i, tau in enumerate(taus):
        out["fraction"][i], out["low"][i], out["high"][i] = stratified_bootstrap_ci(
            strata, lambda *s, t=tau, axis=-1: np.mean([np.mean(above(v, t), axis=axis) for v in s], axis=0),
            n_boot=n_boot, confidence=confidence, seed=seed, vectorized=True)
    return out


def seeds_for_width(values: ArrayLike, width: float, confidence: float = 0.95) -> int:
    """How many seeds a mean over seeds needs for its ``confidence`` interval to be at most
    ``width`` wide (in the values' units), given seeds that vary as ``values`` do: the normal
    approximation n = (2 z s / width)^2, s the sample standard deviation. A small power
    analysis: it assumes the spread seen is the spread there is."""
    _check_confidence(confidence)
    if not width > 0:
        raise ValueError(f"width must be > 0, got {width!r}")
    x = _as_1d(values)
    if x.size < 2:
        raise ValueError("need at least two values to estimate how seeds vary")
    from scipy import stats as _sps

    z = float(_sps.norm.ppf(0.5 + confidence / 2))
    s = float(np.std(x, ddof=1))
    return max(2, int(np.ceil((2 * z * s / width) ** 2)))
