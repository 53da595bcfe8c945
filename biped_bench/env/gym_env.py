"""The biped-bench gymnasium env: observation, reward and termination, written once.

Everything engine-specific sits below, in :mod:`biped_bench.backends`; this module only
talks to a backend through ``set_state``, ``step`` and ``read``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from biped_bench.backends import Backend, PhysicsConfig, check_backend_name, make_backend
from biped_bench.backends.base import PhysicsDivergedError
from biped_bench.model.spec import DEFAULT_URDF, load_spec
from biped_bench.env.perturb import Perturbations
from biped_bench.values import is_number

MAX_EPISODE_STEPS = 1600  # 32 s at 50 Hz, as the original training script
OBSERVATION_NAMES = (
    "x_velocity_mps", "z_velocity_mps",
    "hipR_rad", "hipR_radps", "hipL_rad", "hipL_radps",
    "kneeR_rad", "kneeR_radps", "kneeL_rad", "kneeL_radps",
    "contact_footR", "contact_footL",
)
# Short names of the four leg joints, in action and observation order (hipR, hipL, kneeR, kneeL).
LEG_LABELS = ("hipR", "hipL", "kneeR", "kneeL")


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


REWARD_TERMS = ("time", "progress", "velocity", "ctrl", "fall", "goal")
MAX_GOAL_DISTANCE_M = 1000.0  # m: 100 times the paper's 10 m, the bound a run's goal_distance_m has


def _check_range(name: str, value: Any, low: float, high: float, unit: str, low_open: bool = False,
                 high_open: bool = False) -> None:
    """ValueError naming ``name`` unless ``value`` is a finite number in the range (``*_open``:
    that end excluded)."""
    ok = is_number(value) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        span = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be a number in {span} {unit}, got {value!r}")


class BipedBenchEnv(gym.Env):
    r"""The planar 5-link boom biped of Kumar, Paul and Omkar (2018), in a physics engine of your choice.

    ## Description
    A waist, two thighs and two shanks with foot contact sensors. A boom lets the waist
    slide forward (x) and up and down (z) but never rotate. The task is to walk forward
    along +x without falling, as in the paper's DDPG experiment. The same URDF
    (``biped_bench/model/walker.urdf``) and the same physics settings run in every engine.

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

    ## Version history
    - v0: first release.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, backend: str = "mujoco", *, torque_scale_nm: float = 1.0,
                 reward: str = "original", goal_distance_m: float = 10.0,
                 fall_drop_m: float = 0.10, reset_noise_scale: float = 0.01,
                 physics: PhysicsConfig | dict | None = None,
                 urdf_path: str | Path = DEFAULT_URDF, render_mode: str | None = None,
                 render_width: int = 480, render_height: int = 270,
                 perturb: Perturbations | dict | None = None, **reward_weights: float) -> None:
        self.backend_name = check_backend_name(backend)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: valid are None and "
                             f"{', '.join(map(repr, self.metadata['render_modes']))}")
        for name, value in (("render_width", render_width), ("render_height", render_height)):
            if not (isinstance(value, int) and 64 <= value <= 4096):
                raise ValueError(f"{name} must be an integer in [64, 4096] pixels, got {value!r}")
        if not (is_number(torque_scale_nm) and torque_scale_nm > 0 and math.isfinite(torque_scale_nm)):
            raise ValueError(f"torque_scale_nm must be a positive number, got {torque_scale_nm!r}")
        _check_range("goal_distance_m", goal_distance_m, 0.0, MAX_GOAL_DISTANCE_M, "m", low_open=True)
        _check_range("reset_noise_scale", reset_noise_scale, 0.0, 1.0, "rad, rad/s")
        self.spec_ = load_spec(urdf_path)  # gym.Env.spec is the registration spec
        _check_range("fall_drop_m", fall_drop_m, 0.0, self.spec_.standing_height_m, "m", low_open=True,
                     high_open=True)
        efforts = [self.spec_.joints[j].effort for j in self.spec_.leg_joints]
        if torque_scale_nm > min(efforts):
            raise ValueError(f"torque_scale_nm {torque_scale_nm} exceeds the URDF's effort limit {min(efforts)} N m")
        self.physics = PhysicsConfig.from_dict(physics) if isinstance(physics, dict) else (physics or PhysicsConfig())
        self.perturb = Perturbations.from_dict(perturb) if isinstance(perturb, dict) else (perturb or Perturbations())
        # Disturbances cost step() one test when there are none.
        self._perturbed = self.perturb.any
        self._delayed: deque[tuple[float, float, float, float]] = deque()
        self._steps = 0
        self._push_step = int(round(self.perturb.push_at_s / self.physics.control_dt_s))
        self.rewards = RewardConfig.preset(reward, **reward_weights)
        self.reward_name = reward
        self.torque_scale_nm = float(torque_scale_nm)
        self.goal_distance_m = float(goal_distance_m)
        self.fall_drop_m = float(fall_drop_m)
        self.reset_noise_scale = float(reset_noise_scale)
        self.dt = self.physics.control_dt_s  # control period (s)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self.dt, 6)}
        self.render_mode = render_mode
        self._render_size = (render_width, render_height)
        # Rendering keeps the waist's trail (world x, z per step, from the reset) and the end of
        # the episode; None without a render_mode, so that step() pays one test for it.
        self._trail: list[tuple[float, float]] | None = None
        self._drawing = None
        self._ended = ""

        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (12,), np.float32)

        self.backend: Backend = make_backend(self.backend_name, self.spec_, self.physics)
        spec = self.spec_
        self._lower, self._upper = spec.lower_limits, spec.upper_limits
        self._x0, self._z0 = spec.waist_origin_m
        self._z_fall = spec.standing_height_m - self.fall_drop_m
        # The vertical slider's value that puts the feet of straight legs on the ground.
        self._q_stand = np.zeros(6)
        self._q_stand[1] = spec.standing_height_m - self._z0
        self._x = self._z = 0.0
        self._x_start = 0.0
        # Why step() refuses to go on ("" while an episode runs): no reset yet, a termination,
        # a divergence. Gymnasium's OrderEnforcing only knows about the first.
        self._ended_by = "no reset() yet"

    # -- state -------------------------------------------------------------------------
    @staticmethod
    def _observation(ql: list[float], vl: list[float], c_r: float, c_l: float,
                     vx: float, vz: float) -> np.ndarray:
        """The paper's 12 values, in its order, as a fresh float32 array (consecutive
        observations share no memory)."""
        return np.array((vx, vz, ql[2], vl[2], ql[3], vl[3], ql[4], vl[4], ql[5], vl[5], c_r, c_l),
                        np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        s = self.reset_noise_scale
        q, qd = self._q_stand.copy(), np.zeros(6)
        if s > 0:
            q[2:] = np.clip(self.np_random.uniform(-s, s, 4), self._lower, self._upper)
            qd[2:] = self.np_random.uniform(-s, s, 4)
        self.backend.set_state(q, qd)
        self._ended_by = ""
        q, qd, contacts = self.backend.read()
        if self._perturbed:
            self._steps = 0
            self._delayed = deque([(0.0, 0.0, 0.0, 0.0)] * self.perturb.action_delay_steps)
        self._x, self._z = self._x0 + float(q[0]), self._z0 + float(q[1])
        self._x_start = self._x
        if self.render_mode is not None:
            self._trail, self._ended = [(self._x, self._z)], ""
        ql, vl, (c_r, c_l) = q.tolist(), qd.tolist(), contacts.tolist()
        obs = self._observation(ql, vl, c_r, c_l, vl[0], vl[1])
        info = {"x_position": self._x, "z_position": self._z, "x_velocity": float(qd[0]),
                "z_velocity": float(qd[1]), "distance_m": 0.0,
                "contact_footR": bool(contacts[0]), "contact_footL": bool(contacts[1])}
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        # This is the hot path: plain Python floats for the 4 actions and the scalar terms
        # are several times cheaper than small numpy operations.
        if self._ended_by:
            raise gym.error.ResetNeeded(f"{self._ended_by}: call reset() before step()")
        if getattr(action, "shape", None) != (4,):
            try:  # a list or tuple of 4 numbers is an action too
                action = np.asarray(action, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"action must be 4 numbers (hipR, hipL, kneeR, kneeL), got {action!r}: {exc}") from None
            if action.shape != (4,):
                raise ValueError(f"action must have shape (4,) (hipR, hipL, kneeR, kneeL), got shape {action.shape}")
        a0, a1, a2, a3 = action.tolist()
        if not math.isfinite(a0 + a1 + a2 + a3) and not all(map(math.isfinite, (a0, a1, a2, a3))):
            raise ValueError(f"action must be finite, got {[a0, a1, a2, a3]}: refused, the state is unchanged")
        a = [-1.0 if v < -1.0 else 1.0 if v > 1.0 else v for v in (a0, a1, a2, a3)]  # clip
        s = self.torque_scale_nm
        torque = (a[0] * s, a[1] * s, a[2] * s, a[3] * s)
        if self._perturbed:
            torque = self._disturb(torque)
        self.backend.step(torque)
        q, qd, contacts = self.backend.read()
        ql, vl = q.tolist(), qd.tolist()
        x, z = self._x0 + ql[0], self._z0 + ql[1]
        if not math.isfinite(x + z + sum(vl)):  # NaN or inf anywhere in the state
            self._ended_by = "the simulation diverged"
            raise PhysicsDivergedError(
                f"{self.backend_name}: non-finite state after a step (q={ql}, qd={vl})")
        dt = self.dt
        dx, dz = x - self._x, z - self._z
        self._x, self._z = x, z
        vx, vz = dx / dt, dz / dt

        w = self.rewards
        distance = x - self._x_start
        fell = z < self._z_fall
        reached = distance >= self.goal_distance_m
        r_time = -w.time_penalty
        r_progress = w.progress_weight * dx if dx > w.progress_threshold_m else 0.0
        r_velocity = w.velocity_weight * vx
        r_ctrl = -w.ctrl_cost_weight * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2] + a[3] * a[3])
        r_fall = -w.fall_penalty if fell else 0.0
        r_goal = w.goal_bonus if reached and not fell else 0.0
        reward = r_time + r_progress + r_velocity + r_ctrl + r_fall + r_goal
        if self._trail is not None:
            self._trail.append((x, z))
            if (fell or reached) and not self._ended:
                from biped_bench.render.frame import end_badge  # Pillow only for an env that renders

                self._ended = end_badge("fell" if fell else "goal", (len(self._trail) - 1) * dt)

        c_r, c_l = contacts.tolist()
        obs = self._observation(ql, vl, c_r, c_l, vx, vz)
        if self._perturbed and self.perturb.obs_noise > 0:
            obs[:10] += self.np_random.normal(0.0, self.perturb.obs_noise, 10).astype(np.float32)
        info = {"x_position": x, "z_position": z, "x_velocity": vx, "z_velocity": vz,
                "distance_m": distance, "contact_footR": c_r > 0, "contact_footL": c_l > 0,
                "fell": fell, "reached_goal": reached,
                "reward_time": r_time, "reward_progress": r_progress, "reward_velocity": r_velocity,
                "reward_ctrl": r_ctrl, "reward_fall": r_fall, "reward_goal": r_goal}
        if fell or reached:
            self._ended_by = f"the episode ended ({'fell' if fell else 'reached the goal'})"
        return obs, reward, fell or reached, False, info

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
        self._perturbed = perturb.any
        self._push_step = int(round(perturb.push_at_s / self.dt))

    # -- disturbances (biped_bench.env.perturb) ----------------------------------------------
    def _disturb(self, torque: tuple[float, float, float, float]) -> tuple[float, ...]:
        """The torque that acts this step (N m): the one given ``action_delay_steps`` ago, plus
        noise; and the push, if this step starts at its time."""
        p = self.perturb
        if p.action_delay_steps:
            self._delayed.append(torque)
            torque = self._delayed.popleft()
        if p.torque_noise_nm > 0:
            torque = tuple(np.asarray(torque) + self.np_random.normal(0.0, p.torque_noise_nm, 4))
        if p.push_ns != 0.0 and self._steps == self._push_step:
            self.push(p.push_ns)
        self._steps += 1
        return torque

    def push(self, impulse_ns: float) -> None:
        """An impulse on the waist along +x (N s), now: the generalised velocities jump by
        M(q)^-1 J^T impulse, and the waist only translates, so J^T = (1, 0, 0, 0, 0, 0): the
        robot's forward momentum grows by exactly ``impulse_ns``."""
        q, qd, _ = self.backend.read()
        kick = np.zeros(6)
        kick[0] = impulse_ns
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
        from biped_bench.render.frame import FrameText, View, WalkerDrawing, draw_frame

        if self._drawing is None:
            self._drawing = WalkerDrawing(self.spec_)
        q, _, contacts = self.backend.read()
        width, height = self._render_size
        text = FrameText(status=self._ended)
        return draw_frame(self._drawing, q, contacts, (len(self._trail) - 1) * self.dt, np.asarray(self._trail),
                          step_s=self.dt, x_start_m=self._x_start, goal_distance_m=self.goal_distance_m,
                          view=View(width, height), text=text)

    # -- exact save and replay ---------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """A snapshot of the episode (engine state included) for :meth:`set_state`."""
        state = {"backend": self.backend.snapshot(), "x": self._x, "z": self._z, "x_start": self._x_start,
                 "ended_by": self._ended_by}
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
        self._x, self._z, self._x_start = state["x"], state["z"], state["x_start"]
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
