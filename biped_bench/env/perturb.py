"""Disturbances the env adds above the engine: delay, noise and a push, the same in every engine.

What only an engine can change (friction, link masses, contact softness) lives in
:class:`~biped_bench.backends.base.PhysicsConfig`; what is the same whatever the engine lives
here, applied by :class:`~biped_bench.env.gym_env.BipedBenchEnv`. Every field has a neutral default (no
disturbance), physical units and a range checked when the settings are made. Noise is drawn
from the env's own seeded generator (``np_random``), so an episode repeats from its reset seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from typing import Any, Mapping

# Accepted ranges, (low, high) inclusive, and why:
# - action_delay_steps <= 50: one second at 50 Hz; a longer delay is no controller.
# - torque_noise_nm, obs_noise <= 10: ten times the torque of a full action (1 N m), ten times
#   any joint angle's range; beyond, the number is a typing error.
# - push_ns in [-10, 10]: the robot weighs about 0.6 kg, so 10 N s would throw it at 17 m/s.
# - push_at_s in [0, 1000]: an episode lasts 32 s; 1000 leaves room for longer ones.
PERTURB_RANGES: dict[str, tuple[float, float]] = {
    "action_delay_steps": (0, 50),
    "torque_noise_nm": (0.0, 10.0),
    "obs_noise": (0.0, 10.0),
    "push_ns": (-10.0, 10.0),
    "push_at_s": (0.0, 1000.0),
}


@dataclass(frozen=True)
class Perturbations:
    """The env's disturbances; the defaults disturb nothing.

    ``action_delay_steps``: an action acts this many control steps after it is given (the
    first steps of an episode apply zero torque). ``torque_noise_nm``: the standard deviation of
    Gaussian noise added to each joint torque, after clipping the action (N m). ``obs_noise``:
    the standard deviation of Gaussian noise added to each observed velocity (m/s), angle (rad)
    and angular velocity (rad/s); contacts are not noised. ``push_ns``: an impulse on the waist
    along +x (N s; negative pushes backward), given at episode time ``push_at_s`` (s).
    """

    action_delay_steps: int = 0
    torque_noise_nm: float = 0.0
    obs_noise: float = 0.0
    push_ns: float = 0.0
    push_at_s: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            low, high = PERTURB_RANGES[f.name]
            whole = f.name == "action_delay_steps"
            ok_type = isinstance(value, int) if whole else isinstance(value, (int, float))
            if isinstance(value, bool) or not ok_type or not math.isfinite(value) or not low <= value <= high:
                kind = "a whole number" if whole else "a number"
                raise ValueError(f"perturbation {f.name}={value!r}: expected {kind} in [{low:g}, {high:g}]")
            if not whole:
                object.__setattr__(self, f.name, float(value))

    @property
    def any(self) -> bool:
        """Whether anything is disturbed."""
        return self != Perturbations()

    @classmethod
    def from_dict(cls, values: Mapping[str, Any] | None) -> "Perturbations":
        """Settings from a dict (config.json, ``--set env=...``); unknown keys are refused,
        listing the valid ones."""
        values = dict(values or {})
        names = [f.name for f in fields(cls)]
        bad = [k for k in values if k not in names]
        if bad:
            raise ValueError(f"unknown perturbation{'s' if len(bad) > 1 else ''} {', '.join(map(repr, bad))}: "
                             f"valid are {', '.join(names)}")
        return cls(**values)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
