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
- Any RobotSpec (the walker, Hopper, Walker2d): Bullet's URDF loader reads <capsule>; the
  massless root links of Gymnasium's robots (mass 0) load and step as they are (mass matrix
  equal to MuJoCo's, less its armature, to 1e-15; a free fall exact to g); each link's friction
  is its pair value against the ground's 1; self-collision (``spec.self_collision``) is
  Bullet's URDF_USE_SELF_COLLISION, which leaves out each link and its parent.
- Joint damping (``spec.joints[j].damping``, none on the walker): Bullet's ``jointDamping``,
  a torque computed once per ``stepSimulation`` call from the velocity at its start and held
  for all its ``numSubSteps``. A damped robot is stepped one physics step per call (its
  torques set again before each), so that the damping follows each physics step.
- Armature (``spec.armature``, MuJoCo's rotor inertia) has no Bullet counterpart: it is left
  out (``loaded_model().notes`` says so). What that costs: Hopper's armature of 1 kg m^2 is
  89 % of the foot hinge's diagonal entry of MuJoCo's mass matrix (5 % of the whole, Frobenius);
  Walker2d's 0.01 kg m^2 is 15 % of its foot hinges' entry (0.1 % of the whole).
"""

from __future__ import annotations

import numpy as np


from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, quiet_c_output

with quiet_c_output():
    import pybullet as pb
from biped_bench.model.spec import RobotSpec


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

    def __init__(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        self._cid = pb.connect(pb.DIRECT)
        cid = self._cid
        # Joint damping is a torque Bullet computes once per stepSimulation call, from the
        # velocity at its start, and holds for all its numSubSteps: a damped robot steps each
        # physics step by its own call (see step), an undamped one (the walker) as before.
        self._damped = any(spec.joints[j].damping > 0 for j in spec.dof_joints)
        self._calls = physics.substeps if self._damped else 1
        pb.resetSimulation(physicsClientId=cid)
        pb.setGravity(0, 0, -physics.gravity_mps2, physicsClientId=cid)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=physics.control_dt_s / self._calls, numSubSteps=physics.substeps // self._calls,
            deterministicOverlappingPairs=1, physicsClientId=cid)
        if physics.solver is not None:  # None leaves Bullet's own default untouched, as before
            pb.setPhysicsEngineParameter(numSolverIterations=_SOLVER_ITERATIONS[physics.solver],
                                         physicsClientId=cid)
        half = physics.ground_half_extent_m
        ground_shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[half, half, 0.5],
                                               physicsClientId=cid)
        self._ground = pb.createMultiBody(0, ground_shape, basePosition=[0, 0, -0.5],
                                          physicsClientId=cid)
        # Self-collision: Bullet's default with this flag leaves out each link and its parent.
        flags = pb.URDF_USE_INERTIA_FROM_FILE | (pb.URDF_USE_SELF_COLLISION if spec.self_collision else 0)
        with quiet_c_output():
            self._robot = pb.loadURDF(str(spec.urdf_path), useFixedBase=True, flags=flags, physicsClientId=cid)
        robot = self._robot
        self._joint_index: dict[str, int] = {}
        self._link_index: dict[str, int] = {}
        self._joint_of_link: dict[int, str] = {}
        for i in range(pb.getNumJoints(robot, physicsClientId=cid)):
            info = pb.getJointInfo(robot, i, physicsClientId=cid)
            self._joint_index[info[1].decode()] = i
            self._link_index[info[12].decode()] = i
            self._joint_of_link[i] = info[1].decode()
        self._base_link = pb.getBodyInfo(robot, physicsClientId=cid)[0].decode()
        self._dof = [self._joint_index[j] for j in spec.dof_joints]
        self._legs = [self._joint_index[j] for j in spec.actuated_joints]
        self._feet = [self._link_index[f] for f in spec.contact_links]
        self._slot = {link: k for k, link in enumerate(self._feet)}  # link index -> contact flag
        # Bullet's generalised coordinates are its movable joints in index order;
        # _perm[k] is the Bullet coordinate of canonical coordinate k.
        movable = sorted(self._dof)
        self._perm = np.array([movable.index(j) for j in self._dof])
        self._set_dynamics(spec, physics)
        pb.setJointMotorControlArray(robot, self._dof, pb.VELOCITY_CONTROL,
                                     forces=[0.0] * len(self._dof), physicsClientId=cid)
        self._torque_mode = pb.TORQUE_CONTROL

    def _set_dynamics(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        """Friction, damping, restitution, mass scales and contact stiffness of every link."""
        cid, robot = self._cid, self._robot
        # Frictions multiply in Bullet: 1 on the ground times each link's pair value on the link.
        pb.changeDynamics(self._ground, -1, lateralFriction=1.0, restitution=0.0,
                          physicsClientId=cid)
        for link in range(-1, pb.getNumJoints(robot, physicsClientId=cid)):
            name = self._base_link if link < 0 else pb.getJointInfo(robot, link, physicsClientId=cid)[12].decode()
            joint = self._joint_of_link.get(link)
            damping = spec.joints[joint].damping if joint in spec.joints else 0.0
            pb.changeDynamics(robot, link, linearDamping=0.0, angularDamping=0.0,
                              jointDamping=damping, restitution=0.0,
                              lateralFriction=spec.friction_of(name, physics.friction), physicsClientId=cid)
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

    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        for j, qi, vi in zip(self._dof, q, qd):
            pb.resetJointState(self._robot, j, float(qi), float(vi), physicsClientId=self._cid)
        # Contact points are those of the last step: recompute them for the new state.
        pb.performCollisionDetection(physicsClientId=self._cid)

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        # Bullet clears the torques after each stepSimulation: a damped robot, stepped one
        # physics step per call, sets them again before each.
        for _ in range(self._calls):
            pb.setJointMotorControlArray(self._robot, self._legs, self._torque_mode,
                                         forces=list(torque_nm), physicsClientId=self._cid)
            pb.stepSimulation(physicsClientId=self._cid)

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        states = pb.getJointStates(self._robot, self._dof, physicsClientId=self._cid)
        q = np.array([s[0] for s in states])
        qd = np.array([s[1] for s in states])
        contacts = np.zeros(len(self._feet))
        slot = self._slot
        for point in pb.getContactPoints(self._robot, self._ground, physicsClientId=self._cid):
            if point[8] <= 0.0 and point[3] in slot:  # contactDistance: positive means a gap, not a contact
                contacts[slot[point[3]]] = 1.0
        return q, qd, contacts

    def snapshot(self) -> int:
        # An in-memory Bullet state (contact cache and warm starts included).
        return pb.saveState(physicsClientId=self._cid)

    def restore(self, snapshot: int) -> None:
        pb.restoreState(stateId=snapshot, physicsClientId=self._cid)
        pb.performCollisionDetection(physicsClientId=self._cid)

    def _to_bullet(self, x: np.ndarray) -> list[float]:
        out = np.empty(self.spec.n_dof)
        out[self._perm] = x
        return out.tolist()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self.set_state(q, np.zeros(self.spec.n_dof))
        full = np.array(pb.calculateMassMatrix(self._robot, self._to_bullet(q),
                                               physicsClientId=self._cid))
        return full[np.ix_(self._perm, self._perm)]

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self.set_state(q, qd)
        tau = np.array(pb.calculateInverseDynamics(
            self._robot, self._to_bullet(q), self._to_bullet(qd), [0.0] * self.spec.n_dof,
            physicsClientId=self._cid))
        return tau[self._perm]

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        pb.setGravity(*map(float, g_mps2), physicsClientId=self._cid)

    def raw_loop(self):
        cid, robot, ground, legs, dof, calls = self._cid, self._robot, self._ground, self._legs, self._dof, self._calls

        def step(tau: np.ndarray) -> None:
            for _ in range(calls):  # one call per control step, or per physics step for a damped robot
                pb.setJointMotorControlArray(robot, legs, pb.TORQUE_CONTROL, forces=tau.tolist(), physicsClientId=cid)
                pb.stepSimulation(physicsClientId=cid)
            pb.getJointStates(robot, dof, physicsClientId=cid)
            [p[3] for p in pb.getContactPoints(robot, ground, physicsClientId=cid) if p[8] <= 0]
        return step

    def _geometry(self) -> dict[str, str]:
        """Each link's collision shapes as Bullet holds them, in the link frame (m)."""
        cid, robot = self._cid, self._robot
        geoms = {}
        for name, i in self._link_index.items():
            # Bullet reports shape positions in the link's inertial frame: shift to the link frame.
            com = np.array(pb.getDynamicsInfo(robot, i, physicsClientId=cid)[3])
            for k, shape in enumerate(pb.getCollisionShapeData(robot, i, physicsClientId=cid)):
                kind = {pb.GEOM_SPHERE: "sphere", pb.GEOM_BOX: "box", pb.GEOM_CYLINDER: "cylinder",
                        pb.GEOM_CAPSULE: "capsule"}.get(shape[2], f"type {shape[2]}")
                # A capsule's size is (length, radius, 0): its axis along the shape frame's z.
                geoms[f"{name}_collision" if k == 0 else f"{name}_collision_{k}"] = (
                    f"{kind} size={np.round(shape[3], 6).tolist()} "
                    f"pos={np.round(np.array(shape[5]) + com, 6).tolist()} on {name}")
        geoms["ground"] = f"box half extents {self.physics.ground_half_extent_m} m, top at z=0"
        return geoms

    def loaded_model(self) -> LoadedModel:
        cid, robot = self._cid, self._robot
        masses, inertias, coms = {}, {}, {}
        for name, i in [(self._base_link, -1), *self._link_index.items()]:
            info = pb.getDynamicsInfo(robot, i, physicsClientId=cid)
            masses[name] = float(info[0])
            inertias[name] = tuple(float(v) for v in info[2])
            coms[name] = tuple(float(v) for v in info[3])
        limits = {}
        for j in self.spec.dof_joints:
            info = pb.getJointInfo(robot, self._joint_index[j], physicsClientId=cid)
            # Bullet marks an unlimited (URDF continuous) joint by lower > upper.
            limits[j] = (float(info[8]), float(info[9])) if info[8] <= info[9] else (-np.inf, np.inf)
        notes = ["contacts: Bullet's rigid multibody contacts (LCP, ERP default)",
                 "joint limits: Bullet's multibody limit constraints"]
        if self._damped:
            notes.append("joint damping: Bullet's jointDamping, one physics step per stepSimulation call "
                         "(explicit: the torque from each step's starting velocity)")
        if any(self.spec.armature.values()):
            notes.append("armature: none in Bullet: the rotor inertias "
                         f"{dict(self.spec.armature)} kg m^2 are left out of the mass matrix")
        return LoadedModel(
            engine=self.name, version=str(pb.getAPIVersion()),
            n_dof=len([i for i in self._joint_index.values()
                       if pb.getJointInfo(robot, i, physicsClientId=cid)[2] != pb.JOINT_FIXED]),
            link_mass_kg=masses, link_inertia_diag=inertias, link_com_m=coms, joint_limits=limits,
            contact_geometry=self._geometry(), notes=notes)

    def close(self) -> None:
        if getattr(self, "_cid", None) is not None:
            try:
                pb.disconnect(physicsClientId=self._cid)
            except pb.error:
                pass
            self._cid = None
