"""Engine backends, imported lazily: only the engine you ask for is ever imported.

>>> from biped_bench.backends import make_backend
>>> backend = make_backend("mujoco")          # imports mujoco, and only mujoco
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig

if TYPE_CHECKING:
    from biped_bench.model.spec import WalkerSpec

# name -> (module, class, pip requirement that provides the engine)
_REGISTRY: dict[str, tuple[str, str, str]] = {
    "pybullet": ("biped_bench.backends.pybullet_backend", "PybulletBackend", "pybullet"),
    "mujoco": ("biped_bench.backends.mujoco_backend", "MujocoBackend", "mujoco"),
    "dart": ("biped_bench.backends.dart_backend", "DartBackend", "dartpy<7"),
}

BACKEND_NAMES: tuple[str, ...] = tuple(_REGISTRY)


class UnknownBackendError(ValueError):
    """An engine name that biped-bench does not know."""


def check_backend_name(name: str) -> str:
    """Return ``name`` lower-cased if it is a known backend, else raise listing the valid ones."""
    key = str(name).strip().lower()
    if key not in _REGISTRY:
        raise UnknownBackendError(
            f"unknown backend {name!r}: valid backends are {', '.join(BACKEND_NAMES)}")
    return key


def parse_backends(text: str) -> list[str]:
    """Parse a comma-separated list of engine names, or ``all``."""
    if text.strip().lower() == "all":
        return list(BACKEND_NAMES)
    return [check_backend_name(part) for part in text.split(",") if part.strip()]


def parse_engine_set(text: str) -> str:
    """A set of training engines, ``pybullet+mujoco`` (or ``pybullet,mujoco``; ``all`` for the
    three), as its canonical name: the engines joined by ``+`` in biped-bench's order."""
    names = BACKEND_NAMES if str(text).strip().lower() == "all" else \
        {check_backend_name(p) for p in str(text).replace(",", "+").split("+") if p.strip()}
    if not names:
        raise UnknownBackendError(f"no engine in {text!r}: valid backends are {', '.join(BACKEND_NAMES)}")
    return "+".join(b for b in BACKEND_NAMES if b in names)


def engines_of(engine_set: str) -> list[str]:
    """The engines of a canonical engine set (``"pybullet+dart"`` -> ``["pybullet", "dart"]``)."""
    return [check_backend_name(p) for p in engine_set.split("+")]


def backend_class(name: str) -> type[Backend]:
    """The backend class for ``name``, importing its engine now."""
    module_name, class_name, requirement = _REGISTRY[check_backend_name(name)]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(
            f"the {name} backend needs the {requirement!r} package, which failed to import "
            f"({exc}); install it with: pip install '{requirement}'") from exc
    return getattr(module, class_name)


def make_backend(name: str, spec: "WalkerSpec | None" = None,
                 physics: PhysicsConfig | None = None) -> Backend:
    """Build the walker in engine ``name`` (default walker, default physics)."""
    from biped_bench.model.spec import load_spec

    return backend_class(name)(spec or load_spec(), physics or PhysicsConfig())


__all__ = ["BACKEND_NAMES", "Backend", "LoadedModel", "PhysicsConfig", "UnknownBackendError",
           "backend_class", "check_backend_name", "engines_of", "make_backend", "parse_backends",
           "parse_engine_set"]
