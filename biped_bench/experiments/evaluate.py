"""Deterministic evaluation episodes of a policy, on any engine.

Used by training (the periodic evaluations of the learning curve) and by
``biped-bench eval`` (``eval.csv`` and ``trajectory.csv``, the raw material of the gait
and transfer analyses).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from biped_bench.analysis.gait import TRAJECTORY_COLUMNS
from biped_bench.env import LEG_LABELS
from biped_bench.io import ResultExistsError, finish_out_dir, prepare_out_dir, read_csv, write_csv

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
    """The registered env (with its TimeLimit) for ``backend`` and a run's env settings."""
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
    scale = base.torque_scale_nm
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
            action = np.asarray(act(obs), dtype=np.float32).reshape(4)
            obs, reward, terminated, truncated, info = env.step(action)
            ep.ret += float(reward)
            ep.steps += 1
            done = terminated or truncated
            if on_state is not None:
                on_state(base)
            if record:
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
        ep.distance_m = float(info["distance_m"])
        ep.fell = bool(info.get("fell", False))
        ep.reached_goal = bool(info.get("reached_goal", False))
        out.append(ep)
    return out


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


def parse_physics(items: Sequence[str]) -> dict[str, Any]:
    """``--physics KEY=VALUE`` items as a dict (as ``--set`` reads them; ``null`` puts a field
    back to its default); ValueError for an unknown field or a value that is not a number."""
    import dataclasses

    from biped_bench.agents import parse_overrides
    from biped_bench.backends.base import PhysicsConfig
    from biped_bench.runs import check_env_kwargs

    valid = [f.name for f in dataclasses.fields(PhysicsConfig)]
    out = parse_overrides(list(items))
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
    """``--perturb KEY=VALUE`` items (:mod:`biped_bench.perturb`) as changes keyed
    ``perturb.KEY``, to travel with the physics changes (folder names, manifests); ValueError
    naming the setting for an unknown one or a value out of range."""
    from biped_bench.agents import parse_overrides
    from biped_bench.perturb import Perturbations

    out = parse_overrides(list(items))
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
    ``trust`` (:class:`~biped_bench.trust.UntrustedFileError` otherwise).
    """
    from biped_bench import runs, trust as trust_mod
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
    from biped_bench import runs
    from biped_bench.agents.policy import sha256_file

    run = Path(run)
    return sha256_file(run / runs.POLICY_NPZ if runs.has_policy(run) else run / runs.MODEL)


def policy_id(run: Path) -> str:
    """A short name of what a run's policy is, to key cached evaluations: two runs of the same
    name in different folders are different policies."""
    return policy_sha256(run)[:12]


def _require_finished(run: Path) -> None:
    from biped_bench import runs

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

    Raises RunError for a folder that is not a finished run and ResultExistsError if
    ``out`` already holds a finished evaluation (unless ``overwrite``).
    """
    from biped_bench import runs
    from biped_bench.paths import command_line, relative_to

    run = Path(run)
    config = runs.read_config(run)
    engine = backend or config.backends[0]
    _require_finished(run)
    physics_changes = split_changes(physics)[0]
    env_kwargs, solver_left_out = solver_for_engine(with_physics(config.env_kwargs(), physics), engine,
                                                    physics_changes)
    runs.check_env_kwargs(env_kwargs)  # before anything is written: bad physics fails here
    out = Path(out) if out else default_eval_dir(run, engine, seed, episodes, physics)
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
                   files, {"run": relative_to(run, out), "policy_sha256": policy_sha256(run), "backend": engine,
                           "trained_on": config.backend, **({"physics": physics_changes} if physics_changes else {}),
                           # the training engine's solver option, which this engine does not offer
                           **({"solver_left_out": solver_left_out} if solver_left_out else {}),
                           **({"perturb": env_kwargs["perturb"]} if env_kwargs.get("perturb") else {})})
    return out, eps


def default_eval_dir(run: Path, backend: str, seed: int, episodes: int, physics: dict[str, Any] | None = None) -> Path:
    """Where ``biped-bench eval`` writes by default: ``out/eval/RUN-POLICY/ENGINE-seedS-nN``
    (git-ignored, never inside the run folder, which may be shared or committed)."""
    from biped_bench.paths import default_out

    return default_out("eval") / f"{Path(run).name}-{policy_id(run)}" / eval_out_dir(run, backend, seed, episodes, physics).name


def evaluation_dir(run: Path, backend: str, episodes: int, seed: int,
                   physics: dict[str, Any] | None = None, trust: bool = False) -> Path:
    """The folder of the finished evaluation (run, backend, episodes, seed, physics changes):
    the run's own ``eval/`` one if it has it, else the evaluation cache's
    (:func:`default_eval_dir`), made now if need be and kept for next time."""
    own = eval_out_dir(run, backend, seed, episodes, physics)
    if (own / "manifest.json").is_file():  # before the cache: a packed run may have no policy to key it
        return own
    cached = default_eval_dir(run, backend, seed, episodes, physics)
    if (cached / "manifest.json").is_file():
        return cached
    try:
        evaluate_run(run, backend, episodes, seed, cached, physics=physics, trust=trust)
    except ResultExistsError:  # another process finished it meanwhile
        pass
    return cached


def evaluation(run: Path, backend: str, episodes: int, seed: int,
               physics: dict[str, Any] | None = None, trust: bool = False) -> list[dict[str, str]]:
    """The rows of ``eval.csv`` of :func:`evaluation_dir`'s evaluation (numbers checked finite)."""
    out = evaluation_dir(run, backend, episodes, seed, physics, trust)
    return read_csv(out / "eval.csv", EVAL_COLUMNS, numeric=EVAL_COLUMNS[1:])
