"""MuJoCo backend: the URDF read by ``MjSpec``, with floor, motors and contact sensors added.

Quirks handled:
- ``MjSpec.from_file`` fuses fixed joints by default, which would merge each foot into its
  shank and lose its name: ``fusestatic`` is turned off.
- A URDF brings no floor, no actuators and a 2 ms step: all are added here.
- Every geom collides with every other by default: contype/conaffinity allow robot-floor
  pairs only, or (``spec.self_collision``) robot-robot pairs too; MuJoCo's filterparent leaves
  parent and child links out.
- MuJoCo refuses massless moving bodies ("mass and inertia of moving bodies must be larger than
  mjMINVAL"), and Hopper's and Walker2d's URDF root sliders are massless links: their joints are
  moved onto the root link's body (rootx, rootz, rooty on the torso, Gymnasium's own tree) and
  the massless bodies dropped. Measured against Gymnasium's models: mass matrices within 4e-15,
  qpos within 6e-14 over 1,000 control steps (benchmarks/gymnasium_equality.py); the fallback,
  for a massless chain that cannot be folded, is compiler.boundmass/boundinertia 1e-12 (2e-12).
- Friction: MuJoCo combines a pair's frictions with max(). Each robot geom gets its link's
  ``spec.friction_of`` and the floor the smallest of them, so every link-floor pair has its
  link's value; a robot-robot pair gets the larger link's (Hopper's are frictionless: condim 1).
- ``spec.mujoco``: geom_solimp (robot geoms and the floor, since pairs mix both sides'),
  geom_margin, geom_condim (robot geoms: a pair takes the larger condim, the floor's 3), and
  joint_limit_solref = "mujoco-default" (MuJoCo's 0.02 s limits, as Gymnasium's XML).
- Contact flags are contact sensors, one per contact link (a link with several geoms: any of
  them). Sensors are evaluated once per physics step, at its start; RK4 finds contacts again at
  each stage, so with RK4 ``data.contact`` (the last stage's) may be one physics step ahead.
- Joint limits are soft by default (a knee went 0.13 rad past its limit on impact):
  ``solref_limit`` is set to a time constant of 2 physics steps, the stiffest stable value
  (unless the robot keeps MuJoCo's default, above). Damping comes from the URDF's
  ``<dynamics damping>`` (MuJoCo's URDF parser reads it); ``spec.armature`` is joint armature.
- On a NaN or huge position, velocity or acceleration MuJoCo silently resets the state to the model's home pose
  and goes on: that is caught here (its BADQPOS/QVEL/QACC warning counters) and raised.
- Contacts stay MuJoCo's default soft contacts: that softness is one of the engine
  differences biped-bench exists to show. ``PhysicsConfig.contact_timeconst_s`` sets
  their time constant (solref), for experiments on that difference.
- MuJoCo prints its warnings and appends them to MUJOCO_LOG.TXT in the working directory:
  they are Python warnings here instead (unless the process set a handler of its own).
- Solver options (``PhysicsConfig.solver``): MuJoCo's integrators; the default stays the
  semi-implicit Euler this backend always used.
"""

from __future__ import annotations

import warnings

import mujoco
import numpy as np

from biped_bench.backends.base import Backend, LoadedModel, PhysicsConfig, PhysicsDivergedError
from biped_bench.model.spec import RobotSpec

FLOOR_NAME = "floor"
# Everything mj_step depends on, the solver's warm start included: exact replay.
_FULL_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
_BAD_STATE_WARNINGS = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                       mujoco.mjtWarning.mjWARN_BADQACC)


def _warn(message: str) -> None:
    warnings.warn(f"MuJoCo: {message.strip()}", RuntimeWarning, stacklevel=2)


if mujoco.get_mju_user_warning() is None:
    mujoco.set_mju_user_warning(_warn)


_INTEGRATORS: dict[str, "mujoco.mjtIntegrator"] = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
}


class MujocoBackend(Backend):
    name = "mujoco"
    SOLVERS = {
        "euler": "semi-implicit Euler, first order (MuJoCo's default, and this backend's)",
        "implicitfast": "implicit in velocity, no Coriolis derivatives (first order; damping-stable)",
        "implicit": "implicit in velocity, full derivatives (first order; damping-stable)",
        "rk4": "fourth-order Runge-Kutta (four evaluations a step)",
    }
    DEFAULT_SOLVER = "euler"
    contact_timeconst = True  # solref's time constant, with every integrator

    def __init__(self, spec: RobotSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        mj = mujoco.MjSpec.from_file(str(spec.urdf_path))
        mj.compiler.fusestatic = False
        _root_joints_on_root_link(mj, spec)
        mj.option.timestep = physics.dt_s
        mj.option.gravity = [0.0, 0.0, -physics.gravity_mps2]
        mj.option.integrator = _INTEGRATORS[self.solver]  # default euler: semi-implicit, as the others
        _add_floor_and_contacts(mj, spec, physics)
        _set_joints(mj, spec, physics)
        scales = physics.link_mass_scales(spec)
        for body in mj.bodies:
            scale = scales.get(body.name, 1.0)
            if scale != 1.0:
                body.mass *= scale
                body.inertia = np.asarray(body.inertia) * scale
                body.fullinertia = np.asarray(body.fullinertia) * scale
        for name in spec.actuated_joints:
            mj.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                            gainprm=[1.0] + [0.0] * 9, ctrllimited=False)
        _add_contact_sensors(mj, spec)
        with warnings.catch_warnings():  # the root joints' move (an attach without prefix) warns
            warnings.filterwarnings("ignore", message=_EMPTY_PREFIX)
            self.model = mj.compile()
        self.data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in spec.dof_joints])
        self._vadr = np.array([self.model.joint(j).dofadr[0] for j in spec.dof_joints])
        self._sensor_adr = np.array(
            [self.model.sensor(f"{f}_contact").adr[0] for f in spec.contact_links])
        self._ctrl_order = np.array([self.model.actuator(j).id for j in spec.actuated_joints])
        # Actuators are added in canonical order, so a slice (cheaper than fancy indexing) works.
        n_act = len(spec.actuated_joints)
        assert list(self._ctrl_order) == list(range(n_act))
        self._ctrl_slice = slice(0, n_act)
        self._nstep = physics.substeps
        self._bad_state = [self.data.warning[w] for w in _BAD_STATE_WARNINGS]
        mujoco.mj_forward(self.model, self.data)

    def set_state(self, q: np.ndarray, qd: np.ndarray) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self._bad_state = [self.data.warning[w] for w in _BAD_STATE_WARNINGS]
        self.data.qpos[self._qadr] = q
        self.data.qvel[self._vadr] = qd
        mujoco.mj_forward(self.model, self.data)

    def step(self, torque_nm: np.ndarray | tuple[float, ...]) -> None:
        self.data.ctrl[self._ctrl_slice] = torque_nm
        mujoco.mj_step(self.model, self.data, nstep=self._nstep)
        if any(w.number for w in self._bad_state):
            for w in self._bad_state:
                w.number = 0
            raise PhysicsDivergedError(
                "mujoco: non-finite state (NaN, Inf or huge position, velocity or acceleration); "
                "MuJoCo reset the simulation")

    def read(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = self.data
        q, qd = d.qpos[self._qadr], d.qvel[self._vadr]  # fancy indexing copies
        # The sensors count contacts with the floor; 0/1 is what the walker's sensors report.
        contacts = np.minimum(d.sensordata[self._sensor_adr], 1.0)
        return q, qd, contacts

    def snapshot(self) -> np.ndarray:
        state = np.empty(mujoco.mj_stateSize(self.model, _FULL_STATE))
        mujoco.mj_getState(self.model, self.data, state, _FULL_STATE)
        return state

    def restore(self, snapshot: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, snapshot, _FULL_STATE)
        mujoco.mj_forward(self.model, self.data)  # sensors; leaves the warm start alone

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        self.set_state(q, np.zeros(self.spec.n_dof))
        full = np.zeros((self.model.nv, self.model.nv))
        mujoco.mj_fullM(self.model, full, self.data.qM) if hasattr(self.data, "qM") else \
            mujoco.mj_fullM(self.model, self.data, full)
        return full[np.ix_(self._vadr, self._vadr)]

    def bias_forces(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        self.set_state(q, qd)
        return self.data.qfrc_bias[self._vadr].copy()

    def set_gravity_vector(self, g_mps2: tuple[float, float, float]) -> None:
        self.model.opt.gravity[:] = g_mps2

    def raw_loop(self):
        m, d, n = self.model, self.data, self._nstep
        qadr, vadr, sadr = self._qadr, self._vadr, self._sensor_adr

        def step(tau: np.ndarray) -> None:
            d.ctrl[:] = tau
            mujoco.mj_step(m, d, nstep=n)
            d.qpos[qadr], d.qvel[vadr], d.sensordata[sadr]
        return step

    def loaded_model(self) -> LoadedModel:
        m = self.model
        geoms = {}
        for i in range(m.ngeom):
            g = m.geom(i)
            kind = mujoco.mjtGeom(g.type[0]).name.removeprefix("mjGEOM_").lower()
            body = m.body(g.bodyid[0]).name
            geoms[g.name] = (f"{kind} size={np.round(g.size, 6).tolist()} "
                             f"pos={np.round(g.pos, 6).tolist()} on {body or 'world'}")
        tc = self.physics.mujoco_contact_timeconst_s
        contacts = "default solref 0.02 s" if tc is None else f"solref {tc} s"
        return LoadedModel(
            engine=self.name, version=mujoco.__version__, n_dof=m.nv,
            link_mass_kg={m.body(i).name: float(m.body_mass[i]) for i in range(1, m.nbody)},
            link_inertia_diag={m.body(i).name: _inertia_diag_in_body_frame(m, i)
                               for i in range(1, m.nbody)},
            link_com_m={m.body(i).name: tuple(float(v) for v in m.body_ipos[i]) for i in range(1, m.nbody)},
            # An unlimited joint (a planar robot's pitch) has range (0, 0) in MuJoCo: it is unlimited.
            joint_limits={j: (tuple(float(v) for v in m.joint(j).range) if m.jnt_limited[m.joint(j).id]
                              else (-float("inf"), float("inf"))) for j in self.spec.dof_joints},
            contact_geometry=geoms,
            notes=[f"contacts: MuJoCo soft contacts ({contacts})", *self._model_notes()])

    def _model_notes(self) -> list[str]:
        """What this robot's model sets beyond the walker's (the walker: the limits' note alone)."""
        spec, opts = self.spec, self.spec.mujoco
        if opts.get("joint_limit_solref") == "mujoco-default":
            notes = ["joint limits: MuJoCo's default solref_limit (0.02 s), as the robot's original"]
        else:
            notes = [f"joint limits: solref_limit {2 * self.physics.dt_s} s (stiffest stable)"]
        if spec.armature:
            notes.append("armature (kg m^2): " + ", ".join(f"{j} {a:g}" for j, a in spec.armature.items()))
        if spec.link_friction is not None:
            notes.append("ground friction per link: " + ", ".join(
                f"{link} {spec.friction_of(link, self.physics.friction):g}" for link in spec.colliding_links))
        if spec.self_collision:
            notes.append("self-collision: links that are not parent and child collide (conaffinity 1)")
        extra = {k: v for k, v in opts.items() if k != "joint_limit_solref"}
        if extra:
            notes.append("MuJoCo contact options: " + ", ".join(f"{k} {v}" for k, v in extra.items()))
        return notes


# MjSpec's attach warns (in Python and through mju_warning) that an element copied without a
# name prefix may not save to XML; the root joints' move does that on purpose (same names).
_EMPTY_PREFIX = r".*Attaching a spec with an empty prefix"
# The MjsJoint fields a root joint keeps when it moves onto the root link's body.
_JOINT_FIELDS = ("type", "axis", "range", "limited", "damping", "armature", "stiffness", "ref", "springref",
                 "frictionloss", "margin", "solref_limit", "solimp_limit", "actfrclimited", "actfrcrange")
# The fallback for massless links that cannot be folded away: MuJoCo's floor for them (kg, kg m^2).
_BOUND_MASS_KG, _BOUND_INERTIA = 1e-12, 1e-12
# MuJoCo's default torsional and rolling friction: unused with condim 3 (sliding only).
_SPIN_ROLL = [0.005, 0.0001]


def _massless_root_chain(mj: mujoco.MjSpec, spec: RobotSpec) -> list[str]:
    """The bodies between the world and ``spec.root_link`` (outermost first) when one of them
    is massless, as Gymnasium's root sliders are in URDF form; [] otherwise (the walker: its
    boom's slider and boom weigh something, and its tree stays as the URDF has it)."""
    chain, body = [], mj.body(spec.root_link).parent
    while body.name != mj.worldbody.name:
        chain.insert(0, body.name)
        body = body.parent
    if all(mj.body(b).mass > 0 for b in chain):
        return []
    for name in chain:
        body = mj.body(name)
        if len(body.joints) != 1 or body.geoms or not np.allclose(body.quat, [1, 0, 0, 0]):
            # Not a bare joint chain (one joint, no collision, no rotation per link): it stays, and
            # massless bodies get a negligible mass and inertia instead (measured on Hopper: its mass
            # matrix then differs from Gymnasium's by 2e-12, against 4e-15 when folded).
            mj.compiler.boundmass, mj.compiler.boundinertia = _BOUND_MASS_KG, _BOUND_INERTIA
            return []
    return chain


def _root_joints_on_root_link(mj: mujoco.MjSpec, spec: RobotSpec) -> None:
    """Moves the joints of a massless root chain onto the root link's body, in the same order,
    and drops the massless bodies: MuJoCo refuses moving bodies without mass ("mass and inertia
    of moving bodies must be larger than mjMINVAL"), and Gymnasium's XML has all three root
    joints on the torso. The kinematic tree is then Gymnasium's, body for body."""
    chain = _massless_root_chain(mj, spec)
    if not chain:
        return
    root = mj.body(spec.root_link)
    offsets, at = {}, np.zeros(3)
    for name in [*chain, root.name]:  # world position of each body's frame (no rotations)
        at = at + np.asarray(mj.body(name).pos, float)
        offsets[name] = at.copy()
    joints = []
    for name in [*chain, root.name]:
        for joint in mj.body(name).joints:
            fields = {f: np.array(getattr(joint, f)) if np.ndim(getattr(joint, f)) else getattr(joint, f)
                      for f in _JOINT_FIELDS}
            # Its anchor, from its own body's frame to the root link's (a slider's is immaterial).
            fields["pos"] = np.asarray(joint.pos, float) + offsets[name] - offsets[root.name]
            joints.append((joint.name, fields))
    copy = mj.copy()
    mj.delete(mj.body(chain[0]))  # and everything below it, the root link included
    frame = mj.worldbody.add_frame(pos=offsets[root.name], quat=np.asarray(root.quat, float))
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_EMPTY_PREFIX)
        moved = frame.attach_body(copy.body(spec.root_link), "", "")
    for joint in list(moved.joints):
        mj.delete(joint)
    for name, fields in joints:
        joint = moved.add_joint(name=name)
        for key, value in fields.items():
            setattr(joint, key, value)


def _add_floor_and_contacts(mj: mujoco.MjSpec, spec: RobotSpec, physics: PhysicsConfig) -> None:
    """The floor, and which geoms touch what with which friction and contact parameters."""
    # MuJoCo combines frictions with max(): the floor gets the smallest link value and each
    # robot geom its link's, so that every link-floor pair has spec.friction_of(link).
    # The walker: every link has physics.friction, so both sides get that value.
    link_mu = {g.parent.name: spec.friction_of(g.parent.name, physics.friction)
               for g in mj.geoms if g.name != FLOOR_NAME}
    floor_mu = min(link_mu.values(), default=physics.friction)
    mj.worldbody.add_geom(
        name=FLOOR_NAME, type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[physics.ground_half_extent_m, physics.ground_half_extent_m, 0.1],
        friction=[floor_mu, *_SPIN_ROLL], contype=0, conaffinity=1)
    # Robot geoms touch the floor only, or (self_collision) each other too; MuJoCo's
    # filterparent leaves parent and child links out, as the spec's rule does.
    affinity = 1 if spec.self_collision else 0
    opts = spec.mujoco
    for geom in mj.geoms:
        if geom.name == FLOOR_NAME:
            if "geom_solimp" in opts or "floor_solimp" in opts:  # pairs mix both sides' solimp
                geom.solimp = _solimp(geom, opts.get("floor_solimp", opts.get("geom_solimp")))
            if "geom_margin" in opts:  # pairs take the larger margin: for the model's equality only
                geom.margin = float(opts["geom_margin"])  # type: ignore[arg-type]
            continue
        geom.contype, geom.conaffinity = 1, affinity
        geom.friction = [link_mu[geom.parent.name], *_SPIN_ROLL]
        if "geom_solimp" in opts:
            geom.solimp = _solimp(geom, opts["geom_solimp"])
        if "geom_margin" in opts:
            geom.margin = float(opts["geom_margin"])  # type: ignore[arg-type]
        if "geom_condim" in opts:  # pairs take the larger condim: the floor's 3 (sliding friction) wins
            geom.condim = int(opts["geom_condim"])  # type: ignore[call-overload]
    timeconst = physics.contact_timeconst_s
    if timeconst is None:  # the older, MuJoCo-only name of the same setting
        timeconst = physics.mujoco_contact_timeconst_s
    if timeconst is not None:  # both sides: MuJoCo averages them
        for geom in mj.geoms:
            geom.solref = [timeconst, 1.0]


def _solimp(geom: "mujoco.MjsGeom", values: object) -> np.ndarray:
    """MuJoCo's 5 solimp numbers with the given leading ones (as MJCF reads 3: midpoint and
    power keep their defaults)."""
    out = np.array(geom.solimp, float)
    given = np.asarray(values, float).ravel()
    out[:len(given)] = given
    return out


def _set_joints(mj: mujoco.MjSpec, spec: RobotSpec, physics: PhysicsConfig) -> None:
    """Joint limits' stiffness and rotor inertias (damping comes with the URDF's <dynamics>)."""
    if spec.mujoco.get("joint_limit_solref") != "mujoco-default":
        for joint in mj.joints:
            joint.solref_limit = [2 * physics.dt_s, 1.0]
    for name, armature in spec.armature.items():
        mj.joint(name).armature = float(armature)


def _add_contact_sensors(mj: mujoco.MjSpec, spec: RobotSpec) -> None:
    """One contact sensor per contact link against the floor: its one geom's (the walker's
    feet), or its body's, which counts the contacts of all its geoms."""
    for link in spec.contact_links:
        mine = [g for g in mj.geoms if g.parent.name == link]
        for k, geom in enumerate(mine):
            if not geom.name:  # a URDF <collision> without a name: a sensor needs one
                geom.name = f"{link}_collision_{k}"
        geoms = [g.name for g in mine]
        if not geoms:
            raise ValueError(f"mujoco: contact link {link!r} has no collision geometry")
        if len(geoms) == 1:
            objtype, objname = mujoco.mjtObj.mjOBJ_GEOM, geoms[0]
        else:
            objtype, objname = mujoco.mjtObj.mjOBJ_BODY, link
        mj.add_sensor(name=f"{link}_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                      objtype=objtype, objname=objname,
                      reftype=mujoco.mjtObj.mjOBJ_GEOM, refname=FLOOR_NAME,
                      intprm=[1, 0, 1], dim=1)  # dataspec "found", no reduction, 1 slot


def _inertia_diag_in_body_frame(model: mujoco.MjModel, body: int) -> tuple[float, float, float]:
    """MuJoCo stores principal moments and their frame; rotate back to the link frame."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    rot = rot.reshape(3, 3)
    full = rot @ np.diag(model.body_inertia[body]) @ rot.T
    return tuple(float(v) for v in np.diag(full))
