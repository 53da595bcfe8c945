"""Settings that vary: ranges for domain randomisation and grids for robustness, and the
training env that draws an engine and the settings for every episode.

One name space for every setting that can vary, each either a physics setting (the engine is
rebuilt with it, :class:`~biped_bench.backends.base.PhysicsConfig`) or a disturbance the env
adds (:class:`~biped_bench.env.perturb.Perturbations`), each with the units of its field:

- ``friction`` (Coulomb coefficient), ``mass_scale`` (times every moving link's mass),
  ``waist_mass_scale``, ``thigh_mass_scale``, ``shank_mass_scale`` (times one body part's, on top),
  ``contact_timeconst_s`` (s; PyBullet, MuJoCo and Drake's SAP only, see ``PhysicsConfig``), ``gravity_mps2``;
- ``action_delay_steps`` (control steps), ``torque_noise_nm`` (N m), ``obs_noise``,
  ``push_ns`` (N s), ``push_at_s`` (s).

An engine that lacks a setting (DART has no contact time constant) runs without it: the
setting is left out for that engine, never approximated.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import Any, Iterable, Mapping, Sequence

import gymnasium as gym
import numpy as np

from biped_bench.backends import check_backend_name, engines_with
from biped_bench.backends import engine_has as _engine_has
from biped_bench.backends.base import PhysicsConfig
from biped_bench.env.perturb import Perturbations

# name -> where it lives: "physics" (PhysicsConfig) or "perturb" (Perturbations).
SETTINGS: dict[str, str] = {
    "friction": "physics", "mass_scale": "physics", "waist_mass_scale": "physics", "thigh_mass_scale": "physics",
    "shank_mass_scale": "physics", "contact_timeconst_s": "physics", "gravity_mps2": "physics",
    "action_delay_steps": "perturb", "torque_noise_nm": "perturb", "obs_noise": "perturb",
    "push_ns": "perturb", "push_at_s": "perturb",
}
WHOLE = ("action_delay_steps",)  # drawn and stepped as whole numbers
UNITS = {"friction": "", "mass_scale": "x", "waist_mass_scale": "x", "thigh_mass_scale": "x", "shank_mass_scale": "x",
         "contact_timeconst_s": "s", "gravity_mps2": "m/s^2",
         "action_delay_steps": "steps", "torque_noise_nm": "N m", "obs_noise": "", "push_ns": "N s", "push_at_s": "s"}
# The value each setting has when nothing changes it (PyBullet's and DART's contacts are rigid:
# contact_timeconst_s has no neutral number, so MuJoCo's default, 0.02 s, is shown).
NOMINAL: dict[str, float] = {"friction": 1.0, "mass_scale": 1.0, "waist_mass_scale": 1.0, "thigh_mass_scale": 1.0,
                             "shank_mass_scale": 1.0, "contact_timeconst_s": 0.02, "gravity_mps2": 9.81,
                             "action_delay_steps": 0, "torque_noise_nm": 0.0, "obs_noise": 0.0, "push_ns": 0.0,
                             "push_at_s": 1.0}
MAX_POINTS = 101


def engine_has(engine: str, name: str, solver: str | None = None) -> bool:
    """Whether ``engine`` has setting ``name`` (with solver option ``solver``, None: its default):
    a disturbance every engine has; a physics setting as the engine's backend class declares it
    (``Backend.has_setting``; settings only some engines have import the engine to ask)."""
    return SETTINGS.get(name) != "physics" or _engine_has(engine, name, solver)


def _engines_text(name: str) -> str:
    """Which of biped-bench's engines have setting ``name``, and with which solvers where not all:
    "pybullet, mujoco, drake; drake only with its sap solver"."""
    having = engines_with(name)
    return ", ".join(having) + "".join(f"; {e} only with its {', '.join(x for x in solvers if x)} solver"
                                       for e, solvers in having.items() if solvers is not None)


def solver_of(env_kwargs: Mapping[str, Any] | None) -> str | None:
    """The solver option a run's env settings name, if any."""
    return ((env_kwargs or {}).get("physics") or {}).get("solver")


def lacking(engines: Sequence[str], ranges: Sequence["Range"], solver: str | None = None) -> str | None:
    """The message for the first randomised setting none of ``engines`` has (None if each has an
    engine that has it): a run that randomises it would randomise nothing."""
    for r in ranges:
        if not any(engine_has(b, r.name, solver) for b in engines):
            return f"--randomize {r.name}: not in {'+'.join(engines)}" + (
                f" with solver {solver!r}" if solver else "") + f" (it is for {_engines_text(r.name)})"
    return None


def check_value(name: str, value: float) -> float:
    """``value`` for setting ``name``, checked by the config that holds it (ValueError naming
    the setting and its range); whole-number settings must be whole."""
    if name not in SETTINGS:
        raise ValueError(f"unknown setting {name!r}: valid are {', '.join(SETTINGS)}")
    if name in WHOLE:
        if float(value) != int(value):
            raise ValueError(f"{name} takes whole numbers, got {value:g}")
        value = int(value)
    if SETTINGS[name] == "physics":
        PhysicsConfig.from_dict({name: value})
    else:
        Perturbations.from_dict({name: value})
    return value


@dataclass(frozen=True)
class Range:
    """A setting from ``low`` to ``high`` (inclusive, its units); ``points`` for a grid."""

    name: str
    low: float
    high: float
    points: int = 0

    def grid(self) -> list[float]:
        """``points`` evenly spaced values from low to high (whole numbers stay whole)."""
        values = np.linspace(self.low, self.high, self.points).tolist()
        if self.name in WHOLE:
            values = sorted({int(round(v)) for v in values})
        return values

    def as_text(self) -> str:
        return f"{self.name}={self.low:g}:{self.high:g}" + (f":{self.points}" if self.points else "")


def parse_range(text: str, grid: bool = False) -> Range:
    """``NAME=LO:HI`` (``grid``: ``NAME=LO:HI:N``) as a checked :class:`Range`; ValueError
    saying what is wrong (unknown name, LO > HI, a value out of the setting's range)."""
    form = "NAME=LO:HI:N" if grid else "NAME=LO:HI"
    name, sep, rest = text.partition("=")
    name = name.strip()
    parts = rest.split(":")
    if not sep or len(parts) != (3 if grid else 2):
        raise ValueError(f"{text!r}: expected {form}, e.g. friction=0.5:1.5{':5' if grid else ''}")
    if name not in SETTINGS:
        raise ValueError(f"{text!r}: unknown setting {name!r}: valid are {', '.join(SETTINGS)}")
    try:
        low, high = float(parts[0]), float(parts[1])
    except ValueError:
        raise ValueError(f"{text!r}: LO and HI must be numbers ({form})") from None
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"{text!r}: LO and HI must be finite")
    if low > high:
        raise ValueError(f"{text!r}: LO ({low:g}) is above HI ({high:g})")
    low, high = check_value(name, low), check_value(name, high)
    points = 0
    if grid:
        try:
            points = int(parts[2])
        except ValueError:
            raise ValueError(f"{text!r}: N must be a whole number of points ({form})") from None
        if not 1 <= points <= MAX_POINTS or (points == 1) != (low == high):
            raise ValueError(f"{text!r}: N must be 2 to {MAX_POINTS} points (1 when LO = HI), got {points}")
    return Range(name, low, high, points)


def parse_ranges(texts: Iterable[str], grid: bool = False) -> list[Range]:
    """Several ranges; a setting named twice is refused."""
    out = [parse_range(t, grid) for t in texts]
    seen = Counter(r.name for r in out)
    twice = [n for n, c in seen.items() if c > 1]
    if twice:
        raise ValueError(f"setting{'s' if len(twice) > 1 else ''} {', '.join(twice)} given more than once")
    return out


def apply(engine: str, physics: PhysicsConfig, perturb: Perturbations, values: Mapping[str, float]
          ) -> tuple[PhysicsConfig, Perturbations]:
    """The physics and disturbances with ``values`` set (those ``engine`` has; the rest left out)."""
    ph = {k: v for k, v in values.items() if SETTINGS[k] == "physics" and engine_has(engine, k, physics.solver)}
    pt = {k: v for k, v in values.items() if SETTINGS[k] == "perturb"}
    return replace(physics, **ph), replace(perturb, **pt)


class EpisodePlan:
    """Which engine and which settings episode ``k`` of a run gets: drawn from a generator seeded
    by (run seed, k) alone, so the sequence repeats from the seed and a resumed run goes on with
    the very episodes an unbroken one would have had. Each setting is uniform on [LO, HI]
    (whole numbers for whole-number settings); the engine uniform over ``backends``."""

    SALT = 0x0B1FED  # keeps these streams apart from every other use of the run seed

    def __init__(self, backends: Sequence[str], randomize: Sequence[Range], seed: int,
                 solvers: Mapping[str, str | None] | None = None) -> None:
        self.backends = [check_backend_name(b) for b in backends]
        self.randomize = sorted(randomize, key=lambda r: r.name)
        self.seed = int(seed)
        self.solvers = dict(solvers or {})  # each engine's solver option, where it decides what it has

    def episode(self, k: int) -> tuple[str, dict[str, float], int]:
        """(engine, settings, reset seed) of episode ``k`` (0-based)."""
        rng = np.random.default_rng([self.seed, int(k), self.SALT])
        engine = self.backends[int(rng.integers(len(self.backends)))] if len(self.backends) > 1 else self.backends[0]
        values: dict[str, float] = {}
        for r in self.randomize:
            value = int(rng.integers(r.low, r.high + 1)) if r.name in WHOLE else float(rng.uniform(r.low, r.high))
            if engine_has(engine, r.name, self.solvers.get(engine)):  # drawn either way: the stream stays
                values[r.name] = value
        return engine, values, int(rng.integers(2 ** 31 - 1))

    def engine_counts(self, n_episodes: int) -> dict[str, int]:
        """How many of the first ``n_episodes`` episodes each engine gets."""
        counts = Counter(self.episode(k)[0] for k in range(n_episodes))
        return {b: counts.get(b, 0) for b in self.backends}


class TrainingEnv(gym.Env):
    """The env a multi-engine or randomised run trains in: one :class:`BipedBenchEnv` per engine,
    all loaded in this process, and at every ``reset`` the engine and settings of the next
    episode from an :class:`EpisodePlan`. ``next_episode`` is the index of the episode the next
    ``reset`` starts (a resumed run sets it); ``visits`` counts the episodes each engine had."""

    metadata = {"render_modes": []}

    def __init__(self, plan: EpisodePlan, env_kwargs: Mapping[str, Any]) -> None:
        from biped_bench.env.gym_env import BipedBenchEnv

        self.plan = plan
        kwargs = dict(env_kwargs)
        self._envs = {b: BipedBenchEnv(b, **kwargs) for b in plan.backends}
        first = self._envs[plan.backends[0]]
        self.nominal = {b: (e.physics, e.perturb) for b, e in self._envs.items()}
        plan.solvers = {b: physics.solver for b, (physics, _) in self.nominal.items()}
        self.action_space, self.observation_space = first.action_space, first.observation_space
        self.env = first
        self.next_episode = 0
        self.visits: Counter[str] = Counter()
        self.settings: dict[str, float] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # The plan's own reset seed: the episode depends on its index only, never on when the
        # vector env was seeded (SB3 seeds it once, at the start of every process).
        engine, values, reset_seed = self.plan.episode(self.next_episode)
        self.next_episode += 1
        env = self._envs[engine]
        if self.plan.randomize:
            physics, perturb = apply(engine, *self.nominal[engine], values)
            env.set_physics(physics)
            env.set_perturb(perturb)
        self.env, self.settings = env, values
        self.visits[engine] += 1
        obs, info = env.reset(seed=reset_seed)
        return obs, {**info, "backend": engine}

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["backend"] = self.env.backend_name
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        for env in self._envs.values():
            env.close()


def make_training_env(backends: Sequence[str], randomize: Sequence[Range], seed: int,
                      env_kwargs: Mapping[str, Any]) -> gym.Env:
    """A :class:`TrainingEnv` under the registered env's time limit (1600 steps; another
    robot's own, Hopper's and Walker2d's 1,000)."""
    from biped_bench.env.gym_env import MAX_EPISODE_STEPS

    env = TrainingEnv(EpisodePlan(backends, randomize, seed), env_kwargs)
    steps = MAX_EPISODE_STEPS if env.env.robot.is_walker else env.env.robot.max_episode_steps
    return gym.wrappers.TimeLimit(env, steps)
