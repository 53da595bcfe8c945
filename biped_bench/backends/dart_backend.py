"""DART backend (dartpy 6.x): the URDF parsed by DartLoader, on a welded ground box.

Quirks handled:
- The URDF keeps a ``world`` link with a fixed joint, so the root is welded, not free.
- Joint limits are loaded but not enforced by default: enforcement is switched on. That
  also enforces the URDF's velocity limits (7 rad/s) as constraints, which neither PyBullet
  nor MuJoCo does (nor Gazebo's physics): DART's velocity limits are lifted so that all
  three engines run the same dynamics.
- ``World.step()`` clears applied forces: torques are set once per control step and the
  substeps run with ``step(False)``, which keeps them.
- Resting skeletons fall asleep after 0.5 s and then report no contacts: deactivation is off.
- The ground is a welded skeleton with a box shape; FCL (the default detector) is kept, made
  anew at every set_state and control step: its broad phase's history changes the
  order of the contacts, and so the LCP's answer (see ``_fresh_collision_detector``).
- Solver options (``PhysicsConfig.solver``): the boxed-LCP solver of contacts and limits.
  DART's default, kept for None, is Dantzig's pivoting solver with PGS as its fallback.
- FCL's contacts depend on the process's memory layout: two DART envs in one process, the
  same seed and actions, parted (3.5e-18 at step 146 of 400 seeded random actions, 0.055 m
  later) when the other env stepped, reset or merely made FCL detectors in between; a fresh
  detector's objects land at other addresses, and FCL's broad phase orders what it reports
  by them. ``solver="dantzig-dart-detector"`` swaps FCL for DART's own detector (analytic
  sphere-box, every pair in a fixed order), with which no neighbour changed a thing, at the
  same speed; FCL stays the default because every DART result so far was made with it
  (``benchmarks/neighbours.py`` measures both).
"""

from __future__ import annotations

import dartpy as dart
import numpy as np

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig
from biped_bench.model.spec import WalkerSpec


class DartBackend(Backend):
    name = "dart"
    SOLVERS = {
        "dantzig": "Dantzig's pivoting boxed-LCP solver, PGS as fallback (DART's default)",
        "pgs": "projected Gauss-Seidel boxed-LCP solver first (DART's default options), Dantzig where it fails",
        "dantzig-dart-detector": "Dantzig's solver, PGS as fallback, with DART's own collision detector instead "
                                 "of FCL: contacts that do not depend on what else the process allocated",
    }
    DEFAULT_SOLVER = "dantzig"
    contact_timeconst = False  # rigid contact constraints: no stiffness or time constant to set

    def __init__(self, spec: WalkerSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        if physics.contact_timeconst_s is not None:
            raise ValueError("dart: contact_timeconst_s is not available: DART's contacts are rigid constraints "
                             "with no stiffness or time constant to set (it is for pybullet, mujoco and drake)")
        world = self._make_world(physics)
        robot = self._load_robot(spec, physics)
        ground = self._make_ground(physics)
        world.addSkeleton(robot)
        world.addSkeleton(ground)
        self.world, self.robot, self.ground = world, robot, ground
        self._dof = np.array([robot.getJoint(j).getIndexInSkeleton(0) for j in spec.dof_joints])
        self._legs = self._dof[2:]
        self._feet = [robot.getBodyNode(f) for f in spec.foot_links]
        self._forces = np.zeros(robot.getNumDofs())
        self._nstep = physics.substeps
        self._collision_option = dart.collision.CollisionOption()
        self._reset_contacts: dart.collision.CollisionResult | None = None
        self._held_contacts: np.ndarray | None = None  # a restored snapshot's, until the next step

    def _make_world(self, physics: PhysicsConfig) -> "dart.simulation.World":
        """The world: gravity, time step, the LCP solver pair and collision detector the solver
        option names, and no deactivation."""
        world = dart.simulation.World()
        world.setGravity([0.0, 0.0, -physics.gravity_mps2])
        world.setTimeStep(physics.dt_s)
        if physics.solver == "pgs":  # None and "dantzig" keep DART's default solver pair untouched
            # PGS first, Dantzig where PGS has not converged (PGS alone zeroes the impulses of
            # every step it fails, and it fails often here: the walker fell through the floor).
            # dartpy cannot construct either solver: the world's own pair is swapped (the
            # fallback dropped first: DART ignores a primary equal to its secondary).
            solver = world.getConstraintSolver()
            dantzig, pgs = solver.getBoxedLcpSolver(), solver.getSecondaryBoxedLcpSolver()
            solver.setSecondaryBoxedLcpSolver(None)
            solver.setBoxedLcpSolver(pgs)
            solver.setSecondaryBoxedLcpSolver(dantzig)
        # FCL, made anew at every set_state and control step (see _fresh_collision_detector), or
        # DART's own detector, made once: it keeps no history between queries.
        self._own_detector = physics.solver == "dantzig-dart-detector"
        if self._own_detector:
            world.getConstraintSolver().setCollisionDetector(dart.collision.DARTCollisionDetector())
        sleep = world.getDeactivationOptions()
        sleep.mEnabled = False
        world.setDeactivationOptions(sleep)
        return world

    @staticmethod
    def _load_robot(spec: WalkerSpec, physics: PhysicsConfig) -> "dart.dynamics.Skeleton":
        """The URDF's skeleton: limits enforced (velocity limits lifted), no joint damping, friction
        or springs, the configured friction on every shape, the links' masses scaled."""
        robot = dart.utils.DartLoader().parseSkeleton(str(spec.urdf_path))
        if robot is None:
            raise RuntimeError(f"DART could not parse {spec.urdf_path}")
        robot.disableSelfCollisionCheck()  # robot-ground contacts only
        for name in spec.dof_joints:
            joint = robot.getJoint(name)
            joint.setLimitEnforcement(True)
            joint.setVelocityLowerLimit(0, -np.inf)
            joint.setVelocityUpperLimit(0, np.inf)
        for i in range(robot.getNumDofs()):
            dof = robot.getDof(i)
            dof.setDampingCoefficient(0.0)
            dof.setCoulombFriction(0.0)
            dof.setSpringStiffness(0.0)
        for bn in robot.getBodyNodes():
            for sn in bn.getShapeNodes():
                if sn.hasDynamicsAspect():
                    # DART combines frictions with min(): both sides get the configured value.
                    sn.getDynamicsAspect().setFrictionCoeff(physics.friction)
                    sn.getDynamicsAspect().setRestitutionCoeff(0.0)
        for name, scale in physics.link_mass_scales(spec).items():
            if scale != 1.0:
                bn = robot.getBodyNode(name)
                inertia = bn.getInertia()
                inertia.setMass(inertia.getMass() * scale)
                inertia.setMoment(np.asarray(inertia.getMoment()) * scale)
                bn.setInertia(inertia)
        return robot

    @staticmethod
    def _make_ground(physics: PhysicsConfig) -> "dart.dynamics.Skeleton":
        """A welded box of half extent ``ground_half_extent_m``, 1 m thick, top face at z = 0."""
        ground = dart.dynamics.Skeleton("ground")
        _, body = ground.createWeldJointAndBodyNodePair()
        half = physics.ground_half_extent_m
        box = dart.dynamics.BoxShape([2 * half, 2 * half, 1.0])
        node = body.createShapeNode(box)
        node.createCollisionAspect()
        node.createDynamicsAspect()
        node.getDynamicsAspect().setFrictionCoeff(physics.friction)
        node.getDynamicsAspect().setRestitutionCoeff(0.0)
        tf = dart.math.Isometry3()
        tf.set_translation([0.0, 0.0, -0.5])  # top face at z = 0
        node.setRelativeTransform(tf)
        return ground

    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        n = self.robot.getNumDofs()
        pos, vel = np.zeros(n), np.zeros(n)
        pos[self._dof], vel[self._dof] = q, qd
        self.robot.setPositions(pos)
        self.robot.setVelocities(vel)
        self.robot.resetAccelerations()
        self.robot.clearConstraintImpulses()
        self.world.setTime(0.0)
        self._fresh_collision_detector()
        self._held_contacts = None
        # The last step's contacts are stale now: check collisions at the new state, as the
        # other engines do on reset.
        self._reset_contacts = dart.collision.CollisionResult()
        self.world.checkCollision(self._collision_option, self._reset_contacts)

    def _fresh_collision_detector(self) -> None:
        """A new FCL detector (and collision group) for the world, at every set_state and control
        step, so that what follows depends only on the state: FCL's broad phase
        keeps a tree of the shapes' bounding boxes that changes as they move, the order in which
        it reports contacts depends on that history, and DART's LCP solves them in that order.
        With the hips and knees colliding as well as the feet, a backend that had been set to
        other states (a mass matrix at a random pose, a fall) ran the same torques from the same
        state 1e-3 rad apart from a fresh one within 0.5 s, and a restored snapshot did not
        replay. It costs about 14 % of a control step (benchmarks/link_collisions.py has the
        cost of the spheres with it). Nothing to renew for DART's own detector."""
        if not self._own_detector:
            self.world.getConstraintSolver().setCollisionDetector(dart.collision.FCLCollisionDetector())

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        self._forces[self._legs] = torque_nm
        self.robot.setForces(self._forces)
        self._fresh_collision_detector()  # each control step from the same start: exact replay
        step = self.world.step
        for _ in range(self._nstep):
            step(False)  # keep the applied forces for every substep
        self._reset_contacts = self._held_contacts = None

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = self.robot.getPositions()[self._dof]
        qd = self.robot.getVelocities()[self._dof]
        if self._held_contacts is not None:
            return q, qd, self._held_contacts.copy()
        result = self._reset_contacts or self.world.getLastCollisionResult()
        contacts = np.array([float(result.inCollision(self._feet[0])),
                             float(result.inCollision(self._feet[1]))])
        return q, qd, contacts

    def snapshot(self) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
        # The foot contacts as read now (the world's last collision result moves on with it).
        return (self.robot.getPositions().copy(), self.robot.getVelocities().copy(),
                self.world.getTime(), self.read()[2])

    def restore(self, snapshot: tuple) -> None:
        pos, vel, time_s, contacts = snapshot
        self.robot.setPositions(pos)
        self.robot.setVelocities(vel)
        self.robot.resetAccelerations()
        self.robot.clearConstraintImpulses()
        self.world.setTime(time_s)
        # The saved contacts until the next step. No collision check here: one at the restored
        # state moved the replay's first step by 1e-7 (the next step makes a fresh detector anyway).
        self._held_contacts = np.array(contacts, dtype=float)

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self.set_state(q, np.zeros(6))
        return np.asarray(self.robot.getMassMatrix())[np.ix_(self._dof, self._dof)]

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self.set_state(q, qd)
        return np.asarray(self.robot.getCoriolisAndGravityForces())[self._dof]

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        self.world.setGravity([float(v) for v in g_mps2])

    def raw_loop(self):
        world, robot, feet, legs, n = self.world, self.robot, self._feet, self._legs, self._nstep
        forces = np.zeros(robot.getNumDofs())
        solver, detector = world.getConstraintSolver(), dart.collision.FCLCollisionDetector
        fresh = not self._own_detector

        def step(tau: np.ndarray) -> None:
            forces[legs] = tau
            robot.setForces(forces)
            if fresh:
                solver.setCollisionDetector(detector())  # as the backend does: the same motion
            for _ in range(n):
                world.step(False)
            robot.getPositions(), robot.getVelocities()
            result = world.getLastCollisionResult()
            result.inCollision(feet[0]), result.inCollision(feet[1])
        return step

    def loaded_model(self) -> LoadedModel:
        masses, inertias, coms, geoms = {}, {}, {}, {}
        for bn in self.robot.getBodyNodes():
            masses[bn.getName()] = float(bn.getMass())
            coms[bn.getName()] = tuple(float(v) for v in np.asarray(bn.getLocalCOM()))
            inertia = np.asarray(bn.getInertia().getMoment())
            inertias[bn.getName()] = tuple(float(v) for v in np.diag(inertia))
            for sn in bn.getShapeNodes():
                shape = sn.getShape()
                if isinstance(shape, dart.dynamics.SphereShape):
                    desc = f"sphere size=[{shape.getRadius():g}]"
                else:
                    desc = type(shape).__name__
                pos = np.round(np.asarray(sn.getRelativeTranslation()), 6).tolist()
                geoms[sn.getName()] = f"{desc} pos={pos} on {bn.getName()}"
        geoms["ground"] = f"box half extents {self.physics.ground_half_extent_m} m, top at z=0"
        limits = {j: (float(self.robot.getJoint(j).getPositionLowerLimit(0)),
                      float(self.robot.getJoint(j).getPositionUpperLimit(0)))
                  for j in self.spec.dof_joints}
        return LoadedModel(
            engine=self.name, version=getattr(dart, "__version__", "6"),
            n_dof=int(self.robot.getNumDofs()), link_mass_kg=masses,
            link_inertia_diag=inertias, link_com_m=coms, joint_limits=limits, contact_geometry=geoms,
            notes=[f"contacts: DART boxed-LCP rigid contacts, {'DART' if self._own_detector else 'FCL'} detector",
                   "joint limits: DART joint-limit constraints (setLimitEnforcement)"])
