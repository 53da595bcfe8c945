"""Engine backends, found through the ``biped_bench.backends`` entry-point group and imported
lazily: only the engine you ask for is ever imported.

Two words, kept apart: an *engine* is the physics library (PyBullet, MuJoCo, DART, Drake); a
*backend* is biped-bench's adapter class for one engine (:class:`Backend`, e.g.
``MujocoBackend``), registered under the engine's name. The command-line flag that picks one
stays ``--backend``. What an engine can do (a contact softness to set, with which solver
options) its backend class declares (``Backend.contact_timeconst``); shared code asks the class
(:func:`engine_has`), never a list of names.

>>> from biped_bench.backends import make_backend
>>> backend = make_backend("mujoco")          # imports mujoco, and only mujoco

The three reference engines (PyBullet, MuJoCo, DART) and the optional Drake backend are
registered in biped-bench's own ``pyproject.toml``, the way any package adds an engine::

    [project.entry-points."biped_bench.backends"]
    myengine = "my_package.backend:MyEngineBackend"   # a biped_bench.backends.Backend subclass

Installing such a package makes ``--backend myengine`` work everywhere, with no change to
biped-bench; ``biped-bench engines`` lists what is installed and ``biped-bench conformance
--backend myengine`` checks it against the reference engines. ``all`` means the three
reference engines (the matrices in results/ are theirs); name a plugin to add it,
``all,myengine``.
"""

from __future__ import annotations

import importlib
import re
import warnings
from dataclasses import dataclass
from functools import lru_cache
from importlib import metadata
from typing import TYPE_CHECKING

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig

if TYPE_CHECKING:
    from biped_bench.model.spec import WalkerSpec

ENTRY_POINT_GROUP = "biped_bench.backends"

# The reference engines, in biped-bench's order: what ``all`` means and what every result
# in results/ was made with.
BACKEND_NAMES: tuple[str, ...] = ("pybullet", "mujoco", "dart")
REFERENCE_ENGINES = BACKEND_NAMES

# biped-bench's own engines: (entry-point value, the engine's pip distribution, how to install
# it). The same as pyproject.toml's entry points; used as they are when biped-bench runs from
# a source tree that was never installed (no entry points on record), so that it still works.
_BUILTIN: dict[str, tuple[str, str, str]] = {
    "pybullet": ("biped_bench.backends.pybullet_backend:PybulletBackend", "pybullet", "pip install pybullet"),
    "mujoco": ("biped_bench.backends.mujoco_backend:MujocoBackend", "mujoco", "pip install mujoco"),
    "dart": ("biped_bench.backends.dart_backend:DartBackend", "dartpy", "pip install 'dartpy<7'"),
    "drake": ("biped_bench.backends.drake_backend:DrakeBackend", "drake", "pip install 'biped-bench[drake]' (drake 1.51.1, the last wheel for Python 3.11)"),
    # Not a physics library of its own: Gymnasium's env (its MJCF in MuJoCo) for the robots that copy
    # one (hopper, walker2d), the control that biped-bench's copies are measured against.
    "gymnasium": ("biped_bench.backends.gymnasium_backend:GymnasiumBackend", "gymnasium", "pip install 'gymnasium[mujoco]'"),
}
# A name is typed on command lines and joined with "+" and "," into engine sets.
_NAME = re.compile(r"^[a-z][a-z0-9_-]{0,31}$")


@dataclass(frozen=True)
class EngineEntry:
    """One registered engine: where its backend class is and who provides it."""

    name: str
    target: str  # "module:Class"
    provider: str  # the distribution that registered it ("biped-bench", or a plugin's)
    engine_distribution: str | None  # the engine's own pip package, for its version
    install_hint: str

    @property
    def builtin(self) -> bool:
        return self.provider == "biped-bench"


class UnknownBackendError(ValueError):
    """An engine name that biped-bench does not know."""


def _entry_points() -> list[metadata.EntryPoint]:
    """Every distribution's engines, the shadowed ones too: ``metadata.entry_points()`` keeps one
    distribution per name, and a stale ``biped_bench.egg-info`` in a checkout (from an old
    ``pip install -e``) would hide the installed one's entry points."""
    return [ep for dist in metadata.distributions() for ep in dist.entry_points if ep.group == ENTRY_POINT_GROUP]


@lru_cache(maxsize=1)
def registry() -> dict[str, EngineEntry]:
    """Every registered engine by name: biped-bench's own, then plugins' in name order.

    A plugin that takes a built-in name, or a name that is not a lower-case word
    (``[a-z][a-z0-9_-]*``, not ``all``), is left out with a warning saying which package did it.
    """
    found: dict[str, EngineEntry] = {}
    plugins: dict[str, EngineEntry] = {}
    for ep in _entry_points():
        provider = ep.dist.name if ep.dist is not None else "?"
        if provider.replace("_", "-").lower() == "biped-bench":
            builtin = _BUILTIN.get(ep.name)
            found[ep.name] = EngineEntry(ep.name, ep.value, "biped-bench", builtin[1] if builtin else None,
                                         builtin[2] if builtin else "pip install biped-bench")
            continue
        if not _NAME.match(ep.name) or ep.name == "all":
            warnings.warn(f"engine plugin {ep.name!r} from package {provider!r} left out: an engine name is a "
                          "lower-case word of letters, digits, '-' and '_' (and not 'all')", RuntimeWarning)
            continue
        if ep.name in plugins and (plugins[ep.name].provider, plugins[ep.name].target) == (provider, ep.value):
            continue  # the same package found twice on the path
        if ep.name in _BUILTIN or ep.name in plugins:
            holder = "biped-bench" if ep.name in _BUILTIN else plugins[ep.name].provider
            warnings.warn(f"engine plugin {ep.name!r} from package {provider!r} left out: {holder} already "
                          f"registers an engine of that name", RuntimeWarning)
            continue
        plugins[ep.name] = EngineEntry(ep.name, ep.value, provider, None, f"pip install {provider}")
    for name, (target, dist, hint) in _BUILTIN.items():
        found.setdefault(name, EngineEntry(name, target, "biped-bench", dist, hint))
    ordered = {name: found[name] for name in _BUILTIN if name in found}
    ordered.update({name: plugins[name] for name in sorted(plugins)})
    return ordered


def engine_names() -> tuple[str, ...]:
    """Every registered engine (installed or not): the reference three, Drake, then plugins."""
    return tuple(registry())


def _unknown(name: str) -> UnknownBackendError:
    return UnknownBackendError(f"unknown backend {name!r}: valid backends are {', '.join(engine_names())}"
                               " (plugins register more through the 'biped_bench.backends' entry points)")


def check_backend_name(name: str) -> str:
    """Return ``name`` lower-cased if it is a registered backend, else raise listing the valid ones."""
    key = str(name).strip().lower()
    if key not in registry():
        raise _unknown(name)
    return key


def parse_backends(text: str) -> list[str]:
    """Parse a comma-separated list of engine names; ``all`` stands for the three reference
    engines and may be combined (``all,drake``). Each engine once, in the order given."""
    names: list[str] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        for name in (BACKEND_NAMES if part.lower() == "all" else (check_backend_name(part),)):
            if name not in names:
                names.append(name)
    return names


def parse_engine_set(text: str) -> str:
    """A set of training engines, ``pybullet+mujoco`` (or ``pybullet,mujoco``; ``all`` for the
    three), as its canonical name: the engines joined by ``+`` in biped-bench's order."""
    names = set(parse_backends(str(text).replace("+", ",")))
    if not names:
        raise UnknownBackendError(f"no engine in {text!r}: valid backends are {', '.join(engine_names())}")
    return "+".join(b for b in engine_names() if b in names)


def engines_of(engine_set: str) -> list[str]:
    """The engines of a canonical engine set (``"pybullet+dart"`` -> ``["pybullet", "dart"]``)."""
    return [check_backend_name(p) for p in engine_set.split("+")]


def backend_class(name: str) -> type[Backend]:
    """The backend class for ``name``, importing its engine now.

    ImportError (with the install command) if the engine is not installed; TypeError if the
    entry point does not name a :class:`Backend` subclass whose ``name`` is ``name``.
    """
    entry = registry()[check_backend_name(name)]
    module_name, _, attr = entry.target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"the {entry.name} backend ({entry.target}, registered by {entry.provider}) failed to "
                          f"import ({exc}); install it with: {entry.install_hint}") from exc
    obj = module
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part, None)
    if not (isinstance(obj, type) and issubclass(obj, Backend)):
        raise TypeError(f"the {entry.name} engine's entry point {entry.target!r} (package {entry.provider}) "
                        "does not name a biped_bench.backends.Backend subclass")
    if getattr(obj, "name", None) != entry.name:
        raise TypeError(f"the {entry.name} engine's entry point names {obj.__qualname__}, whose name is "
                        f"{getattr(obj, 'name', None)!r}: a backend's name must be the one it is registered under")
    return obj


def engine_version(name: str) -> str | None:
    """The installed version of engine ``name``'s own package (pybullet, mujoco, dartpy, ...),
    from its metadata without importing it; None if not installed or not known."""
    entry = registry()[check_backend_name(name)]
    dist = entry.engine_distribution or entry.provider
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def engine_has(name: str, setting: str, solver: str | None = None) -> bool:
    """Whether engine ``name`` has physics setting ``setting`` with solver option ``solver``
    (None: its default), as its backend class declares (:meth:`Backend.has_setting`: a setting of
    PARTIAL_SETTINGS, or none at all for an engine of fixed physics, Gymnasium's own env). This
    imports the engine: one that is not installed has every setting but those (ImportError with
    the install command for those)."""
    from biped_bench.backends.base import PARTIAL_SETTINGS

    try:
        cls = backend_class(name)
    except ImportError:
        if setting in PARTIAL_SETTINGS:
            raise
        return True  # evaluating there says it is not installed, with the install command
    return cls.has_setting(setting, solver)


def engines_with(setting: str) -> dict[str, tuple[str | None, ...] | None]:
    """biped-bench's own engines that have physics setting ``setting``, in its order, each with
    the solver options it has it with (None: every option); engines not installed are left out
    (this imports the others)."""
    found: dict[str, tuple[str | None, ...] | None] = {}
    for name, entry in registry().items():
        if not entry.builtin:
            continue
        try:
            cls = backend_class(name)
        except ImportError:
            continue
        options = (None, *cls.SOLVERS)
        having = tuple(option for option in options if cls.has_setting(setting, option))
        if having:
            found[name] = None if having == options else having
    return found


def make_backend(name: str, spec: "WalkerSpec | None" = None,
                 physics: PhysicsConfig | None = None) -> Backend:
    """Build the walker in engine ``name`` (default walker, default physics)."""
    from biped_bench.model.spec import load_spec

    return backend_class(name)(spec or load_spec(), physics or PhysicsConfig())


__all__ = ["BACKEND_NAMES", "ENTRY_POINT_GROUP", "REFERENCE_ENGINES", "Backend", "EngineEntry", "LoadedModel",
           "PhysicsConfig", "UnknownBackendError", "backend_class", "check_backend_name", "engine_has",
           "engine_names", "engine_version", "engines_with", "engines_of", "make_backend", "parse_backends", "parse_engine_set", "registry"]
