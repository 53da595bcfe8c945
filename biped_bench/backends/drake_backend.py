"""Drake backend (pydrake 1.51): the URDF parsed into a discrete MultibodyPlant, on a welded ground box.

Quirks handled:
- The URDF has no transmissions, so Drake's parser makes no actuators: one JointActuator per
  leg joint is added, in canonical leg order (so the actuation input is the torque vector as
  given) and with no effort limit, as PyBullet's torque control and MuJoCo's unlimited motors.
- Drake orders its coordinates along the tree (slide_x, slide_z, hipR, kneeR, hipL, kneeL):
  reads and writes go through a permutation to the canonical order.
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
- Drake combines two frictions as 2ab/(a+b): feet and ground all get the configured value, so
  the pair has it. Static and dynamic coefficients are equal (SAP uses the dynamic one only).
- The ground is a box of half extent ``ground_half_extent_m`` and 1 m thick, top at z = 0, as in
  PyBullet and DART: a half-space would have no extent to configure.
- The URDF's collision spheres (feet, hips, knees) are the robot's collision geometry;
  collisions between the robot's own geometries are filtered out (as MuJoCo's and DART's
  backends do), so they meet the ground only. Friction and contact settings go on every one.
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
from pydrake.geometry import (AddContactMaterial, Box, CollisionFilterDeclaration, GeometrySet,
                              ProximityProperties, Role, RoleAssign, Sphere)
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
from pydrake.multibody.tree import BodyIndex, SpatialInertia
from pydrake.systems.framework import DiagramBuilder

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, PhysicsDivergedError
from biped_bench.model.spec import WalkerSpec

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

    def __init__(self, spec: WalkerSpec, physics: PhysicsConfig) -> None:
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
            if scale != 1.0:
                body = plant.GetBodyByName(name)
                inertia = body.CalcSpatialInertiaInBodyFrame(self.context)
                body.SetSpatialInertiaInBodyFrame(self.context, SpatialInertia(
                    inertia.get_mass() * scale, inertia.get_com(), inertia.get_unit_inertia()))
        self._qidx = np.array([plant.GetJointByName(j).position_start() for j in spec.dof_joints])
        self._vidx = np.array([plant.GetJointByName(j).velocity_start() for j in spec.dof_joints])
        self._torque = plant.get_actuation_input_port().FixValue(self.context, np.zeros(len(spec.leg_joints)))
        self._contact_port = plant.get_contact_results_output_port()
        self._query_port = plant.get_geometry_query_input_port()
        self._feet = tuple(plant.GetBodyByName(f).index() for f in spec.foot_links)
        self._foot_geometry = {gid: k for k, body in enumerate(self._feet)
                               for gid in plant.GetCollisionGeometriesForBody(plant.get_body(body))}
        self._nstep = physics.substeps
        # Contacts at a state that set_state made, until the next step (see the module notes).
        self._reset_contacts: np.ndarray | None = None
        # A non-finite (positions, velocities) that set_state was given, in Drake's order.
        self._bad_state: tuple[np.ndarray, np.ndarray] | None = None

    def _set_contact_properties(self, plant: Any, scene_graph: Any, model: Any) -> None:
        """Ground box, friction, stiffness and dissipation on every contact geometry (the robot's
        are those of model instance ``model``); collisions within the robot off."""
        physics, spec = self.physics, self.spec
        mu = physics.friction
        tc = physics.contact_timeconst_s
        if tc is None:  # Drake's own contact: friction only
            stiffness = hunt_crossley = relaxation = None
        else:
            m = physics.robot_mass_kg(spec)
            stiffness = 2.0 * m / tc ** 2  # two in series: m / tc^2
            hunt_crossley = None  # SAP ignores it, and only SAP takes contact_timeconst_s
            relaxation = tc  # summed over the pair: tau_d = 2 tc = (2 m / tc) / k

        def properties(base: ProximityProperties | None = None) -> ProximityProperties:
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

        robot = []  # every collision shape the URDF gives (today the two foot spheres)
        inspector = scene_graph.model_inspector()
        for index in plant.GetBodyIndices(model):
            for gid in plant.GetCollisionGeometriesForBody(plant.get_body(index)):
                scene_graph.AssignRole(plant.get_source_id(), gid,
                                       properties(inspector.GetProximityProperties(gid)), RoleAssign.kReplace)
                robot.append(gid)
        half = physics.ground_half_extent_m
        plant.RegisterCollisionGeometry(
            plant.world_body(), RigidTransform([0.0, 0.0, -GROUND_THICKNESS_M / 2]),
            Box(2 * half, 2 * half, GROUND_THICKNESS_M), GROUND_NAME, properties())
        scene_graph.collision_filter_manager().Apply(
            CollisionFilterDeclaration().ExcludeWithin(GeometrySet(robot)))

    # -- state ---------------------------------------------------------------------------
    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        pos, vel = np.empty(6), np.empty(6)
        pos[self._qidx], vel[self._vidx] = q, qd
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            # Drake refuses a non-finite state with a failed DRAKE_DEMAND, which pydrake turns into
            # SystemExit: keep it here instead, and let the next step raise, as the other engines do.
            self._bad_state = (pos, vel)
            self._reset_contacts = np.zeros(2)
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
        """Feet (R, L) that touch the ground at the current state, from SceneGraph's point pairs."""
        out = np.zeros(2)
        for pair in self._query_port.Eval(self.context).ComputePointPairPenetration():
            for gid in (pair.id_A, pair.id_B):
                if gid in self._foot_geometry:
                    out[self._foot_geometry[gid]] = 1.0
        return out

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        self._refuse_bad_state()
        self._torque.GetMutableData().get_mutable_value().SetFromVector(np.asarray(torque_nm, dtype=float))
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
            return self._bad_state[0][self._qidx], self._bad_state[1][self._vidx], np.zeros(2)
        q = plant.GetPositions(context)[self._qidx]  # fancy indexing copies
        qd = plant.GetVelocities(context)[self._vidx]
        if self._reset_contacts is not None:
            return q, qd, self._reset_contacts.copy()
        results = self._contact_port.Eval(context)
        contacts = np.zeros(2)
        right, left = self._feet
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            a, b = info.bodyA_index(), info.bodyB_index()
            if a == right or b == right:
                contacts[0] = 1.0
            if a == left or b == left:
                contacts[1] = 1.0
        return q, qd, contacts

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
        self.set_state(q, np.zeros(6))
        self._refuse_bad_state()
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
        run, port, right, left = plant.ExecuteForcedEvents, self._contact_port, *self._feet

        def step(tau: np.ndarray) -> None:
            fixed.GetMutableData().get_mutable_value().SetFromVector(tau)
            try:
                for _ in range(n):
                    run(context, False)
            except RuntimeError as exc:  # a solve that fails to converge (TAMSI at 5 ms does), as step says
                raise PhysicsDivergedError(f"drake: a failed {self.solver} solve ({exc})") from exc
            plant.GetPositions(context), plant.GetVelocities(context)
            results = port.Eval(context)
            for i in range(results.num_point_pair_contacts()):
                info = results.point_pair_contact_info(i)
                info.bodyA_index() in (right, left) or info.bodyB_index() in (right, left)
        return step

    def loaded_model(self) -> LoadedModel:
        plant, context = self.plant, self.context
        masses, inertias, coms, geoms = {}, {}, {}, {}
        for i in range(1, plant.num_bodies()):  # 0 is Drake's world (the URDF's "world" link)
            body = plant.get_body(BodyIndex(i))
            spatial = body.CalcSpatialInertiaInBodyFrame(context)
            com = spatial.get_com()
            about_com = spatial.Shift(com).CalcRotationalInertia().CopyToFullMatrix3()
            masses[body.name()] = float(spatial.get_mass())
            coms[body.name()] = tuple(float(v) for v in com)
            inertias[body.name()] = tuple(float(v) for v in np.diag(about_com))
        inspector = self._query_port.Eval(context).inspector()
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            shape = inspector.GetShape(gid)
            pos = np.round(inspector.GetPoseInFrame(gid).translation(), 6).tolist()
            frame = inspector.GetName(inspector.GetFrameId(gid)).split("::")[-1]  # the URDF's link name
            if isinstance(shape, Sphere):
                desc = f"sphere size=[{shape.radius():g}]"
            elif isinstance(shape, Box):
                desc = f"box size={np.round(shape.size(), 6).tolist()}"
            else:
                desc = type(shape).__name__
            props = inspector.GetProximityProperties(gid)
            k = (f"{props.GetProperty('material', 'point_contact_stiffness'):.6g} N/m"
                 if props.HasProperty("material", "point_contact_stiffness") else "Drake's default")
            mu = props.GetProperty("material", "coulomb_friction").dynamic_friction()
            name = inspector.GetName(gid).split("::")[-1]
            # "... on LINK" last, as every backend writes it (check matches each link's spheres so)
            geoms[name] = f"{desc} pos={pos}, friction {mu:g}, point stiffness {k}, on {frame}"
        limits = {j: (float(plant.GetJointByName(j).position_lower_limits()[0]),
                      float(plant.GetJointByName(j).position_upper_limits()[0])) for j in self.spec.dof_joints}
        tc = self.physics.contact_timeconst_s
        contact = ("Drake's own point contact" if tc is None
                   else f"point contact, critically damped spring-damper of time constant {tc} s per kg of robot")
        limit_note = ("joint limits: Drake's penalty (TAMSI)" if self.solver == "tamsi"
                      else "joint limits: SAP limit constraints")
        return LoadedModel(
            engine=self.name, version=metadata.version("drake"), n_dof=int(plant.num_velocities()),
            link_mass_kg=masses, link_inertia_diag=inertias, link_com_m=coms, joint_limits=limits,
            contact_geometry=geoms,
            notes=[f"solver: {self.solver} ({self.SOLVERS[self.solver]})", f"contacts: {contact}", limit_note])

    def close(self) -> None:
        # Drop the references (the context before the diagram that owns its systems).
        for attr in ("_torque", "context", "_root", "plant", "_diagram"):
            if hasattr(self, attr):
                setattr(self, attr, None)
