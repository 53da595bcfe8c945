"""biped-bench: one planar biped, three physics engines, one gymnasium env.

Importing this package registers the envs and imports no physics engine:

>>> import gymnasium as gym, biped_bench
>>> env = gym.make("BipedBench-v0", backend="dart")     # or "BipedBench-DART-v0"
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

__version__ = "0.1.0"

ENV_ID = "BipedBench-v0"
# One id per engine; the backend module is imported only when the env is made.
ENGINE_ENV_IDS = {
    "pybullet": "BipedBench-PyBullet-v0",
    "mujoco": "BipedBench-MuJoCo-v0",
    "dart": "BipedBench-DART-v0",
    "drake": "BipedBench-Drake-v0",  # registered always; made only where drake is installed
}

ROBOT_ENV_IDS = {"hopper": "BipedBench-Hopper-v0", "walker2d": "BipedBench-Walker2d-v0"}


def _register() -> None:
    from biped_bench.env.gym_env import MAX_EPISODE_STEPS

    entry = "biped_bench.env.gym_env:BipedBenchEnv"
    # The env passes gymnasium's and SB3's full check_env in the test suite, so the passive
    # checker wrapper (one more Python call on every step) is left out.
    common = {"entry_point": entry, "max_episode_steps": MAX_EPISODE_STEPS, "disable_env_checker": True}
    if ENV_ID not in registry:
        register(id=ENV_ID, **common)
    for backend, env_id in ENGINE_ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, kwargs={"backend": backend}, **common)
    # Gymnasium's robots, with their time limit (Hopper-v5's and Walker2d-v5's 1,000 steps).
    for robot, env_id in ROBOT_ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, kwargs={"robot": robot}, **{**common, "max_episode_steps": 1000})


_register()
