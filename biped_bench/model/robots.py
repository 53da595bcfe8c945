"""Robots as data: a URDF plus a ``robot.toml``, found by name or by folder.

A robot is its URDF (bodies, joints, limits, damping, collision shapes) and a ``robot.toml``
beside it for what URDF cannot say: which joints are the planar root, which are actuated, which
links report contacts, rotor inertias, per-link friction, self-collision, default physics, and
the task and its keyword defaults. Reading one runs no code: TOML and XML only.

Where robots come from, in this order:

- biped-bench's own: ``walker`` (the paper's, the default), ``hopper`` and ``walker2d``
  (Gymnasium's Hopper-v5 and Walker2d-v5, :mod:`biped_bench.model.gymnasium_urdf`);
- the ``biped_bench.robots`` entry points of installed packages, the way engines register::

      [project.entry-points."biped_bench.robots"]
      myrobot = "my_package.robots:MYROBOT_FOLDER"   # a folder path, or a function returning one

- a folder (or its ``robot.toml``) given as a path: ``--robot ./myrobot``.
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

from biped_bench.model.spec import DEFAULT_URDF, RobotSpec, SpecError, load_robot_spec, load_spec

ENTRY_POINT_GROUP = "biped_bench.robots"
DEFAULT_ROBOT = "walker"
HERE = Path(__file__).parent
_BUILTIN_FOLDERS = {"hopper": HERE / "hopper", "walker2d": HERE / "walker2d"}
TASKS = ("walker", "locomotion")
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")
# robot.toml's keys: required, then optional with their defaults.
_REQUIRED = ("name", "urdf", "task", "root_link", "dof_joints", "actuated_joints", "contact_links", "init_q")
_OPTIONAL: dict[str, Any] = {"description": "", "reference_env": None, "self_collision": False,
                             "max_episode_steps": 1000, "armature": {}, "link_friction": None, "physics": {},
                             "solver": {}, "mujoco": {}, "task_kwargs": {}}


class RobotError(ValueError):
    """A robot name nobody registers, or a robot folder whose files are missing or wrong (the
    message names the file and the field)."""


@dataclass(frozen=True, eq=False)
class Robot:
    """One robot: where its files are, the task it does, and its defaults."""

    name: str
    description: str
    urdf_path: Path
    task: str  # "walker" (the paper's task) or "locomotion" (Gymnasium's v5 Hopper/Walker2d task)
    provider: str  # "biped-bench", an installed package's name, or "folder"
    toml_path: Path | None = None
    root_link: str = "waist"
    dof_joints: tuple[str, ...] = ()
    actuated_joints: tuple[str, ...] = ()
    contact_links: tuple[str, ...] = ()
    init_q: tuple[float, ...] = ()
    reference_env: str | None = None  # the gymnasium env id this robot copies, if any
    self_collision: bool = False
    max_episode_steps: int = 1000
    armature: dict[str, float] = field(default_factory=dict)
    link_friction: dict[str, float] | None = None
    physics: dict[str, Any] = field(default_factory=dict)  # PhysicsConfig defaults for this robot
    solver: dict[str, str] = field(default_factory=dict)  # engine -> its solver option by default
    mujoco: dict[str, Any] = field(default_factory=dict)
    task_kwargs: dict[str, Any] = field(default_factory=dict)  # the task's keyword defaults

    @property
    def is_walker(self) -> bool:
        return self.task == "walker"

    @property
    def spec(self) -> RobotSpec:
        """The robot read from its URDF (read once)."""
        cached = self.__dict__.get("_spec")
        if cached is None:
            cached = _spec_of(self)
            object.__setattr__(self, "_spec", cached)
        return cached

    def physics_for(self, engine: str, physics: dict[str, Any] | None = None) -> dict[str, Any]:
        """The physics settings for ``engine``: this robot's defaults, then ``physics`` over
        them; the robot's solver for that engine where ``physics`` names none."""
        values = {**self.physics, **(physics or {})}
        if values.get("solver") is None and engine in self.solver:
            values["solver"] = self.solver[engine]
        return values

    def record(self) -> dict[str, Any]:
        """What a run records of its robot (config.json): the name, where it came from, and the
        hashes of its files, so that a replay can tell it is on the same robot."""
        out: dict[str, Any] = {"name": self.name, "provider": self.provider,
                               "urdf_sha256_16": _sha16(self.urdf_path)}
        if self.toml_path is not None:
            out["toml_sha256_16"] = _sha16(self.toml_path)
        return out


def _sha16(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def _spec_of(robot: Robot) -> RobotSpec:
    if robot.is_walker:
        return load_spec(robot.urdf_path)
    return load_robot_spec(robot.urdf_path, dof_joints=robot.dof_joints, actuated_joints=robot.actuated_joints,
                           contact_links=robot.contact_links, root_link=robot.root_link, name=robot.name,
                           armature=robot.armature, link_friction=robot.link_friction,
                           self_collision=robot.self_collision, mujoco=robot.mujoco,
                           where=str(robot.toml_path or robot.name))


WALKER = Robot("walker", "the paper's planar 5-link boom biped (Kumar, Paul and Omkar), 4 leg torques",
               DEFAULT_URDF, "walker", "biped-bench")


def _entry_points() -> list[metadata.EntryPoint]:
    return [ep for dist in metadata.distributions() for ep in dist.entry_points if ep.group == ENTRY_POINT_GROUP]


@lru_cache(maxsize=1)
def registry() -> dict[str, tuple[str, str]]:
    """Every robot by name: ``name -> (where, provider)``, biped-bench's own first, then the
    entry points' in name order (one that takes a taken name is left out, with a warning)."""
    found: dict[str, tuple[str, str]] = {"walker": ("builtin", "biped-bench")}
    found.update({name: (str(folder), "biped-bench") for name, folder in _BUILTIN_FOLDERS.items()})
    plugins: dict[str, tuple[str, str]] = {}
    for ep in _entry_points():
        provider = ep.dist.name if ep.dist is not None else "?"
        if not _NAME.match(ep.name):
            warnings.warn(f"robot plugin {ep.name!r} from package {provider!r} left out: a robot name is a "
                          "lower-case word of letters, digits, '-' and '_'", RuntimeWarning)
        elif ep.name in found or (ep.name in plugins and plugins[ep.name] != (ep.value, provider)):
            holder = found.get(ep.name, plugins.get(ep.name, ("", "?")))[1]
            warnings.warn(f"robot plugin {ep.name!r} from package {provider!r} left out: {holder} already "
                          "registers a robot of that name", RuntimeWarning)
        else:
            plugins[ep.name] = (ep.value, provider)
    return {**found, **dict(sorted(plugins.items()))}


def robot_names() -> tuple[str, ...]:
    return tuple(registry())


def load_robot(name_or_path: str | Path | None = None) -> Robot:
    """The robot called ``name_or_path`` (None: the walker), or the one in that folder (or
    ``robot.toml``). RobotError listing the known names for an unknown one, or naming the file
    and the field that is wrong."""
    if isinstance(name_or_path, Robot):
        return name_or_path
    key = DEFAULT_ROBOT if name_or_path is None else str(name_or_path).strip()
    if key in registry():
        where, provider = registry()[key]
        if where == "builtin":
            return WALKER
        if provider == "biped-bench":
            return load_robot_folder(Path(where), provider)
        return load_robot_folder(_plugin_folder(key, where, provider), provider)
    path = Path(key).expanduser()
    if "/" in key or path.suffix == ".toml" or path.exists():
        return load_robot_folder(path, "folder")
    raise RobotError(f"unknown robot {key!r}: valid robots are {', '.join(robot_names())}, or a folder with a "
                     "robot.toml and its URDF (plugins register more through the 'biped_bench.robots' entry points)")


def _plugin_folder(name: str, target: str, provider: str) -> Path:
    """The folder an entry point names: a path, or a function returning one."""
    module_name, _, attr = target.partition(":")
    try:
        import importlib

        obj: Any = importlib.import_module(module_name)
        for part in attr.split(".") if attr else ():
            obj = getattr(obj, part)
        folder = obj() if callable(obj) else obj
        return Path(folder)
    except Exception as exc:  # a broken plugin must name itself
        raise RobotError(f"robot {name!r} (entry point {target!r}, package {provider}) failed to load: {exc}") from exc


def load_robot_folder(path: str | Path, provider: str = "folder") -> Robot:
    """A robot from ``path``: a folder holding ``robot.toml`` or the file itself."""
    path = Path(path)
    toml_path = path / "robot.toml" if path.is_dir() else path
    if not toml_path.is_file():
        raise RobotError(f"{toml_path}: robot file not found (a robot folder holds robot.toml and its URDF)")
    try:
        data = tomllib.loads(toml_path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RobotError(f"{toml_path}: not valid TOML ({exc})") from exc
    values = _check_toml(data, toml_path)
    urdf = (toml_path.parent / values.pop("urdf")).resolve()
    folder = toml_path.parent.resolve()
    if folder not in urdf.parents:
        raise RobotError(f"{toml_path}: urdf: {urdf.name!r} must be a file inside the robot's folder")
    if not urdf.is_file():
        raise RobotError(f"{toml_path}: urdf: {urdf} not found")
    robot = Robot(urdf_path=urdf, provider=provider, toml_path=toml_path.resolve(), **values)
    try:
        robot.spec  # read the URDF now: a bad one is named before anything runs
    except SpecError as exc:
        raise RobotError(str(exc)) from None
    return robot


def _check_toml(data: dict[str, Any], where: Path) -> dict[str, Any]:
    """robot.toml's values, checked: every required key, no unknown one, the right types."""
    data = dict(data)
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise RobotError(f"{where}: missing {', '.join(missing)} (required: {', '.join(_REQUIRED)})")
    unknown = [k for k in data if k not in _REQUIRED and k not in _OPTIONAL]
    if unknown:
        raise RobotError(f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}: valid keys "
                         f"are {', '.join((*_REQUIRED, *_OPTIONAL))}")
    values = {**_OPTIONAL, **data}
    if not (isinstance(values["name"], str) and _NAME.match(values["name"])):
        raise RobotError(f"{where}: name = {values['name']!r}: a lower-case word of letters, digits, '-' and '_'")
    if values["task"] != "locomotion":
        raise RobotError(f"{where}: task = {values['task']!r}: a robot file's task is 'locomotion' (Gymnasium's "
                         "v5 Hopper/Walker2d task; the walker's own task is built in)")
    for key in ("dof_joints", "actuated_joints", "contact_links"):
        if not (isinstance(values[key], list) and values[key] and all(isinstance(v, str) for v in values[key])):
            raise RobotError(f"{where}: {key} must be a non-empty list of names, got {values[key]!r}")
        values[key] = tuple(values[key])
    init_q = values["init_q"]
    if not (isinstance(init_q, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                             and math.isfinite(v) for v in init_q)):
        raise RobotError(f"{where}: init_q must be a list of finite numbers, got {init_q!r}")
    if len(init_q) != len(values["dof_joints"]):
        raise RobotError(f"{where}: init_q has {len(init_q)} values; dof_joints has {len(values['dof_joints'])}")
    values["init_q"] = tuple(float(v) for v in init_q)
    for key in ("armature", "physics", "solver", "mujoco", "task_kwargs"):
        if not isinstance(values[key], dict):
            raise RobotError(f"{where}: [{key}] must be a table of KEY = VALUE")
    if values["link_friction"] is not None and not isinstance(values["link_friction"], dict):
        raise RobotError(f"{where}: [link_friction] must be a table of LINK = COEFFICIENT")
    steps = values["max_episode_steps"]
    if not (isinstance(steps, int) and not isinstance(steps, bool) and 1 <= steps <= 1_000_000):
        raise RobotError(f"{where}: max_episode_steps = {steps!r}: a whole number in [1, 1000000]")
    if not isinstance(values["self_collision"], bool):
        raise RobotError(f"{where}: self_collision = {values['self_collision']!r}: true or false")
    from biped_bench.backends.base import check_physics

    try:
        check_physics(values["physics"])
    except ValueError as exc:
        raise RobotError(f"{where}: [physics]: {exc}") from None
    values["task_kwargs"] = {k: _inf(v) for k, v in values["task_kwargs"].items()}
    return values


def _inf(value: Any) -> Any:
    """TOML has inf, but a range is easier to read as [0.7, "inf"]: both are accepted."""
    if isinstance(value, list):
        return tuple(_inf(v) for v in value)
    if isinstance(value, str) and value.strip().lower() in ("inf", "+inf", "-inf"):
        return float(value)
    return value
