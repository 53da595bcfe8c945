"""Toy engines for biped-bench's plugin tests: MuJoCo's backend under other names."""

from __future__ import annotations

import numpy as np

from biped_bench.backends.mujoco_backend import MujocoBackend


class MujocoCopy(MujocoBackend):
    """MuJoCo, registered by another package. A plugin declares what its engine can do as the
    built-in backends do, in class attributes: these inherit MuJoCo's (``contact_timeconst``)."""

    name = "mujoco-copy"


class HeavyWaist(MujocoBackend):
    """MuJoCo with the waist 10 % heavier than the URDF says (a wrong model)."""

    name = "heavy-waist"

    def __init__(self, spec, physics) -> None:
        super().__init__(spec, physics)
        waist = self.model.body("waist").id
        self.model.body_mass[waist] *= 1.1
        self.model.body_inertia[waist] *= 1.1


class SwappedHips(MujocoBackend):
    """MuJoCo that applies the right hip's torque to the left hip and back (a joint order bug)."""

    name = "swapped-hips"

    def step(self, torque_nm) -> None:
        tau = np.asarray(torque_nm, dtype=float)
        super().step(tau[[1, 0, 2, 3]])
