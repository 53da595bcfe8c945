"""Every link meets the ground: hips and knees collide in every engine, so a fall lands on them.

The same fall with the feet-only walker (the hip and knee spheres taken out) sinks a knee
through the floor: the check can fail.
"""

from __future__ import annotations

import numpy as np
import pytest

from biped_bench.backends import BACKEND_NAMES, make_backend
from biped_bench.backends.base import PhysicsConfig
from biped_bench.experiments.engines.check import bent_start, open_loop_torques
from biped_bench.model.spec import DEFAULT_URDF, feet_only_urdf, load_spec
from biped_bench.render.frame import WalkerDrawing


def lowest_sphere_bottom(urdf, engine: str, steps: int = 150) -> tuple[float, float, float]:
    """The open-loop gait of ``biped-bench check`` (it falls within about 1 s) in ``engine``:
    the lowest bottom of any hip, knee or foot sphere of the full walker (m; below 0 = inside
    the ground) over the run and over its last 0.5 s (at rest), and the waist's final height (m)."""
    full = load_spec()
    drawing = WalkerDrawing(full)
    spheres = [(link, c, r) for link in full.colliding_links for c, r in full.links[link].spheres]
    backend = make_backend(engine, load_spec(urdf), PhysicsConfig())
    try:
        backend.set_state(bent_start(full), np.zeros(6))
        bottoms = []
        for tau in open_loop_torques(steps, seed=0):
            backend.step(tau)
            q = backend.read()[0]
            poses = drawing.link_poses(q)
            bottoms.append(min(poses[link][1] - c[0] * np.sin(poses[link][2]) + c[2] * np.cos(poses[link][2]) - r
                               for link, c, r in spheres))
        return float(min(bottoms)), float(min(bottoms[-25:])), full.waist_origin_m[1] + float(q[1])
    finally:
        backend.close()


def test_the_urdf_gives_hips_knees_and_feet_their_spheres():
    spec = load_spec()
    assert spec.colliding_links == ("thighR", "shankR", "footR", "thighL", "shankL", "footL")
    for side in "RL":
        (hip, r_hip), = spec.links[f"thigh{side}"].spheres
        (knee, r_knee), = spec.links[f"shank{side}"].spheres
        assert hip == knee == (0.0, 0.0, 0.0) and r_hip == r_knee == 0.011  # at the joints, 22 mm thick
    assert spec.standing_height_m == pytest.approx(0.385)  # standing still rests on the feet


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_a_fall_lands_on_the_knees_instead_of_sinking_through_the_ground(engine, tmp_path):
    peak, at_rest, waist = lowest_sphere_bottom(DEFAULT_URDF, engine)
    # Rigid engines stop a sphere at the surface (within their contact slop); MuJoCo's soft
    # contacts (time constant 20 ms) let a knee landing at about 1 m/s in by up to v tc = 2 cm.
    assert peak > (-0.02 if engine == "mujoco" else -0.006), f"{engine}: a sphere went {-peak * 1000:.1f} mm in"
    assert at_rest > -0.003, f"{engine}: at rest a sphere is {-at_rest * 1000:.1f} mm into the ground"
    assert 0.12 < waist < 0.17, f"{engine}: the fallen waist rests at {waist:.3f} m"  # on its knees
    sunk, _, sunk_waist = lowest_sphere_bottom(feet_only_urdf(tmp_path), engine)
    assert sunk < -0.05 and sunk_waist < 0.06, (engine, sunk, sunk_waist)  # through the floor


def test_runs_record_the_walker_so_a_replay_on_an_edited_urdf_says_so():
    import hashlib

    from biped_bench.store import runs

    recorded = runs.versions()
    assert recorded[runs.WALKER_KEY] == hashlib.sha256(DEFAULT_URDF.read_bytes()).hexdigest()[:16]
    assert runs.version_drift(recorded) == []
    feet_only = {**recorded, runs.WALKER_KEY: "0123456789abcdef"}  # made with another walker
    assert runs.version_drift(feet_only) == [f"{runs.WALKER_KEY} 0123456789abcdef (now {recorded[runs.WALKER_KEY]})"]
