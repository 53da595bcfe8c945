"""The environment layer: the gymnasium env (:mod:`.gym_env`), an adapter between gymnasium, one
engine's backend and one task (:mod:`.task`: observation, reward, termination, starting state);
its disturbances (:mod:`.perturb`) and per-episode physics randomisation (:mod:`.randomize`)."""
