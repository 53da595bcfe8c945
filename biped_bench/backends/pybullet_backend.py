"""PyBullet backend: the URDF loaded as a fixed-base multibody on a ground plane.

Quirks handled:
- Inertias are taken from the file (``URDF_USE_INERTIA_FROM_FILE``), not recomputed from
  the collision shapes.
- Every 1-DOF joint starts with a locking velocity motor: all are switched off.
- Torque commands are cleared after every ``stepSimulation``: one call with
  ``fixedTimeStep = control period`` and ``numSubSteps = substeps`` applies the torque
  to every 1 ms substep.
- Defaults changed: gravity (0), time step (1/240 s), lateral friction (0.5, and the two
  bodies' frictions multiply), link damping (0.04).
- Contact points with a positive distance (gaps) are not contacts.
- Every call names its physics client, so several backends can live in one process.
- Solver options (``PhysicsConfig.solver``): the iterations of Bullet's constraint solver
  (``numSolverIterations``, which this backend never set before: Bullet's default, 50).
"""

from __future__ import annotations

import numpy as np


from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, quiet_c_output

with quiet_c_output():
    import pybullet as pb
from biped_bench.model.spec import WalkerSpec


# Solver option -> numSolverIterations of Bullet's sequential-impulse (PGS) constraint solver.
_SOLVER_ITERATIONS: dict[str, int] = {"iterations-50": 50, "iterations-10": 10, "iterations-200": 200}


class PybulletBackend(Backend):
    name = "pybullet"
    SOLVERS = {
        "iterations-50": "constraint solver with 50 iterations per step (Bullet's default)",
        "iterations-10": "constraint solver with 10 iterations per step (faster, looser contacts and limits)",
        "iterations-200": "constraint solver with 200 iterations per step (slower, closer to converged)",
    }
    DEFAULT_SOLVER = "iterations-50"
    contact_timeconst = True  # contactStiffness and contactDamping, with every solver option

    def __init__(self, spec: WalkerSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        self._cid = pb.connect(pb.DIRECT)
        cid = self._cid
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -physics.gravity_mps2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=physics.control_dt_s, numSubSteps=physics.substeps,
            deterministicOverlappingPairs=1, physicsClientId=cid)
        if physics.solver is not None:  # None leaves Bullet's own default untouched, as before
            pb.setPhysicsEngineParameter(numSolverIterations=_SOLVER_ITERATIONS[physics.solver],
                                         physicsClientId=cid)
        half = physics.ground_half_extent_m
        ground_shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half, half, 0.5],
                                               physicsClientId=cid)
        self._ground = pb.createMultiBody(0, ground_shape, basePosition=[0, 0, -0.5],
                                          physicsClientId=cid)
        with quiet_c_output():
            self._robot = pb.loadURDF(str(spec.urdf_path), useFixedBase=True,
                                      flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)
        robot = self._robot
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {}
        for i in range(pb.getNumJoints(robot, physicsClientId=cid)):
            info = pb.getJointInfo(robot, i, physicsClientId=cid)
            self._joint_index[info[1].decode()] = i
            self._link_index[info[12].decode()] = i
        self._base_link = pb.getBodyInfo(robot, physicsClientId=cid)[0].decode()
        self._dof = [self._joint_index[j] for j in spec.dof_joints]
        self._legs = [self._joint_index[j] for j in spec.leg_joints]
        self._feet = [self._link_index[f] for f in spec.foot_links]
        # Bullet's generalised coordinates are its movable joints in index order;
        # _perm[k] is the Bullet coordinate of canonical coordinate k.
        movable = sorted(self._dof)
        self._perm = np.array([movable.index(j) for j in self._dof])
        # Frictions multiply in Bullet: 1 on the ground times the configured value on the feet.
        pb.changeDynamics(self._ground, -1, lateralFriction=1.0, restitution=0.0,
                          physicsClientId=cid)
        for link in range(-1, pb.getNumJoints(robot, physicsClientId=cid)):
            pb.changeDynamics(robot, link, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=0.0, restitution=0.0,
                              lateralFriction=physics.friction, physicsClientId=cid)
        for name, scale in physics.link_mass_scales(spec).items():
            if scale != 1.0:
                link = self._link_index[name]
                info = pb.getDynamicsInfo(robot, link, physicsClientId=cid)
                pb.changeDynamics(robot, link, mass=info[0] * scale,
                                  localInertiaDiagonal=[v * scale for v in info[2]], physicsClientId=cid)
        timeconst = physics.contact_timeconst_s
        if timeconst is not None:
            # A spring and damper per kilogram of robot equal to MuJoCo's solref (timeconst,
            # dampratio 1): k / m = 1 / tc^2, b / m = 2 / tc (Bullet's contacts are rigid otherwise).
            m = physics.robot_mass_kg(spec)
            for name in spec.colliding_links:
                pb.changeDynamics(robot, self._link_index[name], contactStiffness=m / timeconst ** 2,
                                  contactDamping=2.0 * m / timeconst, physicsClientId=cid)
        pb.setJointMotorControlArray(robot, self._dof, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * len(self._dof), physicsClientId=cid)
        self._torque_mode = pb.TORQUE_CONTROL

    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        for j, qi, vi in zip(self._dof, q, qd):
            pb.resetJointState(self._robot, j, float(qi), float(vi), physicsClientId=self._cid)
        # Contact points are those of the last step: recompute them for the new state.
        pb.performCollisionDetection(physicsClientId=self._cid)

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        pb.setJointMotorControlArray(self._robot, self._legs, self._torque_mode,
                                     forces=list(torque_nm), physicsClientId=self._cid)
        pb.stepSimulation(physicsClientId=self._cid)

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        states = pb.getJointStates(self._robot, self._dof, physicsClientId=self._cid)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        contacts = np.zeros(2)
        for point in pb.getContactPoints(self._robot, self._ground, physicsClientId=self._cid):
            if point[8] <= 0.0:  # contactDistance: positive means a gap, not a contact
                link = point[3]
                if link == self._feet[0]:
                    contacts[0] = 1.0
                elif link == self._feet[1]:
                    contacts[1] = 1.0
        return q, qd, contacts

    def snapshot(self) -> int:
        # An in-memory Bullet state (contact cache and warm starts included).
        return pb.saveState(physicsClientId=self._cid)

    def restore(self, snapshot: int) -> None:
        pb.restoreState(stateId=snapshot, physicsClientId=self._cid)
        pb.performCollisionDetection(physicsClientId=self._cid)

    def _to_bullet(self, x: np.ndarray) -> list[float]:
        out = np.empty(6)
        out[self._perm] = x
        return out.tolist()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self.set_state(q, np.zeros(6))
        full = np.array(pb.calculateMassMatrix(self._robot, self._to_bullet(q),
                                               physicsClientId=self._cid))
        return full[np.ix_(self._perm, self._perm)]

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self.set_state(q, qd)
        tau = np.array(pb.calculateInverseDynamics(
            self._robot, self._to_bullet(q), self._to_bullet(qd), [0.0] * 6,
            physicsClientId=self._cid))
        return tau[self._perm]

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        pb.setGravity(*map(float, g_mps2), physicsClientId=self._cid)

    def raw_loop(self):
        cid, robot, ground, legs, dof = self._cid, self._robot, self._ground, self._legs, self._dof

        def step(tau: np.ndarray) -> None:
            pb.setJointMotorControlArray(robot, legs, pb.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid)
            pb.stepSimulation(physicsClientId=cid)
            pb.getJointStates(robot, dof, physicsClientId=cid)
            [p[3] for p in pb.getContactPoints(robot, ground, physicsClientId=cid) if p[8] <= 0]
        return step

    def loaded_model(self) -> LoadedModel:
        cid, robot = self._cid, self._robot
        masses, inertias, coms, geoms = {}, {}, {}, {}
        for name, i in [(self._base_link, -1), *self._link_index.items()]:
            info = pb.getDynamicsInfo(robot, i, physicsClientId=cid)
            masses[name] = float(info[0])
            inertias[name] = tuple(float(v) for v in info[2])
            coms[name] = tuple(float(v) for v in info[3])
        for name, i in self._link_index.items():
            # Bullet reports shape positions in the link's inertial frame: shift to the link frame.
            com = np.array(pb.getDynamicsInfo(robot, i, physicsClientId=cid)[3])
            for shape in pb.getCollisionShapeData(robot, i, physicsClientId=cid):
                kind = {pb.GEOM_SPHERE: "sphere", pb.GEOM_BOX: "box",
                        pb.GEOM_CYLINDER: "cylinder"}.get(shape[2], f"type {shape[2]}")
                geoms[f"{name}_collision"] = (
                    f"{kind} size={np.round(shape[3], 6).tolist()} "
                    f"pos={np.round(np.array(shape[5]) + com, 6).tolist()} on {name}")
        geoms["ground"] = f"box half extents {self.physics.ground_half_extent_m} m, top at z=0"
        limits = {}
        for j in self.spec.dof_joints:
            info = pb.getJointInfo(robot, self._joint_index[j], physicsClientId=cid)
            limits[j] = (float(info[8]), float(info[9]))
        return LoadedModel(
            engine=self.name, version=str(pb.getAPIVersion()),
            n_dof=len([i for i in self._joint_index.values()
                       if pb.getJointInfo(robot, i, physicsClientId=cid)[2] != pb.JOINT_FIXED]),
            link_mass_kg=masses, link_inertia_diag=inertias, link_com_m=coms, joint_limits=limits,
            contact_geometry=geoms,
            notes=["contacts: Bullet's rigid multibody contacts (LCP, ERP default)",
                   "joint limits: Bullet's multibody limit constraints"])

    def close(self) -> None:
        if getattr(self, "_cid", None) is not None:
            try:
                pb.disconnect(physicsClientId=self._cid)
            except pb.error:
                pass
            self._cid = None
