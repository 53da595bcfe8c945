"""Drake backend (pydrake 1.51): the URDF parsed into a discrete MultibodyPlant, on a welded ground box.

Any planar :class:`~biped_bench.model.spec.RobotSpec` (the walker, Hopper, Walker2d): n_dof
coordinates, one torque per actuated joint, one contact flag per contact link.

Quirks handled:
- The URDF has no transmissions, so Drake's parser makes no actuators: one JointActuator per
  actuated joint is added, in the spec's order (so the actuation input is the torque vector as
  given) and with no effort limit, as PyBullet's torque control and MuJoCo's unlimited motors.
- Drake orders its coordinates along the tree (the walker's: slide_x, slide_z, hipR, kneeR, hipL,
  kneeL): reads and writes go through a permutation to the canonical order (spec.dof_joints).
- Rotor inertia (spec.armature, MuJoCo's armature) is the joint's actuator's default rotor
  inertia with gear ratio 1: Drake adds the reflected inertia J * ratio^2 to that joint's
  mass-matrix diagonal, exactly as MuJoCo adds armature, and CalcMassMatrix includes it. A joint
  with armature but no torque gets an actuator of its own whose input is held at zero (after the
  actuated joints', so the torque vector keeps its order). Measured: the Hopper's and Walker2d's
  mass matrices equal Gymnasium's MuJoCo model's, armature included, to 4e-16 relative
  (tests/test_robots_drake.py).
- Joint damping is the URDF's ``<dynamics damping>``, which Drake's parser reads; the discrete
  solvers treat it implicitly. CalcBiasTerm has none of it (bias_forces is damping-free).
- Massless root links (Hopper's and Walker2d's rootx_link, rootz_link: mass and inertia 0) are
  accepted as they are: the articulated inertia below them is positive, and Drake's mass matrix
  is that of the MuJoCo original.
- No Simulator: ``ExecuteForcedEvents`` runs exactly one plant step (the update its periodic
  event runs), so a control step is exactly ``substeps`` plant steps, whatever a float sum of
  event times would round to. The context's clock is not advanced: nothing here depends on it.
- The default contact model, hydroelastic with point fallback, is set to point contact
  explicitly: the URDF's spheres carry no hydroelastic properties, and a pressure-field model
  would be another reference, not this one.
- ``contact_timeconst_s`` None keeps Drake's own point contact: at Finalize Drake gives every
  contact geometry a stiffness of 1e6 N/m (a pair, in series, 5e5 N/m), whatever the gravity
  and the penetration allowance (measured in discrete mode at g = 9.81 and 20 m/s^2, allowances
  1 and 10 mm). SAP's near-rigid regularisation makes it softer in practice, 1.07e4 N/m here
  (0.28 mm under each foot standing on straight legs; 6 um with "lagged"), and SAP's dissipation
  time constant is its default, 0.1 s per geometry.
- ``contact_timeconst_s`` is honoured with the "sap" solver only, whose contact is a linear
  spring-damper f = k (x + tau_d xdot): per geometry k' = 2 m / tc^2 and relaxation_time tc, so
  the pair (stiffnesses in series, time constants summed) has k = m / tc^2 and k tau_d = 2 m / tc,
  PyBullet's mapping exactly (m the robot's mass, boom excluded). The other solvers' contact is
  Hunt-Crossley, f = k x (1 + d xdot), whose damping grows with the penetration: no critically
  damped spring-damper to map onto, so they refuse it with a ValueError, as DART's backend does.
- Drake combines two frictions as 2ab/(a+b): the walker's feet and the ground all get the
  configured value, so the pair has it. Where links differ (spec.link_friction), the ground gets
  the largest pair value g and a link whose pair value is p gets p g / (2 g - p), so that the
  pair is p (spec.friction_of); two links that meet (self-collision) combine their own values so,
  not MuJoCo's max. Static and dynamic coefficients are equal (SAP uses the dynamic one only).
- The ground is a box of half extent ``ground_half_extent_m`` and 1 m thick, top at z = 0, as in
  PyBullet and DART: a half-space would have no extent to configure.
- The URDF's collision shapes (the walker's spheres: feet, hips, knees; Hopper's and Walker2d's
  capsules, which Drake's parser reads) are the robot's collision geometry; unless
  spec.self_collision, collisions between the robot's own geometries are filtered out (as
  MuJoCo's and DART's backends do), so they meet the ground only. With it, Drake's own filter
  (bodies joined by a joint) is the only one, as MuJoCo's parent/child filter. A contact flag is
  a contact of that link with the ground, not with another link. Friction and contact settings
  go on every shape.
- Joint limits: the SAP-based solvers ("sap", "lagged", "similar") enforce them as constraints
  (30 N m on every leg joint, in the air: 2e-5 rad past a limit, MuJoCo 0.09, DART 2e-10); TAMSI
  as a penalty that the same torque pushes 9.5 rad through (tests/test_drake.py).
- With Drake's sampled output ports, contact results are those of the last step (computed at
  its start, as the other engines report theirs); after ``set_state`` they would be stale, so
  until the next step the contacts are SceneGraph's point pairs at the new state.
- SAP keeps no warm start between steps (each solve starts from the state's velocities); a
  snapshot is the whole context: the discrete state, the last step's sampled results (an
  abstract state), the torque input and the parameters.
- Drake has no setter for a body's default mass: ``mass_scale`` sets the scaled masses and
  inertias as parameters of the one context, once.
- A NaN torque or a state that blows up makes the solver throw (or leaves a non-finite state):
  PhysicsDivergedError. Drake refuses a NaN or infinite state outright, with a failed assertion
  that pydrake turns into SystemExit: set_state keeps such a state aside instead, read() returns
  it, and the next step raises PhysicsDivergedError, as MuJoCo's backend does.
- TAMSI's deprecation notice comes through Python's logging (logger "drake"), once a process.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from importlib import metadata
from typing import Any, ClassVar

import numpy as np
from pydrake.geometry import (AddContactMaterial, Box, Capsule, CollisionFilterDeclaration, GeometrySet,
                              ProximityProperties, Role, RoleAssign, Sphere)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex, SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, PhysicsDivergedError
from biped_bench.model.spec import RobotSpec, WalkerSpec

GROUND_NAME = "ground"
GROUND_THICKNESS_M = 1.0


class DrakeBackend(Backend):
    name = "drake"

    # Drake's discrete contact approximations (MultibodyPlantConfig.discrete_contact_approximation).
    # Their speeds: biped-bench accuracy --backends drake --solvers all (steps_per_s).
    SOLVERS: ClassVar[dict[str, str]] = {
        "sap": "SAP convex solver, linear spring-damper contact, joint limits as constraints (the default)",
        "lagged": "SAP solver, Hunt-Crossley contact with the last step's normal force (Drake's own default); "
                  "as fast as sap",
        "similar": "SAP solver, Hunt-Crossley contact in a convex approximation; as fast as sap",
        "tamsi": "TAMSI, deprecated in Drake: about 5x faster than sap, but its joint limits are a penalty "
                 "that 30 N m pushes 9 rad through",
    }
    DEFAULT_SOLVER: ClassVar[str] = "sap"
    # SAP's linear contact only: the other solvers' Hunt-Crossley contact refuses it (see above).
    contact_timeconst = True
    contact_timeconst_solvers = (None, "sap")

    def __init__(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        if physics.contact_timeconst_s is not None and not self.has_setting("contact_timeconst_s", physics.solver):
            raise ValueError(
                f"drake: contact_timeconst_s needs solver 'sap' (got {self.solver!r}): only SAP's contact is a "
                "linear spring-damper; the others' Hunt-Crossley contact has no time constant to set")
        builder = DiagramBuilder()
        config = MultibodyPlantConfig(time_step=physics.dt_s, contact_model="point",
                                      discrete_contact_approximation=self.solver)
        plant, scene_graph = AddMultibodyPlant(config, builder)
        (model,) = Parser(plant).AddModels(str(spec.urdf_path))
        plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, -physics.gravity_mps2])
        for joint in spec.leg_joints:
            plant.AddJointActuator(joint, plant.GetJointByName(joint), math.inf)
        # Zero torques for the actuators that only carry a rotor inertia (none for the walker).
        self._held = np.zeros(self._add_rotor_inertia(plant))
        self._set_contact_properties(plant, scene_graph, model)
        plant.Finalize()
        if plant.num_positions() != len(spec.dof_joints):
            raise RuntimeError(f"drake loaded {plant.num_positions()} coordinates from {spec.urdf_path}, "
                               f"expected {len(spec.dof_joints)}")
        self._diagram = builder.Build()
        self._root = self._diagram.CreateDefaultContext()
        self.plant = plant
        self.context = plant.GetMyMutableContextFromRoot(self._root)
        for name, scale in physics.link_mass_scales(spec).items():
            if scale != 1.0 and spec.links[name].mass_kg > 0:  # a massless link stays massless
                body = plant.GetBodyByName(name)
                inertia = body.CalcSpatialInertiaInBodyFrame(self.context)
                body.SetSpatialInertiaInBodyFrame(self.context, SpatialInertia(
                    inertia.get_mass() * scale, inertia.get_com(), inertia.get_unit_inertia()))
        self._qidx = np.array([plant.GetJointByName(j).position_start() for j in spec.dof_joints])
        self._vidx = np.array([plant.GetJointByName(j).velocity_start() for j in spec.dof_joints])
        self._n = spec.n_dof
        self._torque = plant.get_actuation_input_port().FixValue(
            self.context, np.zeros(len(spec.leg_joints) + len(self._held)))
        self._contact_port = plant.get_contact_results_output_port()
        self._query_port = plant.get_geometry_query_input_port()
        self._feet = tuple(plant.GetBodyByName(f).index() for f in spec.foot_links)
        self._foot_of = {body: k for k, body in enumerate(self._feet)}  # body index -> contact flag
        self._world = plant.world_body().index()
        self._foot_geometry = {gid: k for k, body in enumerate(self._feet)
                               for gid in plant.GetCollisionGeometriesForBody(plant.get_body(body))}
        self._nstep = physics.substeps
        # Contacts at a state that set_state made, until the next step (see the module notes).
        self._reset_contacts: np.ndarray | None = None
        # A non-finite (positions, velocities) that set_state was given, in Drake's order.
        self._bad_state: tuple[np.ndarray, np.ndarray] | None = None

    def _add_rotor_inertia(self, plant: Any) -> int:
        """spec.armature (kg m^2) as rotor inertias at gear ratio 1 on the joints' actuators, an
        actuator of its own for a joint without a torque; returns how many of those were added."""
        added = 0
        for joint, inertia in self.spec.armature.items():
            if inertia == 0.0:
                continue
            if joint in self.spec.actuated_joints:
                actuator = plant.GetJointActuatorByName(joint)
            else:  # after the torques' actuators: its input is held at zero
                actuator = plant.AddJointActuator(f"{joint}_rotor", plant.GetJointByName(joint), math.inf)
                added += 1
            actuator.set_default_rotor_inertia(inertia)
            actuator.set_default_gear_ratio(1.0)  # reflected inertia J * ratio^2 = J: MuJoCo's armature
        return added

    def _friction_values(self) -> tuple[float, dict[str, float]]:
        """The ground's friction coefficient and each colliding link's, such that Drake's
        combination 2ab/(a+b) of the pair is spec.friction_of(link, physics.friction)."""
        mu, spec = self.physics.friction, self.spec
        pairs = {link: spec.friction_of(link, mu) for link in spec.colliding_links}
        ground = max(pairs.values(), default=mu) if spec.link_friction is not None else mu
        # p == ground keeps the value itself (the walker's every link): no rounding of p g / (2g - p).
        return ground, {link: p if p == ground else p * ground / (2.0 * ground - p) for link, p in pairs.items()}

    def _set_contact_properties(self, plant: Any, scene_graph: Any, model: Any) -> None:
        """Ground box, friction, stiffness and dissipation on every contact geometry (the robot's
        are those of model instance ``model``); collisions within the robot off."""
        physics, spec = self.physics, self.spec
        ground_mu, link_mu = self._friction_values()
        tc = physics.contact_timeconst_s
        if tc is None:  # Drake's own contact: friction only
            stiffness = hunt_crossley = relaxation = None
        else:
            m = physics.robot_mass_kg(spec)
            stiffness = 2.0 * m / tc ** 2  # two in series: m / tc^2
            hunt_crossley = None  # SAP ignores it, and only SAP takes contact_timeconst_s
            relaxation = tc  # summed over the pair: tau_d = 2 tc = (2 m / tc) / k

        def properties(mu: float, base: ProximityProperties | None = None) -> ProximityProperties:
            props = ProximityProperties(base) if base is not None else ProximityProperties()
            for key in ("coulomb_friction", "point_contact_stiffness", "hunt_crossley_dissipation",
                        "relaxation_time"):
                if props.HasProperty("material", key):
                    props.RemoveProperty("material", key)
            AddContactMaterial(dissipation=hunt_crossley, point_stiffness=stiffness,
                               friction=CoulombFriction(mu, mu), properties=props)
            if relaxation is not None:
                props.AddProperty("material", "relaxation_time", relaxation)
            return props

        robot = []  # every collision shape the URDF gives (the walker's spheres, the others' capsules)
        inspector = scene_graph.model_inspector()
        for index in plant.GetBodyIndices(model):
            body = plant.get_body(index)
            for gid in plant.GetCollisionGeometriesForBody(body):
                scene_graph.AssignRole(plant.get_source_id(), gid,
                                       properties(link_mu[body.name()], inspector.GetProximityProperties(gid)),
                                       RoleAssign.kReplace)
                robot.append(gid)
        half = physics.ground_half_extent_m
        self._ground_geometry = plant.RegisterCollisionGeometry(
            plant.world_body(), RigidTransform([0.0, 0.0, -GROUND_THICKNESS_M / 2]),
            Box(2 * half, 2 * half, GROUND_THICKNESS_M), GROUND_NAME, properties(ground_mu))
        if not spec.self_collision:  # else Drake's own filter of bodies joined by a joint, as MuJoCo's
            scene_graph.collision_filter_manager().Apply(
                CollisionFilterDeclaration().ExcludeWithin(GeometrySet(robot)))

    # -- state ---------------------------------------------------------------------------
    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        pos, vel = np.empty(self._n), np.empty(self._n)
        pos[self._qidx], vel[self._vidx] = q, qd
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            # Drake refuses a non-finite state with a failed DRAKE_DEMAND, which pydrake turns into
            # SystemExit: keep it here instead, and let the next step raise, as the other engines do.
            self._bad_state = (pos, vel)
            self._reset_contacts = np.zeros(len(self._feet))
            return
        self._bad_state = None
        self.plant.SetPositions(self.context, pos)
        self.plant.SetVelocities(self.context, vel)
        self._reset_contacts = self._geometric_contacts()

    def _refuse_bad_state(self) -> None:
        if self._bad_state is not None:
            raise PhysicsDivergedError("drake: non-finite state (NaN or inf given to set_state); "
                                       "set a finite state to go on")

    def _geometric_contacts(self) -> np.ndarray:
        """Contact links (the walker's feet: R, L) that touch the ground at the current state,
        from SceneGraph's point pairs."""
        out = np.zeros(len(self._feet))
        ground = self._ground_geometry
        for pair in self._query_port.Eval(self.context).ComputePointPairPenetration():
            # A pair is the ground's and a link's (with spec.self_collision, two links' too).
            other = pair.id_B if pair.id_A == ground else pair.id_A if pair.id_B == ground else None
            if other in self._foot_geometry:
                out[self._foot_geometry[other]] = 1.0
        return out

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        self._refuse_bad_state()
        tau = np.asarray(torque_nm, dtype=float)
        if len(self._held):  # the rotor-inertia-only actuators' zero inputs after the torques
            tau = np.concatenate([tau, self._held])
        self._torque.GetMutableData().get_mutable_value().SetFromVector(tau)
        run = self.plant.ExecuteForcedEvents
        try:
            for _ in range(self._nstep):
                run(self.context, False)
        except RuntimeError as exc:  # on a NaN torque, or a state that blew up (a NaN inside the solve)
            raise PhysicsDivergedError(f"drake: non-finite state or a failed {self.solver} solve ({exc})") from exc
        finally:
            self._reset_contacts = None
        if not np.isfinite(self.plant.GetPositionsAndVelocities(self.context)).all():
            raise PhysicsDivergedError(f"drake: non-finite state after a {self.solver} step")

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        plant, context = self.plant, self.context
        if self._bad_state is not None:
            return self._bad_state[0][self._qidx], self._bad_state[1][self._vidx], np.zeros(len(self._feet))
        q = plant.GetPositions(context)[self._qidx]  # fancy indexing copies
        qd = plant.GetVelocities(context)[self._vidx]
        if self._reset_contacts is not None:
            return q, qd, self._reset_contacts.copy()
        return q, qd, self._step_contacts()

    def _step_contacts(self) -> np.ndarray:
        """Contact links touching the ground in the last step's contact results (0/1 each)."""
        results = self._contact_port.Eval(self.context)
        contacts = np.zeros(len(self._feet))
        world, foot_of = self._world, self._foot_of
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            a, b = info.bodyA_index(), info.bodyB_index()
            # Only a link's contact with the ground counts (with spec.self_collision links meet too).
            k = foot_of.get(b) if a == world else foot_of.get(a) if b == world else None
            if k is not None:
                contacts[k] = 1.0
        return contacts

    def snapshot(self) -> tuple[Any, np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]:
        # The whole context: discrete state, the last step's sampled results, input, parameters.
        reset = None if self._reset_contacts is None else self._reset_contacts.copy()
        return self._root.Clone(), reset, self._bad_state

    def restore(self, snapshot: tuple[Any, np.ndarray | None, tuple[np.ndarray, np.ndarray] | None]) -> None:
        root, reset, self._bad_state = snapshot
        self._root.SetTimeStateAndParametersFrom(root)
        # The torque is a fixed input, not state: set it back too.
        saved = self.plant.get_actuation_input_port().Eval(self.plant.GetMyContextFromRoot(root))
        self._torque.GetMutableData().get_mutable_value().SetFromVector(saved)
        self._reset_contacts = None if reset is None else reset.copy()

    # -- dynamics ------------------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self.set_state(q, np.zeros(self._n))
        self._refuse_bad_state()
        # Rotor inertias (spec.armature) included: Drake adds the reflected inertia to the diagonal.
        return self.plant.CalcMassMatrix(self.context)[np.ix_(self._vidx, self._vidx)]

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self.set_state(q, qd)
        self._refuse_bad_state()
        # Drake's bias term is C(q, v) v alone and its gravity term is a force on the right-hand
        # side: the others' bias (left-hand side, M qdd + bias = tau) is their difference.
        plant, context = self.plant, self.context
        bias = plant.CalcBiasTerm(context) - plant.CalcGravityGeneralizedForces(context)
        return bias[self._vidx]

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        # Drake 1.51's gravity is the plant's element, not a context parameter: setting it after
        # Finalize takes effect at the next step (measured: free fall with a tilted g moves x by
        # g_x t^2 / 2).
        self.plant.mutable_gravity_field().set_gravity_vector(np.asarray(g_mps2, dtype=float))

    def raw_loop(self) -> Callable[[np.ndarray], None]:
        plant, context, fixed, n = self.plant, self.context, self._torque, self._nstep
        run, port, feet, held = plant.ExecuteForcedEvents, self._contact_port, self._feet, self._held

        def step(tau: np.ndarray) -> None:
            fixed.GetMutableData().get_mutable_value().SetFromVector(
                np.concatenate([tau, held]) if len(held) else tau)
            try:
                for _ in range(n):
                    run(context, False)
            except RuntimeError as exc:  # a solve that fails to converge (TAMSI at 5 ms does), as step says
                raise PhysicsDivergedError(f"drake: a failed {self.solver} solve ({exc})") from exc
            plant.GetPositions(context), plant.GetVelocities(context)
            results = port.Eval(context)
            for i in range(results.num_point_pair_contacts()):
                info = results.point_pair_contact_info(i)
                info.bodyA_index() in feet or info.bodyB_index() in feet
        return step

    def loaded_model(self) -> LoadedModel:
        plant, context = self.plant, self.context
        masses, inertias, coms = {}, {}, {}
        for i in range(1, plant.num_bodies()):  # 0 is Drake's world (the URDF's "world" link)
            body = plant.get_body(BodyIndex(i))
            spatial = body.CalcSpatialInertiaInBodyFrame(context)
            com = spatial.get_com()
            about_com = spatial.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
            masses[body.name()] = float(spatial.get_mass())
            coms[body.name()] = tuple(float(v) for v in com)
            inertias[body.name()] = tuple(float(v) for v in np.diag(about_com))
        limits = {j: (float(plant.GetJointByName(j).position_lower_limits()[0]),
                      float(plant.GetJointByName(j).position_upper_limits()[0])) for j in self.spec.dof_joints}
        return LoadedModel(
            engine=self.name, version=metadata.version("drake"), n_dof=int(plant.num_velocities()),
            link_mass_kg=masses, link_inertia_diag=inertias, link_com_m=coms, joint_limits=limits,
            contact_geometry=self._geometry_descriptions(), notes=self._notes())

    def _geometry_descriptions(self) -> dict[str, str]:
        """Each collision geometry as Drake holds it: shape, sizes (m), friction, stiffness, link."""
        geoms = {}
        inspector = self._query_port.Eval(self.context).inspector()
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            shape = inspector.GetShape(gid)
            pos = np.round(inspector.GetPoseInFrame(gid).translation(), 6).tolist()
            frame = inspector.GetName(inspector.GetFrameId(gid)).split("::")[-1]  # the URDF's link name
            if isinstance(shape, Sphere):
                desc = f"sphere size=[{shape.radius():g}]"
            elif isinstance(shape, Box):
                desc = f"box size={np.round(shape.size(), 6).tolist()}"
            elif isinstance(shape, Capsule):  # size = [radius, length of the cylinder between the caps]
                desc = f"capsule size={[round(shape.radius(), 6), round(shape.length(), 6)]}"
            else:
                desc = type(shape).__name__
            props = inspector.GetProximityProperties(gid)
            k = (f"{props.GetProperty('material', 'point_contact_stiffness'):.6g} N/m"
                 if props.HasProperty("material", "point_contact_stiffness") else "Drake's default")
            mu = props.GetProperty("material", "coulomb_friction").dynamic_friction()
            name = inspector.GetName(gid).split("::")[-1]
            # "... on LINK" last, as every backend writes it (check matches each link's spheres so)
            geoms[name] = f"{desc} pos={pos}, friction {mu:g}, point stiffness {k}, on {frame}"
        return geoms

    def _notes(self) -> list[str]:
        """What ``check`` prints under the model: solver, contact model, limits, and the robot's
        rotor inertias, damping and self-collision where it has them (the walker has none)."""
        spec, tc = self.spec, self.physics.contact_timeconst_s
        contact = ("Drake's own point contact" if tc is None
                   else f"point contact, critically damped spring-damper of time constant {tc} s per kg of robot")
        limit_note = ("joint limits: Drake's penalty (TAMSI)" if self.solver == "tamsi"
                      else "joint limits: SAP limit constraints")
        notes = [f"solver: {self.solver} ({self.SOLVERS[self.solver]})", f"contacts: {contact}", limit_note]
        if any(spec.armature.values()):
            notes.append("armature: rotor inertia at gear ratio 1 on each joint's actuator (kg m^2), in the "
                         "mass matrix: " + ", ".join(f"{j} {v:g}" for j, v in spec.armature.items() if v))
        damped = {j: spec.joints[j].damping for j in spec.dof_joints if spec.joints[j].damping}
        if damped:
            notes.append("joint damping (N m s/rad, URDF <dynamics>): " + ", ".join(f"{j} {v:g}" for j, v in damped.items()))
        if spec.self_collision:
            notes.append("self-collision: links not joined by a joint collide (Drake's own filter only)")
        if spec.link_friction is not None:
            ground, _ = self._friction_values()
            notes.append(f"friction: ground {ground:g}, each link's chosen so that Drake's 2ab/(a+b) gives "
                         "the pair spec.friction_of(link)")
        return notes

    def close(self) -> None:
        # Drop the references (the context before the diagram that owns its systems).
        for attr in ("_torque", "context", "_root", "plant", "_diagram"):
            if hasattr(self, attr):
                setattr(self, attr, None)
