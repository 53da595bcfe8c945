"""Which engine to believe: each engine's physics against analytic answers and a converged
reference, at each time step and solver option, and what each setting costs.

The control rate stays 50 Hz throughout: a physics step ``dt`` runs ``0.02 / dt`` substeps
per control step (a dt that does not divide 20 ms is refused). For each engine, each dt and
each of the engine's solver options (``PhysicsConfig.solver``, ``Backend.SOLVERS``):

- **motion** (contact-free): 1 s of a fixed torque sequence with the walker in the air,
  against a reference that no engine's integrator makes: ``M(q) qdd = S tau - h(q, qd)``
  integrated by scipy's DOP853 at rtol 1e-10, with ``M`` and ``h`` from a backend (they agree
  across engines to 1e-9, tests/test_parity.py) and the torque held over each control step as
  the engines hold it. "In the air": a variant of the URDF with the boom raised to 10 m and
  the vertical slider's range widened to +-20 m (as tests/test_parity.py does), since
  PhysicsConfig puts the ground at z = 0 and the stock slider range (+-0.5 m) would stop a
  fall within 0.3 s. The walker has no joint damping to include: the URDF has none, and every
  backend sets its engine's damping to zero (PyBullet's joint and link damping, DART's
  damping, Coulomb friction and springs; MuJoCo has none from a URDF). The error is the
  RMS and the max over the 50 control steps of the four leg angles' error (rad).
- **energy**: 10 s of free swinging, zero torque, no damping (see above). With gravity off
  the kinetic energy ``qd' M(q) qd / 2`` must stay constant: the relative drift is
  max |E(t) - E(0)| / E(0). With gravity on the walker is in free fall (the only motion with
  gravity that involves no contact and no limit: the boom cannot hold the waist up without a
  constraint that does work), and a first-order symplectic step (semi-implicit Euler, what
  PyBullet, DART and MuJoCo's euler/implicit integrators are) lets the falling COM lag by
  g t dt / 2, so the energy drifts linearly, by ``-m g^2 T dt / 2`` (m: the mass on the
  vertical slider), plus a bounded O(dt) oscillation from the swinging; RK4 is exact for the
  parabola, so its predicted drift is 0. Both are reported, measured and predicted. The
  URDF variant for these has the leg limits widened to +-1000 rad (the legs spin freely,
  through each other; no self-collision) and the vertical range to 1000 m down.
- **contacts**: read at every physics step (``substeps=1``; the same physics). A drop: the
  walker with its legs locked (see friction: with free knees it collapses, and its shanks,
  which do not collide, sink through the floor) from 5 cm above the ground; the penetration at
  rest (how far the lowest foot sphere's bottom is below z = 0, mean of the last 0.25 s of
  2 s; the spheres' centres and radii from the URDF), the rebound (the highest the walker's
  lowest foot point comes back above the ground after the first touch: 0 for the inelastic
  contacts every backend configures) and the settling time (from the first touch until the
  waist stays within 0.1 mm of its final height; near 2 s: it never settles). A limit: in the air, every leg joint pushed
  at its full URDF effort (30 N m) from 0.1 rad inside towards a limit for 1 s; the worst
  excursion past the limit (rad) and the mean excursion while held (the last 0.5 s).
- **friction**: the walker itself slides, not a separate body. The analytic cases need a
  rigid body on the ground; building one in every engine would mean a second model per
  backend, and the walker can be that body: a URDF variant locks its legs by limits 1 mrad
  either side of one pose (hips 0.1, knees 0.2 rad, both legs alike, so both feet touch at
  once), the boom keeps it from pitching, and it slides on its two sphere feet. The mass
  that moves along x is m_x (robot, slider and boom: 0.615121 kg) but the ground carries only
  the weight on the vertical slider, m_z = 0.613121 kg (the slider and the boom hang on the
  stump), so from v0 it stops after ``v0^2 m_x / (2 mu g m_z)`` (friction 0.5, v0 = 2 m/s:
  0.4099 m). A slope of angle a is gravity tilted by a over a flat ground (set on the engine
  after the backend is built, by the small per-engine helper :func:`tilt_gravity`, since
  PhysicsConfig has only a vertical gravity): the walker sticks while
  ``tan a < mu m_z / m_x`` (0.3% below mu) and above slides at
  ``g (sin a - mu cos a m_z / m_x)``. Measured: the feet's creep over the last 0.5 s of 1 s at
  0.8 times the threshold's tangent (0 when it sticks) and the acceleration at 1.25 times it
  (a parabola fitted to the feet's x after 0.2 s).
- **speed**: control steps per second of each setting's raw loop (``Backend.raw_loop``) on
  one core, on gait-like open-loop torques from a bent start (episodes of 1 s), in rounds that
  time every setting once in turn, alternating the order; the best round per setting, and
  each setting's median ratio to its engine's default at 1 ms within the same rounds (this
  machine is shared and noisy: read the ratios).

Its parts: :mod:`.grid` (settings, dt and solver options, the shared rollout), :mod:`.variants`
(the walker variants, kinematics), :mod:`.reference` (DOP853), :mod:`.measures` (the seven
tests), :mod:`.speed`, :mod:`.figures`, :mod:`.markdown`, :mod:`.experiment` (the grid, and
``run`` for ``biped-bench accuracy``) and :mod:`.robots` (``--robot``: another robot's
contact-free tests, motion and speed, and why the others are skipped). Their names are all here too: ``accuracy.measure_slide``.
"""

from __future__ import annotations

from biped_bench.experiments.engines.accuracy.experiment import (reference_of, run, run_accuracy, setting_rows,
                                                                 table)
from biped_bench.experiments.engines.accuracy.figures import (plot_contacts, plot_energy, plot_friction,
                                                              plot_tradeoff)
from biped_bench.experiments.engines.accuracy.grid import (
    ACCURACY_COLUMNS, CONTROL_DT_S, DROP_HEIGHT_M, DROP_S, ENERGY_QD0, ENERGY_STEPS, FREE_WAIST_Z_M, FRICTION,
    FULL_DTS, LIMIT_S, LIMIT_START_INSIDE_RAD, LOCK_HALF_WIDTH_RAD, LOCK_POSE, MOTION_Q0, MOTION_STEPS,
    MOTION_TORQUE_SCALE_NM, QUICK_DTS, SETTLED_M, SLIDE_S, SLIDE_V0_MPS, SLOPE_S, TESTS, make, parse_dts,
    physics_config, rollout, solver_grid, substeps_for)
from biped_bench.experiments.engines.accuracy.markdown import summary_markdown
from biped_bench.experiments.engines.accuracy.measures import (
    EnergyMeter, drop_start, friction_masses, locked_start, measure_drop, measure_energy, measure_limit,
    measure_motion, measure_slide, measure_slope, predicted_energy_drift_J, slip_accel_mps2, slip_threshold_tan,
    stopping_distance_m, tilt_gravity)
from biped_bench.experiments.engines.accuracy.reference import limit_margin, motion_torques, reference_motion
from biped_bench.experiments.engines.accuracy.speed import measure_speed
from biped_bench.experiments.engines.accuracy.variants import Kinematics, Variants, variant_urdf

__all__ = [
    "ACCURACY_COLUMNS", "CONTROL_DT_S", "DROP_HEIGHT_M", "DROP_S", "ENERGY_QD0", "ENERGY_STEPS", "FREE_WAIST_Z_M",
    "FRICTION", "FULL_DTS", "LIMIT_S", "LIMIT_START_INSIDE_RAD", "LOCK_HALF_WIDTH_RAD", "LOCK_POSE", "MOTION_Q0",
    "MOTION_STEPS", "MOTION_TORQUE_SCALE_NM", "QUICK_DTS", "SETTLED_M", "SLIDE_S", "SLIDE_V0_MPS", "SLOPE_S", "TESTS",
    "EnergyMeter", "Kinematics", "Variants", "drop_start", "friction_masses", "limit_margin", "locked_start", "make",
    "measure_drop", "measure_energy", "measure_limit", "measure_motion", "measure_slide", "measure_slope",
    "measure_speed", "motion_torques", "parse_dts", "physics_config", "plot_contacts", "plot_energy",
    "plot_friction", "plot_tradeoff", "predicted_energy_drift_J", "reference_motion", "reference_of", "rollout",
    "run", "run_accuracy", "setting_rows", "slip_accel_mps2", "slip_threshold_tan", "solver_grid",
    "stopping_distance_m", "substeps_for", "summary_markdown", "table", "tilt_gravity", "variant_urdf",
]
