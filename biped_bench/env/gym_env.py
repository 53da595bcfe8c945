"""The biped-bench gymnasium env: the adapter between gymnasium and one backend running one task.

Everything engine-specific sits below, in :mod:`biped_bench.backends`; what the robot is asked
to do (observation, reward, termination, the starting state) in :mod:`biped_bench.env.task`.
This module holds what gymnasium asks for (spaces, seeding, the step and reset protocol) and
what is the same for every task: disturbances, rendering and engine rebuilds.
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from biped_bench.backends import Backend, PhysicsConfig, check_backend_name, make_backend
from biped_bench.backends.base import PhysicsDivergedError
from biped_bench.env.perturb import Perturbations
from biped_bench.env.locomotion import LocomotionTask
from biped_bench.env.task import (LEG_LABELS, MAX_GOAL_DISTANCE_M, OBSERVATION_NAMES, REWARD_TERMS, RewardConfig,
                                  Task, WalkerTask)
from biped_bench.model.robots import Robot, load_robot
from biped_bench.model.spec import DEFAULT_URDF

MAX_EPISODE_STEPS = 1600  # 32 s at 50 Hz, as the original training script
# Re-exported from biped_bench.env.task, where they live now: other modules import them from here.
__all__ = ["LEG_LABELS", "MAX_EPISODE_STEPS", "MAX_GOAL_DISTANCE_M", "OBSERVATION_NAMES", "REWARD_TERMS",
           "BipedBenchEnv", "PhysicsDivergedError", "RewardConfig"]


class BipedBenchEnv(gym.Env):
    r"""The planar 5-link boom biped of Kumar, Paul and Omkar (2018), in a physics engine of your choice.

    ## Description
    A waist, two thighs and two shanks with foot contact sensors. A boom lets the waist
    slide forward (x) and up and down (z) but never rotate. The task is to walk forward
    along +x without falling, as in the paper's DDPG experiment. The same URDF
    (``biped_bench/model/walker.urdf``) and the same physics settings run in every engine.
    The task (actions to torques, observation, reward, episode end, starting state) is a
    :class:`~biped_bench.env.task.WalkerTask`, ``env.unwrapped.task``; the env adapts it and one
    engine's backend to gymnasium.

    ## Action space
    ``Box(-1, 1, (4,), float32)``; each value times ``torque_scale_nm`` is a joint torque.
    Any sequence of 4 numbers is taken (a numpy array, a list, a tuple). Values outside
    [-1, 1] are clipped; NaN or infinite values are refused (ValueError, the state unchanged).

    | index | joint | unit | range |
    |---|---|---|---|
    | 0 | right hip (waist_thighR) | N m | +-torque_scale_nm |
    | 1 | left hip (waist_thighL) | N m | +-torque_scale_nm |
    | 2 | right knee (thighR_shankR) | N m | +-torque_scale_nm |
    | 3 | left knee (thighL_shankL) | N m | +-torque_scale_nm |

    Positive hip torque swings the leg backward; positive knee torque flexes the knee.

    ## Observation space
    ``Box(-inf, inf, (12,), float32)``, the paper's 12 values in the paper's order:

    | index | observation | unit |
    |---|---|---|
    | 0 | forward velocity of the waist (mean over the last control step) | m/s |
    | 1 | vertical velocity of the waist (mean over the last control step) | m/s |
    | 2, 3 | right hip angle, angular velocity | rad, rad/s |
    | 4, 5 | left hip angle, angular velocity | rad, rad/s |
    | 6, 7 | right knee angle, angular velocity | rad, rad/s |
    | 8, 9 | left knee angle, angular velocity | rad, rad/s |
    | 10, 11 | right, left foot contact | 0 or 1 |

    The waist velocities are finite differences of the waist position over the control
    step (``dx/dt``), as a 50 Hz position sensor would give them; joint velocities are
    the engine's instantaneous values.

    ## Rewards
    ``reward = time + progress + velocity + ctrl + fall + goal``, each term in ``info`` as
    ``reward_<term>``:

    - time: ``-time_penalty`` every step;
    - progress: ``progress_weight * dx`` when ``dx > progress_threshold_m`` (dx in m, this step);
    - velocity: ``velocity_weight * dx / dt``;
    - ctrl: ``-ctrl_cost_weight * sum(action**2)``;
    - fall: ``-fall_penalty`` on the step that falls;
    - goal: ``+goal_bonus`` on the step that reaches ``goal_distance_m``.

    ``reward="original"`` (default) is the paper's task: -0.1 a step, 10 x forward progress,
    -100 for a fall, +100 at the goal. ``reward="shaped"`` pays forward velocity and a small
    control cost instead of the time penalty and progress terms.

    ## Starting state
    Legs straight, feet on the ground (waist at the standing height read from the URDF),
    at x = 0, at rest; uniform noise of +-``reset_noise_scale`` on every leg joint angle (rad)
    and angular velocity (rad/s), clipped to the joint limits, from the seeded ``np_random``.

    ## Episode end
    Terminated on a fall (waist more than ``fall_drop_m`` below standing height) or on
    reaching ``goal_distance_m``; truncated after 1600 steps (32 s) by ``TimeLimit``.
    A non-finite simulation state raises :class:`PhysicsDivergedError`. After a termination
    or a divergence, ``step()`` raises ``gymnasium.error.ResetNeeded`` until ``reset()``: a
    fallen walker would otherwise pay the fall penalty again on every further step (the
    ``TimeLimit`` truncation ends nothing in the env, so stepping on past it is allowed).

    ## Info
    ``x_position``, ``z_position`` (waist, m), ``x_velocity``, ``z_velocity`` (m/s),
    ``distance_m`` (forward from the start), ``contact_footR``, ``contact_footL``,
    ``fell``, ``reached_goal``, and the reward terms.

    ## Arguments
    ``gym.make("BipedBench-v0", backend="dart", ...)`` or ``gym.make("BipedBench-DART-v0")``:

    | argument | default | meaning |
    |---|---|---|
    | backend | "mujoco" | "pybullet", "mujoco" or "dart"; "drake" where installed, or a plugin's engine |
    | robot | "walker" | the robot: "walker" (this one), "hopper", "walker2d", a plugin's, or a folder with a robot.toml |
    | torque_scale_nm | 1.0 | torque for action 1 (N m); the original policy used about +-1 N m |
    | reward | "original" | reward preset: "original" or "shaped" |
    | reward weights | preset | any RewardConfig field as a keyword, e.g. ``velocity_weight=2.0`` |
    | goal_distance_m | 10.0 | forward distance that ends an episode with the goal bonus (m), in (0, 1000] |
    | fall_drop_m | 0.10 | drop of the waist below standing height that counts as a fall (m), in (0, standing height) |
    | reset_noise_scale | 0.01 | half-width of the uniform reset noise (rad, rad/s), in [0, 1] |
    | physics | PhysicsConfig() | physics settings shared by all engines (1 ms step, 20 substeps) |
    | urdf_path | the bundled walker | another walker URDF of the same structure |
    | render_mode | None | "rgb_array": ``render()`` returns the frame, (render_height, render_width, 3) uint8 |
    | render_width, render_height | 480, 270 | frame size (pixels) |
    | perturb | Perturbations() | delay, torque and observation noise, a push (:mod:`biped_bench.env.perturb`) |

    ## Rendering
    ``render_mode="rgb_array"`` draws the walker with biped-bench's own renderer
    (:mod:`biped_bench.render.frame`): from the URDF's geometry and the state the engine
    reports, the same for every engine, headless (no display, no GL). ``metadata["render_fps"]``
    is the control rate (50), so gymnasium's ``RecordVideo`` films in real time. Without a
    ``render_mode`` the env keeps nothing for rendering.

    ## Other robots
    ``robot="hopper"`` or ``"walker2d"`` run Gymnasium's Hopper-v5 and Walker2d-v5 (their URDF copies
    in ``biped_bench/model/``) with Gymnasium's v5 task (:mod:`biped_bench.env.locomotion`): its
    observation, reward and termination, its keyword arguments (``forward_reward_weight``,
    ``ctrl_cost_weight``, ``healthy_reward``, ``terminate_when_unhealthy``, ``healthy_z_range``,
    ``healthy_angle_range``, ``healthy_state_range`` (Hopper), ``reset_noise_scale``,
    ``exclude_current_positions_from_observation``) in place of the walker's, and the robot's own
    physics (2 ms steps, 4 a control step, MuJoCo's RK4) under any ``physics`` given. Its time limit
    is the robot's (1,000 steps): ``gym.make("BipedBench-Hopper-v0", backend=...)`` has it, or pass
    ``max_episode_steps=1000`` to ``gym.make("BipedBench-v0", robot="hopper")``.

    ## Version history
    - v0: first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, backend: str = "mujoco", *, robot: "str | Robot | None" = None,
                 physics: PhysicsConfig | dict | None = None, urdf_path: str | Path | None = None,
                 render_mode: str | None = None, render_width: int = 480, render_height: int = 270,
                 perturb: Perturbations | dict | None = None, **task_kwargs: Any) -> None:
        self.backend_name = check_backend_name(backend)
        self._check_render(render_mode, render_width, render_height)
        self.robot = load_robot(robot)
        if self.robot.is_walker:  # the paper's task: torque_scale_nm, reward, goal_distance_m, ... (WalkerTask)
            self.task: Task = WalkerTask(DEFAULT_URDF if urdf_path is None else urdf_path, **task_kwargs)
        else:
            if urdf_path is not None:
                raise ValueError(f"urdf_path is the walker's; robot {self.robot.name!r} brings its own URDF "
                                 f"({self.robot.urdf_path.name}): pass robot=FOLDER for another one")
            self.task = LocomotionTask(self.robot, **task_kwargs)
            if physics is None or isinstance(physics, dict):  # the robot's defaults under what was given
                physics = self.robot.physics_for(self.backend_name, physics)
        self.spec_ = self.task.spec  # gym.Env.spec is the registration spec
        self.physics = PhysicsConfig.from_dict(physics) if isinstance(physics, dict) else (physics or PhysicsConfig())
        self.task.dt = self.physics.control_dt_s  # set_physics keeps it
        self.set_perturb(Perturbations.from_dict(perturb) if isinstance(perturb, dict) else (perturb or Perturbations()))
        self._delayed: deque[tuple[float, ...]] = deque()
        self._steps = 0
        self.dt = self.physics.control_dt_s  # control period (s)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt, 6)}
        self.render_mode = render_mode
        self._render_size = (render_width, render_height)
        # Rendering keeps the waist's trail (world x, z per step, from the reset) and the end of
        # the episode; None without a render_mode, so that step() pays one test for it.
        self._trail: list[tuple[float, float]] | None = None
        self._drawing = None
        self._ended = ""
        self._n_actions = self.task.action_size  # looked up on every step
        self.action_space = spaces.Box(-1.0, 1.0, (self._n_actions,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.task.observation_size,),
                                            getattr(self.task, "observation_dtype", np.float32))
        self.backend: Backend = make_backend(self.backend_name, self.spec_, self.physics)
        # Why step() refuses to go on ("" while an episode runs): no reset yet, a termination,
        # a divergence. Gymnasium's OrderEnforcing only knows about the first.
        self._ended_by = "no reset() yet"

    def _check_render(self, render_mode: str | None, width: int, height: int) -> None:
        """ValueError for a render mode gymnasium's metadata lacks or a frame size out of range."""
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: valid are None and "
                             f"{', '.join(map(repr, self.metadata['render_modes']))}")
        for name, value in (("render_width", width), ("render_height", height)):
            if not (isinstance(value, int) and 64 <= value <= 4096):
                raise ValueError(f"{name} must be an integer in [64, 4096] pixels, got {value!r}")

    # -- the walker task's parameters, as the env has always had them ----------------------
    @property
    def rewards(self) -> RewardConfig:
        return self.task.rewards

    @property
    def reward_name(self) -> str:
        return self.task.reward_name

    @property
    def torque_scale_nm(self) -> float:
        return self.task.torque_scale_nm

    @property
    def goal_distance_m(self) -> float:
        return self.task.goal_distance_m

    @property
    def fall_drop_m(self) -> float:
        return self.task.fall_drop_m

    @property
    def reset_noise_scale(self) -> float:
        return self.task.reset_noise_scale

    # -- the episode ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.backend.set_state(*self.task.initial_state(self.np_random))
        self._ended_by = ""
        obs, info = self.task.begin(*self.backend.read())
        if self._perturbed:
            self._steps = 0
            self._delayed = deque([(0.0,) * self.task.action_size] * self.perturb.action_delay_steps)
        if self.render_mode is not None:
            self._trail, self._ended = [(self.task.x, self.task.z)], ""
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._ended_by:
            raise gym.error.ResetNeeded(f"{self._ended_by}: call reset() before step()")
        a = self._clipped(action)
        torque = self.task.torques(a)
        if self._perturbed:
            torque = self._disturb(torque)
        self.backend.step(torque)
        try:
            obs, reward, end, info = self.task.after_step(*self.backend.read(), a)
        except PhysicsDivergedError as exc:
            self._ended_by = "the simulation diverged"
            raise PhysicsDivergedError(f"{self.backend_name}: {exc}") from None
        if self._trail is not None:
            self._draw_trail(end)
        if self._perturbed and self.perturb.obs_noise > 0:
            n = self.task.noised_observations
            obs[:n] += self.np_random.normal(0.0, self.perturb.obs_noise, n).astype(np.float32)
        if end:
            self._ended_by = f"the episode ended ({self.task.END_TEXT[end]})"
        return obs, reward, bool(end), False, info

    def _clipped(self, action: Any) -> list[float]:
        """The action as plain floats clipped to [-1, 1]; ValueError (the state unchanged) for one
        of the wrong shape or with a NaN or infinite value."""
        # The hot path: plain Python floats are several times cheaper than small numpy operations.
        n = self._n_actions
        if getattr(action, "shape", None) != (n,):
            labels = ", ".join(self.task.action_labels)
            try:  # a list or tuple of numbers is an action too
                action = np.asarray(action, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action must be {n} numbers ({labels}), got {action!r}: {exc}") from None
            if action.shape != (n,):
                raise ValueError(f"action must have shape ({n},) ({labels}), got shape {action.shape}")
        values = action.tolist()
        if not math.isfinite(sum(values)) and not all(map(math.isfinite, values)):
            raise ValueError(f"action must be finite, got {values}: refused, the state is unchanged")
        return [-1.0 if v < -1.0 else 1.0 if v > 1.0 else v for v in values]

    def _draw_trail(self, end: str) -> None:
        """Keep the waist's position for render() and, on the step that ends the episode, its badge."""
        self._trail.append((self.task.x, self.task.z))
        if end and not self._ended:
            from biped_bench.render.frame import end_badge  # Pillow only for an env that renders

            self._ended = end_badge(end, (len(self._trail) - 1) * self.dt)

    # -- settings changed between episodes (domain randomisation) ---------------------------
    def set_physics(self, physics: PhysicsConfig) -> None:
        """Rebuild the engine with other physics settings (same control period); takes effect
        at the next ``reset``. Domain randomisation calls it between episodes."""
        if physics.control_dt_s != self.physics.control_dt_s:
            raise ValueError(f"set_physics keeps the control period ({self.physics.control_dt_s} s), "
                             f"got {physics.control_dt_s} s")
        if physics == self.physics:
            return
        backend = make_backend(self.backend_name, self.spec_, physics)  # first: a refusal changes nothing
        self.backend.close()
        self.backend, self.physics = backend, physics

    def set_perturb(self, perturb: Perturbations) -> None:
        """Other disturbances from the next ``reset`` on."""
        self.perturb = perturb
        self._perturbed = perturb.any  # disturbances cost step() one test when there are none
        self._push_step = int(round(perturb.push_at_s / self.physics.control_dt_s))

    # -- disturbances (biped_bench.env.perturb) ----------------------------------------------
    def _disturb(self, torque: tuple[float, ...]) -> tuple[float, ...]:
        """The torque that acts this step (N m): the one given ``action_delay_steps`` ago, plus
        noise; and the push, if this step starts at its time."""
        p = self.perturb
        if p.action_delay_steps:
            self._delayed.append(torque)
            torque = self._delayed.popleft()
        if p.torque_noise_nm > 0:
            torque = tuple(np.asarray(torque) + self.np_random.normal(0.0, p.torque_noise_nm, len(torque)))
        if p.push_ns != 0.0 and self._steps == self._push_step:
            self.push(p.push_ns)
        self._steps += 1
        return torque

    def push(self, impulse_ns: float) -> None:
        """An impulse on the waist along +x (N s), now: the generalised velocities jump by
        M(q)^-1 J^T impulse, and the waist only translates, so J^T = (1, 0, 0, 0, 0, 0): the
        robot's forward momentum grows by exactly ``impulse_ns``."""
        q, qd, _ = self.backend.read()
        kick = np.zeros(len(qd))
        kick[self.task.forward_dof] = impulse_ns
        self.backend.set_state(q, qd + np.linalg.solve(self.backend.mass_matrix(q), kick))

    # -- rendering -----------------------------------------------------------------------
    def render(self) -> np.ndarray | None:
        """The current frame, (render_height, render_width, 3) uint8, with ``render_mode="rgb_array"``.

        Drawn from the engine's state by the engine-free renderer, without the engine's name:
        the same state gives the same pixels in every engine. Without a render_mode: a warning
        and None (gymnasium's rule).
        """
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode: make the env with render_mode='rgb_array'")
            return None
        if self._trail is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        from biped_bench.render.frame import FrameText, View, draw_frame, drawing_for

        if self._drawing is None:
            self._drawing = drawing_for(self.spec_)
        q, _, contacts = self.backend.read()
        width, height = self._render_size
        text, goal = FrameText(status=self._ended), getattr(self.task, "goal_distance_m", None)  # None: no goal
        return draw_frame(self._drawing, q, contacts, (len(self._trail) - 1) * self.dt, np.asarray(self._trail),
                          step_s=self.dt, x_start_m=self.task.x_start, goal_distance_m=goal,
                          view=View(width, height), text=text)

    # -- exact save and replay ---------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """A snapshot of the episode (engine state included) for :meth:`set_state`."""
        state = {"backend": self.backend.snapshot(), **self.task.get_state(), "ended_by": self._ended_by}
        if self._perturbed:  # the delayed torques, the step count (the push's clock), the noise stream
            state["perturb"] = {"delayed": list(self._delayed), "steps": self._steps,
                                "rng": self.np_random.bit_generator.state}
        if self._trail is not None:
            state["render"] = {"trail": list(self._trail), "ended": self._ended}
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        """Return to a :meth:`get_state` snapshot; the same actions then replay exactly (and,
        when rendering, the same frames are drawn)."""
        self.backend.restore(state["backend"])
        self.task.set_state(state)
        self._ended_by = state.get("ended_by", "")
        if self._perturbed and "perturb" in state:
            self._delayed, self._steps = deque(state["perturb"]["delayed"]), state["perturb"]["steps"]
            self.np_random.bit_generator.state = state["perturb"]["rng"]
        if self.render_mode is not None and "render" in state:
            self._trail, self._ended = list(state["render"]["trail"]), state["render"]["ended"]

    @property
    def joint_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Canonical generalised positions and velocities (6 each), as the backend reads them."""
        q, qd, _ = self.backend.read()
        return q, qd

    def close(self) -> None:
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.close()
