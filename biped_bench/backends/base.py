"""What every engine backend provides, and the physics settings they all share.

A backend is the dm_control-style "Physics" of biped-bench: it builds a robot from a
:class:`~biped_bench.model.spec.RobotSpec` (the walker's: a WalkerSpec), sets and reads the
state in the robot's canonical generalised coordinates ``spec.dof_joints`` (the walker's
``q = (slide_x, slide_z, hipR, hipL, kneeR, kneeL)``), applies one torque per
``spec.actuated_joints``, reports the ground contact of each ``spec.contact_links`` and
advances one control step. Observation, reward and termination
live above it, in the task (:mod:`biped_bench.env.task`), and never in a backend.
"""

from __future__ import annotations

import math
import os
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from biped_bench.model.spec import RobotSpec
from biped_bench.values import is_number


@contextmanager
def quiet_c_output() -> Iterator[None]:
    """Send what an engine writes from C to stdout and stderr to /dev/null (Bullet prints its
    build time and URDF warnings, DART its warnings about non-finite states).
    (Python exceptions still propagate; only the C-level writes are lost.)"""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class PhysicsDivergedError(RuntimeError):
    """The simulation produced a non-finite or unstable state: the episode cannot go on."""


# Accepted ranges of the physics settings, (low, high) inclusive; why each bound:
# - dt_s <= 0.05 s: one physics step per 20 Hz control step. MuJoCo already diverges there
#   (its default contact time constant, 0.02 s, wants a step of 0.01 s or less); a longer step
#   is no simulation of this walker.
# - substeps <= 1000: a control step of at most a thousand physics steps (1 s at 1 ms).
# - gravity_mps2 <= 100 m/s^2: about 10 g, four times Jupiter's surface gravity. Every engine
#   still runs the walker at 100 (it cannot stand); far beyond, the numbers overflow inside
#   an engine (1e308 gave a traceback in one) instead of being refused here.
# - mass_scale in (0, 10]: ten times heavier links still stand; 0 or less is no body. The same
#   for the body parts' scales (waist_, thigh_, shank_mass_scale), which multiply it.
# - friction <= 10: a Coulomb coefficient; rubber on dry concrete is about 1, and above a few
#   no foot slips anyway, so a larger value is a typing error, not an experiment.
# - ground_half_extent_m <= 1e4 m: the walker covers about 10 m per episode.
PHYSICS_RANGES: dict[str, tuple[float, float]] = {
    "dt_s": (0.0, 0.05),  # low exclusive
    "substeps": (1, 1000),
    "gravity_mps2": (0.0, 100.0),  # low exclusive, unless allow_upward_gravity: then [-100, 100]
    "friction": (0.0, 10.0),
    "ground_half_extent_m": (0.0, 1e4),  # low exclusive
    "mass_scale": (0.0, 10.0),  # low exclusive
    "waist_mass_scale": (0.0, 10.0),  # low exclusive
    "thigh_mass_scale": (0.0, 10.0),  # low exclusive
    "shank_mass_scale": (0.0, 10.0),  # low exclusive
}
# The mass scales: every moving link's, then each body part's (WalkerSpec.link_groups).
MASS_SCALES = ("mass_scale", "waist_mass_scale", "thigh_mass_scale", "shank_mass_scale")
# Fields > 0 (low bound exclusive).
_POSITIVE = ("dt_s", "gravity_mps2", "ground_half_extent_m", *MASS_SCALES)


@dataclass(frozen=True)
class PhysicsConfig:
    """The one physics configuration that every engine runs with.

    Every value is checked when the config is made (ValueError naming the field, the value
    and the accepted range, see :data:`PHYSICS_RANGES`): a run with impossible physics is
    refused before an engine is built, rather than marked finished with wrong physics.
    Integers are accepted for the float fields (and stored as floats); bools never are.
    """

    dt_s: float = 0.001  # physics step (s); Gazebo's default, which the paper used
    substeps: int = 20  # physics steps per control step: 20 x 1 ms = 50 Hz control
    gravity_mps2: float = 9.81  # magnitude, pulling along -z; must be > 0 unless allow_upward_gravity
    friction: float = 1.0  # Coulomb friction between feet and ground (combined value)
    # Joint limits are enforced as stiff constraints in every engine; where an engine makes
    # limits soft (MuJoCo), its backend sets the stiffest stable value (see that module).
    ground_half_extent_m: float = 200.0  # the ground is a box/plane at z = 0
    # Every link a joint moves (the five links, the feet, and the boom's 1 g slider and boom)
    # gets this times its URDF mass and inertia, in every engine; the mass matrix scales by it.
    mass_scale: float = 1.0
    # One body part's links (WalkerSpec.link_groups: the waist; both thighs; both shanks with
    # their feet) get this times their mass and inertia on top of mass_scale: a heavier waist
    # or lighter legs than the URDF's, the same in every engine.
    waist_mass_scale: float = 1.0
    thigh_mass_scale: float = 1.0
    shank_mass_scale: float = 1.0
    # The time constant (s) of a soft, critically damped foot-ground contact, in the engines that
    # have one (Backend.contact_timeconst); None keeps each engine's own contact. MuJoCo: its
    # solref (timeconst, dampratio 1), by default 0.02 s. PyBullet: contactStiffness k = m / tc^2
    # and contactDamping b = 2 m / tc on every colliding link, m the robot's mass, boom excluded (the
    # same spring and damper per kilogram as MuJoCo's), by default rigid. Drake, with its SAP solver
    # only: per geometry stiffness 2 m / tc^2 and relaxation time tc, which in series give the pair
    # PyBullet's k and b (its other solvers' Hunt-Crossley contact refuses it). DART's contacts are
    # rigid constraints with no such setting: a DART backend refuses it rather than fake it.
    contact_timeconst_s: float | None = None
    # MuJoCo only, kept for the runs made with it: contact_timeconst_s for MuJoCo alone (where
    # both are set, contact_timeconst_s wins: it is the one an experiment changes).
    mujoco_contact_timeconst_s: float | None = None
    # gravity_mps2 = 0 (weightless) or < 0 (pulling up, along +z) is a deliberate experiment,
    # never a default: it is accepted only with this set (then |gravity_mps2| <= 100).
    allow_upward_gravity: bool = False
    # The engine's solver or integrator option, by name (Backend.SOLVERS of each engine lists
    # its options: MuJoCo's integrators, PyBullet's solver iterations, DART's LCP solvers).
    # None keeps each engine's default, exactly as before this setting existed. Which names an
    # engine accepts is checked by its backend (check_solver), since they differ per engine.
    solver: str | None = None

    def __post_init__(self) -> None:
        given = {name: getattr(self, name) for name in PHYSICS_RANGES}  # as typed, for the messages
        if not isinstance(self.allow_upward_gravity, (bool, np.bool_)):
            raise ValueError(f"allow_upward_gravity={self.allow_upward_gravity!r}: expected true or false")
        object.__setattr__(self, "allow_upward_gravity", bool(self.allow_upward_gravity))
        for name in ("dt_s", "gravity_mps2", "friction", "ground_half_extent_m", *MASS_SCALES):
            value = getattr(self, name)
            if not is_number(value) or not math.isfinite(value):
                raise ValueError(f"{name}={value!r}: expected a finite number, {self._range_text(name)}")
            object.__setattr__(self, name, float(value))
        if not (isinstance(self.substeps, (int, np.integer)) and not isinstance(self.substeps, (bool, np.bool_))):
            raise ValueError(f"substeps={self.substeps!r}: must be a whole number, {self._range_text('substeps')}")
        object.__setattr__(self, "substeps", int(self.substeps))
        for name in PHYSICS_RANGES:
            if not self._in_range(name, getattr(self, name)):
                hint = ("; 0 or upward gravity needs allow_upward_gravity=true"
                        if name == "gravity_mps2" and not self.allow_upward_gravity and -100 <= self.gravity_mps2 <= 0 else "")
                raise ValueError(f"{name}={given[name]!r}: out of range, {self._range_text(name)}{hint}")
        for name in ("contact_timeconst_s", "mujoco_contact_timeconst_s"):
            tc = getattr(self, name)
            if tc is None:
                continue
            if not is_number(tc) or not math.isfinite(tc):
                raise ValueError(f"{name}={tc!r}: expected a finite number of seconds "
                                 "(at least 2 physics steps) or null for the engine's own contact")
            if not 2 * self.dt_s <= tc <= 1.0:
                raise ValueError(f"{name} must be at least 2 physics steps ({2 * self.dt_s} s; stiffer is unstable) "
                                 f"and at most 1 s, got {tc}")
            object.__setattr__(self, name, float(tc))
        if self.solver is not None and not (isinstance(self.solver, str) and self.solver.strip()):
            raise ValueError(f"solver={self.solver!r}: expected an option name (see each engine's SOLVERS) "
                             "or null for the engine's default")

    def _in_range(self, name: str, value: float) -> bool:
        low, high = PHYSICS_RANGES[name]
        if name == "gravity_mps2" and self.allow_upward_gravity:
            return -high <= value <= high
        if name in _POSITIVE:
            return low < value <= high
        return low <= value <= high

    def _range_text(self, name: str) -> str:
        low, high = PHYSICS_RANGES[name]
        if name == "gravity_mps2":
            return (f"accepted range [{-high:g}, {high:g}] m/s^2 (with allow_upward_gravity)" if self.allow_upward_gravity
                    else f"accepted range (0, {high:g}] m/s^2 (the downward magnitude)")
        unit = {"dt_s": " s", "ground_half_extent_m": " m"}.get(name, "")
        opening = "(" if name in _POSITIVE else "["
        return f"accepted range {opening}{low:g}, {high:g}]{unit}"

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> "PhysicsConfig":
        """A config from a dict of fields (as config.json and ``--physics`` give them): unknown
        keys are refused, listing the valid ones; a ``None`` value keeps that field's default."""
        values = dict(values or {})
        bad = [k for k in values if k not in cls.field_names()]
        if bad:
            raise ValueError(f"unknown physics setting{'s' if len(bad) > 1 else ''} {', '.join(map(repr, bad))}: "
                             f"valid settings are {', '.join(cls.field_names())}")
        return cls(**{k: v for k, v in values.items() if v is not None})

    @property
    def control_dt_s(self) -> float:
        """Duration of one control step (s)."""
        return self.dt_s * self.substeps

    @classmethod
    def for_control_rate(cls, control_hz: float = 50.0, dt_s: float = 0.001, **kw: Any) -> "PhysicsConfig":
        """Refuse a control period that is not a whole number of physics steps."""
        n = 1.0 / (control_hz * dt_s)
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ValueError(
                f"a control rate of {control_hz} Hz is {n:g} physics steps of {dt_s} s: "
                "it must be a whole number")
        return cls(dt_s=dt_s, substeps=int(round(n)), **kw)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def link_mass_scales(self, spec: "RobotSpec") -> dict[str, float]:
        """Each moving link's mass and inertia factor: mass_scale times its body part's scale."""
        part = {link: getattr(self, f"{group}_mass_scale") for group, links in spec.link_groups().items()
                for link in links}
        return {link: self.mass_scale * part.get(link, 1.0) for link in spec.moving_links}

    def robot_mass_kg(self, spec: "RobotSpec") -> float:
        """The robot's mass (kg) as the engines load it: the URDF's, boom excluded, scaled."""
        scale = self.link_mass_scales(spec)
        return float(sum(spec.links[name].mass_kg * scale.get(name, 1.0) for name in spec.subtree(spec.root_link)))


# The physics settings that only some engines have; each backend class says whether it has them
# (Backend.contact_timeconst, Backend.has_setting). Every other setting every engine has.
PARTIAL_SETTINGS = ("contact_timeconst_s",)


def __getattr__(name: str) -> Any:
    """``CONTACT_TIMECONST_ENGINES`` (the built-in engines that have a contact softness to set) and
    ``CONTACT_TIMECONST_SOLVERS`` (of those, the ones that have it only with some solver options,
    None their default: Drake's SAP), derived from the backend classes, which declare it; an engine
    that is not installed is left out. Computed on first use: it imports the engines."""
    if name not in ("CONTACT_TIMECONST_ENGINES", "CONTACT_TIMECONST_SOLVERS"):
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    from biped_bench.backends import engines_with

    having = engines_with("contact_timeconst_s")
    if name == "CONTACT_TIMECONST_ENGINES":
        return tuple(having)
    return {engine: solvers for engine, solvers in having.items() if solvers is not None}


def check_physics(values: Mapping[str, Any] | None) -> dict[str, Any]:
    """Validate a dict of physics overrides (``{"friction": 0.6}``) by making the
    :class:`PhysicsConfig` they describe; returns a copy of ``values`` unchanged.

    Raises ValueError for an unknown key (listing the valid ones) or a value out of range
    (naming the field, the value and the accepted range). ``None`` means the field's default,
    as ``--physics KEY=null`` writes it. Call it on what a user typed, before anything is
    written or an engine is built.
    """
    if values is not None and not isinstance(values, Mapping):
        raise ValueError(f"physics settings must be a JSON object of KEY: VALUE, got {values!r}")
    PhysicsConfig.from_dict(values)
    return dict(values or {})


def check_solver(backend_cls: type["Backend"], solver: str | None) -> str | None:
    """The solver option ``solver`` resolved for an engine: its name, or the engine's default
    (``DEFAULT_SOLVER``) for None. ValueError, listing the engine's options, for one it lacks.

    Call it on what a user typed, before anything is written or an engine is built.
    """
    if solver is None:
        return backend_cls.DEFAULT_SOLVER
    if solver not in backend_cls.SOLVERS:
        valid = ", ".join(backend_cls.SOLVERS) or "none (only the default, solver=null)"
        raise ValueError(f"{backend_cls.name}: unknown solver {solver!r}: valid solvers are {valid}")
    return solver


@dataclass
class LoadedModel:
    """What an engine actually loaded, for ``biped-bench check``."""

    engine: str
    version: str
    n_dof: int
    link_mass_kg: dict[str, float]
    link_inertia_diag: dict[str, tuple[float, float, float]]
    joint_limits: dict[str, tuple[float, float]]
    contact_geometry: dict[str, str]
    link_com_m: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


class Backend(ABC):
    """One physics engine running the walker. Subclasses live one per module here."""

    name: ClassVar[str]
    # The engine's solver/integrator options (PhysicsConfig.solver): name -> one-line
    # description. Empty: the engine offers none, and only solver=None is accepted.
    SOLVERS: ClassVar[dict[str, str]] = {}
    # The option that solver=None means (the engine's behaviour before the option existed).
    DEFAULT_SOLVER: ClassVar[str | None] = None
    # Capabilities, declared by each engine's class (a plugin's too) rather than listed in shared
    # code. contact_timeconst: whether PhysicsConfig.contact_timeconst_s sets a soft foot contact
    # here; contact_timeconst_solvers: the solver options (None: the default) it is honoured
    # with, or None for every option. An engine without it refuses a contact_timeconst_s.
    contact_timeconst: ClassVar[bool] = False
    contact_timeconst_solvers: ClassVar[tuple[str | None, ...] | None] = None
    # An engine that runs a model as someone else ships it (Gymnasium's own env) and so has no
    # physics setting to change.
    fixed_physics: ClassVar[bool] = False

    def __init__(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        check_solver(type(self), physics.solver)  # before the engine builds anything
        self.spec = spec
        self.physics = physics

    @classmethod
    def has_setting(cls, name: str, solver: str | None = None) -> bool:
        """Whether this engine has physics setting ``name`` with solver option ``solver`` (None:
        its default); every setting but those of :data:`PARTIAL_SETTINGS` it always has."""
        if cls.fixed_physics:
            return False
        if name not in PARTIAL_SETTINGS:
            return True
        return cls.contact_timeconst and (cls.contact_timeconst_solvers is None
                                          or solver in cls.contact_timeconst_solvers)

    @property
    def solver(self) -> str | None:
        """The solver option this backend runs with (the default's name where none was asked)."""
        return self.physics.solver if self.physics.solver is not None else self.DEFAULT_SOLVER

    @abstractmethod
    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        """Set generalised positions (m, rad) and velocities (m/s, rad/s), canonical order."""

    @abstractmethod
    def step(self, torque_nm: "np.ndarray | tuple[float, ...]") -> None:
        """Apply one torque (N m) per ``spec.actuated_joints`` (the walker's hipR, hipL, kneeR, kneeL) for one control step."""

    @abstractmethod
    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(q, qd, contacts)``: ``spec.n_dof`` positions and velocities, one 0/1 ground contact per ``spec.contact_links`` (the walker's: 6, 6 and its feet R, L).

        The arrays are fresh copies: the caller may keep them.
        """

    @abstractmethod
    def snapshot(self) -> Any:
        """An opaque copy of the engine's full state (solver warm starts included)."""

    @abstractmethod
    def restore(self, snapshot: Any) -> None:
        """Return to a :meth:`snapshot` of this same backend, so that what follows replays exactly."""

    @abstractmethod
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space mass matrix (n_dof x n_dof, rotor inertia included where the engine has it) at ``q``. Changes the state."""

    @abstractmethod
    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """Gravity plus Coriolis/centrifugal generalised forces (n_dof) at ``(q, qd)``. Changes the state."""

    @abstractmethod
    def raw_loop(self) -> Callable[[np.ndarray], None]:
        """For benchmarks: one control step written straight against the engine's API (set 4
        torques, run the substeps, read the positions, velocities and contacts), with no
        abstraction in between: the floor that the env's cost is measured against."""

    @abstractmethod
    def loaded_model(self) -> LoadedModel:
        """Masses, inertias, limits, DOF and contact geometry as the engine holds them."""

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        """Set gravity to the world vector ``g_mps2`` (m/s^2), e.g. tilted to turn the flat ground
        into a slope (``biped-bench accuracy``'s friction test). PhysicsConfig holds a vertical
        gravity only: this changes the built engine, until the next change. Optional for an engine."""
        raise NotImplementedError(f"{self.name}: no way to set a gravity vector")

    def close(self) -> None:
        """Free engine resources. Safe to call twice."""

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
