"""The environment layer: the gymnasium env (:mod:`.gym_env`) over one engine, its disturbances
(:mod:`.perturb`) and per-episode physics randomisation (:mod:`.randomize`)."""
