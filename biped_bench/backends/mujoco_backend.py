"""MuJoCo backend: the URDF read by ``MjSpec``, with floor, motors and contact sensors added.

Quirks handled:
- ``MjSpec.from_file`` fuses fixed joints by default, which would merge each foot into its
  shank and lose its name: ``fusestatic`` is turned off.
- A URDF brings no floor, no actuators and a 2 ms step: all are added here.
- Every geom collides with every other by default: contype/conaffinity allow robot-floor
  pairs only.
- Joint limits are soft by default (a knee went 0.13 rad past its limit on impact):
  ``solref_limit`` is set to a time constant of 2 physics steps, the stiffest stable value.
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
from biped_bench.model.spec import WalkerSpec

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

    def __init__(self, spec: WalkerSpec, physics: PhysicsConfig) -> None:
        super().__init__(spec, physics)
        mj = mujoco.MjSpec.from_file(str(spec.urdf_path))
        mj.compiler.fusestatic = False
        mj.option.timestep = physics.dt_s
        mj.option.gravity = [0.0, 0.0, -physics.gravity_mps2]
        mj.option.integrator = _INTEGRATORS[self.solver]  # default euler: semi-implicit, as the others
        # Far-reaching contact margin off; MuJoCo combines frictions with max(), so setting
        # both sides to the configured value gives that value.
        floor = mj.worldbody.add_geom(
            name=FLOOR_NAME, type=mujoco.mjtGeom.mjGEOM_PLANE,
            size=[physics.ground_half_extent_m, physics.ground_half_extent_m, 0.1],
            friction=[physics.friction, 0.005, 0.0001], contype=0, conaffinity=1)
        del floor
        for geom in mj.geoms:
            if geom.name != FLOOR_NAME:
                geom.contype, geom.conaffinity = 1, 0  # robot geoms touch the floor only
                geom.friction = [physics.friction, 0.005, 0.0001]
        timeconst = physics.contact_timeconst_s
        if timeconst is None:  # the older, MuJoCo-only name of the same setting
            timeconst = physics.mujoco_contact_timeconst_s
        if timeconst is not None:  # both sides: MuJoCo averages them
            for geom in mj.geoms:
                geom.solref = [timeconst, 1.0]
        for joint in mj.joints:
            joint.solref_limit = [2 * physics.dt_s, 1.0]
        scales = physics.link_mass_scales(spec)
        for body in mj.bodies:
            scale = scales.get(body.name, 1.0)
            if scale != 1.0:
                body.mass *= scale
                body.inertia = np.asarray(body.inertia) * scale
                body.fullinertia = np.asarray(body.fullinertia) * scale
        for name in spec.leg_joints:
            mj.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                            gainprm=[1.0] + [0.0] * 9, ctrllimited=False)
        for foot in spec.foot_links:
            geom_name = next(g.name for g in mj.geoms if g.parent.name == foot)
            mj.add_sensor(name=f"{foot}_contact", type=mujoco.mjtSensor.mjSENS_CONTACT,
                          objtype=mujoco.mjtObj.mjOBJ_GEOM, objname=geom_name,
                          reftype=mujoco.mjtObj.mjOBJ_GEOM, refname=FLOOR_NAME,
                          intprm=[1, 0, 1], dim=1)  # dataspec "found", no reduction, 1 slot
        self.model = mj.compile()
        self.data = mujoco.MjData(self.model)
        self._qadr = np.array([self.model.joint(j).qposadr[0] for j in spec.dof_joints])
        self._vadr = np.array([self.model.joint(j).dofadr[0] for j in spec.dof_joints])
        self._sensor_adr = np.array(
            [self.model.sensor(f"{f}_contact").adr[0] for f in spec.foot_links])
        self._ctrl_order = np.array([self.model.actuator(j).id for j in spec.leg_joints])
        # Actuators are added in canonical order, so a slice (cheaper than fancy indexing) works.
        assert list(self._ctrl_order) == [0, 1, 2, 3]
        self._ctrl_slice = slice(0, 4)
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
        self.set_state(q, np.zeros(6))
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
            joint_limits={j: tuple(float(v) for v in m.joint(j).range) for j in self.spec.dof_joints},
            contact_geometry=geoms,
            notes=[f"contacts: MuJoCo soft contacts ({contacts})",
                   f"joint limits: solref_limit {2 * self.physics.dt_s} s (stiffest stable)"])


def _inertia_diag_in_body_frame(model: mujoco.MjModel, body: int) -> tuple[float, float, float]:
    """MuJoCo stores principal moments and their frame; rotate back to the link frame."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.body_iquat[body])
    rot = rot.reshape(3, 3)
    full = rot @ np.diag(model.body_inertia[body]) @ rot.T
    return tuple(float(v) for v in np.diag(full))
