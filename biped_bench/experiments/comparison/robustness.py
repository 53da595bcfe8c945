"""``biped-bench robustness``: what the transfer gap is made of, one setting at a time.

Every policy is evaluated in every engine over a grid of each setting (the others nominal):
``--param friction=0.4:1.6:7`` gives 7 friction values from 0.4 to 1.6. Each point gets fresh
seeded episodes (point ``j`` of a grid starts at reset seed ``seed + 1000 * (j + 1)``), the same
episodes in every engine and for every policy, so engines and policies are compared on common
starts. An engine that lacks a setting (DART: ``contact_timeconst_s``) is left out of that
setting's panel, not approximated; so is gymnasium (Gymnasium's own env, fixed physics) from every
physics setting's.

Runs of another robot (``train --robot hopper``) take every setting that changes something there
(friction, mass_scale, contact_timeconst_s, gravity_mps2 and the disturbances); the walker's
body-part scales (waist_, thigh_, shank_mass_scale) are refused for them, since such a robot has
no body parts to scale (``RobotSpec.link_groups()`` is empty). Success is then the robot's own:
staying healthy to its time limit (Gymnasium's v5 task), and distance its root's forward travel.

Outputs: ``robustness.csv`` (one ``seed`` row per policy, engine, setting and value; one
``point`` row per training group, engine, setting and value with the success rate and distance
over seeds and episodes and their 95 % two-level bootstrap intervals) and ``robustness.png``
(a panel per setting and training group, a line and band per engine, the nominal value marked).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from rich.table import Table

from biped_bench.analysis.stats import hierarchical_bootstrap_ci
from biped_bench.experiments.comparison.common import InputError, Result, prepare
from biped_bench.store.paths import command_line, default_out
from biped_bench.env.randomize import NOMINAL, SETTINGS, UNITS, Range
from biped_bench.env.randomize import engine_has

ROBUSTNESS_COLUMNS = ("kind", "train_backend", "eval_backend", "param", "value", "seed", "run", "n_seeds", "episodes",
                      "success_rate", "success_low", "success_high", "distance_m", "distance_low", "distance_high",
                      "fell")
POINT_SEED_STRIDE = 1000


def check_robots(paths: Sequence[Path], params: Sequence[Range]) -> dict[Path, Any]:
    """The runs under ``paths`` and their configs; InputError for a setting that changes nothing
    for a run's robot: the body-part mass scales (the walker's waist, thighs and shanks) on a
    run of another robot, whose spec has no body parts (``link_groups()`` is empty)."""
    from biped_bench.model.robots import load_robot
    from biped_bench.store.runs import find_runs, read_config

    try:
        configs = {r: read_config(r) for r in find_runs(paths)}
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    parts = [p.name for p in params if p.name.endswith("_mass_scale")]
    for robot in sorted({c.robot for c in configs.values()} if parts else ()):
        groups = load_robot(robot).spec.link_groups()
        missing = [n for n in parts if n.removesuffix("_mass_scale") not in groups]
        if missing:
            runs = [r.name for r, c in configs.items() if c.robot == robot]
            raise InputError(f"{', '.join(missing)}: the walker's body-part mass scale(s) change nothing for "
                             f"{robot} (it has no body parts to scale; runs {', '.join(runs[:3])}"
                             f"{' ...' if len(runs) > 3 else ''}): use mass_scale (every link's mass) instead")
    return configs


def success_text(configs: dict[Path, Any]) -> str:
    """What success is for the runs' robots, for the figure's title."""
    robots = sorted({c.robot for c in configs.values()})
    if robots in ([], ["walker"]):
        return "10 m without a fall"
    from biped_bench.model.robots import load_robot

    limits = sorted({load_robot(r).max_episode_steps for r in robots})
    return (f"{', '.join(robots)}: healthy to the {'/'.join(f'{n:,}' for n in limits)}-step time limit")


def point_seed(seed: int, index: int) -> int:
    """The reset seed of the first episode at grid point ``index`` (fresh episodes per point)."""
    return seed + POINT_SEED_STRIDE * (index + 1)


def change_of(name: str, value: float) -> dict[str, Any]:
    """The evaluation change (as ``eval --physics``/``--perturb`` key it) that sets ``name``."""
    from biped_bench.experiments.training.evaluate import PERTURB_PREFIX

    return {PERTURB_PREFIX + name: value} if SETTINGS[name] == "perturb" else {name: value}


def changes_nothing(env_kwargs: dict[str, Any], name: str, value: float) -> bool:
    """Whether setting ``name`` to ``value`` leaves a run's physics and perturbations as it trained
    them (say ``waist_mass_scale=1`` on a run with none): such points of different settings are one
    evaluation. ``contact_timeconst_s`` always changes something (unset, PyBullet is rigid)."""
    from biped_bench.backends.base import PhysicsConfig
    from biped_bench.experiments.training.evaluate import with_physics
    from biped_bench.env.perturb import Perturbations

    changed = with_physics(env_kwargs, change_of(name, value))
    return (PhysicsConfig.from_dict(changed.get("physics")) == PhysicsConfig.from_dict(env_kwargs.get("physics"))
            and Perturbations.from_dict(changed.get("perturb")) == Perturbations.from_dict(env_kwargs.get("perturb")))


def point_cache(run: Path, engine: str, name: str | None, value: float | None, episodes: int, seed: int) -> Path:
    """Where one point's result is kept (``out/robustness-cache/RUN-POLICY/...json``, data only),
    so that an interrupted grid goes on where it stopped instead of starting over. ``name=None``:
    the point that changes nothing (:func:`changes_nothing`), shared by every setting."""
    from biped_bench.experiments.training.evaluate import policy_id
    from biped_bench.store.paths import default_out

    point = "as-trained" if name is None else f"{name}={value:.12g}"
    return (default_out("robustness-cache") / f"{Path(run).name}-{policy_id(Path(run))}"
            / f"{engine}-{point}-seed{seed}-n{episodes}.json")


def _cached_point(path: Path, episodes: int) -> dict[str, Any] | None:
    """A kept point's result, or None if there is none or it is not one (then it is made again)."""
    import json

    try:
        got = json.loads(path.read_text())
        if all(len(got[k]) == episodes and all(np.isfinite(got[k])) for k in ("success", "distance", "fell")):
            return {k: [float(x) for x in got[k]] for k in ("success", "distance", "fell")}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return None


def _evaluate_point(run: str, engine: str, name: str | None, value: float | None, episodes: int, seed: int,
                    trust: bool) -> dict[str, Any]:
    """One policy in one engine at one value (``name=None``: as trained): its episodes'
    successes, distances and falls (kept in :func:`point_cache`, and read from there when it has
    them)."""
    from biped_bench.store import runs
    from biped_bench.agents.policy import one_torch_thread
    from biped_bench.experiments.training.evaluate import make_env, policy_actor, run_episodes, solver_for_engine, with_physics
    from biped_bench.store.io import write_json

    cache = point_cache(Path(run), engine, name, value, episodes, seed)
    kept = _cached_point(cache, episodes)
    if kept is not None:
        return kept
    config = runs.read_config(Path(run))
    change = {} if name is None else change_of(name, value)
    env = make_env(engine, solver_for_engine(with_physics(config.env_kwargs(), change), engine)[0])
    try:
        with one_torch_thread():
            eps = run_episodes(policy_actor(Path(run), config, trust), env, episodes, seed)
    finally:
        env.close()
    result = {"success": [float(e.success) for e in eps], "distance": [e.distance_m for e in eps],
              "fell": [float(e.fell) for e in eps]}
    cache.parent.mkdir(parents=True, exist_ok=True)
    write_json(cache, result)  # atomic: a kill leaves the point whole or absent
    return result


def check_grid(params: Sequence[Range], backends: Sequence[str]) -> None:
    """ValueError if no engine of ``backends`` has any of the settings (nothing to evaluate)."""
    if not any(engine_has(e, p.name) for e in backends for p in params):
        raise ValueError(f"none of {', '.join(backends)} has any of the settings {', '.join(p.name for p in params)}")


def robustness(paths: Sequence[Path], params: Sequence[Range], backends: Sequence[str], episodes: int = 10,
               seed: int = 0, workers: int = 1, n_boot: int = 2000, trust: bool = False,
               progress: Callable[[int, int], None] | None = None) -> list[dict[str, Any]]:
    """The seed rows and point rows of ``robustness.csv`` (see the module's docstring)."""
    from biped_bench.store.runs import run_state

    configs = check_robots(paths, params)  # every config checked before any evaluation
    found = list(configs)
    unfinished = [f"{r} ({run_state(r)})" for r in found if run_state(r) != "finished"]
    if unfinished:
        raise ValueError(f"runs not finished (resume them first): {', '.join(unfinished)}")
    from biped_bench.experiments.training.evaluate import solver_for_engine
    from biped_bench.env.randomize import solver_of

    # A setting an engine lacks with the solver the run is evaluated with there is left out too.
    solvers = {(r, e): solver_of(solver_for_engine(configs[r].env_kwargs(), e)[0]) for r in found for e in backends}
    jobs = [(r, e, p.name, v, j) for r in found for p in params for j, v in enumerate(p.grid())
            for e in backends if engine_has(e, p.name, solvers[(r, e)])]
    check_grid(params, backends)
    results: dict[tuple, dict[str, Any]] = {}
    for done, (key, result) in enumerate(_evaluate_all(jobs, episodes, seed, workers, trust), start=1):
        results[key] = result
        if progress:
            progress(done, len(jobs))
    rows: list[dict[str, Any]] = []
    groups: dict[tuple, list[dict[str, Any]]] = defaultdict(list)
    for r, e, n, v, _ in jobs:  # in grid order
        res, c = results[(r, e, n, v)], configs[r]
        rows.append({"kind": "seed", "train_backend": c.backend, "eval_backend": e, "param": n, "value": v,
                     "seed": c.seed, "run": r.name, "n_seeds": 1, "episodes": len(res["success"]),
                     "success_rate": float(np.mean(res["success"])), "distance_m": float(np.mean(res["distance"])),
                     "fell": float(np.mean(res["fell"]))})
        groups[(c.backend, e, n, v)].append(res)
    for (trained, e, n, v), cells in groups.items():
        row = {"kind": "point", "train_backend": trained, "eval_backend": e, "param": n, "value": v, "seed": "",
               "run": "", "n_seeds": len(cells), "episodes": sum(len(c["success"]) for c in cells),
               "fell": float(np.mean([np.mean(c["fell"]) for c in cells]))}
        for key, col, ci in (("success", "success_rate", "success"), ("distance", "distance_m", "distance")):
            row[col], row[f"{ci}_low"], row[f"{ci}_high"] = hierarchical_bootstrap_ci(
                [c[key] for c in cells], n_boot=n_boot, seed=0)
        rows.append(row)
    return rows


def _evaluate_all(jobs: Sequence[tuple], episodes: int, seed: int, workers: int, trust: bool):
    """(run, engine, setting, value) and its result for every job, as each finishes, ``workers``
    at a time."""
    from biped_bench.process.pool import as_completed
    from biped_bench.store.runs import read_config

    calls: dict[tuple, list[tuple]] = {}  # one evaluation per distinct point: the as-trained one is shared
    for r, e, n, v, j in jobs:
        same = changes_nothing(read_config(r).env_kwargs(), n, v)
        call = (str(r), e, None if same else n, None if same else v, episodes, point_seed(seed, j), trust)
        calls.setdefault(call, []).append((r, e, n, v))
    distinct = list(calls)
    for k, result in as_completed(_evaluate_point, distinct, workers):
        for key in calls[distinct[k]]:
            yield key, result


def plot_robustness(rows: Sequence[dict[str, Any]], params: Sequence[Range], backends: Sequence[str],
                    out_png: Path, episodes: int, success: str = "10 m without a fall") -> Path:
    """A panel per setting (columns) and training group (rows): success rate (``success``: what
    it is, in the title) against the setting's value, a line and 95 % band per engine evaluated
    on, the nominal value dashed."""
    import matplotlib.figure

    from biped_bench.analysis.style import apply_style, engine_color
    from biped_bench.store.io import save_figure

    apply_style()
    points = [r for r in rows if r["kind"] == "point"]
    trained = list(dict.fromkeys(r["train_backend"] for r in points))
    n_seeds = max((r["n_seeds"] for r in points), default=0)
    fig = matplotlib.figure.Figure(figsize=(3.6 * len(params) + 0.6, 2.9 * len(trained) + 0.9), layout="constrained")
    axes = np.atleast_2d(fig.subplots(len(trained), len(params), squeeze=False, sharey=True))
    for i, group in enumerate(trained):
        for k, p in enumerate(params):
            ax = axes[i, k]
            for e in backends:
                line = sorted((r for r in points if r["train_backend"] == group and r["eval_backend"] == e
                               and r["param"] == p.name), key=lambda r: r["value"])
                if not line:
                    continue
                x = [r["value"] for r in line]
                color = engine_color(e)
                ax.plot(x, [r["success_rate"] for r in line], marker="o", ms=3.5, color=color, label=e)
                ax.fill_between(x, [r["success_low"] for r in line], [r["success_high"] for r in line],
                                color=color, alpha=0.15, lw=0)
            nominal = NOMINAL[p.name]
            if p.low <= nominal <= p.high:
                ax.axvline(nominal, color="0.35", ls="--", lw=1)
            unit = f" ({UNITS[p.name]})" if UNITS[p.name] else ""
            ax.set_xlabel(p.name + unit)
            ax.set_ylim(-0.03, 1.03)
            if k == 0:
                ax.set_ylabel(f"trained on {group}\nsuccess rate")
            if i == 0:
                missing = [e for e in backends if not engine_has(e, p.name)]
                ax.set_title(p.name + (f"  (no {', '.join(missing)}: not in that engine)" if missing else ""),
                             fontsize=9)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    for ax in axes.flat:  # the panel with every engine gives the legend
        h, lab = ax.get_legend_handles_labels()
        if len(lab) > len(labels):
            handles, labels = h, lab
    fig.legend(handles, [f"evaluated on {lab}" for lab in labels], loc="outside lower center", ncol=len(labels),
               fontsize=9, frameon=False)
    soft = any(p.name == "contact_timeconst_s" for p in params)
    fig.suptitle(f"Robustness: success rate ({success}), one setting changed at a time\n"
                 f"{int(n_seeds)} seed(s) x {episodes} fresh episodes per point; band: 95 % bootstrap interval\n"
                 "dashed: nominal" + (" (contact_timeconst_s: MuJoCo's default; PyBullet and DART are rigid unless set)"
                                      if soft else " (the runs as trained)"),
                 fontsize=9.5)
    return save_figure(fig, out_png)


# -- the experiment: check, evaluate the grid, write, report -------------------------------------

def parse_params(texts: Sequence[str], backends: Sequence[str]) -> list[Range]:
    """``NAME=LO:HI:N`` texts as grids, at least one of them in an engine of ``backends``;
    InputError naming what is wrong."""
    from biped_bench.env.randomize import parse_ranges

    try:
        params = parse_ranges(list(texts), grid=True)
        check_grid(params, backends)
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    return params


def run(paths: Sequence[Path], params: Sequence[Range] | Sequence[str], backends: Sequence[str], episodes: int = 10,
        seed: int = 0, *, out: Path = default_out("robustness"), overwrite: bool = False, workers: int | None = None,
        trust: bool = False, progress: Callable[[int, int], None] | None = None,
        command: str | None = None) -> Result:
    """:func:`robustness` over ``params`` (grids, or the command's ``NAME=LO:HI:N`` texts), into
    ``out``: robustness.csv (the Result's rows), robustness.png, the manifest last. InputError
    for bad input before any work; ValueError for runs that cannot be evaluated (nothing written)."""
    from biped_bench.experiments.training.sweep import default_workers
    from biped_bench.store.io import finish_out_dir, write_csv

    engines = list(backends)
    grids = parse_params(params, engines) if params and isinstance(params[0], str) else list(params)
    configs = check_robots(paths, grids)  # before the folder is touched
    prepare(out, overwrite)
    rows = robustness(paths, grids, engines, episodes, seed, workers or default_workers(), trust=trust,
                      progress=progress)
    files = [write_csv(out / "robustness.csv", rows, ROBUSTNESS_COLUMNS),
             plot_robustness(rows, grids, engines, out / "robustness.png", episodes, success_text(configs))]
    finish_out_dir(out, command or command_line(), files, {"params": [p.as_text() for p in grids],
                                                           "backends": engines, "episodes": episodes, "seed": seed})
    return Result(rows, files, {"engines": engines, "episodes": episodes})


def table(result: Result) -> Table:
    """Success rate per training group, setting and value (rows) and engine (columns)."""
    engines = result.summary["engines"]
    out = Table(title=f"Robustness: success rate per grid point ({result.summary['episodes']} episodes per policy)")
    for col in ("trained on", "setting", "value", *engines):
        out.add_column(col, justify="left" if col in ("trained on", "setting") else "right")
    points = [r for r in result.rows if r["kind"] == "point"]
    for key in dict.fromkeys((r["train_backend"], r["param"], r["value"]) for r in points):
        cells = {r["eval_backend"]: r for r in points if (r["train_backend"], r["param"], r["value"]) == key}
        out.add_row(key[0], key[1], f"{key[2]:g}",
                    *[f"{c['success_rate']:.0%}" if (c := cells.get(e)) else "-" for e in engines])
    return out
