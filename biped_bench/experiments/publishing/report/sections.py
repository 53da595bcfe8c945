"""The sections of the report: one per kind of result (check, curves, transfer, robustness and
the main table of the others), the bench's wall-clock and the runs' configurations and versions.

Rates (success rates, their intervals and gaps) are shown as whole percentages with their
intervals at the same precision, ``7% [0%, 27%]`` (:func:`~.doc.rate`), as the figures show
them; returns and distances keep their units.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from biped_bench.experiments.publishing.report.doc import Doc, csv_cell, is_rate_column, number, rate
from biped_bench.experiments.publishing.report.folder import Folder, SubResult, show, warn

MAIN_TABLE = {"speed": "speed.csv", "transfer": "transfer_matrix.csv", "gait": "gait.csv", "video": "events.csv"}
MAX_ROWS = 60  # rows of a CSV shown on the page; the CSV has them all
VERSION_KEYS = (("python", "Python"), ("stable-baselines3", "SB3"), ("torch", "torch"),
                ("gymnasium", "gymnasium"), ("pybullet", "pybullet"), ("mujoco", "mujoco"),
                ("dartpy", "dartpy"))


# -- sections -----------------------------------------------------------------------------

def _read(path: Path) -> list[dict[str, str]]:
    """The rows of the CSV at ``path`` (ValueError for one that cannot be read)."""
    from biped_bench.store.io import read_csv

    return read_csv(path)


def _csv_table(doc: Doc, path: Path, folder: Path, columns: Sequence[str] | None = None) -> None:
    """All (or the given) columns of a CSV as a table, at most MAX_ROWS rows."""
    try:
        rows = _read(path)
    except ValueError as exc:
        doc.p(f"(could not read the table: {exc})")
        return
    if not rows:
        doc.p(f"{show(path, folder)} has no rows.")
        return
    cols = [c for c in (columns or list(rows[0])) if c in rows[0]]
    note = f"{show(path, folder)}"
    if len(rows) > MAX_ROWS:
        note += f": first {MAX_ROWS} of {len(rows)} rows shown; the CSV has all"
    doc.table(cols, [[rate(r[c]) if is_rate_column(c) else csv_cell(r[c]) for c in cols] for r in rows[:MAX_ROWS]],
              note)


def _robustness_section(doc: Doc, res: "SubResult", folder: Path) -> None:
    """robustness.csv's grid points (not its per-seed rows): the success rate and its interval
    per training group, engine, setting and value."""
    path = res.file("robustness.csv")
    if path is None:
        return
    try:
        points = [r for r in _read(path) if r.get("kind") == "point"]
    except ValueError as exc:
        doc.p(f"(could not read the table: {exc})")
        return
    rows = [[r["train_backend"], r["eval_backend"], r["param"], csv_cell(r["value"]), r["n_seeds"], r["episodes"],
             rate(r["success_rate"], r["success_low"], r["success_high"]),
             f"{number(r['distance_m']):.2f}"] for r in points]
    note = f"{show(path, folder)}: the grid points" + (f", first {MAX_ROWS} of {len(rows)}" if len(rows) > MAX_ROWS else "")
    doc.table(["trained on", "evaluated on", "setting", "value", "seeds", "episodes", "success [95 % CI]",
               "distance (m)"], rows[:MAX_ROWS], note)


def _group_by(rows: list[dict], key: str) -> dict[str, list[dict]]:
    """Rows grouped by the value of column ``key``, in order of first appearance."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(r[key], []).append(r)
    return groups


def _check_section(doc: Doc, res: SubResult, folder: Path) -> None:
    model_path, div_path = res.file("model.csv"), res.file("divergence.csv")
    if model_path is not None:
        try:
            rows = _read(model_path)
            per = _group_by(rows, "engine")
            table = []
            for engine, rs in per.items():
                bad = [r for r in rs if r["ok"] not in ("1", "True", "true")]
                finite = [d for d in (number(r["rel_diff"]) for r in rs) if math.isfinite(d)]
                table.append([engine, len(rs), len(bad), f"{max(finite, default=0.0):.1e}",
                              "match" if not bad else f"{len(bad)} DIFFER"])
            doc.p("Loaded model against the URDF (model.csv has every value):")
            doc.table(["engine", "values compared", "differ", "max rel. diff", "status"], table,
                      show(model_path, folder))
            bad = [r for r in rows if r["ok"] not in ("1", "True", "true")]
            if bad:
                doc.table(["engine", "quantity", "item", "URDF", "loaded"],
                          [[r["engine"], r["quantity"], r["item"], r["urdf"], r["loaded"]] for r in bad],
                          "values that differ from the URDF")
        except (ValueError, KeyError) as exc:
            doc.p(f"(could not summarise model.csv: {exc})")
    if div_path is not None:
        try:
            rows = _read(div_path)
            pairs = _group_by(rows, "pair")
            table = []
            for pair, rs in pairs.items():
                early = [r for r in rs if number(r["t_s"]) <= 0.5 + 1e-9] or rs
                table.append([pair, f"{max(number(r['t_s']) for r in rs):g}",
                              f"{max(number(r['dz_m']) for r in early):.2e}", f"{max(number(r['dz_m']) for r in rs):.2e}",
                              f"{max(number(r['dx_m']) for r in rs):.2e}",
                              f"{max(number(r['max_joint_rad']) for r in early):.2e}",
                              f"{max(number(r['max_joint_rad']) for r in rs):.2e}"])
            doc.p("Cross-engine replay, same torques from the same start: largest divergence per pair of engines:")
            doc.table(["pair", "replay (s)", "max |dz| first 0.5 s (m)", "max |dz| (m)", "max |dx| (m)",
                       "max |dq| first 0.5 s (rad)", "max |dq| (rad)"], table, show(div_path, folder))
        except (ValueError, KeyError) as exc:
            doc.p(f"(could not summarise divergence.csv: {exc})")


def _iqm(row: dict[str, str], metric: str) -> str:
    """A final.csv row's IQM and its interval: a percentage where the metric is a rate."""
    if is_rate_column(metric):
        return rate(row["final_iqm"], row["final_iqm_low"], row["final_iqm_high"])
    return (f"{number(row['final_iqm']):.4g} [{number(row['final_iqm_low']):.4g}, "
            f"{number(row['final_iqm_high']):.4g}]")


def _curves_section(doc: Doc, res: SubResult, folder: Path) -> None:
    """final.csv per group (the IQM over seeds and its interval, walks, time to walk), the
    probabilities of improvement and the per-seed table."""
    path = res.file("final.csv")
    if path is None:
        return
    try:
        rows = _read(path)
        metric = rows[0].get("metric", "") if rows else ""
        conf = number(rows[0].get("confidence", "0.95")) if rows else 0.95
        table = [[r["group"], r["n_seeds"], _iqm(r, metric), csv_cell(r["final_distance_m_mean"]),
                  rate(r["final_success_rate_mean"]), r["walked"],
                  csv_cell(r["median_first_walk_steps"]) or "-", csv_cell(r["median_first_walk_wall_s"]) or "-"]
                 for r in rows]
        doc.p(f"Final evaluation per group: {metric} as the interquartile mean over seeds with a "
              f"{conf:.0%} bootstrap interval; seeds that {_succeeded(res)}, and the median steps "
              "and seconds to the first evaluation that did:")
        doc.table(["group", "seeds", f"final {metric} IQM [{conf:.0%} CI]", "mean final distance (m)",
                   "mean final success rate", "walked", "median steps to walk", "median time to walk (s)"],
                  table, show(path, folder))
    except (ValueError, KeyError) as exc:
        doc.p(f"(could not read final.csv: {exc})")
        return
    _improvement_table(doc, res, folder, ("group_x", "group_y", "score"),
                       "Probability that a seed of the first group beats one of the second (ties half), "
                       "rliable's probability of improvement, with its 95 % bootstrap interval; an interval "
                       "that holds 0.5 does not tell the two apart:")
    seeds = res.file("final_seeds.csv")
    if seeds is not None:
        doc.p("Per seed:")
        _csv_table(doc, seeds, folder, ["group", "seed", "final_return", "final_distance_m", "final_success_rate",
                                        "first_walk_steps", "first_walk_wall_s", "final_steps", "run_state"])


def _succeeded(res: SubResult) -> str:
    """What a seed that 'walked' did, for the runs a curves result lists: the walker walked the
    goal distance; another robot's evaluation stayed healthy to its time limit."""
    import os

    listed = res.manifest.get("runs") if isinstance(res.manifest.get("runs"), list) else []
    root = Path(os.path.normpath(res.folder.path if res.folder is not None else res.path))
    # Curves lists its runs from its own folder ("../runs/X"): resolved lexically, and read only
    # where inside the report's folder and a regular file there (the page's runs table warns of the others).
    runs = [Path(os.path.normpath(res.path / r)) for r in listed if isinstance(r, str) and r and not os.path.isabs(r)]
    inside = [r for r in runs if r.is_relative_to(root) and (res.folder is None or res.folder.file(r / "config.json"))]
    robots = robots_of(inside)
    if not robots or robots == ["walker"]:
        return "walked the goal distance"
    return f"succeeded ({', '.join(robots)}: an evaluation that stayed healthy to the time limit; 'walked' below)"


def _improvement_table(doc: Doc, res: SubResult, folder: Path, keys: tuple[str, ...], intro: str) -> None:
    """improvement.csv (curves or transfer) as a table: the compared things, P [interval], seeds."""
    path = res.file("improvement.csv")
    if path is None:
        return
    try:
        rows = _read(path)
        table = [[*(r[k] for k in keys), f"{number(r['probability']):.2f} [{number(r['low']):.2f}, {number(r['high']):.2f}]",
                  f"{r['n_x']} / {r['n_y']}", "no" if number(r["low"]) <= 0.5 <= number(r["high"]) else "yes"]
                 for r in rows[:MAX_ROWS]]
    except (ValueError, KeyError) as exc:
        doc.p(f"(could not read improvement.csv: {exc})")
        return
    doc.p(intro)
    doc.table([*keys, "P(first beats second) [95 % CI]", "seeds", "settled"], table, show(path, folder))


def _transfer_section(doc: Doc, res: SubResult, folder: Path) -> bool:
    """transfer_matrix.csv with each value and its interval in one cell; False if its columns differ."""
    path = res.file("transfer_matrix.csv")
    if path is None:
        return False
    try:
        rows = _read(path)
    except ValueError:
        return False
    pairs = (("success_rate", "success_low", "success_high"), ("distance_m", "distance_low", "distance_high"),
             ("return", "return_low", "return_high"), ("gap_success", "gap_success_low", "gap_success_high"),
             ("gap_distance_m", "gap_distance_low", "gap_distance_high"))
    need = {"train_backend", "eval_backend", "n_seeds", "episodes", *(c for t in pairs for c in t)}
    if not rows or not need <= set(rows[0]):
        return False

    def ci(r: dict, v: str, lo: str, hi: str) -> str:
        if r[v] == "":
            return "-"
        if is_rate_column(v):
            return rate(r[v], r[lo], r[hi]) if r[lo] != "" else rate(r[v])
        return f"{csv_cell(r[v])} [{csv_cell(r[lo])}, {csv_cell(r[hi])}]" if r[lo] != "" else csv_cell(r[v])

    doc.p("Policies trained in one engine (rows) evaluated in each engine; values with their bootstrap "
          "intervals; gaps are relative to evaluating in the training engine:")
    doc.table(["trained on", "evaluated on", "seeds", "episodes", "success rate", "distance (m)", "return",
               "success gap", "distance gap (m)"],
              [[r["train_backend"], r["eval_backend"], r["n_seeds"], r["episodes"], *(ci(r, *t) for t in pairs)]
               for r in rows[:MAX_ROWS]], show(path, folder))
    _improvement_table(doc, res, folder, ("comparison", "x", "y", "tasks"),
                       "Probabilities of improvement on seed success rates (rliable's, ties half, 95 % bootstrap "
                       "intervals, each cell's seeds resampled on their own): home against away cells of a row, "
                       "averaged over its away engines; row against row in the same engines:")
    return True


def result_section(doc: Doc, res: SubResult, folder: Path, many: bool) -> None:
    if many:
        doc.h(3, show(res.path, folder))
    else:
        doc.p(f"Folder: {show(res.path, folder)}")
    doc.p("Made by:")
    doc.code(str(res.manifest.get("command", "(no command recorded)")))
    if res.manifest.get("finished_utc"):
        doc.p(f"Finished {res.manifest['finished_utc']}.")
    for f in res.files():
        picture = res.file(f) if f.endswith((".png", ".gif")) else None
        if picture is not None:
            doc.img(picture, show(picture, folder))
        film = res.file(f) if f.endswith(".mp4") else None
        if film is not None:
            doc.video(film, show(film, folder))
    if res.kind == "check":
        _check_section(doc, res, folder)
    elif res.kind == "curves":
        _curves_section(doc, res, folder)
    elif res.kind == "transfer" and _transfer_section(doc, res, folder):
        pass
    elif res.kind == "robustness":
        _robustness_section(doc, res, folder)
    else:
        name = MAIN_TABLE.get(res.kind)
        if res.kind == "transfer" and res.file("transfer_matrix.csv") is None:
            name = "transfer.csv"
        path = res.file(name) if name else None
        if path is not None:
            _csv_table(doc, path, folder)


RUN_COLUMNS = ("run", "engine", "algo", "preset", "seed", "steps (done / budget)", "status", "first walk (steps)",
               "overrides", "task (env)")


def bench_section(doc: Doc, reader: Folder) -> None:
    """The wall-clock of the bench that made the folder, session by session, from its bench.json
    (nothing where there is none)."""
    from biped_bench.experiments.training.bench import BENCH_JSON, sessions_of, total_s

    path = reader.file(reader.path / BENCH_JSON)
    if path is None:
        return
    try:
        bench = json.loads(reader.read_bytes(path))
        sessions = sessions_of(bench)
        total = total_s(sessions)
    except (OSError, ValueError, TypeError, AttributeError) as exc:
        doc.h(2, "Wall-clock (bench)")
        doc.p(f"bench.json cannot be read ({type(exc).__name__}); not shown.")
        return
    doc.h(2, "Wall-clock (bench)")
    unfinished = "" if sessions and sessions[-1].get("ended") == "finished" else ", up to this report"
    robot = f"{bench['robot']}, " if isinstance(bench.get("robot"), str) else ""  # another robot's bench
    doc.p(f"{total / 3600:.2f} h of wall-clock in all{unfinished}, over {len(sessions)} session"
          f"{'s' if len(sessions) != 1 else ''} of `biped-bench bench` on this folder "
          f"({bench.get('plan', '?')} plan, {robot}{bench.get('algo', '?')}/{bench.get('preset', '?')}, seeds "
          f"{bench.get('seeds', '?')}, {bench.get('steps', '?')} steps per run).")
    for name, why in bench_skips(bench).items():
        doc.p(f"Step {name} skipped for {robot.rstrip(', ') or 'this robot'}: {why}.")
    rows = []
    for k, sess in enumerate(sessions, 1):
        timings = sess.get("timings_s") if isinstance(sess.get("timings_s"), dict) else {}
        steps = ", ".join(f"{name} {number(str(v)) / 60:.1f}" for name, v in timings.items())
        rows.append([k, sess.get("started_utc", "?"), f"{number(str(sess.get('wall_s', 'nan'))) / 60:.1f}",
                     steps or "-", sess.get("ended", "?")])
    doc.table(["session", "started (UTC)", "wall-clock (min)", "steps (min)", "ended"], rows,
              "from bench.json; a session that stopped part-way counts for the time it ran")


def bench_skips(bench: Any) -> dict[str, str]:
    """The steps a bench.json's contents say were skipped -> why (another robot's bench: gait)."""
    skipped = bench.get("skipped") if isinstance(bench, dict) else None
    return {str(k): str(v) for k, v in skipped.items()} if isinstance(skipped, dict) else {}


def read_bench(reader: Folder) -> dict[str, Any]:
    """The folder's bench.json's contents ({} where there is none or it cannot be read)."""
    from biped_bench.experiments.training.bench import BENCH_JSON

    path = reader.file(reader.path / BENCH_JSON)
    try:
        got = json.loads(reader.read_bytes(path)) if path is not None else {}
    except (OSError, ValueError, TypeError):
        return {}
    return got if isinstance(got, dict) else {}


def robots_of(runs: Sequence[Path]) -> list[str]:
    """The robots the runs were trained on (config.json's ``train.robot``; the walker where it
    names none, as every run made before other robots), in order, each once."""
    from biped_bench.store import runs as runs_mod

    names: list[str] = []
    for run in runs:
        try:
            train = runs_mod.read_config_json(run).get("train", {})
            robot = train.get("robot", "walker") if isinstance(train, dict) else "walker"
        except (OSError, ValueError, AttributeError):
            continue  # an unreadable run is in the runs table as such
        if str(robot) not in names:
            names.append(str(robot))
    return names


def run_rows(runs: Sequence[Path], folder: Path, reader: "Folder | None" = None) -> list[list[Any]]:
    """One row per run: :data:`RUN_COLUMNS`, then the versions (from config.json and status.json),
    read through ``reader`` (default: a :class:`Folder` of ``folder``) so that only regular
    files inside the folder are read."""
    from biped_bench.store import runs as runs_mod

    reader = reader or Folder(folder)
    rows = []
    for run in runs:
        try:
            paths = [reader.file(run / name) for name in (runs_mod.CONFIG, runs_mod.STATUS)]
            if None in paths:
                raise ValueError("config.json or status.json is missing or refused")
            cfg, status = runs_mod.read_config_json(run), runs_mod.read_status(run)
            _check_config_shape(cfg, run / runs_mod.CONFIG)
        except (OSError, ValueError) as exc:
            warn(f"run {show(run, folder)} is unreadable, listed as such: {exc}")
            rows.append([show(run, folder), f"(unreadable: {exc})"] + [""] * (len(RUN_COLUMNS) + len(VERSION_KEYS) - 2))
            continue
        tr, ver = cfg.get("train", {}), cfg.get("versions", {})
        overrides = dict(tr.get("overrides") or {})
        if tr.get("randomize"):
            overrides["randomize"] = tr["randomize"]
        env = cfg.get("env", {})
        walked = status.get("first_walk_timesteps")
        rows.append([show(run, folder), tr.get("backend", ""), tr.get("algo", ""), tr.get("preset", ""),
                     tr.get("seed", ""), f"{status.get('timesteps', '?')} / {tr.get('total_steps', '?')}",
                     status.get("state", "?"), "-" if walked in (None, "") else walked,
                     ", ".join(f"{k}={json.dumps(v)}" for k, v in overrides.items()) or "-",
                     ", ".join(f"{k}={v}" for k, v in env.items()) or "-",
                     *[ver.get(k, "") for k, _ in VERSION_KEYS]])
    return rows


def _check_config_shape(cfg: dict[str, Any], path: Path) -> None:
    """ValueError naming ``path`` unless the parts of config.json the table reads have the shapes
    train writes (``train``, ``versions``, ``env`` and ``train.overrides`` objects, ``train.randomize``
    a list): a config.json whose ``train`` was a list raised AttributeError."""
    shapes = {"train": dict, "versions": dict, "env": dict}
    for key, want in shapes.items():
        if key in cfg and not isinstance(cfg[key], want):
            raise ValueError(f"{path}: {key!r} is {_json_kind(cfg[key])}, not a JSON object")
    train = cfg.get("train", {})
    for key, want, words in (("overrides", (dict, type(None)), "a JSON object or null"),
                             ("randomize", (list, type(None)), "a list or null")):
        if key in train and not isinstance(train[key], want):
            raise ValueError(f"{path}: 'train.{key}' is {_json_kind(train[key])}, not {words}")


def _json_kind(value: Any) -> str:
    """A JSON value's kind in words: "a list", "a string", ..."""
    kinds = {dict: "a JSON object", list: "a list", str: "a string", bool: "true or false", type(None): "null"}
    return kinds.get(type(value), "a number")

