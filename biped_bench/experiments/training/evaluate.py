"""Deterministic evaluation episodes of a policy, on any engine.

Used by training (the periodic evaluations of the learning curve) and by
``biped-bench eval`` (``eval.csv`` and ``trajectory.csv``, the raw material of the gait
and transfer analyses).

An evaluation's manifest records everything that defines its numbers (:func:`evaluation_key`:
the policy's hash, the walker's (another robot's name and file hashes), the env settings with
their physics and perturbations, the engine, the episodes and the seed); a cached evaluation answers only for that same key
(:func:`evaluation_dir`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from biped_bench.experiments.comparison.gait import TRAJECTORY_COLUMNS
from biped_bench.env.gym_env import LEG_LABELS
from biped_bench.store.io import ResultExistsError, finish_out_dir, prepare_out_dir, read_csv, write_csv

EVAL_COLUMNS = ("backend", "episode", "seed", "return", "distance_m", "mean_speed_mps", "fell",
                "steps", "success")
assert TRAJECTORY_COLUMNS == (
    "episode", "t_s", "x_m", "z_m", "vx_mps", "vz_mps",
    *(f"q_{n}_rad" for n in LEG_LABELS), *(f"qd_{n}_radps" for n in LEG_LABELS),
    "contact_footR", "contact_footL", *(f"tau_{n}_nm" for n in LEG_LABELS),
), "the gait reader and the evaluation writer must agree on trajectory.csv"
# Seeds of evaluation episodes are offset from training seeds, so that no evaluation
# episode starts where a training episode did.
EVAL_SEED_OFFSET = 1_000_000
# Bounds of `eval` and `transfer`: a seed fits the engines' 32-bit seeds (episode i resets
# with seed + i); more episodes than this per policy and engine is a typo (1e9 ran until killed).
MAX_SEED = 2 ** 31 - 1
MAX_EPISODES = 10_000


@dataclass
class Episode:
    """One evaluation episode: its totals and, if recorded, its trajectory rows."""

    backend: str
    episode: int
    seed: int
    ret: float
    distance_m: float
    steps: int
    fell: bool
    reached_goal: bool
    dt_s: float
    trajectory: list[dict[str, Any]] = field(default_factory=list)
    cut: bool = False  # stopped at max_steps before the episode ended

    @property
    def mean_speed_mps(self) -> float:
        return self.distance_m / (self.steps * self.dt_s) if self.steps else 0.0

    @property
    def success(self) -> bool:
        """Walked the goal distance without a fall."""
        return self.reached_goal and not self.fell

    def as_row(self) -> dict[str, Any]:
        return {"backend": self.backend, "episode": self.episode, "seed": self.seed, "return": self.ret,
                "distance_m": self.distance_m, "mean_speed_mps": self.mean_speed_mps, "fell": self.fell,
                "steps": self.steps, "success": self.success}


def make_env(backend: str, env_kwargs: dict[str, Any]) -> gym.Env:
    """The registered env (with its TimeLimit: the robot's, for a robot other than the walker)
    for ``backend`` and a run's env settings."""
    if env_kwargs.get("robot", "walker") != "walker":
        from biped_bench.model.robots import load_robot

        steps = load_robot(env_kwargs["robot"]).max_episode_steps
        return gym.make("BipedBench-v0", backend=backend, max_episode_steps=steps, **env_kwargs)
    return gym.make("BipedBench-v0", backend=backend, **env_kwargs)


def run_episodes(act: Callable[[np.ndarray], np.ndarray], env: gym.Env, n_episodes: int, seed: int,
                 record: bool = False, max_steps: int | None = None,
                 on_state: Callable[[gym.Env], None] | None = None) -> list[Episode]:
    """``n_episodes`` episodes of the deterministic policy ``act`` (obs -> action in [-1, 1]).

    Episode ``i`` is reset with seed ``seed + i``, so any subset can be replayed. ``max_steps``
    cuts an episode short (``Episode.cut``); ``on_state(env.unwrapped)`` is called after the
    reset and after every step (the films read the engine's state there).
    """
    base = env.unwrapped
    backend, dt = base.backend_name, base.dt
    n_actions = base.action_space.shape[0]
    walker = base.robot.is_walker
    out = []
    for i in range(n_episodes):
        obs, info = env.reset(seed=seed + i)
        ep = Episode(backend, i, seed + i, 0.0, 0.0, 0, False, False, dt)
        if on_state is not None:
            on_state(base)
        done = False
        while not done:
            if max_steps is not None and ep.steps >= max_steps:
                ep.cut = True
                break
            action = np.asarray(act(obs), dtype=np.float32).reshape(n_actions)
            obs, reward, terminated, truncated, info = env.step(action)
            ep.ret += float(reward)
            ep.steps += 1
            done = terminated or truncated
            if on_state is not None:
                on_state(base)
            if record and walker:
                _record_walker(ep, base, i, info, action)
            elif record:
                ep.trajectory.append(_robot_row(base, i, ep.steps * dt, info, action))
        ep.distance_m = float(info["distance_m"])
        ep.fell = bool(info.get("fell", False))
        # The walker succeeds on reaching its goal; another robot by staying healthy to the time limit.
        ep.reached_goal = bool(info.get("reached_goal", truncated and not ep.fell and not ep.cut))
        out.append(ep)
    return out


def _robot_row(base: gym.Env, episode: int, t_s: float, info: dict[str, Any], action: np.ndarray) -> dict[str, Any]:
    """One trajectory row of a robot other than the walker: time, root, every coordinate and
    velocity, contacts and torques, named after the robot's joints."""
    q, qd = base.joint_state
    spec = base.spec_
    row: dict[str, Any] = {"episode": episode, "t_s": t_s, "x_m": info["x_position"], "z_m": float(q[1])}
    for k, joint in enumerate(spec.dof_joints):
        row[f"q_{joint}"], row[f"qd_{joint}"] = float(q[k]), float(qd[k])
    for link in spec.contact_links:
        row[f"contact_{link}"] = int(info[f"contact_{link}"])
    for joint, tau in zip(spec.actuated_joints, base.task.torques(np.clip(action, -1.0, 1.0).tolist())):
        row[f"tau_{joint}_nm"] = float(tau)
    return row


def _record_walker(ep: "Episode", base: gym.Env, i: int, info: dict[str, Any], action: np.ndarray) -> None:
    """One trajectory row of the walker, in its columns (gait analysis reads them)."""
    dt, scale = base.dt, base.torque_scale_nm
    q, qd = base.joint_state
    row = {"episode": i, "t_s": ep.steps * dt, "x_m": info["x_position"], "z_m": info["z_position"],
           "vx_mps": info["x_velocity"], "vz_mps": info["z_velocity"],
           "contact_footR": int(info["contact_footR"]), "contact_footL": int(info["contact_footL"])}
    clipped = np.clip(action, -1.0, 1.0) * scale
    for k, n in enumerate(LEG_LABELS):
        row[f"q_{n}_rad"] = q[2 + k]
        row[f"qd_{n}_radps"] = qd[2 + k]
        row[f"tau_{n}_nm"] = float(clipped[k])
    ep.trajectory.append(row)


def sb3_actor(model) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic action function of an SB3 model, on one torch thread (as an exported
    policy: see :func:`biped_bench.agents.policy.one_torch_thread`)."""
    from biped_bench.agents.policy import one_torch_thread

    def act(obs: np.ndarray) -> np.ndarray:
        with one_torch_thread():
            action, _ = model.predict(obs, deterministic=True)
        return action
    return act


def summarize(episodes: list[Episode]) -> dict[str, float]:
    """Mean return, distance and speed, fall and success rates over episodes."""
    return {
        "return": float(np.mean([e.ret for e in episodes])),
        "distance_m": float(np.mean([e.distance_m for e in episodes])),
        "speed_mps": float(np.mean([e.mean_speed_mps for e in episodes])),
        "fell": float(np.mean([e.fell for e in episodes])),
        "success_rate": float(np.mean([e.success for e in episodes])),
        "episodes": len(episodes),
    }


def eval_out_dir(run: Path, backend: str, seed: int, episodes: int, physics: dict[str, Any] | None = None) -> Path:
    """The folder of an evaluation inside a run's own ``eval/`` (where earlier versions wrote
    them, and committed results keep them): one per engine, seed, count and physics change
    (``mujoco-seed0-n10``, ``mujoco-seed0-n10-mujoco_contact_timeconst_s=null``)."""
    return Path(run) / "eval" / f"{backend}-seed{seed}-n{episodes}{physics_tag(physics, '-')}"


def physics_tag(physics: dict[str, Any] | None, sep: str = ", ") -> str:
    """The physics changes as text, each after ``sep``: ``", friction=0.5"`` ("" for none)."""
    # names (a solver option) bare, so that a folder's name has no quotes in it
    return "".join(f"{sep}{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in sorted((physics or {}).items()))


def _parse_items(items: Sequence[str], option: str) -> dict[str, Any]:
    """``KEY=VALUE`` items as a dict, each value JSON (through :func:`biped_bench.store.io.parse_json`:
    JSON nested too deep, or NaN, is refused with a ValueError naming ``option`` and the key) or,
    where it is no JSON at all, the text itself (a solver's name)."""
    from biped_bench.store.io import parse_json

    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = str(item).partition("=")
        if not sep or not key.strip():
            raise ValueError(f"{option} {item!r}: expected KEY=VALUE")
        key = key.strip()
        try:
            out[key] = parse_json(value, f"{option} {key}")
        except ValueError as exc:
            if "not valid JSON" not in str(exc) or value.lstrip()[:1] in ("[", "{", '"'):
                raise ValueError(str(exc)) from None  # broken JSON, too deep, NaN: said as such
            out[key] = value  # a bare word (solver=rk4)
    return out


def parse_physics(items: Sequence[str]) -> dict[str, Any]:
    """``--physics KEY=VALUE`` items as a dict (as ``--set`` reads them; ``null`` puts a field
    back to its default); ValueError for an unknown field or a value that is not a number."""
    import dataclasses

    from biped_bench.backends.base import PhysicsConfig
    from biped_bench.store.runs import check_env_kwargs

    valid = [f.name for f in dataclasses.fields(PhysicsConfig)]
    out = _parse_items(items, "--physics")
    for key, value in out.items():
        if key not in valid:
            raise ValueError(f"--physics {key}: expected KEY=VALUE with KEY one of {', '.join(valid)}")
        if key == "solver":  # an option's name (each engine checks it against its own list)
            if value is not None and not isinstance(value, str):
                raise ValueError(f"--physics solver={value!r}: expected an option name or null")
            continue
        if isinstance(value, bool) != (key == "allow_upward_gravity") or isinstance(value, (str, list, dict)):
            raise ValueError(f"--physics {key}={value!r}: the value is not a number or null")
    try:
        check_env_kwargs({"physics": {k: v for k, v in out.items() if v is not None}})
    except ValueError as exc:
        raise ValueError(f"--physics: {exc}") from None
    return out


PERTURB_PREFIX = "perturb."  # a change of a perturbation among the physics changes: perturb.push_ns


def parse_perturb(items: Sequence[str]) -> dict[str, Any]:
    """``--perturb KEY=VALUE`` items (:mod:`biped_bench.env.perturb`) as changes keyed
    ``perturb.KEY``, to travel with the physics changes (folder names, manifests); ValueError
    naming the setting for an unknown one or a value out of range."""
    from biped_bench.env.perturb import Perturbations

    out = _parse_items(items, "--perturb")
    try:
        Perturbations.from_dict({k: v for k, v in out.items() if v is not None})
    except (TypeError, ValueError) as exc:
        raise ValueError(f"--perturb: {exc}") from None
    return {PERTURB_PREFIX + k: v for k, v in out.items()}


def split_changes(changes: dict[str, Any] | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(physics changes, perturbation changes) of a changes dict."""
    changes = changes or {}
    physics = {k: v for k, v in changes.items() if not k.startswith(PERTURB_PREFIX)}
    perturb = {k[len(PERTURB_PREFIX):]: v for k, v in changes.items() if k.startswith(PERTURB_PREFIX)}
    return physics, perturb


def with_physics(env_kwargs: dict[str, Any], physics: dict[str, Any] | None) -> dict[str, Any]:
    """``env_kwargs`` with its physics fields and perturbations (keys ``perturb.KEY``) changed
    (a ``None`` value: back to the default)."""
    if not physics:
        return env_kwargs
    out = dict(env_kwargs)
    for key, change in zip(("physics", "perturb"), split_changes(physics)):
        if change:
            merged = {**env_kwargs.get(key, {}), **change}
            out[key] = {k: v for k, v in merged.items() if v is not None}
    return out


def solver_for_engine(env_kwargs: dict[str, Any], engine: str,
                      asked: dict[str, Any] | None = None) -> tuple[dict[str, Any], str | None]:
    """``env_kwargs`` for evaluating on ``engine``, and the solver option left out, if any.

    A run trained with one engine's solver option (say MuJoCo's ``rk4``) is evaluated on another
    engine with that engine's default solver: solver names are per engine, and the option is part
    of the training engine, not of the task. A solver asked for in ``asked`` (``--physics
    solver=X``) is kept, and the engine refuses it if it does not offer it.
    """
    from biped_bench.backends import backend_class

    solver = (env_kwargs.get("physics") or {}).get("solver")
    if solver is None or "solver" in (asked or {}) or solver in backend_class(engine).SOLVERS:
        return env_kwargs, None
    physics = {k: v for k, v in env_kwargs["physics"].items() if k != "solver"}
    return {**env_kwargs, "physics": physics}, solver


def policy_actor(run: Path, config=None, trust: bool = False) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic policy of a finished run, as obs -> action.

    From the exported ``policy.json`` + ``policy.npz`` (data: nothing in them runs) where the
    run has them; else from ``model.zip``, a pickle, only if this machine wrote it or
    ``trust`` (:class:`~biped_bench.store.trust.UntrustedFileError` otherwise).
    """
    from biped_bench.store import runs, trust as trust_mod
    from biped_bench.agents import load_model
    from biped_bench.agents.policy import load_policy

    run = Path(run)
    if runs.has_policy(run):
        return load_policy(run)
    config = config or runs.read_config(run)
    blob = trust_mod.read_trusted(run / runs.MODEL, trust)  # loaded from the very bytes checked
    return sb3_actor(load_model(config.algo, config.impl, blob, config.policy))


def policy_sha256(run: Path) -> str:
    """The sha256 of what a run's policy is: its policy.npz (or, for a run without one, its
    model.zip)."""
    from biped_bench.store import runs
    from biped_bench.agents.policy import sha256_file

    run = Path(run)
    return sha256_file(run / runs.POLICY_NPZ if runs.has_policy(run) else run / runs.MODEL)


def policy_id(run: Path) -> str:
    """A short name of what a run's policy is, to key cached evaluations: two runs of the same
    name in different folders are different policies."""
    return policy_sha256(run)[:12]


@functools.lru_cache(maxsize=1)
def walker_sha256() -> str:
    """The walker's URDF hash, as :func:`biped_bench.store.runs.versions` records it
    (``walker.urdf sha256``, 16 hex digits): an edited walker is another task."""
    from biped_bench.store import runs

    return runs.versions()[runs.WALKER_KEY]


def _canonical(value: Any) -> str:
    """``value`` as sorted JSON: two keys are the same evaluation when their texts are equal."""
    return json.dumps(value, sort_keys=True, default=str)


def evaluation_key(run: Path, backend: str, episodes: int, seed: int, physics: dict[str, Any] | None = None,
                   config=None) -> dict[str, Any]:
    """Everything that defines the numbers of an evaluation of ``run``: its policy's sha256
    (None for a run whose policy was left out), the walker's URDF hash (and another robot's
    record: name, provider, file hashes), the env settings it
    runs with (the run's task with ``physics`` changes and perturbations, the solver for
    ``backend``), the engine, the number of episodes and the first episode's seed."""
    from biped_bench.store import runs

    run = Path(run)
    config = config or runs.read_config(run)
    env_kwargs, _ = solver_for_engine(with_physics(config.task_env(), physics), backend, split_changes(physics)[0])
    has_policy = runs.has_policy(run) or (run / runs.MODEL).is_file()
    key = {"policy_sha256": policy_sha256(run) if has_policy else None, "walker_sha256": walker_sha256(),
           "env": env_kwargs, "backend": backend, "episodes": int(episodes), "seed": int(seed)}
    robot = config.robot_record()
    if robot is not None:  # another robot's files (the walker's hash is walker_sha256)
        key["robot"] = robot
    return json.loads(_canonical(key))  # as a manifest holds it (lists, not tuples)


def task_id(run: Path, config=None) -> str:
    """A short hash of the run's own task (its env settings and the walker), in the name of its
    folder of the evaluation cache: a copy of a run with other physics is another folder."""
    import hashlib

    from biped_bench.store import runs

    config = config or runs.read_config(run)
    robot = config.robot_record()
    text = _canonical({"env": config.task_env(), "walker_sha256": walker_sha256(),
                       **({"robot": robot} if robot is not None else {})})
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def key_mismatch(folder: Path, key: dict[str, Any], legacy: bool = False) -> str | None:
    """Why the finished evaluation in ``folder`` is not the evaluation ``key`` (None when it
    is). Its manifest must record the same policy hash (unless ``key`` has none: the run's
    policy was left out) and the same walker, env settings, engine, episodes and seed;
    ``legacy``: a field it does not record is not held against it (a run's own ``eval/``
    written by earlier versions), except the policy hash where the run has a policy."""
    from biped_bench.store.io import parse_json

    try:
        manifest = parse_json((Path(folder) / "manifest.json").read_bytes(), str(Path(folder) / "manifest.json"))
    except (OSError, ValueError) as exc:
        return f"its manifest is unreadable ({exc})"
    if not isinstance(manifest, dict):
        return "its manifest is not a JSON object"
    for field, want in key.items():
        if field == "policy_sha256" and want is None:
            continue  # nothing to compare with: the evaluation is the run's record of its policy
        if field not in manifest:
            if legacy and field != "policy_sha256":
                continue
            return f"it does not record its {field}"
        if _canonical(manifest[field]) != _canonical(want):
            return f"its {field} is {_canonical(manifest[field])[:80]} (wanted {_canonical(want)[:80]})"
    return None


def check_counts(episodes: int, seed: int) -> None:
    """ValueError for a count of episodes or a seed out of the bounds a user could mean."""
    if not 1 <= episodes <= MAX_EPISODES:
        raise ValueError(f"--episodes {episodes:,}: at least 1 and at most {MAX_EPISODES:,}")
    if not 0 <= seed or seed + episodes - 1 > MAX_SEED:
        raise ValueError(f"--seed {seed:,}: from 0, and seed + episodes - 1 at most {MAX_SEED:,} "
                         "(episode i resets with seed + i, a 32-bit seed)")


def check_out_not_in_run(out: Path) -> None:
    """ValueError if ``out`` is a run folder or inside one: a finished run is never changed."""
    from biped_bench.store import runs

    out = Path(out).absolute()
    for folder in (out, *out.parents):
        if folder.is_dir() and runs.is_run(folder):
            where = "is" if folder == out else f"is inside {folder}, which is"
            raise ValueError(f"--out {out} {where} a run folder: a run is never written by eval; "
                             "give a folder of its own")


def _require_finished(run: Path) -> None:
    from biped_bench.store import runs

    has_policy = runs.has_policy(run) or (run / runs.MODEL).is_file()
    if runs.is_finished(run) and not has_policy:  # a shared run whose policy was left out (results/ keeps light)
        raise runs.RunError(f"{run}: finished, but its policy files ({runs.POLICY_NPZ}, {runs.MODEL}) are not here: "
                            "its curves can be read, not replayed; its config.json's command trains it again")
    if not has_policy or not runs.is_finished(run):
        raise runs.RunError(f"{run}: no final policy (the run is not finished: {runs.run_state(run)}); "
                            f"finish it with: biped-bench train --resume {run}")


def evaluate_run(run: Path, backend: str | None = None, episodes: int = 10, seed: int = 0,
                 out: Path | None = None, overwrite: bool = False, command: str = "",
                 physics: dict[str, Any] | None = None, trust: bool = False) -> tuple[Path, list[Episode]]:
    """Evaluate a finished run's policy on ``backend`` (default: its own), with the run's task
    but ``physics`` fields changed if given, and write ``eval.csv`` and ``trajectory.csv`` into
    ``out`` (default :func:`default_eval_dir`, outside the run folder).

    Raises RunError for a folder that is not a finished run, ValueError for an ``out`` that is
    (or is inside) a run folder or counts out of :func:`check_counts`' bounds, and
    ResultExistsError if ``out`` already holds a finished evaluation (unless ``overwrite``).
    The manifest records the evaluation's :func:`evaluation_key`.
    """
    from biped_bench.model.versions import current_record
    from biped_bench.store import runs
    from biped_bench.store.paths import command_line, relative_to

    run = Path(run)
    config = runs.read_config(run)
    engine = backend or config.backends[0]
    _require_finished(run)
    physics_changes = split_changes(physics)[0]
    env_kwargs, solver_left_out = solver_for_engine(with_physics(config.env_kwargs(), physics), engine,
                                                    physics_changes)
    runs.check_env_kwargs(env_kwargs)  # before anything is written: bad physics fails here
    check_counts(episodes, seed)
    out = Path(out) if out else default_eval_dir(run, engine, seed, episodes, physics)
    check_out_not_in_run(out)
    key = evaluation_key(run, engine, episodes, seed, physics, config)
    act = policy_actor(run, config, trust)
    env = make_env(engine, env_kwargs)
    try:
        prepare_out_dir(out, overwrite)
        eps = run_episodes(act, env, episodes, seed, record=True)
    finally:
        env.close()
    files = [write_csv(out / "eval.csv", [e.as_row() for e in eps], EVAL_COLUMNS),
             write_csv(out / "trajectory.csv", [r for e in eps for r in e.trajectory], TRAJECTORY_COLUMNS)]
    finish_out_dir(out, command or command_line(["eval", str(run), "--backend", engine, "--episodes", str(episodes),
                                                 "--seed", str(seed)]),
                   files, {"run": relative_to(run, out), **key, "walker": current_record(),
                           "trained_on": config.backend, **({"physics": physics_changes} if physics_changes else {}),
                           # the training engine's solver option, which this engine does not offer
                           **({"solver_left_out": solver_left_out} if solver_left_out else {}),
                           **({"perturb": env_kwargs["perturb"]} if env_kwargs.get("perturb") else {})})
    return out, eps


def default_eval_dir(run: Path, backend: str, seed: int, episodes: int, physics: dict[str, Any] | None = None) -> Path:
    """Where ``biped-bench eval`` writes by default: ``out/eval/RUN-POLICY-TASK/ENGINE-seedS-nN``
    (git-ignored, never inside the run folder, which may be shared or committed): one folder
    per policy hash and task (:func:`task_id`: the run's env settings and the walker)."""
    from biped_bench.store.paths import default_out

    name = f"{Path(run).name}-{policy_id(run)}-{task_id(run)}"
    return default_out("eval") / name / eval_out_dir(run, backend, seed, episodes, physics).name


def evaluation_dir(run: Path, backend: str, episodes: int, seed: int,
                   physics: dict[str, Any] | None = None, trust: bool = False) -> Path:
    """The folder of the finished evaluation (run, backend, episodes, seed, physics changes):
    the run's own ``eval/`` one if it is this evaluation, else the evaluation cache's
    (:func:`default_eval_dir`), made now if need be and kept for next time.

    Either answers only for the very :func:`evaluation_key` it was made with: a run's own
    evaluation of another policy (a policy.npz swapped in since, or a manifest that records no
    hash while the run has a policy) or of another task is passed over for the cache, and a
    cached one that differs is refused (ValueError), never used nor overwritten."""
    key = evaluation_key(run, backend, episodes, seed, physics)
    own = eval_out_dir(run, backend, seed, episodes, physics)
    # Before the cache: a packed run may have no policy to key it (its key's policy is None).
    if (own / "manifest.json").is_file() and key_mismatch(own, key, legacy=True) is None:
        return own
    if key["policy_sha256"] is None:
        _require_finished(run)  # no policy to evaluate: say so
    cached = default_eval_dir(run, backend, seed, episodes, physics)
    if not (cached / "manifest.json").is_file():
        try:
            evaluate_run(run, backend, episodes, seed, cached, physics=physics, trust=trust)
        except ResultExistsError:  # another process finished it meanwhile
            pass
    problem = key_mismatch(cached, key)
    if problem:
        raise ValueError(f"{cached}: a cached evaluation of another policy or task ({problem}); "
                         "move it away to evaluate again")
    return cached


def evaluation(run: Path, backend: str, episodes: int, seed: int,
               physics: dict[str, Any] | None = None, trust: bool = False) -> list[dict[str, str]]:
    """The rows of ``eval.csv`` of :func:`evaluation_dir`'s evaluation (numbers checked finite,
    one row per episode asked for)."""
    out = evaluation_dir(run, backend, episodes, seed, physics, trust)
    rows = read_csv(out / "eval.csv", EVAL_COLUMNS, numeric=EVAL_COLUMNS[1:])
    if len(rows) != episodes:
        raise ValueError(f"{out / 'eval.csv'}: {len(rows)} episodes, not the {episodes} of its name")
    return rows


def episodes_table(eps: Sequence[Episode], title: str):
    """The rich table ``biped-bench eval`` prints: one row per episode (return, distance in m,
    mean speed in m/s, steps, fell, success), then their means."""
    from rich.table import Table

    table = Table(title=title)
    for col in ("episode", "return", "distance (m)", "speed (m/s)", "steps", "fell", "success"):
        table.add_column(col, justify="right")
    for e in eps:
        table.add_row(str(e.episode), f"{e.ret:.1f}", f"{e.distance_m:.2f}", f"{e.mean_speed_mps:.3f}",
                      str(e.steps), "yes" if e.fell else "no", "yes" if e.success else "no")
    s = summarize(eps)
    table.add_row("mean", f"{s['return']:.1f}", f"{s['distance_m']:.2f}", f"{s['speed_mps']:.3f}", "",
                  f"{s['fell']:.0%}", f"{s['success_rate']:.0%}")
    return table
