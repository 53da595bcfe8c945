"""Run folders: the one module that knows their layout, reads them and writes their state.

A run folder (``biped-bench train`` makes one) holds:

- ``config.json``: the resolved configuration (:class:`TrainConfig`, the preset, the env
  settings), the versions of everything that ran it, and the command;
- ``status.json``: ``created``, ``running``, ``interrupted``, ``failed`` (with the error) or
  ``finished`` (with the final evaluation and the first walk); :func:`run_state` tells a live
  run from a ``dead`` one (status ``running``, but no process holds the folder's lock);
- ``progress.csv``: one row per finished training episode (``kind=train``) and one per
  periodic deterministic evaluation (``kind=eval``);
- ``policy.json`` + ``policy.npz``: the final deterministic policy as data (weights and a
  description of the network), which anyone can replay without running code;
- ``model.zip`` and ``checkpoints/`` (model, replay buffer, counters): pickles, for resuming
  one's own run; opening one this machine did not write needs ``--trust``;
- ``.lock``: held by the one process that trains the run.

Every other module reads runs through this one; none parses these files itself.

A run folder may come from anyone, so nothing outside it is read, written or deleted through
it: its files are opened without following links (``O_NOFOLLOW``), a ``.lock`` or a
``checkpoints/`` (or an entry of it) that is a symbolic link is refused (:class:`RunError`
naming it), and its JSON is parsed with :func:`biped_bench.store.io.parse_json` (no NaN, no
nesting deeper than any file biped-bench writes).
"""

from __future__ import annotations

import errno
import fcntl
import json
import math
import os
import platform
import shutil
import socket
import stat
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from biped_bench import agents
from biped_bench.store.io import (LinkedFileError, parse_json, read_csv, read_regular_file, utc_timestamp, write_csv,
                                  write_json)
from biped_bench.model.versions import WALKER_KEY

CONFIG = "config.json"
STATUS = "status.json"
PROGRESS = "progress.csv"
MODEL = "model.zip"
POLICY_JSON = "policy.json"
POLICY_NPZ = "policy.npz"
CHECKPOINTS = "checkpoints"
# A folder robot's robot.toml and URDF, copied into its run when the run is made: a shared run
# carries its robot, and replaying it reads nothing outside the run folder.
ROBOT_DIR = "robot"
LOCK = ".lock"
PROGRESS_COLUMNS = ("kind", "timesteps", "episode", "wall_s", "return", "length", "distance_m",
                    "speed_mps", "fell", "success_rate", "eval_episodes", "backend")
# Read from every progress.csv; "backend" (the engine of a training episode, the run's engines
# for an evaluation) came later: rows of older runs get the run's own.
REQUIRED_PROGRESS_COLUMNS = PROGRESS_COLUMNS[:-1]
_INT_COLUMNS = ("timesteps", "episode")
_FLOAT_COLUMNS = ("wall_s", "return", "length", "distance_m", "speed_mps", "fell", "success_rate")
# "eval": the first evaluation whose episodes all walk; "robust": then at least 9 of 10 fresh
# episodes (ROBUST_EPISODES, ROBUST_MIN) walk in every training engine; "strict": then all 10
# (RULE_MIN). A strict run keeps training past a robust test that one fresh fall fails, which
# selects the policy to keep by its walk in every engine, at the price of more steps (issue 28).
SUCCESS_RULES = ("eval", "robust", "strict")
ROBUST_EPISODES, ROBUST_MIN = 10, 0.9
RULE_MIN = {"robust": ROBUST_MIN, "strict": 1.0}  # the worst engine's share of the fresh episodes
STATES = ("created", "running", "interrupted", "failed", "finished")
KEEP_CHECKPOINTS = 2
# Packages whose versions a run records, and whose differences eval, report and check point out.
VERSIONED = ("biped-bench", "pybullet", "mujoco", "dartpy", "stable-baselines3", "torch", "gymnasium",
             "numpy", "jax", "jaxlib", "flax", "sbx-rl")



class RunError(ValueError):
    """A run folder that cannot be used as asked (not a run, finished, corrupt, locked)."""


class RunLockedError(RunError):
    """Another process is training this run."""


@dataclass
class TrainConfig:
    """Everything that defines a run. Saved, resolved, in ``config.json``."""

    # One engine, or several joined by "+" ("pybullet+mujoco"): each training episode then runs
    # in one of them, drawn from the run's seed (biped_bench.env.randomize.EpisodePlan).
    backend: str = "mujoco"
    algo: str = agents.DEFAULT_ALGO
    preset: str = agents.DEFAULT_PRESET
    seed: int = 0
    total_steps: int = 200_000  # environment steps (50 Hz control steps)
    overrides: dict[str, Any] = field(default_factory=dict)  # preset fields set on the command line
    eval_every_steps: int = 10_000  # a deterministic evaluation at the first episode end after this many steps
    eval_every_episodes: int = 100  # ... or after this many training episodes, as the paper's Fig. 4
    eval_episodes: int = 5
    checkpoint_every_steps: int = 20_000
    goal_distance_m: float = 10.0
    stop_on_success: bool = False  # end the run at the first evaluation with every episode a success
    torch_threads: int = 1  # small networks train fastest on one thread per run
    # Domain randomisation: "NAME=LO:HI" texts (biped_bench.env.randomize), drawn anew every episode.
    randomize: list[str] = field(default_factory=list)
    # When a run has walked: "eval" (an evaluation's episodes all walk), "robust" (at least
    # 9 of 10 fresh episodes walk, in every training engine) or "strict" (all 10 of them, in
    # every training engine); stop_on_success stops there.
    success_rule: str = "eval"
    # The robot (biped_bench.model.robots): "walker" (the paper's), "hopper", "walker2d", a
    # plugin's name, or a robot folder. Another robot brings its own task (Gymnasium's v5
    # locomotion task) in place of the walker's reward and goal.
    robot: str = "walker"

    @property
    def backends(self) -> list[str]:
        """The training engines (one for a plain run)."""
        from biped_bench.backends import engines_of

        return engines_of(self.backend)

    def randomize_ranges(self) -> list:
        """The randomised settings as :class:`biped_bench.env.randomize.Range` (checked)."""
        from biped_bench.env.randomize import parse_ranges

        return parse_ranges(self.randomize)

    def resolved(self, check: bool = False) -> dict[str, Any]:
        """The preset with the overrides applied; ``check``: every value type-checked against
        the algorithm's constructor (done when a run is made; it imports SB3 or SBX)."""
        return agents.resolve(self.algo, self.preset, self.overrides, check=check)

    def env_kwargs(self) -> dict[str, Any]:
        """The env's settings for this run. The walker's are its reward, goal and the preset's env
        (as every walker run has always had them); another robot's are its name and the preset's
        physics, since the walker's reward and goal do not apply to it."""
        preset = self.resolved()
        if self.robot == "walker":
            return {"reward": preset.get("reward", "original"), "goal_distance_m": self.goal_distance_m,
                    **preset.get("env", {})}
        env = preset.get("env", {})
        return {"robot": self.robot, **({"physics": env["physics"]} if "physics" in env else {})}

    @property
    def is_walker(self) -> bool:
        return self.robot == "walker"

    def robot_record(self) -> dict[str, Any] | None:
        """The robot's name, provider and file hashes (None for the walker, whose URDF hash
        ``walker_sha256`` records): what tells two runs' robots apart, wherever their files lie."""
        if self.is_walker:
            return None
        from biped_bench.model.robots import load_robot

        return load_robot(self.robot).record()

    def task_env(self) -> dict[str, Any]:
        """:meth:`env_kwargs` with another robot named by its name rather than where its files
        lie (a folder robot's run loads the copy in its own folder): equal for runs of one task."""
        env = self.env_kwargs()
        record = self.robot_record()
        return env if record is None else {**env, "robot": record["name"]}

    @property
    def impl(self) -> str:
        """``sb3`` or ``sbx``."""
        return self.resolved().get("impl", "sb3")

    @property
    def policy(self) -> str:
        """The preset's policy: ``mlp`` or ``paper`` (the batch-normalised actor)."""
        return self.resolved().get("policy", "mlp")

    def run_name(self, when: float) -> str:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(when))
        return f"{self.backend}-{self.algo}-{self.preset}-s{self.seed}-{stamp}"

    def validate(self, full: bool = True) -> "TrainConfig":
        """Check every field before anything is written: the engine, the algorithm and preset,
        each override's type (``full``; a run read back was checked when made), the env's
        physics, the counts. Raises ValueError naming the field."""
        from biped_bench.backends import parse_engine_set

        self.backend = parse_engine_set(self.backend)
        self.algo = agents.check_algo(self.algo)
        from biped_bench.model.robots import load_robot

        if not isinstance(self.robot, str):
            raise ValueError(f"robot must be a robot's name or folder, got {self.robot!r}")
        load_robot(self.robot)  # RobotError (a ValueError) naming the robot or its file
        if not isinstance(self.randomize, list) or not all(isinstance(t, str) for t in self.randomize):
            raise ValueError(f"randomize must be a list of NAME=LO:HI texts, got {self.randomize!r}")
        ranges = self.randomize_ranges()
        from biped_bench.env.randomize import lacking, solver_of

        problem = lacking(self.backends, ranges, solver_of(self.env_kwargs()))  # it would randomise nothing
        if problem:
            raise ValueError(problem)
        self.randomize = [r.as_text() for r in ranges]
        if self.success_rule not in SUCCESS_RULES:
            raise ValueError(f"unknown success rule {self.success_rule!r}: valid are {', '.join(SUCCESS_RULES)}")
        self.resolved(check=full)
        for name in ("seed", "total_steps", "eval_every_steps", "eval_every_episodes", "eval_episodes",
                     "checkpoint_every_steps", "torch_threads"):
            value = getattr(self, name)
            low = 0 if name == "seed" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < low or value >= 2 ** 31:
                raise ValueError(f"{name} must be a whole number from {low} to {2 ** 31 - 1}, got {value!r}")
        g = self.goal_distance_m
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not (math.isfinite(g) and 0 < g <= 1000):
            raise ValueError(f"goal_distance_m must be a distance in metres in (0, 1000], got {g!r}")
        check_env_kwargs(self.env_kwargs())
        return self


def check_env_kwargs(env_kwargs: dict[str, Any]) -> None:
    """Refuse env settings the env would refuse (physics out of range, unknown keys), without
    starting an engine. Raises ValueError naming the setting."""
    from biped_bench.backends.base import PhysicsConfig

    from biped_bench.env.perturb import Perturbations

    for key, check in (("physics", PhysicsConfig.from_dict), ("perturb", Perturbations.from_dict)):
        values = env_kwargs.get(key) or {}
        if not isinstance(values, dict):
            raise ValueError(f"env {key} must be a mapping of settings, got {values!r}")
        check(values)


# -- versions ------------------------------------------------------------------------------

def versions() -> dict[str, str]:
    """Versions of Python, the engines and the learning stack, and the machine."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for dist in VERSIONED:
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    # The walker itself: a URDF edited since (e.g. the hip and knee spheres of issue 14) is a
    # different task, which a replay should say.
    from biped_bench.model.versions import current_sha16

    out[WALKER_KEY] = current_sha16()
    # Drake and plugin engines, where installed: the packages that provide them.
    from biped_bench.backends import BACKEND_NAMES, engine_version, registry

    for name, entry in registry().items():
        if name not in BACKEND_NAMES:
            version = engine_version(name)
            if version is not None:
                out[entry.engine_distribution or entry.provider] = version
    out["machine"] = f"{platform.machine()} {platform.system()} {platform.release()}, {os.cpu_count()} CPUs"
    out[CPU_KEY] = cpu_description()
    return out


CPU_KEY = "cpu"
VECTOR_ISAS = ("avx512f", "avx2", "avx", "sse4_2")  # widest first


def cpu_description(cpuinfo: str | None = None) -> str:
    """The CPU's model and its widest vector instructions, ``"AMD EPYC, avx512f"``. XLA compiles
    for the CPU it runs on, so a JAX (SBX) run repeats bit for bit on the same kind of CPU only:
    the first evaluation of a committed ``ddpg/paper-jax`` run returned -103.7640354 where it
    was made and -103.7640378 on another machine, with the same code and versions."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    model, flags = "", set()
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and not model:
            model = value.strip()
        elif key.strip() in ("flags", "Features") and not flags:
            flags = set(value.split())
    isa = next((i for i in VECTOR_ISAS if i in flags), "")
    model = model or platform.processor() or platform.machine()
    return f"{model}, {isa}" if isa else model


def version_drift(recorded: dict[str, Any], keys: Sequence[str] | None = None) -> list[str]:
    """``"mujoco 4.0.1 (now 4.1.0)"`` for each package whose running version differs from the
    recorded one, and the CPU if it is another kind (see :func:`cpu_description`). What the
    record does not name is skipped (older runs name fewer)."""
    now = versions()
    keys = keys or ("python", *VERSIONED, WALKER_KEY, CPU_KEY)
    return [f"{k} {recorded[k]} (now {now[k]})" for k in keys
            if k in recorded and k in now and str(recorded[k]) != str(now[k]) and k != "biped-bench"]


def locked_versions() -> dict[str, str]:
    """The versions pinned in this checkout's ``requirements.lock`` (empty when biped-bench is
    installed without one, e.g. from a wheel)."""
    lock = Path(__file__).resolve().parents[1] / "requirements.lock"
    out: dict[str, str] = {}
    try:
        lines = lock.read_text().splitlines()
    except OSError:
        return out
    for line in lines:
        name, sep, version = line.split("#", 1)[0].strip().partition("==")
        if sep:
            out[name.strip().lower().replace("_", "-")] = version.strip()
    return out


def drift_warning(runs_versions: Sequence[dict[str, Any]]) -> str | None:
    """One line saying which versions differ from those the runs were made with (None: none)."""
    drift = sorted({d for v in runs_versions for d in version_drift(v)})
    if not drift:
        return None
    return ("this machine runs other versions than the run(s) were made with: " + ", ".join(drift)
            + "; numbers may differ from the recorded ones (make install installs the locked versions)")


# -- finding and reading runs --------------------------------------------------------------

def is_run(path: Path) -> bool:
    """Whether ``path`` is a run folder (config.json and status.json as regular files)."""
    path = Path(path)
    return all((path / name).is_file() and not (path / name).is_symlink() for name in (CONFIG, STATUS))


def find_runs(paths: Sequence[Path]) -> list[Path]:
    """Run folders among ``paths``: each a run folder or a folder searched recursively (not
    following symbolic links; a run's own sub-folders are not runs). Each run once.

    Raises ValueError when none is found (or a path does not exist).
    """
    found: dict[Path, Path] = {}
    for p in map(Path, paths):
        if not p.exists():
            raise ValueError(f"{p}: no such file or folder")
        if is_run(p):
            found.setdefault(p.resolve(), p)
            continue
        if not p.is_dir():
            raise ValueError(f"{p}: not a run folder (it needs {CONFIG} and {STATUS})")
        for root, dirs, _files in os.walk(p, followlinks=False):
            here = Path(root)
            if is_run(here):
                found.setdefault(here.resolve(), here)
                dirs.clear()  # checkpoints/ and eval/ of a run are not runs
            else:
                dirs.sort()
    if not found:
        raise ValueError(f"no run folders in {', '.join(str(p) for p in paths) or '(no paths given)'} "
                         f"(a run folder holds {CONFIG} and {STATUS}, as 'biped-bench train' writes)")
    return sorted(found.values(), key=lambda r: str(r))


# More than any JSON file of a run holds (config.json is a few kB): a bigger one is not one.
MAX_JSON_BYTES = 16 << 20


def _read_json(path: Path, what: str) -> dict[str, Any]:
    """A run's JSON file as an object: RunError naming it for a link (a shared folder's link
    could point anywhere on this machine), an unreadable file, NaN or over-deep JSON."""
    try:  # opened once, not following a link: no check-then-open window
        blob = read_regular_file(path, limit=MAX_JSON_BYTES)
    except LinkedFileError as exc:
        raise RunError(f"{path}: {what} is a symbolic link or not a regular file; "
                       "a run's files are read only as regular files") from exc
    except (OSError, ValueError) as exc:
        raise RunError(f"{path}: {what} is unreadable ({exc})") from exc
    try:
        data = parse_json(blob, f"{path}")
    except ValueError as exc:
        raise RunError(f"{what} is unreadable: {exc}") from exc
    if not isinstance(data, dict):
        raise RunError(f"{path}: {what} is not a JSON object")
    return data


def read_config_json(run: Path) -> dict[str, Any]:
    """The whole config.json of a run (train, preset, env, versions, command, created_utc)."""
    run = Path(run)
    if not run.is_dir():
        raise RunError(f"{run}: no such run folder")
    if not is_run(run):
        raise RunError(f"{run}: not a run folder (it needs {CONFIG} and {STATUS}, as 'biped-bench train' writes)")
    return _read_json(run / CONFIG, CONFIG)


def read_config(run: Path) -> TrainConfig:
    """A run's :class:`TrainConfig`, checked: RunError for a config.json that is not one, or
    that names an engine, algorithm or preset this installation does not have."""
    run = Path(run)
    data = read_config_json(run)
    try:
        config = TrainConfig(**data["train"])
        config.robot = run_robot(run, config.robot)
        config.validate(full=False)
    except (KeyError, TypeError) as exc:
        raise RunError(f"{run / CONFIG}: not a biped-bench run configuration ({type(exc).__name__}: {exc})") from exc
    except ValueError as exc:
        raise RunError(f"{run / CONFIG}: {exc}") from exc
    return config


def run_robot(run: Path, robot: Any) -> Any:
    """The robot a run trains and replays on: the copy in its ``robot/`` folder where it has one
    (a folder robot's run), else the robot as recorded (a registered name). RunError for a
    name that is neither, or a copy that is a link or lies outside the run."""
    from biped_bench.model.robots import registry

    copy = Path(run) / ROBOT_DIR
    if copy.is_symlink() or (copy / "robot.toml").is_symlink():
        raise RunError(f"{copy}: a run's robot folder is its own files, not a link")
    if (copy / "robot.toml").is_file():
        if Path(run).resolve() not in copy.resolve().parents:
            raise RunError(f"{copy}: outside the run folder")
        return str(copy)
    if not isinstance(robot, str) or robot in registry():
        return robot  # a registered name; TrainConfig.validate names a bad value
    raise RunError(f"{Path(run) / CONFIG}: robot {robot!r} is not a robot installed here ({', '.join(registry())}) "
                   f"and the run holds no copy of it in {copy}: a run of a robot folder carries the folder's "
                   "robot.toml and URDF there (runs made before biped-bench copied them do not: copy the folder "
                   "there), a plugin's robot needs its package installed")


def robots_of(configs: Iterable[TrainConfig]) -> dict[str, str]:
    """The distinct robots of ``configs``: what loads each (a registered name, or a run's copy of
    a folder robot) -> its name. Runs whose copies hold the same files share one robot."""
    seen: dict[str, tuple[str, str]] = {}
    for c in configs:
        record = c.robot_record()
        key = "walker" if record is None else json.dumps(record, sort_keys=True)
        seen.setdefault(key, (c.robot, "walker" if record is None else record["name"]))
    return dict(seen.values())


def copy_robot(config: TrainConfig, run: Path) -> str:
    """Copy a folder robot's robot.toml and URDF into ``run``/robot (byte for byte: the same
    hashes) and return what config.json records as ``train.robot``: the robot's name for a
    folder robot, the name as given for a registered one (the walker, Hopper, a plugin's)."""
    from biped_bench.model.robots import load_robot

    robot = load_robot(config.robot)
    if robot.provider != "folder" or robot.toml_path is None:
        return config.robot
    folder = robot.toml_path.parent
    copy = Path(run) / ROBOT_DIR
    for src, rel in ((robot.toml_path, Path("robot.toml")), (robot.urdf_path, robot.urdf_path.relative_to(folder))):
        target = copy / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(read_regular_file(src))
    return robot.name


def read_versions(run: Path) -> dict[str, Any]:
    """The versions a run was made with (from config.json)."""
    return dict(read_config_json(run).get("versions") or {})


def read_status(run: Path) -> dict[str, Any]:
    """status.json as written (see :func:`run_state` for whether a ``running`` run is alive)."""
    status = _read_json(Path(run) / STATUS, STATUS)
    if status.get("state") not in STATES:
        raise RunError(f"{Path(run) / STATUS}: unknown state {status.get('state')!r} (one of {', '.join(STATES)})")
    return status


def run_state(run: Path) -> str:
    """``created``, ``running`` (a process holds the run now), ``dead`` (status says running,
    but the process that wrote it is gone: killed, or its machine lost), ``interrupted``,
    ``failed`` or ``finished``."""
    state = read_status(run)["state"]
    if state == "running" and lock_holder(run) is None:
        return "dead"
    return state


def is_finished(run: Path) -> bool:
    return read_status(run)["state"] == "finished"


def read_progress(run: Path, until_steps: int | None = None) -> list[dict[str, Any]]:
    """progress.csv as typed rows (ints for steps and episodes, floats for the rest, ``None``
    for a train row's ``eval_episodes``); ValueError naming the file and line for a row that is
    not one (a non-finite number, an unknown kind): :class:`RunError`. ``until_steps``: rows up
    to that step only."""
    path = Path(run) / PROGRESS
    if not path.exists():
        return []
    rows = read_csv(path, REQUIRED_PROGRESS_COLUMNS)
    own = None
    out = []
    for line, r in enumerate(rows, start=2):
        def num(col: str) -> float:
            try:
                v = float(r[col])
            except ValueError:
                raise RunError(f"{path}, line {line}: {col} is not a number ({r[col]!r})") from None
            if not math.isfinite(v):
                raise RunError(f"{path}, line {line}: {col} is {r[col]}, not a finite number")
            return v

        if r["kind"] not in ("train", "eval", "robust"):
            raise RunError(f"{path}, line {line}: kind must be train, eval or robust, got {r['kind']!r}")
        row: dict[str, Any] = {"kind": r["kind"]}
        for col in _INT_COLUMNS:
            row[col] = int(num(col))
        for col in _FLOAT_COLUMNS:
            row[col] = num(col)
        row["eval_episodes"] = int(num("eval_episodes")) if r["kind"] != "train" else None
        if not r.get("backend"):
            own = own or read_config(run).backend
        row["backend"] = r.get("backend") or own
        if until_steps is None or row["timesteps"] <= until_steps:
            out.append(row)
    return out


def write_progress(run: Path, rows: Sequence[dict[str, Any]]) -> None:
    write_csv(Path(run) / PROGRESS, [{**r, "eval_episodes": "" if r.get("eval_episodes") is None
                                      else r["eval_episodes"]} for r in rows], PROGRESS_COLUMNS)


def first_walk(rows: Sequence[dict[str, Any]], rule: str = "eval") -> dict[str, Any] | None:
    """The row where a run first walked (None: never). ``rule="eval"``: the first evaluation in
    which every episode succeeded; ``"robust"``: the first robust test (``kind`` robust, made
    after such an evaluation on :data:`ROBUST_EPISODES` fresh episodes per training engine)
    whose worst engine walked at least :data:`ROBUST_MIN` of them; ``"strict"``: the first
    robust test whose worst engine walked all of them."""
    if rule in RULE_MIN:
        return next((r for r in rows if r["kind"] == "robust" and float(r["success_rate"]) >= RULE_MIN[rule] - 1e-9), None)
    return next((r for r in rows if r["kind"] == "eval" and float(r["success_rate"]) == 1.0), None)


def has_policy(run: Path) -> bool:
    return (Path(run) / POLICY_JSON).is_file() and (Path(run) / POLICY_NPZ).is_file()


# -- writing -------------------------------------------------------------------------------

def _utc(when: float | None = None) -> str:
    return utc_timestamp(when)


def set_status(run: Path, state: str, **extra: Any) -> None:
    """Write status.json (atomically): the state, when, and ``extra``."""
    assert state in STATES, state
    write_json(Path(run) / STATUS, {"state": state, "updated_utc": _utc(), **extra})


def create_run(config: TrainConfig, out: Path, name: str | None = None, command: str = "") -> Path:
    """Make a new run folder under ``out``, after checking the whole configuration; never
    reuse an existing folder. Raises ValueError (nothing written) for a bad configuration."""
    from biped_bench.store.paths import check_out_dir

    config.validate()
    check_out_dir(out)
    resolved = config.resolved(check=True)
    if name is not None and (not name or "/" in name or name in (".", "..") or name.startswith(".")):
        raise RunError(f"--name {name!r}: a run name is one folder name, not starting with a dot")
    now = time.time()
    base = Path(out) / (name or config.run_name(now))
    run, k = base, 1
    while True:
        try:
            run.mkdir(parents=True, exist_ok=False)
            break
        except FileExistsError:
            if name:
                raise RunError(f"{run} already exists: biped-bench never overwrites a run; "
                               "pick another --name, or resume it with --resume") from None
            k += 1
            run = base.with_name(f"{base.name}-{k}")
    from biped_bench.model.versions import current_record

    # "walker": the walker trained on (URDF hash, version number), what replays compare with theirs.
    extra: dict[str, Any] = {}
    train = asdict(config)
    if not config.is_walker:  # another robot: its name, provider and file hashes
        extra["robot"] = config.robot_record()
        train["robot"] = copy_robot(config, run)
    write_json(run / CONFIG, {"train": train, "preset": resolved, "env": config.task_env(),
                              "versions": versions(), "walker": current_record(), **extra, "command": command,
                              "created_utc": _utc(now)})
    set_status(run, "created", timesteps=0)
    return run


# -- one writer: the run's lock ------------------------------------------------------------

def lock_holder(run: Path, name: str = LOCK) -> dict[str, Any] | None:
    """Who trains ``run`` now (pid, host, since, command), or None if nobody does."""
    path = Path(run) / name
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except FileNotFoundError:
        return None
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # a link is no lock: locked() refuses it, so nobody holds it
            return None
        raise
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            try:
                holder = parse_json(os.pread(fd, 4096, 0) or b"{}", str(path))
            except ValueError:  # torn, or not ours: someone holds it all the same
                return {"pid": "?"}
            return holder if isinstance(holder, dict) and holder else {"pid": "?"}
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)


def _holder_text(holder: dict[str, Any]) -> str:
    return (f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, since {holder.get('since_utc', '?')}"
            + (f": {holder['command']}" if holder.get("command") else ""))


@contextmanager
def locked(run: Path, command: str = "", name: str = LOCK, doing: str = "trained") -> Iterator[None]:
    """Hold ``run``'s lock for the block: the one process that may write it. Raises
    :class:`RunLockedError` naming the holder if another process has it. The lock is the
    kernel's (flock), so a killed holder lets go at once; the lock file is removed when the
    block ends, so a finished folder keeps nothing of it. (``name``, ``doing``: the same for
    another folder, e.g. a sweep's.)

    A lock file that is a symbolic link is refused (:class:`RunError`): it would truncate and
    rewrite whatever it points to."""
    path = Path(run) / name
    tries = 0
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise RunError(f"{path}: the lock file is a symbolic link; biped-bench writes no file "
                               "through a link (it could point anywhere on this machine): remove it") from None
            raise
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or device named .lock
            os.close(fd)
            raise RunError(f"{path}: the lock file is not a regular file: remove it")
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            tries += 1
            if tries < 20:  # lock_holder() looks for a moment (a shared lock): not a holder
                time.sleep(0.05)
                continue
            holder = lock_holder(run, name) or {}
            raise RunLockedError(f"{run} is being {doing} by another process ({_holder_text(holder)}); "
                                 "wait for it to end, or stop it (a run then resumes from its last checkpoint)") from None
        try:
            same = os.fstat(fd).st_ino == os.lstat(path).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed it as we opened it: take the new one
    try:
        info = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since_utc": _utc(),
                           "command": command}).encode()
        os.ftruncate(fd, 0)
        os.pwrite(fd, info, 0)
        yield
    finally:
        path.unlink(missing_ok=True)  # before letting go: a waiting opener sees it gone and retries
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def clean_leftovers(run: Path) -> list[Path]:
    """Remove what an interrupted write left (``checkpoints/.tmp-*``, ``.NAME.*.tmp`` files);
    call it holding the lock. Returns what was removed. A symbolic link among them is removed
    itself, never what it points to; a ``checkpoints/`` that is a link is refused (RunError)."""
    run = Path(run)
    checkpoints_dir(run)
    removed = []
    for p in [*run.glob(".*.tmp"), *run.glob(".*.tmp.zip"), *(run / CHECKPOINTS).glob(".tmp-*"),
              *(run / CHECKPOINTS).glob(".*.tmp")]:
        _remove(p)
        removed.append(p)
    return removed


# -- checkpoints ---------------------------------------------------------------------------

CHECKPOINT_FILES = (MODEL, "replay_buffer.pkl", "state.json")


def checkpoints_dir(run: Path) -> Path:
    """``run/checkpoints`` (it may not exist yet); RunError if it is a symbolic link: the
    checkpoints would be written into, and pruned from, whatever folder it points to."""
    root = Path(run) / CHECKPOINTS
    if root.is_symlink():
        raise RunError(f"{root}: is a symbolic link; biped-bench writes and deletes checkpoints only in "
                       "a real folder of the run (a link could point anywhere on this machine): remove it")
    return root


def latest_checkpoint(run: Path) -> Path | None:
    """The folder of the run's latest complete checkpoint (None if it has none); RunError for
    a corrupt pointer, an incomplete checkpoint, or a link among them."""
    root = checkpoints_dir(run)
    pointer = root / "latest.json"
    if not (pointer.exists() or pointer.is_symlink()):
        return None
    try:
        name = _read_json(pointer, "checkpoint pointer")["checkpoint"]
    except KeyError as exc:
        raise RunError(f"{pointer}: corrupt checkpoint pointer (no {exc})") from exc
    if not isinstance(name, str) or "/" in name or not name.startswith("step"):
        raise RunError(f"{pointer}: corrupt checkpoint pointer (names {name!r})")
    path = root / name
    for p in (path, *(path / f for f in CHECKPOINT_FILES)):
        if p.is_symlink():
            raise RunError(f"{p}: a checkpoint's folder and files are never links (it could point anywhere "
                           "on this machine): remove it")
    if not (path / MODEL).is_file() or not (path / "state.json").is_file():
        raise RunError(f"{path}: checkpoint is incomplete (needs {MODEL} and state.json)")
    return path


def resume_point(run: Path) -> int:
    """The step a ``train --resume`` of ``run`` starts from: its latest checkpoint's (0: none)."""
    ckpt = latest_checkpoint(run)
    return 0 if ckpt is None else int(read_checkpoint_state(ckpt)["timesteps"])


def _remove(path: Path) -> None:
    """Remove ``path``: a link itself (never what it points to), a folder with what it holds."""
    if path.is_symlink() or not path.is_dir():
        path.unlink(missing_ok=True)
    else:
        shutil.rmtree(path, ignore_errors=True)


def read_checkpoint_state(ckpt: Path) -> dict[str, Any]:
    return _read_json(Path(ckpt) / "state.json", "checkpoint state.json")


def save_checkpoint(run: Path, model, state: dict[str, Any], midway: Callable[[], None] | None = None) -> Path:
    """Save model, replay buffer and counters as ``checkpoints/stepNNNNNNNNN`` (written under a
    temporary name, then renamed), point ``latest.json`` at it, keep the last two. Only inside
    the run's own ``checkpoints/`` folder (RunError if it is a link); links there are removed
    themselves, never followed. ``midway``: called between the model and the replay buffer
    (a test's failpoint: a signal inside the write)."""
    from biped_bench.store import trust

    root = checkpoints_dir(run)
    root.mkdir(exist_ok=True)
    name = f"step{state['timesteps']:09d}"
    tmp = root / f".tmp-{name}"
    _remove(tmp)
    tmp.mkdir()
    model.save(tmp / MODEL)
    if midway is not None:
        midway()
    model.save_replay_buffer(tmp / "replay_buffer.pkl")
    for pickled in (tmp / MODEL, tmp / "replay_buffer.pkl"):
        trust.record_written(pickled)  # this machine wrote them: it may open them again
    write_json(tmp / "state.json", state)
    final = root / name
    _remove(final)
    os.replace(tmp, final)
    write_json(root / "latest.json", {"checkpoint": name, "timesteps": state["timesteps"]})
    for old in sorted(p for p in root.iterdir() if p.name.startswith("step"))[:-KEEP_CHECKPOINTS]:
        _remove(old)
    return final


def save_final(run: Path, model, config: TrainConfig) -> dict[str, Any]:
    """The finished run's policy: ``model.zip`` (a pickle, to go on training it) and the
    exported ``policy.json`` + ``policy.npz`` (data, to replay it). Returns the policy's record
    for status.json (its files and sha256)."""
    from biped_bench.store import trust

    run = Path(run)
    tmp = run / f".{MODEL}.{os.getpid()}.tmp.zip"  # SB3 appends .zip to a name without it
    model.save(tmp)
    trust.record_written(tmp)
    os.replace(tmp, run / MODEL)
    return _export(model, config, run)


def _export(model, config: TrainConfig, run: Path) -> dict[str, Any]:
    """Write the run's policy.json + policy.npz; their record for status.json."""
    from biped_bench.agents.policy import export_policy, sha256_file

    export_policy(model, config.algo, config.impl, run)
    return {"files": [POLICY_JSON, POLICY_NPZ], "sha256": sha256_file(run / POLICY_NPZ)}


def export_run_policy(run: Path, trust: bool = False) -> dict[str, Any]:
    """Export a finished run's policy from its ``model.zip`` (for runs made before runs
    exported it): writes policy.json + policy.npz and records them in status.json; nothing
    else in the run changes. The model.zip must be one this machine wrote, or ``trust``.
    Returns the policy's record (its files and sha256)."""
    from biped_bench.store import trust as trust_mod

    run = Path(run)
    config = read_config(run)
    status = read_status(run)
    if status["state"] != "finished":
        raise RunError(f"{run}: not finished ({run_state(run)}): no final policy to export")
    if not (run / MODEL).is_file():
        raise RunError(f"{run}: has no {MODEL} to export the policy from")
    # The very bytes that were checked are loaded: a file swapped in meanwhile is never opened.
    blob = trust_mod.read_trusted(run / MODEL, trust)
    model = agents.load_model(config.algo, config.impl, blob, config.policy)
    policy = _export(model, config, run)
    write_json(run / STATUS, {**status, "policy": policy})
    return policy
