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
- Capsules (Hopper, Walker2d): DartLoader parses URDF with urdfdom, which fails on
  <capsule> ("Unknown geometry type 'capsule'") and drops the link's collision shape, and
  DART's CapsuleShape is one FCL does not have (it puts a sphere of 0.1 m in its place). The
  URDF is loaded with its capsule collisions cut from the text, and each capsule added from
  ``spec.shapes`` as a cylinder with a sphere at each end: the capsule's surface exactly, in
  shapes FCL has. DART's own detector has no cylinder: solver "dantzig-dart-detector" is
  refused for such a robot. The set_state contact check uses the constraint solver's filter
  there (unfiltered, one capsule's cylinder and spheres touch each other).
- Massless links (Gymnasium's root links, mass 0 on purpose): DART warns of each while
  parsing (that output is silenced; the shapes are counted instead) but steps them correctly:
  mass matrix equal to MuJoCo's, less its armature, to 1e-15; a free fall exact to g.
- Friction: DART takes the smaller of two bodies' frictions: each link's shapes get its pair
  value with the ground (``spec.friction_of``), the ground the largest of those.
- Joint damping: DART's DOF damping coefficients from the URDF (``spec.joints[j].damping``;
  none on the walker), which DART integrates implicitly. Self-collision
  (``spec.self_collision``): DART's self-collision check without adjacent bodies; the
  contact flags then count contacts with the ground only.
- Armature (``spec.armature``, MuJoCo's rotor inertia): DART 6 has none; it is left out
  (``loaded_model().notes``). Hopper's 1 kg m^2 is 89 % of the foot hinge's diagonal entry of
  MuJoCo's mass matrix; Walker2d's 0.01 kg m^2 15 % of its feet's.
"""

from __future__ import annotations

import re

import dartpy as dart
import numpy as np

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, quiet_c_output
from biped_bench.model.spec import RobotSpec, ShapeSpec

# A URDF <collision> element whose geometry is a <capsule>, which urdfdom cannot read.
_CAPSULE_COLLISION = re.compile(r"\s*<collision\b(?:(?!</collision>).)*?<capsule\b.*?</collision>", re.S)


def _rotation(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF's rotation of roll, pitch, yaw (rad): Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, cp, cy), (sr, sp, sy) = np.cos(rpy), np.sin(rpy)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def _add_capsule(bn: "dart.dynamics.BodyNode", shape: ShapeSpec, name: str) -> None:
    """A URDF capsule on ``bn`` as a cylinder and a sphere at each end: exactly the capsule's
    surface, in shapes FCL has (DART's CapsuleShape it has not: it puts a sphere of 0.1 m in
    its place). The cylinder's axis is its frame's z, as the capsule's is in URDF."""
    tf = dart.math.Isometry3()
    tf.set_rotation(_rotation(shape.rpy))
    tf.set_translation(list(shape.origin_m))
    parts = [(dart.dynamics.CylinderShape(shape.radius_m, shape.length_m), f"{name}_cylinder", tf)]
    for k, end in enumerate(shape.end_points()):
        at = dart.math.Isometry3()
        at.set_translation(end.tolist())
        parts.append((dart.dynamics.SphereShape(shape.radius_m), f"{name}_end{k}", at))
    for geometry, node_name, where in parts:
        node = bn.createShapeNode(geometry, node_name)
        node.createCollisionAspect()
        node.createDynamicsAspect()
        node.setRelativeTransform(where)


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

    def __init__(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        if physics.contact_timeconst_s is not None:
            raise ValueError("dart: contact_timeconst_s is not available: DART's contacts are rigid constraints "
                             "with no stiffness or time constant to set (it is for pybullet, mujoco and drake)")
        self._capsules = any(sh.kind == "capsule" for link in spec.links.values() for sh in link.shapes)
        if self._capsules and physics.solver == "dantzig-dart-detector":
            raise ValueError(f"dart: solver 'dantzig-dart-detector' cannot run {spec.name}: DART's own collision "
                             "detector has no capsules (use 'dantzig' or 'pgs', with FCL)")
        world = self._make_world(physics)
        robot = self._load_robot(spec, physics)
        # DART takes the smaller of two frictions: the ground gets the largest link's, so that
        # each link-ground pair has that link's value (the walker's: physics.friction).
        ground = self._make_ground(physics, max([spec.friction_of(link, physics.friction)
                                                 for link in spec.colliding_links] or [physics.friction]))
        world.addSkeleton(robot)
        world.addSkeleton(ground)
        self.world, self.robot, self.ground = world, robot, ground
        self._dof = np.array([robot.getJoint(j).getIndexInSkeleton(0) for j in spec.dof_joints])
        self._legs = np.array([robot.getJoint(j).getIndexInSkeleton(0) for j in spec.actuated_joints])
        self._feet = [robot.getBodyNode(f) for f in spec.contact_links]
        # With self-collision on, a contact link's collision may be with another link: contacts
        # are then read pair by pair (robot shape node name -> contact flag), not per body.
        self._self_collision = spec.self_collision
        self._foot_shapes = {sn.getName(): k for k, bn in enumerate(self._feet) for sn in bn.getShapeNodes()}
        self._forces = np.zeros(robot.getNumDofs())
        self._nstep = physics.substeps
        # The set_state check with the solver's own filter where the robot has capsules: without
        # it, the cylinder and end spheres of one capsule report contacts with each other (the
        # walker's has none, and keeps the unfiltered option it always had).
        self._collision_option = (world.getConstraintSolver().getCollisionOption() if self._capsules
                                  else dart.collision.CollisionOption())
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
    def _parse(spec: RobotSpec) -> "dart.dynamics.Skeleton":
        """The URDF's skeleton, its capsule collisions (which urdfdom cannot read: it drops the
        link's collision shape, saying "Unknown geometry type 'capsule'") added from ``spec.shapes``
        as a cylinder and two end spheres each (:func:`_add_capsule`)."""
        capsules = any(sh.kind == "capsule" for link in spec.links.values() for sh in link.shapes)
        if not capsules:  # the walker: the file itself, as always
            return dart.utils.DartLoader().parseSkeleton(str(spec.urdf_path))
        text = _CAPSULE_COLLISION.sub("", spec.urdf_path.read_text())
        # DART warns of every massless body (Gymnasium's root links, massless on purpose: see
        # the module's docstring); shapes are checked below instead of trusting the quiet.
        with quiet_c_output():
            robot = dart.utils.DartLoader().parseSkeletonString(
                text, dart.common.Uri.createFromPath(str(spec.urdf_path)))
        if robot is None:
            return None
        for name, link in spec.links.items():
            bn = robot.getBodyNode(name)
            if bn is None:
                continue  # the world link: welded away
            for k, shape in enumerate(sh for sh in link.shapes if sh.kind == "capsule"):
                _add_capsule(bn, shape, f"{name}_capsule_{k}")
            expected = sum(3 if sh.kind == "capsule" else 1 for sh in link.shapes)
            if bn.getNumShapeNodes() != expected:  # a shape urdfdom dropped, silenced above
                raise RuntimeError(f"DART has {bn.getNumShapeNodes()} collision shapes on {name} of "
                                   f"{spec.urdf_path}, which has {len(link.shapes)} ({expected} shapes here)")
        return robot

    @classmethod
    def _load_robot(cls, spec: RobotSpec, physics: PhysicsConfig) -> "dart.dynamics.Skeleton":
        """The URDF's skeleton: limits enforced (velocity limits lifted), the URDF's joint damping
        (none on the walker), no joint friction or springs, each link's ground friction on its
        shapes, the links' masses scaled, self-collision where the spec asks for it."""
        robot = cls._parse(spec)
        if robot is None:
            raise RuntimeError(f"DART could not parse {spec.urdf_path}")
        if spec.self_collision:  # every pair of links but parent and child
            robot.enableSelfCollisionCheck()
            robot.disableAdjacentBodyCheck()
        else:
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
        for name in spec.dof_joints:
            robot.getJoint(name).setDampingCoefficient(0, spec.joints[name].damping)
        for bn in robot.getBodyNodes():
            for sn in bn.getShapeNodes():
                if sn.hasDynamicsAspect():
                    # DART combines frictions with min(): the ground has the largest link's.
                    sn.getDynamicsAspect().setFrictionCoeff(spec.friction_of(bn.getName(), physics.friction))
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
    def _make_ground(physics: PhysicsConfig, friction: float) -> "dart.dynamics.Skeleton":
        """A welded box of half extent ``ground_half_extent_m``, 1 m thick, top face at z = 0,
        with friction coefficient ``friction``."""
        ground = dart.dynamics.Skeleton("ground")
        _, body = ground.createWeldJointAndBodyNodePair()
        half = physics.ground_half_extent_m
        box = dart.dynamics.BoxShape([2 * half, 2 * half, 1.0])
        node = body.createShapeNode(box)
        node.createCollisionAspect()
        node.createDynamicsAspect()
        node.getDynamicsAspect().setFrictionCoeff(friction)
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
        if self._self_collision:
            return q, qd, self._ground_contacts(result)
        contacts = np.array([float(result.inCollision(foot)) for foot in self._feet])
        return q, qd, contacts

    def _ground_contacts(self, result: "dart.collision.CollisionResult") -> np.ndarray:
        """Contact flags of the contact links with the ground alone, from ``result``'s pairs
        (a link's collision with another link of the robot is no ground contact)."""
        contacts = np.zeros(len(self._feet))
        ground, slot = self.ground.getName(), self._foot_shapes
        for contact in result.getContacts():
            a, b = contact.collisionObject1.getShapeFrame(), contact.collisionObject2.getShapeFrame()
            if a.getSkeleton().getName() == ground and b.getName() in slot:
                contacts[slot[b.getName()]] = 1.0
            elif b.getSkeleton().getName() == ground and a.getName() in slot:
                contacts[slot[a.getName()]] = 1.0
        return contacts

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
        self.set_state(q, np.zeros(self.spec.n_dof))
        return np.asarray(self.robot.getMassMatrix())[np.ix_(self._dof, self._dof)]

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self.set_state(q, qd)
        return np.asarray(self.robot.getCoriolisAndGravityForces())[self._dof]

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        self.world.setGravity([float(v) for v in g_mps2])

    def raw_loop(self):
        world, robot, feet, legs, n = self.world, self.robot, self._feet, self._legs, self._nstep
        pairs = self._ground_contacts if self._self_collision else None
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
            if pairs is not None:
                pairs(result)
            else:
                [result.inCollision(foot) for foot in feet]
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
                elif isinstance(shape, dart.dynamics.CylinderShape):
                    desc = f"cylinder radius={shape.getRadius():g} height={shape.getHeight():g} (of a capsule)"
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
            notes=self._notes())

    def _notes(self) -> list[str]:
        """What the engine does with the robot's contacts, limits and what it cannot express."""
        notes = [f"contacts: DART boxed-LCP rigid contacts, {'DART' if self._own_detector else 'FCL'} detector",
                 "joint limits: DART joint-limit constraints (setLimitEnforcement)"]
        if self._capsules:
            notes.append("capsules: each a cylinder and two end spheres (urdfdom cannot read <capsule>, "
                         "FCL has no DART CapsuleShape)")
        if any(self.spec.joints[j].damping for j in self.spec.dof_joints):
            notes.append("joint damping: DART's DOF damping coefficients (implicit in each step)")
        if any(self.spec.armature.values()):
            notes.append("armature: none in DART: the rotor inertias "
                         f"{dict(self.spec.armature)} kg m^2 are left out of the mass matrix")
        return notes
