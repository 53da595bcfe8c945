"""``biped-bench curves``: learning curves and final performance over seeds, per engine.

Reads run folders made by ``biped-bench train`` and, for every group of runs with the same
(engine, algorithm, preset), aggregates the periodic deterministic evaluations over seeds:

- ``curves.csv`` / ``curves.png``: the mean evaluation metric over seeds and its 95 %
  percentile-bootstrap band, against environment steps and against wall-clock time;
- ``final.csv``: per group, the final evaluation summarised the rliable way (interquartile
  mean over seeds with a bootstrap interval), the mean final distance and success rate, and
  how many seeds walked the goal distance and how soon (the median over all seeds, one that
  never walked counting as the slowest: empty when half or more never walked);
- ``final_seeds.csv``: the same numbers per seed, to check the summary by hand.

Runs of another robot (``train --robot hopper``) are read alike: the default metric, the return,
is the one rl-zoo3 and Gymnasium report for Hopper and Walker2d (success there is only staying
healthy to the time limit, which a policy that stands reaches); the axes name the robot's own
control rate and success, and ``distance_m`` is its root's forward travel.

Runs of different tasks (a different ``config["env"]``: reward, goal distance, physics...) or
settings (``--set`` overrides) are refused unless ``allow_mixed``, which makes each setting a
group of its own, labelled by what differs. Step budgets may differ (a run
that stopped on success is held at its last evaluation up to the group's largest budget).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from biped_bench.store.runs import find_runs

METRICS: dict[str, str] = {
    "return": "evaluation return (sum of rewards)",
    "distance_m": "distance walked (m)",
    "success_rate": "success rate (fraction of evaluation episodes)",
}
CURVES_COLUMNS = ("group", "backend", "algo", "preset", "axis", "x", "mean", "low", "high", "n_seeds", "metric")
FINAL_COLUMNS = ("group", "backend", "algo", "preset", "n_seeds", "metric", "final_iqm", "final_iqm_low",
                 "final_iqm_high", "final_mean", "final_distance_m_mean", "final_success_rate_mean",
                 "walked", "n_walked", "median_first_walk_steps", "median_first_walk_wall_s",
                 "robust", "n_robust", "median_robust_walk_steps", "median_robust_walk_wall_s",
                 "confidence", "n_boot", "n_unfinished")
FINAL_SEEDS_COLUMNS = ("group", "seed", "run", "final_return", "final_distance_m", "final_success_rate",
                       "first_walk_steps", "first_walk_wall_s", "robust_walk_steps", "robust_walk_wall_s",
                       "final_steps", "run_state")
IMPROVEMENT_COLUMNS = ("group_x", "group_y", "score", "n_x", "n_y", "probability", "low", "high", "confidence", "n_boot")
# The scores compared seed against seed: the final evaluation (higher is better), and how soon
# a seed first walked (fewer steps is better; a seed that never did loses to every one that did).
IMPROVEMENT_SCORES = ("final", "first_walk")
CONFIDENCE = 0.95
MAX_GRID = 400  # curve points per group and axis: enough for a smooth plot, small CSV
ENGINE_ORDER = ("pybullet", "mujoco", "dart")
LINE_STYLES = ("-", "--", ":", "-.")
# Columns of progress.csv this command reads.
_NEEDED = ("kind", "timesteps", "wall_s", "return", "distance_m", "success_rate")


@dataclass
class RunCurves:
    """One run's evaluation rows as arrays: steps (env steps), wall_s (s), metrics."""

    path: Path
    backend: str
    algo: str
    preset: str
    seed: int
    total_steps: int
    state: str
    stopped_on_success: bool
    env: dict[str, Any]
    preset_config: dict[str, Any]
    steps: np.ndarray
    wall_s: np.ndarray
    values: dict[str, np.ndarray] = field(default_factory=dict)  # metric -> per eval row
    randomize: list[str] = field(default_factory=list)  # the run's domain randomisation
    # The first robust walk (9 of 10 fresh episodes in every training engine): steps, seconds.
    robust_walk: tuple[float, float] | None = None
    robust_tested: bool = False  # runs made before the robust test have no robust rows
    robot: str = "walker"  # the run's robot (train --robot)

    @property
    def label(self) -> str:
        """"engine algo/preset", "pybullet+dart td3/fast" for a multi-engine run, and the
        randomised settings: a randomised run is trained differently, on the same task."""
        names = ",".join(t.partition("=")[0] for t in self.randomize)
        return f"{self.backend} {self.algo}/{self.preset}" + (f" DR({names})" if names else "")

    @property
    def task(self) -> str:
        """What must be equal for curves to compare: the env config (the task itself)."""
        return json.dumps({"env": self.env}, sort_keys=True)


# -- finding and reading runs -------------------------------------------------------------

def load_runs(runs: Sequence[Path]) -> list[RunCurves]:
    """Config and evaluation rows of every run; ValueError naming the file for a bad one."""
    from biped_bench.store import runs as rf

    out = []
    for run in map(Path, runs):
        config = rf.read_config(run)  # RunError (a ValueError) names the file
        raw = rf.read_config_json(run)
        status = rf.read_status(run)
        progress = rf.read_progress(run)
        evals = [r for r in progress if r["kind"] == "eval"]
        robust = rf.first_walk(progress, "robust")
        if not evals:
            raise ValueError(f"{run}: has no evaluation yet ({run / rf.PROGRESS} has no kind=eval row); "
                             "wait for its first evaluation or leave it out")
        cols = {c: np.array([float(r[c]) for r in evals]) for c in _NEEDED[1:]}
        if np.any(np.diff(cols["timesteps"]) <= 0) or np.any(np.diff(cols["wall_s"]) < 0):
            raise ValueError(f"{run / rf.PROGRESS}: evaluation rows are not in increasing step and time order")
        out.append(RunCurves(
            path=run, backend=config.backend, algo=config.algo, preset=config.preset, seed=int(config.seed),
            total_steps=int(config.total_steps), state=rf.run_state(run),
            stopped_on_success=bool(status.get("stopped_on_success", False)),
            env=raw.get("env", {}), preset_config=raw.get("preset", {}),
            steps=cols["timesteps"], wall_s=cols["wall_s"],
            values={"return": cols["return"], "distance_m": cols["distance_m"],
                    "success_rate": cols["success_rate"]}, randomize=list(config.randomize),
            robust_walk=(float(robust["timesteps"]), float(robust["wall_s"])) if robust else None,
            robust_tested=any(r["kind"] == "robust" for r in progress) or "success_rule" in raw.get("train", {}),
            robot=config.robot))
    return out


@dataclass(frozen=True)
class Wording:
    """What the figures call the runs' robot, steps and success (the walker's words by default)."""

    robot: str = "walker"
    steps: str = "environment steps (50 Hz control steps)"
    metrics: dict[str, str] = field(default_factory=lambda: dict(METRICS))
    succeeded: str = "walked"  # "fraction of seeds that had ...": the y axis of the profiles' right panel
    success_title: str = "Seeds that had walked the goal distance, by steps"
    title: str = ""  # put before each figure's title


def wording(groups: dict[str, list[RunCurves]]) -> Wording:
    """The walker's words, or another robot's: its name, its control rate (Hz, from its physics
    in the first run's engine), success as staying healthy to its time limit."""
    from biped_bench.backends.base import PhysicsConfig
    from biped_bench.model.robots import load_robot

    robots = sorted({load_robot(r.robot).name for rs in groups.values() for r in rs})
    if robots == ["walker"]:
        return Wording()

    first = next(iter(groups.values()))[0]
    robot = load_robot(first.robot)
    physics = first.env.get("physics") if isinstance(first.env.get("physics"), dict) else None
    hz = 1.0 / PhysicsConfig.from_dict(robot.physics_for(first.backend.split("+")[0], physics)).control_dt_s
    healthy = f"healthy to the {robot.max_episode_steps:,}-step time limit"
    return Wording(robot=", ".join(robots), steps=f"environment steps ({hz:g} Hz control steps)",
                   metrics={**METRICS, "distance_m": "distance travelled (m, the root's forward x)",
                            "success_rate": f"success rate (fraction of evaluation episodes {healthy})"},
                   succeeded="succeeded", success_title="Seeds whose evaluation stayed healthy to the limit, by steps",
                   title=f"{', '.join(robots)}: ")


def _engine_key(name: str) -> tuple[int, str]:
    return (ENGINE_ORDER.index(name) if name in ENGINE_ORDER else len(ENGINE_ORDER), name)


def group_runs(runs: Sequence[RunCurves], allow_mixed: bool = False) -> dict[str, list[RunCurves]]:
    """Runs by "engine algo/preset" label, engines in a fixed order, seeds sorted.

    ValueError for runs of different tasks or a group whose runs differ in their resolved
    preset (unless ``allow_mixed``: then each setting is a group, labelled by what differs),
    or one seed twice in a group (always: it would count one configuration as two seeds).
    """
    if not allow_mixed:
        tasks: dict[str, list[RunCurves]] = {}
        for r in runs:
            tasks.setdefault(r.task, []).append(r)
        if len(tasks) > 1:
            lines = "; ".join(f"task {t} : {', '.join(str(r.path) for r in rs)}" for t, rs in tasks.items())
            raise ValueError(f"the runs are of {len(tasks)} different tasks (env settings), "
                             f"whose curves do not compare: {lines}. Pass fewer runs, or --allow-mixed")
    groups: dict[str, list[RunCurves]] = {}
    for r in sorted(runs, key=lambda r: (_engine_key(r.backend), r.algo, r.preset, r.seed, str(r.path))):
        groups.setdefault(r.label, []).append(r)
    if allow_mixed:
        groups = {label: rs for base, group in groups.items() for label, rs in _split_by_setting(base, group).items()}
    for label, rs in groups.items():
        seeds = [r.seed for r in rs]
        dups = sorted({s for s in seeds if seeds.count(s) > 1})
        if dups:
            twice = [str(r.path) for r in rs if r.seed in dups]
            raise ValueError(f"group {label!r} has seed(s) {dups} more than once ({', '.join(twice)}); "
                             "pass one run per seed")
        presets = {json.dumps(r.preset_config, sort_keys=True) for r in rs}
        if len(presets) > 1 and not allow_mixed:
            raise ValueError(f"the runs of group {label!r} differ in their settings (--set overrides?): "
                             f"{', '.join(str(r.path) for r in rs)}. Pass fewer runs, or --allow-mixed")
    return groups


def _leaves(tree: dict[str, Any]) -> dict[str, str]:
    """Every leaf of a nested settings dict, by its own key: {"mujoco_contact_timeconst_s": "0.002"}."""
    out: dict[str, str] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_leaves(value))
        elif not key.startswith("_"):
            out[key] = json.dumps(value)
    return out


def _split_by_setting(base: str, runs: list[RunCurves]) -> dict[str, list[RunCurves]]:
    """Runs of one engine and preset that differ in a setting, one group per setting, each
    labelled by what differs ("mujoco td3/fast [mujoco_contact_timeconst_s=0.002]")."""
    settings = [_leaves(r.env) | _leaves(r.preset_config) for r in runs]
    varying = sorted({k for s in settings for k in s if any(t.get(k) != s.get(k) for t in settings)})
    if not varying:
        return {base: runs}
    out: dict[str, list[RunCurves]] = {}
    for r, s in zip(runs, settings):
        tag = ", ".join(f"{k}={s[k] if k in s else 'default'}" for k in varying)
        out.setdefault(f"{base} [{tag}]", []).append(r)
    return out


# -- statistics ---------------------------------------------------------------------------

def _curve(r: RunCurves, axis: str, metric: str, hold_to: float | None) -> tuple[np.ndarray, np.ndarray]:
    x = r.steps if axis == "steps" else r.wall_s
    y = r.values[metric]
    # Wall-clock time can repeat (two rows in the same timer tick): keep the later row.
    keep = np.append(np.diff(x) > 0, True)
    x, y = x[keep], y[keep]
    if hold_to is not None and hold_to > x[-1]:
        # Otherwise the common x range of the group would end where it stopped.
        x, y = np.append(x, hold_to), np.append(y, y[-1])
    return x, y


def _common_range(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[float, float]:
    """(latest first x, earliest last x) of the curves: the x range all of them cover, empty
    when the first is above the second."""
    return max(float(x[0]) for x, _ in curves), min(float(x[-1]) for x, _ in curves)


def _grid(curves: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The evaluation points of all seeds within their common range (capped at MAX_GRID).

    Using the seeds' own points, not an arbitrary linspace, keeps every mean at a point
    where seeds were evaluated exactly what those seeds measured.
    """
    lo, hi = _common_range(curves)
    grid = np.unique(np.concatenate([x for x, _ in curves]))
    grid = grid[(grid >= lo) & (grid <= hi)]
    if grid.size > MAX_GRID:
        grid = np.linspace(lo, hi, MAX_GRID)
    return grid


def aggregate_group(runs: Sequence[RunCurves], metric: str, n_boot: int, seed: int) -> dict[str, dict]:
    """Mean curve and bootstrap band over seeds, per axis ("steps", "wall_s"); None for the
    wall-clock axis when the seeds share no moment of it."""
    from biped_bench.analysis.stats import aggregate_curves

    out = {}
    for axis in ("steps", "wall_s"):
        # A run that stopped on success would have gone on walking: held to the group's
        # largest budget (steps) or latest time (wall-clock), whatever its own budget was.
        end = max(float(r.total_steps) for r in runs) if axis == "steps" else max(float(r.wall_s[-1]) for r in runs)
        hold = [end if r.stopped_on_success else None for r in runs]
        curves = [_curve(r, axis, metric, h) for r, h in zip(runs, hold)]
        lo, hi = _common_range(curves)
        if axis == "wall_s" and lo > hi:
            # Seeds on machines of very different speeds (or short runs on a busy one): one
            # seed's first evaluation after another's last. No time has all seeds, so no mean;
            # the figure draws each seed's own curve instead, and curves.csv has no wall rows.
            out[axis] = None
            continue
        out[axis] = aggregate_curves(curves, grid=_grid(curves), n_boot=n_boot, confidence=CONFIDENCE, seed=seed)
    return out


def seed_rows(label: str, runs: Sequence[RunCurves]) -> list[dict[str, Any]]:
    """One row per seed: final evaluation, first evaluation that walked the goal."""
    from biped_bench.analysis.stats import first_crossing

    rows = []
    for r in runs:
        walked = r.values["success_rate"] == 1.0
        rows.append({
            "group": label, "seed": r.seed, "run": str(r.path),
            "final_return": float(r.values["return"][-1]), "final_distance_m": float(r.values["distance_m"][-1]),
            "final_success_rate": float(r.values["success_rate"][-1]),
            "first_walk_steps": first_crossing(r.steps, walked), "first_walk_wall_s": first_crossing(r.wall_s, walked),
            "robust_walk_steps": r.robust_walk[0] if r.robust_walk else None,
            "robust_walk_wall_s": r.robust_walk[1] if r.robust_walk else None,
            "final_steps": int(r.steps[-1]), "run_state": r.state})
    return rows


def _median_of_all(seeds: list[dict], key: str) -> float | str:
    """Median of ``key`` over every seed, a seed that never walked counting as slower than all
    that did (it would have walked after its budget, if ever); "" when half or more never walked."""
    values = [np.inf if s[key] is None else float(s[key]) for s in seeds]
    median = float(np.median(values)) if values else np.inf
    return median if np.isfinite(median) else ""


def final_row(label: str, runs: Sequence[RunCurves], seeds: list[dict], metric: str, n_boot: int,
              seed: int) -> dict[str, Any]:
    """Per group: IQM over seeds of the final metric with its bootstrap interval, and more."""
    from biped_bench.analysis.stats import bootstrap_ci, iqm

    final = np.array([float(r.values[metric][-1]) for r in runs])
    point, low, high = bootstrap_ci(final, iqm, n_boot=n_boot, confidence=CONFIDENCE, seed=seed)
    walked = [s for s in seeds if s["first_walk_steps"] is not None]
    robust = [s for s in seeds if s["robust_walk_steps"] is not None]
    r0 = runs[0]
    return {
        "group": label, "backend": r0.backend, "algo": r0.algo, "preset": r0.preset, "n_seeds": len(runs),
        "metric": metric, "final_iqm": point, "final_iqm_low": low, "final_iqm_high": high,
        "final_mean": float(final.mean()),
        "final_distance_m_mean": float(np.mean([s["final_distance_m"] for s in seeds])),
        "final_success_rate_mean": float(np.mean([s["final_success_rate"] for s in seeds])),
        "walked": f"{len(walked)}/{len(runs)}", "n_walked": len(walked),
        "median_first_walk_steps": _median_of_all(seeds, "first_walk_steps"),
        "median_first_walk_wall_s": _median_of_all(seeds, "first_walk_wall_s"),
        # "-": runs made before the robust test existed were never tested (not: never robust).
        "robust": f"{len(robust)}/{len(runs)}" if any(r.robust_tested for r in runs) else "-",
        "n_robust": len(robust),
        "median_robust_walk_steps": _median_of_all(seeds, "robust_walk_steps"),
        "median_robust_walk_wall_s": _median_of_all(seeds, "robust_walk_wall_s"),
        "confidence": CONFIDENCE, "n_boot": n_boot,
        "n_unfinished": sum(r.state != "finished" for r in runs)}


def _scores(seeds: list[dict], score: str, metric: str) -> np.ndarray:
    """One score per seed, higher is better: the final ``metric``, or minus the steps to the
    first walk (minus infinity for a seed that never walked)."""
    if score == "final":
        return np.array([float(s[f"final_{metric}"]) for s in seeds])
    return np.array([-np.inf if s["first_walk_steps"] is None else -float(s["first_walk_steps"]) for s in seeds])


def improvement_rows(seeds: dict[str, list[dict]], metric: str, n_boot: int, seed: int) -> list[dict[str, Any]]:
    """For each pair of groups and each score of :data:`IMPROVEMENT_SCORES`: the probability
    that a seed of the first beats a seed of the second (ties half), with a 95 % bootstrap
    interval, each group's seeds resampled on their own (rliable's probability of improvement).
    An interval that holds 0.5 does not tell the two apart."""
    from biped_bench.analysis.stats import probability_of_improvement

    labels = list(seeds)
    rows = []
    for i, a in enumerate(labels):
        for b in labels[i + 1:]:
            for score in IMPROVEMENT_SCORES:
                x, y = _scores(seeds[a], score, metric), _scores(seeds[b], score, metric)
                point, low, high = probability_of_improvement([x], [y], n_boot=n_boot, confidence=CONFIDENCE, seed=seed)
                rows.append({"group_x": a, "group_y": b, "score": metric if score == "final" else "first_walk_steps",
                             "n_x": x.size, "n_y": y.size, "probability": point, "low": low, "high": high,
                             "confidence": CONFIDENCE, "n_boot": n_boot})
    return rows


def _line_styles(groups: dict[str, list[RunCurves]]) -> dict[str, str]:
    """Group label -> line style: groups of one engine share its colour, so they differ by style."""
    per_engine: dict[str, list[str]] = {}
    for label, rs in groups.items():
        per_engine.setdefault(rs[0].backend, []).append(label)
    return {label: LINE_STYLES[per_engine[rs[0].backend].index(label) % len(LINE_STYLES)]
            for label, rs in groups.items()}


def plot_profiles(groups: dict[str, list[RunCurves]], seeds: dict[str, list[dict]], metric: str, n_boot: int,
                  seed: int, out_png: Path) -> Path:
    """rliable's performance profile of the final metric (fraction of seeds at or above each value), and
    the fraction of seeds that had walked by each step count, a line and 95 % band per group."""
    import matplotlib.figure
    from matplotlib.ticker import FuncFormatter

    from biped_bench.analysis.stats import performance_profile
    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    words = wording(groups)
    fig = matplotlib.figure.Figure(figsize=(12.5, 4.8))
    ax_final, ax_walk = fig.subplots(1, 2)
    finals = np.concatenate([_scores(rows, "final", metric) for rows in seeds.values()])
    lo, hi = (0.0, 1.0) if metric == "success_rate" else (float(finals.min()), float(finals.max()))
    taus = np.linspace(lo, hi, 41) if hi > lo else np.array([lo])
    budget = max(float(r.total_steps) for rs in groups.values() for r in rs)
    walks = [float(s["first_walk_steps"]) for rows in seeds.values() for s in rows if s["first_walk_steps"] is not None]
    steps = np.unique(np.concatenate([np.linspace(0.0, budget, 61), walks]))  # each walk at its own step
    styles = _line_styles(groups)
    for k, (label, rs) in enumerate(groups.items()):
        color, ls = engine_color(rs[0].backend), styles[label]
        lw = max(3.2 - 0.7 * k, 1.2)  # each group thinner than the one before: equal profiles stay visible
        for ax, x, prof in ((ax_final, taus, performance_profile([_scores(seeds[label], "final", metric)], taus,
                                                                  n_boot=n_boot, seed=seed, inclusive=True)),
                            # walked by s: -first_walk > -s - 1/2 (steps are integers)
                            (ax_walk, steps, performance_profile([_scores(seeds[label], "first_walk", metric)],
                                                                 -steps - 0.5, n_boot=n_boot, seed=seed))):
            # fractions of seeds change in steps: drawn as steps, not slopes between grid points
            ax.plot(x, prof["fraction"], color=color, ls=ls, lw=lw, drawstyle="steps-post", label=f"{label} (n={len(rs)})")
            ax.fill_between(x, prof["low"], prof["high"], color=color, alpha=0.15, lw=0, step="post")
    ax_final.set(xlabel=f"final {words.metrics[metric]}", ylabel="fraction of seeds at or above", ylim=(-0.03, 1.03),
                 title="Performance profile of the final evaluation")
    ax_walk.set(xlabel="environment steps" if not words.title else words.steps,
                ylabel=f"fraction of seeds that had {words.succeeded}", ylim=(-0.03, 1.03), title=words.success_title)
    if budget >= 10_000:
        ax_walk.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))
    ax_walk.legend(loc="best")
    fig.suptitle(f"{words.title}{_seeds_text(groups)} per group; bands: {CONFIDENCE:.0%} bootstrap over seeds",
                 fontsize=13)
    fig.tight_layout()
    return save_figure(fig, out_png)


# -- the figure ---------------------------------------------------------------------------

def _seeds_text(groups: dict[str, list[RunCurves]]) -> str:
    ns = sorted({len(rs) for rs in groups.values()})
    return f"{ns[0]} seed{'s' if ns[0] != 1 else ''}" if len(ns) == 1 else f"{ns[0]}-{ns[-1]} seeds"


def plot_curves(groups: dict[str, list[RunCurves]], aggregated: dict[str, dict[str, dict]], metric: str,
                out_png: Path) -> Path:
    """Two panels: the metric against environment steps and against wall-clock minutes."""
    from biped_bench.analysis.style import REFERENCE_COLOR, apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    import matplotlib.figure
    from matplotlib.ticker import FuncFormatter

    words = wording(groups)
    fig = matplotlib.figure.Figure(figsize=(12.5, 5.0))
    ax_steps, ax_wall = fig.subplots(1, 2, sharey=True)
    styles = _line_styles(groups)
    # Minutes, as training runs go; seconds for runs shorter than two minutes (tests, smoke runs).
    longest = max(float(r.wall_s[-1]) for rs in groups.values() for r in rs)
    wall_scale, wall_unit = (1 / 60, "min") if longest >= 120 else (1.0, "s")
    for label, rs in groups.items():
        engine = rs[0].backend
        ls = styles[label]
        color = engine_color(engine)
        if aggregated[label]["wall_s"] is None:  # no shared moment: each seed on its own, thin
            for k, r in enumerate(rs):
                ax_wall.plot(r.wall_s * wall_scale, r.values[metric], color=color, ls=ls, lw=0.9, alpha=0.7,
                             label=f"{label}, each seed (no common time)" if k == 0 else None)
        for ax, axis, scale in ((ax_steps, "steps", 1.0), (ax_wall, "wall_s", wall_scale)):
            a = aggregated[label][axis]
            if a is None:
                continue
            x = a["x"] * scale
            # One shared point draws as a marker (a line needs two).
            marker = "o" if x.size == 1 else None
            ax.plot(x, a["mean"], color=color, ls=ls, marker=marker, label=f"{label} (n={len(rs)})")
            ax.fill_between(x, a["low"], a["high"], color=color, alpha=0.18, lw=0)
    goals = {float(r.env.get("goal_distance_m") or 0.0) for rs in groups.values() for r in rs}
    for ax in (ax_steps, ax_wall):
        if metric == "distance_m" and len(goals) == 1 and goals != {0.0}:
            ax.axhline(next(iter(goals)), color=REFERENCE_COLOR, ls=":", lw=1.2, label="goal distance")
        if metric == "success_rate":
            ax.set_ylim(-0.03, 1.03)
    longest_steps = max(float(aggregated[label]["steps"]["x"][-1]) for label in groups)
    if longest_steps >= 10_000:
        ax_steps.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))
    ax_steps.set(xlabel=words.steps, ylabel=words.metrics[metric], title="Against environment steps")
    ax_wall.set(xlabel=f"wall-clock training time ({wall_unit})", title="Against wall-clock time")
    ax_wall.yaxis.set_tick_params(labelleft=True)
    ax_steps.legend(loc="best")
    if any(aggregated[label]["wall_s"] is None for label in groups):
        ax_wall.legend(loc="best")
    what = {"return": "Deterministic evaluation return", "distance_m": "Distance walked in deterministic evaluations",
            "success_rate": "Success rate of deterministic evaluations"}[metric]
    if words.title:  # another robot: it travels, and its success is staying healthy
        what = words.title + what.replace("Distance walked", "Distance travelled")
    if all(len(rs) == 1 for rs in groups.values()):
        band = "one seed per group, so no band"
    else:
        band = f"{_seeds_text(groups)} per group: mean and {CONFIDENCE:.0%} bootstrap band over seeds"
    fig.suptitle(f"{what}, {band}", fontsize=13)
    fig.tight_layout()
    return save_figure(fig, out_png)


# -- the command --------------------------------------------------------------------------

def _command_text(paths: Sequence[Path], out: Path, metric: str, allow_mixed: bool, n_boot: int, seed: int) -> str:
    from biped_bench.store.paths import command_line

    parts = ["curves", *map(str, paths), "--out", str(out), "--metric", metric, "--n-boot", str(n_boot),
             "--seed", str(seed)]
    return command_line([*parts, *(["--allow-mixed"] if allow_mixed else [])])


def curves(paths: Sequence[Path], out: Path, metric: str = "return", n_boot: int = 2000, seed: int = 0,
           allow_mixed: bool = False, overwrite: bool = False, command: str | None = None) -> dict[str, Any]:
    """Aggregate the runs under ``paths`` into ``out``; returns {"files", "final", "seeds", "groups"}.

    Every input is read and checked before ``out`` is touched; manifest.json is written last,
    so a failure at any point leaves ``out`` without one (not a finished result). Raises
    ValueError for bad input and ResultExistsError for a finished ``out`` (unless overwrite).
    """
    from biped_bench.store.io import finish_out_dir, prepare_out_dir, write_csv
    from biped_bench.store.paths import relative_to

    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}: choose one of {', '.join(METRICS)}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    out = Path(out)
    runs = load_runs(find_runs(paths))
    groups = group_runs(runs, allow_mixed)
    aggregated = {label: aggregate_group(rs, metric, n_boot, seed) for label, rs in groups.items()}
    seeds = {label: seed_rows(label, rs) for label, rs in groups.items()}
    final = [final_row(label, rs, seeds[label], metric, n_boot, seed) for label, rs in groups.items()]
    improvement = improvement_rows(seeds, metric, n_boot, seed)

    curve_rows = []
    for label, rs in groups.items():
        r0 = rs[0]
        for axis in ("steps", "wall_s"):
            a = aggregated[label][axis]
            for k in range(0 if a is None else a["x"].size):
                curve_rows.append({"group": label, "backend": r0.backend, "algo": r0.algo, "preset": r0.preset,
                                   "axis": axis, "x": float(a["x"][k]), "mean": float(a["mean"][k]),
                                   "low": float(a["low"][k]), "high": float(a["high"][k]),
                                   "n_seeds": a["n"], "metric": metric})

    for rows in seeds.values():  # paths in a file are relative to its folder: the result travels
        for row in rows:
            row["run"] = relative_to(row["run"], out)
    prepare_out_dir(out, overwrite)
    files = [write_csv(out / "curves.csv", curve_rows, CURVES_COLUMNS),
             write_csv(out / "final.csv", final, FINAL_COLUMNS),
             write_csv(out / "final_seeds.csv", [s for rows in seeds.values() for s in rows], FINAL_SEEDS_COLUMNS),
             write_csv(out / "improvement.csv", improvement, IMPROVEMENT_COLUMNS),
             plot_curves(groups, aggregated, metric, out / "curves.png"),
             plot_profiles(groups, seeds, metric, n_boot, seed, out / "profiles.png")]
    finish_out_dir(out, command or _command_text(paths, out, metric, allow_mixed, n_boot, seed), files,
                   {"metric": metric, "n_boot": n_boot, "seed": seed, "confidence": CONFIDENCE,
                    "runs": [relative_to(r.path, out) for rs in groups.values() for r in rs]})
    return {"files": files, "final": final, "seeds": seeds, "groups": groups, "improvement": improvement}


def run(paths: Sequence[Path], out: Path | None = None, metric: str = "return", n_boot: int = 2000, seed: int = 0,
        allow_mixed: bool = False, overwrite: bool = False, command: str | None = None) -> Any:
    """:func:`curves` as every experiment returns: a Result whose rows are final.csv's (one per
    group), files those written, summary its "seeds", "groups", "improvement" and "metric"."""
    from biped_bench.experiments.comparison.common import Result
    from biped_bench.store.paths import default_out

    got = curves(paths, default_out("curves") if out is None else out, metric, n_boot, seed, allow_mixed, overwrite,
                 command)
    return Result(got["final"], got["files"], {"seeds": got["seeds"], "groups": got["groups"],
                                               "improvement": got["improvement"], "metric": metric})


def _fmt(v: Any, spec: str) -> str:
    return "-" if v == "" or v is None else format(v, spec)


def final_table(final: list[dict], metric: str, robot: str = "walker") -> Table:
    """The per-group final-performance table printed by the command (fits 80 columns). For
    another robot than the walker, success is an evaluation whose episodes all stay healthy to
    the time limit, and the walker's robust-walk columns are left out."""
    from rich import box

    walker = robot == "walker"
    table = Table(title=f"Final evaluation: {metric}, IQM over seeds [{CONFIDENCE:.0%} bootstrap CI]"
                        + ("" if walker else f"; {robot}: success = all episodes healthy to the time limit"),
                  box=box.SIMPLE_HEAD, pad_edge=False, collapse_padding=True)
    success = ("walked", "median\nsteps to\nwalk", "median\nmin to\nwalk") if walker else \
        ("healthy", "median\nsteps to\nhealthy", "median\nmin to\nhealthy")
    robust_cols = ("robust\nwalk", "median\nmin to\nrobust") if walker else ()
    for col in ("group", "n", f"final {metric}\nIQM [CI]", "final\ndist. (m)", *success, *robust_cols):
        # Cells stay on one line; headers are pre-wrapped.
        table.add_column(col, justify="left" if col == "group" else "right", no_wrap=True)
    for f in final:
        wall, robust = f["median_first_walk_wall_s"], f["median_robust_walk_wall_s"]
        cells = [f["group"], str(f["n_seeds"]),
                 f"{f['final_iqm']:.3g} [{f['final_iqm_low']:.3g}, {f['final_iqm_high']:.3g}]"
                 if f["n_seeds"] > 1 else f"{f['final_iqm']:.3g}",
                 f"{f['final_distance_m_mean']:.2f}", f["walked"],
                 _fmt(f["median_first_walk_steps"], ",.0f"), _fmt(wall / 60 if wall != "" else "", ".1f")]
        if walker:
            cells += [f["robust"], _fmt(robust / 60 if robust != "" else "", ".1f")]
        table.add_row(*cells)
    return table


def nothing_finished(out: Path) -> str:
    """What a failed :func:`curves` left in ``out``: bad input is found before it is touched."""
    from biped_bench.store.io import MANIFEST

    if (Path(out) / MANIFEST).exists():
        return f"nothing was written: {out} still holds its earlier finished result"
    return f"no manifest.json was written: {out} holds no finished curves result"


def unfinished_runs(seeds: dict[str, list[dict]]) -> list[str]:
    """The runs among a result's seed rows that are not finished (their last evaluation counts)."""
    return [s["run"] for rows in seeds.values() for s in rows if s["run_state"] != "finished"]


def improvement_lines(improvement: Sequence[dict]) -> list[str]:
    """One line per probability of improvement, "(settled: 0.5 outside)" where its interval says."""
    from biped_bench.experiments.comparison.common import settled

    lines = []
    for row in improvement:
        lines.append(f"P({row['group_x']} beats {row['group_y']} on {row['score']}) = {row['probability']:.2f} "
                     f"[{row['low']:.2f}, {row['high']:.2f}]{settled(row)}")
    return lines


def __getattr__(name: str) -> Any:
    """``curves_command``, the typer command, lives in :mod:`biped_bench.cli.comparison` (an
    experiment holds no typer code); the old name here still finds it."""
    if name == "curves_command":
        from biped_bench.cli.comparison import curves_command

        return curves_command
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
