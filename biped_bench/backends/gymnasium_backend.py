"""Gymnasium's own env as an engine: the control that biped-bench's copy is measured against.

``--backend gymnasium`` runs a robot that names a ``reference_env`` (Hopper: ``Hopper-v5``,
Walker2d: ``Walker2d-v5``) on Gymnasium's env itself: its MJCF file, its MuJoCo model and data,
and its ``do_simulation`` (``mj_step`` for ``frame_skip`` steps, then ``mj_rnePostConstraint``).
Only the task (observation, reward, termination) is biped-bench's, and that equals Gymnasium's
step for step (``tests/test_gymnasium_equal.py``), so a policy trained here is a policy trained
on Gymnasium's env, and it is evaluated on the other engines like any other run.

Quirks handled:
- The torques the task gives (gear times action, N m) go back to actions (torque / gear): MuJoCo's
  motors multiply by the gear again, so the joint torque is the same to the last bit or one.
- Physics settings are Gymnasium's own (its XML's 2 ms step, RK4, contacts and frictions):
  a setting that differs from the robot's defaults is refused rather than silently ignored.
- Contacts are read as the MuJoCo backend reads them: a link touches the floor when one of its
  geoms is in ``data.contact`` with the floor geom.
"""

from __future__ import annotations

import mujoco
import numpy as np

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, PhysicsDivergedError
from biped_bench.backends.mujoco_backend import MujocoBackend
from biped_bench.model.spec import RobotSpec


class GymnasiumBackend(Backend):
    name = "gymnasium"
    SOLVERS = {"rk4": "Gymnasium's XML's integrator (the only option)"}
    DEFAULT_SOLVER = "rk4"
    fixed_physics = True  # Gymnasium's XML's physics: no setting of PhysicsConfig changes it

    def __init__(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        from biped_bench.model.robots import load_robot

        reference = _reference_env(spec)
        robot = load_robot(spec.name)
        expected = PhysicsConfig.from_dict(robot.physics_for("mujoco"))
        changed = [k for k in PhysicsConfig.field_names() if k != "solver" and getattr(physics, k) != getattr(expected, k)]
        if changed:
            raise ValueError(f"gymnasium: runs {reference} as Gymnasium ships it; physics settings cannot change "
                             f"({', '.join(f'{k}={getattr(physics, k)!r}' for k in changed)}): use the mujoco "
                             "backend for a changed physics")
        import gymnasium as gym

        self.env = gym.make(reference, reset_noise_scale=0.0).unwrapped
        self.model, self.data = self.env.model, self.env.data
        m = self.model
        self._qadr = np.array([m.joint(j).qposadr[0] for j in spec.dof_joints])
        self._vadr = np.array([m.joint(j).dofadr[0] for j in spec.dof_joints])
        self._gear = np.array([m.actuator_gear[m.actuator(_actuator_of(m, j)).id, 0] for j in spec.actuated_joints])
        self._floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        self._link_geoms = [{g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name == link}
                            for link in spec.contact_links]
        self._frame_skip = self.env.frame_skip
        self._link_of_geom = np.full(m.ngeom, -1)  # geom -> index of its contact link, or -1
        for k, geoms in enumerate(self._link_geoms):
            self._link_of_geom[list(geoms)] = k

    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        qpos, qvel = self.env.init_qpos.copy(), self.env.init_qvel.copy()
        qpos[self._qadr], qvel[self._vadr] = q, qd
        self.env.set_state(qpos, qvel)  # mj_resetData, the state, mj_forward: Gymnasium's reset

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        self.env.do_simulation(np.asarray(torque_nm, float) / self._gear, self._frame_skip)
        if not np.isfinite(self.data.qpos.sum() + self.data.qvel.sum()):
            raise PhysicsDivergedError("gymnasium: non-finite state")

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.data
        contacts = np.zeros(len(self._link_geoms))
        if d.ncon:  # the links whose geoms touch the floor, from MuJoCo's contact list (no Python loop)
            pair = d.contact.geom[:d.ncon]
            other = np.where(pair[:, 0] == self._floor, pair[:, 1], np.where(pair[:, 1] == self._floor, pair[:, 0], -1))
            links = self._link_of_geom[other[other >= 0]]
            contacts[links[links >= 0]] = 1.0
        return d.qpos[self._qadr], d.qvel[self._vadr], contacts

    # The state, the mass matrix and the bias forces are read as the MuJoCo backend reads them
    # (the same attribute names: model, data, _vadr).
    snapshot = MujocoBackend.snapshot
    restore = MujocoBackend.restore
    mass_matrix = MujocoBackend.mass_matrix
    bias_forces = MujocoBackend.bias_forces

    def raw_loop(self):
        env, gear, n = self.env, self._gear, self._frame_skip
        d, qadr, vadr = self.data, self._qadr, self._vadr

        def step(tau: np.ndarray) -> None:
            env.do_simulation(tau / gear, n)
            d.qpos[qadr], d.qvel[vadr], d.contact
        return step

    def loaded_model(self) -> LoadedModel:
        m = self.model
        geoms = {m.geom(g).name: f"{mujoco.mjtGeom(m.geom_type[g]).name.removeprefix('mjGEOM_').lower()} "
                                 f"size={np.round(m.geom_size[g], 6).tolist()} on {m.body(m.geom_bodyid[g]).name}"
                 for g in range(m.ngeom)}
        limits = {j: (tuple(float(v) for v in m.joint(j).range) if m.jnt_limited[m.joint(j).id] else (-np.inf, np.inf))
                  for j in self.spec.dof_joints}
        return LoadedModel(
            engine=self.name, version=f"gymnasium {__import__('gymnasium').__version__}, mujoco {mujoco.__version__}",
            n_dof=m.nv, link_mass_kg={m.body(i).name: float(m.body_mass[i]) for i in range(1, m.nbody)},
            link_inertia_diag={m.body(i).name: tuple(float(v) for v in m.body_inertia[i]) for i in range(1, m.nbody)},
            joint_limits=limits, contact_geometry=geoms,
            link_com_m={m.body(i).name: tuple(float(v) for v in m.body_ipos[i]) for i in range(1, m.nbody)},
            notes=[f"Gymnasium's own {_reference_env(self.spec)} (its XML, model and do_simulation); "
                   "link inertias are principal moments in MuJoCo's body frames"])

    def close(self) -> None:
        env = getattr(self, "env", None)
        if env is not None:
            env.close()
            self.env = None


def _reference_env(spec: RobotSpec) -> str:
    """The Gymnasium env a robot copies; ValueError for one that copies none (the walker)."""
    from biped_bench.model.robots import load_robot

    try:
        robot = load_robot(spec.name)
    except ValueError:
        robot = None
    if robot is None or robot.reference_env is None or robot.urdf_path != spec.urdf_path:
        raise ValueError(f"gymnasium: robot {spec.name!r} copies no Gymnasium env (only robots with a "
                         "reference_env, hopper and walker2d, run on Gymnasium's own)")
    return robot.reference_env


def _actuator_of(model: mujoco.MjModel, joint: str) -> int:
    """The id of the actuator that drives ``joint``."""
    jid = model.joint(joint).id
    return next(a for a in range(model.nu) if model.actuator_trnid[a, 0] == jid)
