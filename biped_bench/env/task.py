"""What the robot is asked to do, in dm_control's Physics/Task sense: the backend is the Physics
(state in, torques in, state out); a :class:`Task` turns actions into joint torques and a state
into an observation, a reward (term by term) and an ending, and says where an episode starts.

:class:`~biped_bench.env.gym_env.BipedBenchEnv` is the gymnasium adapter around one Task and
one backend: spaces, seeding, stepping the engine, disturbances, rendering, engine rebuilds.
Another robot is another Task subclass with its own parameters, not more branches in the env.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from biped_bench.backends.base import PhysicsDivergedError
from biped_bench.model.spec import DEFAULT_URDF, WalkerSpec, load_spec
from biped_bench.values import is_number

OBSERVATION_NAMES = (
    "x_velocity_mps", "z_velocity_mps",
    "hipR_rad", "hipR_radps", "hipL_rad", "hipL_radps",
    "kneeR_rad", "kneeR_radps", "kneeL_rad", "kneeL_radps",
    "contact_footR", "contact_footL",
)
# Short names of the four leg joints, in action and observation order (hipR, hipL, kneeR, kneeL).
LEG_LABELS = ("hipR", "hipL", "kneeR", "kneeL")
REWARD_TERMS = ("time", "progress", "velocity", "ctrl", "fall", "goal")
MAX_GOAL_DISTANCE_M = 1000.0  # m: 100 times the paper's 10 m, the bound a run's goal_distance_m has


@dataclass(frozen=True)
class RewardConfig:
    """Weights of the reward terms; each term is reported in ``info`` as ``reward_<term>``.

    ``original`` is the paper's task; ``shaped`` rewards forward speed for faster walking.
    """

    time_penalty: float = 0.1  # subtracted every step
    progress_weight: float = 10.0  # times the forward progress of the step (m)
    # Progress counts only when a step moves forward by more than this (m). The original
    # script used 0.09 m per 20 ms step (4.5 m/s), which no walking gait reaches, so its
    # progress term was in effect never paid; 0 pays every forward step.
    progress_threshold_m: float = 0.0
    velocity_weight: float = 0.0  # times the forward velocity (m/s)
    ctrl_cost_weight: float = 0.0  # times the sum of squared normalised actions
    fall_penalty: float = 100.0  # subtracted once, on a fall
    goal_bonus: float = 100.0  # added once, on reaching the goal distance

    @classmethod
    def preset(cls, name: str, **overrides: float | None) -> "RewardConfig":
        """Preset ``name`` ("original" or "shaped") with the weights in ``overrides`` set
        (None keeps the preset's); ValueError naming an unknown preset or weight."""
        presets = {
            "original": {},
            "shaped": {"time_penalty": 0.0, "progress_weight": 0.0, "velocity_weight": 1.0,
                       "ctrl_cost_weight": 0.01},
        }
        if name not in presets:
            raise ValueError(f"unknown reward {name!r}: valid rewards are {', '.join(presets)}")
        values = {**presets[name], **{k: v for k, v in overrides.items() if v is not None}}
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise ValueError(f"unknown reward weights {sorted(unknown)}: valid are {sorted(known)}")
        return cls(**values)


def check_range(name: str, value: Any, low: float, high: float, unit: str, low_open: bool = False,
                high_open: bool = False) -> None:
    """ValueError naming ``name`` unless ``value`` is a finite number in the range (``*_open``:
    that end excluded)."""
    ok = is_number(value) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        span = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be a number in {span} {unit}, got {value!r}")


class Task(ABC):
    """One robot's task over a backend's canonical state ``(q, qd, contacts)``.

    Subclasses name their actions, observations and reward terms (the env's spaces and
    ``info`` keys come from them), and implement :meth:`initial_state`, :meth:`begin`,
    :meth:`torques` and :meth:`after_step`. A Task keeps whatever it needs between steps
    (the last position, the start) and hands it out through :meth:`get_state`.
    """

    action_labels: ClassVar[tuple[str, ...]]  # one per action, in order
    observation_names: ClassVar[tuple[str, ...]]  # one per observation, in order
    reward_terms: ClassVar[tuple[str, ...]]  # reported in info as reward_<term>
    # How many leading observations are measured values that observation noise disturbs (the
    # rest, contacts, are not noised).
    noised_observations: ClassVar[int]
    # The generalised velocity a push along +x changes (the forward slider).
    forward_dof: ClassVar[int] = 0
    # Why an episode ended, by the code after_step returns, as step()'s refusal says it.
    END_TEXT: ClassVar[dict[str, str]] = {}

    spec: WalkerSpec
    # The world position (m) of the body the task follows (the waist), after the last reset or
    # step, and where it was at the reset: the env's render trail and frame read them.
    x: float
    z: float
    x_start: float

    @property
    def action_size(self) -> int:
        return len(self.action_labels)

    @property
    def observation_size(self) -> int:
        return len(self.observation_names)

    @abstractmethod
    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The state an episode starts from, ``(q, qd)`` in the canonical coordinates, with the
        reset noise drawn from ``rng`` (the env's seeded ``np_random``)."""

    @abstractmethod
    def begin(self, q: np.ndarray, qd: np.ndarray, contacts: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode from the state the engine reads back: ``(observation, info)``."""

    @abstractmethod
    def torques(self, action: list[float]) -> tuple[float, ...]:
        """The joint torques (N m) of a clipped action (values in [-1, 1])."""

    @abstractmethod
    def after_step(self, q: np.ndarray, qd: np.ndarray, contacts: np.ndarray, action: list[float]
                   ) -> tuple[np.ndarray, float, str, dict[str, Any]]:
        """``(observation, reward, end, info)`` after one control step with the clipped
        ``action``; ``end`` is "" while the episode goes on, else a key of :attr:`END_TEXT`.
        Raises :class:`PhysicsDivergedError` on a non-finite state."""

    @abstractmethod
    def get_state(self) -> dict[str, Any]:
        """What the task keeps between steps, for :meth:`set_state`."""

    @abstractmethod
    def set_state(self, state: dict[str, Any]) -> None:
        """Return to a :meth:`get_state` snapshot (given as a dict with at least its keys)."""


class WalkerTask(Task):
    """The paper's task for the planar 5-link boom biped: walk forward along +x without falling.

    Actions are the four leg torques over ``torque_scale_nm``; the observation is the paper's 12
    values; the reward is ``time + progress + velocity + ctrl + fall + goal`` (see
    :class:`RewardConfig`); the episode ends on a fall (the waist ``fall_drop_m`` below standing
    height) or on reaching ``goal_distance_m``. It starts with straight legs, the feet on the
    ground, at rest, with uniform noise of +-``reset_noise_scale`` (rad, rad/s) on the leg joints.
    """

    action_labels = LEG_LABELS
    observation_names = OBSERVATION_NAMES
    reward_terms = REWARD_TERMS
    noised_observations = 10  # the velocities, angles and angular velocities; not the contacts
    END_TEXT = {"fell": "fell", "goal": "reached the goal"}

    def __init__(self, urdf_path: str | Path = DEFAULT_URDF, *, torque_scale_nm: float = 1.0,
                 reward: str = "original", goal_distance_m: float = 10.0, fall_drop_m: float = 0.10,
                 reset_noise_scale: float = 0.01, **reward_weights: float) -> None:
        self._check(torque_scale_nm, goal_distance_m, reset_noise_scale)
        self.spec = spec = load_spec(urdf_path)
        check_range("fall_drop_m", fall_drop_m, 0.0, spec.standing_height_m, "m", low_open=True, high_open=True)
        efforts = [spec.joints[j].effort for j in spec.leg_joints]
        if torque_scale_nm > min(efforts):
            raise ValueError(f"torque_scale_nm {torque_scale_nm} exceeds the URDF's effort limit {min(efforts)} N m")
        self.rewards = RewardConfig.preset(reward, **reward_weights)
        self.reward_name = reward
        self.torque_scale_nm = float(torque_scale_nm)
        self.goal_distance_m = float(goal_distance_m)
        self.fall_drop_m = float(fall_drop_m)
        self.reset_noise_scale = float(reset_noise_scale)
        # The control period (s), over which the waist's velocities are differences: the env
        # sets it from its physics settings (which are checked after the task's).
        self.dt = 0.02
        self._lower, self._upper = spec.lower_limits, spec.upper_limits
        self._x0, self._z0 = spec.waist_origin_m
        self._z_fall = spec.standing_height_m - self.fall_drop_m
        # The vertical slider's value that puts the feet of straight legs on the ground.
        self._q_stand = np.zeros(6)
        self._q_stand[1] = spec.standing_height_m - self._z0
        self.x = self.z = 0.0  # the waist's world position (m) after the last step
        self.x_start = 0.0  # and at the reset

    @staticmethod
    def _check(torque_scale_nm: float, goal_distance_m: float, reset_noise_scale: float) -> None:
        """The checks that need no URDF, in the order the env has always made them."""
        if not (is_number(torque_scale_nm) and torque_scale_nm > 0 and math.isfinite(torque_scale_nm)):
            raise ValueError(f"torque_scale_nm must be a positive number, got {torque_scale_nm!r}")
        check_range("goal_distance_m", goal_distance_m, 0.0, MAX_GOAL_DISTANCE_M, "m", low_open=True)
        check_range("reset_noise_scale", reset_noise_scale, 0.0, 1.0, "rad, rad/s")

    @staticmethod
    def _observation(ql: list[float], vl: list[float], c_r: float, c_l: float,
                     vx: float, vz: float) -> np.ndarray:
        """The paper's 12 values, in its order, as a fresh float32 array (consecutive
        observations share no memory)."""
        return np.array((vx, vz, ql[2], vl[2], ql[3], vl[3], ql[4], vl[4], ql[5], vl[5], c_r, c_l),
                        np.float32)

    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        s = self.reset_noise_scale
        q, qd = self._q_stand.copy(), np.zeros(6)
        if s > 0:  # the angles first, then the velocities: the order of the draws is the seed's meaning
            q[2:] = np.clip(rng.uniform(-s, s, 4), self._lower, self._upper)
            qd[2:] = rng.uniform(-s, s, 4)
        return q, qd

    def begin(self, q: np.ndarray, qd: np.ndarray, contacts: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        self.x, self.z = self._x0 + float(q[0]), self._z0 + float(q[1])
        self.x_start = self.x
        ql, vl, (c_r, c_l) = q.tolist(), qd.tolist(), contacts.tolist()
        obs = self._observation(ql, vl, c_r, c_l, vl[0], vl[1])
        info = {"x_position": self.x, "z_position": self.z, "x_velocity": float(qd[0]),
                "z_velocity": float(qd[1]), "distance_m": 0.0,
                "contact_footR": bool(contacts[0]), "contact_footL": bool(contacts[1])}
        return obs, info

    def torques(self, action: list[float]) -> tuple[float, ...]:
        s = self.torque_scale_nm
        return (action[0] * s, action[1] * s, action[2] * s, action[3] * s)

    def after_step(self, q: np.ndarray, qd: np.ndarray, contacts: np.ndarray, action: list[float]
                   ) -> tuple[np.ndarray, float, str, dict[str, Any]]:
        # The hot path: plain Python floats for the scalar terms are several times cheaper
        # than small numpy operations.
        ql, vl = q.tolist(), qd.tolist()
        x, z = self._x0 + ql[0], self._z0 + ql[1]
        if not math.isfinite(x + z + sum(vl)):  # NaN or inf anywhere in the state
            raise PhysicsDivergedError(f"non-finite state after a step (q={ql}, qd={vl})")
        dt = self.dt
        dx, dz = x - self.x, z - self.z
        self.x, self.z = x, z
        vx, vz = dx / dt, dz / dt
        distance = x - self.x_start
        fell = z < self._z_fall
        reached = distance >= self.goal_distance_m
        w, a = self.rewards, action  # the terms in REWARD_TERMS order (see RewardConfig)
        r_time = -w.time_penalty
        r_progress = w.progress_weight * dx if dx > w.progress_threshold_m else 0.0
        r_velocity = w.velocity_weight * vx
        r_ctrl = -w.ctrl_cost_weight * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
        r_fall = -w.fall_penalty if fell else 0.0
        r_goal = w.goal_bonus if reached and not fell else 0.0
        reward = r_time + r_progress + r_velocity + r_ctrl + r_fall + r_goal
        c_r, c_l = contacts.tolist()
        obs = self._observation(ql, vl, c_r, c_l, vx, vz)
        info = {"x_position": x, "z_position": z, "x_velocity": vx, "z_velocity": vz,
                "distance_m": distance, "contact_footR": c_r > 0, "contact_footL": c_l > 0,
                "fell": fell, "reached_goal": reached,
                "reward_time": r_time, "reward_progress": r_progress, "reward_velocity": r_velocity,
                "reward_ctrl": r_ctrl, "reward_fall": r_fall, "reward_goal": r_goal}
        return obs, reward, "fell" if fell else "goal" if reached else "", info

    def get_state(self) -> dict[str, Any]:
        return {"x": self.x, "z": self.z, "x_start": self.x_start}

    def set_state(self, state: dict[str, Any]) -> None:
        self.x, self.z, self.x_start = state["x"], state["z"], state["x_start"]
