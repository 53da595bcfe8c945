"""Gymnasium's v5 locomotion task (Hopper-v5, Walker2d-v5), written once above the engines.

The observation, reward, termination and reset follow ``gymnasium/envs/mujoco/hopper_v5.py``
and ``walker2d_v5.py`` line for line, with their keyword arguments, so that biped-bench's MuJoCo
Hopper equals ``gymnasium.make("Hopper-v5")`` step for step (``tests/test_gymnasium_equal.py``)
and the same task runs in every engine:

- observation: ``qpos[1:]`` (``qpos`` with ``exclude_current_positions_from_observation=False``)
  then ``clip(qvel, -10, 10)``, float64, in the robot's canonical order (the planar root's x, z
  and pitch, then the joints);
- reward: ``forward_reward_weight * x_velocity + healthy_reward * is_healthy
  - ctrl_cost_weight * sum(action^2)``, the terms in ``info`` as ``reward_forward``,
  ``reward_survive``, ``reward_ctrl`` (Gymnasium's names); ``x_velocity`` is the root's
  forward displacement over the control period (m/s);
- healthy: ``z`` (the root's height, m) inside ``healthy_z_range``, the pitch (rad) inside
  ``healthy_angle_range`` and, where the robot has one (Hopper), every other coordinate and
  every velocity inside ``healthy_state_range`` (open intervals, as Gymnasium's);
- terminated when unhealthy (with ``terminate_when_unhealthy``);
- reset: the robot's ``init_q`` and zero velocity, plus uniform noise of
  +-``reset_noise_scale`` on every position, then every velocity (Gymnasium's order of draws,
  so that the same seed gives the same start).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from biped_bench.backends.base import PhysicsDivergedError
from biped_bench.env.task import Task, check_range
from biped_bench.model.robots import Robot
from biped_bench.values import is_number

# Gymnasium's keyword arguments of the v5 locomotion envs, and what each must be.
RANGE_KWARGS = ("healthy_state_range", "healthy_z_range", "healthy_angle_range")
WEIGHT_KWARGS = ("forward_reward_weight", "ctrl_cost_weight", "healthy_reward")
FLAG_KWARGS = ("terminate_when_unhealthy", "exclude_current_positions_from_observation")
VELOCITY_CLIP = 10.0  # Gymnasium clips the observed velocities to +-10


def _short(joint: str) -> str:
    return joint.removesuffix("_joint")


class LocomotionTask(Task):
    """Gymnasium's v5 Hopper/Walker2d task for a planar robot (module docstring)."""

    reward_terms: ClassVar[tuple[str, ...]] = ("forward", "ctrl", "survive")
    END_TEXT = {"unhealthy": "became unhealthy (fell)"}
    observation_dtype = np.float64

    def __init__(self, robot: Robot, **kwargs: Any) -> None:
        self.robot = robot
        self.spec = spec = robot.spec
        known = robot.task_kwargs
        unknown = [k for k in kwargs if k not in known]
        if unknown:
            raise ValueError(f"{robot.name}: unknown task setting{'s' if len(unknown) > 1 else ''} "
                             f"{', '.join(map(repr, unknown))}: valid are {', '.join(known)}")
        values = {**known, **kwargs}
        self.kwargs = self._checked(values)
        for key, value in self.kwargs.items():
            setattr(self, key, value)
        self.init_q = np.array(robot.init_q, float)
        self.gear = [spec.joints[j].effort for j in spec.actuated_joints]
        self.action_labels = tuple(_short(j) for j in spec.actuated_joints)
        positions = [f"{_short(j)}_pos" for j in spec.dof_joints]
        velocities = [f"{_short(j)}_vel" for j in spec.dof_joints]
        skip = 1 if self.exclude_current_positions_from_observation else 0
        self.observation_names = tuple(positions[skip:] + velocities)
        self.noised_observations = len(self.observation_names)
        self._skip = skip
        self._z0 = float(self.init_q[1])
        self._contact_keys = tuple(f"contact_{link}" for link in spec.contact_links)
        self.dt = 0.008  # the control period (s): the env sets it from its physics settings
        self.x = self.z = self.x_start = 0.0

    @staticmethod
    def _checked(values: dict[str, Any]) -> dict[str, Any]:
        """The task's settings, checked: ValueError naming a setting of the wrong kind."""
        out = dict(values)
        for key in WEIGHT_KWARGS:
            if key in out:
                if not (is_number(out[key]) and math.isfinite(out[key])):
                    raise ValueError(f"{key} must be a finite number, got {out[key]!r}")
                out[key] = float(out[key])
        for key in FLAG_KWARGS:
            if key in out and not isinstance(out[key], (bool, np.bool_)):
                raise ValueError(f"{key} must be true or false, got {out[key]!r}")
        for key in RANGE_KWARGS:
            if key in out and out[key] is not None:
                pair = out[key]
                if not (isinstance(pair, (tuple, list)) and len(pair) == 2 and all(is_number(v) for v in pair)
                        and not math.isnan(pair[0] + pair[1]) and pair[0] < pair[1]):
                    raise ValueError(f"{key} must be two numbers (low, high) with low < high, got {pair!r}")
                out[key] = (float(pair[0]), float(pair[1]))
        if "reset_noise_scale" in out:
            check_range("reset_noise_scale", out["reset_noise_scale"], 0.0, 1.0, "m, rad, m/s, rad/s")
            out["reset_noise_scale"] = float(out["reset_noise_scale"])
        out.setdefault("healthy_state_range", None)
        return out

    # -- the episode -------------------------------------------------------------------
    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        s, n = self.reset_noise_scale, self.spec.n_dof
        q = self.init_q + rng.uniform(low=-s, high=s, size=n)
        qd = np.zeros(n) + rng.uniform(low=-s, high=s, size=n)
        return q, qd

    def _observation(self, ql: list[float], vl: list[float]) -> np.ndarray:
        """Gymnasium's observation (positions, then velocities clipped to +-10) as a fresh float64
        array, built from plain floats: on the hot path that is several times cheaper than
        numpy's concatenate and clip on arrays this small, and gives the same values."""
        c = VELOCITY_CLIP
        return np.array(ql[self._skip:] + [-c if v < -c else c if v > c else v for v in vl])

    def is_healthy(self, q: "np.ndarray | list[float]", qd: "np.ndarray | list[float]") -> bool:
        """Gymnasium's ``is_healthy``: z and pitch in their open ranges, and the rest of the state
        in ``healthy_state_range`` where the robot has one."""
        ql = q.tolist() if isinstance(q, np.ndarray) else q
        vl = qd.tolist() if isinstance(qd, np.ndarray) else qd
        lo_z, hi_z = self.healthy_z_range
        lo_a, hi_a = self.healthy_angle_range
        healthy = lo_z < ql[1] < hi_z and lo_a < ql[2] < hi_a
        if healthy and self.healthy_state_range is not None:
            lo, hi = self.healthy_state_range
            healthy = all(lo < v < hi for v in ql[2:]) and all(lo < v < hi for v in vl)
        return bool(healthy)

    def begin(self, q: np.ndarray, qd: np.ndarray, contacts: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        self.x, self.z = float(q[0]), float(q[1])
        self.x_start = self.x
        info = {"x_position": self.x, "z_distance_from_origin": self.z - self.init_q[1],
                "distance_m": 0.0, **self._contact_info(contacts)}
        return self._observation(q.tolist(), qd.tolist()), info

    def _contact_info(self, contacts: np.ndarray) -> dict[str, bool]:
        return dict(zip(self._contact_keys, (c > 0 for c in contacts.tolist())))

    def torques(self, action: list[float]) -> tuple[float, ...]:
        return tuple(g * a for g, a in zip(self.gear, action))

    def after_step(self, q: np.ndarray, qd: np.ndarray, contacts: np.ndarray, action: list[float]
                   ) -> tuple[np.ndarray, float, str, dict[str, Any]]:
        # The hot path: plain Python floats are several times cheaper than small numpy operations.
        ql, vl = q.tolist(), qd.tolist()
        if not math.isfinite(sum(ql) + sum(vl)):  # NaN or inf anywhere in the state
            raise PhysicsDivergedError(f"non-finite state after a step (q={ql}, qd={vl})")
        x = ql[0]
        x_velocity = (x - self.x) / self.dt
        self.x, self.z = x, ql[1]
        healthy = self.is_healthy(ql, vl)
        forward = self.forward_reward_weight * x_velocity
        survive = healthy * self.healthy_reward
        ctrl = self.ctrl_cost_weight * sum(a * a for a in action)
        reward = (forward + survive) - ctrl  # Gymnasium's order of the sums
        end = "unhealthy" if (not healthy and self.terminate_when_unhealthy) else ""
        info = {"x_position": x, "z_distance_from_origin": self.z - self._z0, "x_velocity": x_velocity,
                "distance_m": x - self.x_start, "healthy": healthy, "fell": bool(end),
                "reward_forward": forward, "reward_ctrl": -ctrl, "reward_survive": survive,
                **self._contact_info(contacts)}
        return self._observation(ql, vl), reward, end, info

    def get_state(self) -> dict[str, Any]:
        return {"x": self.x, "z": self.z, "x_start": self.x_start}

    def set_state(self, state: dict[str, Any]) -> None:
        self.x, self.z, self.x_start = state["x"], state["z"], state["x_start"]
