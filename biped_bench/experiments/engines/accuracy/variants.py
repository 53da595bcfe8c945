"""The walker variants the accuracy tests run (raised, unlimited, locked), and an engine-free
planar kinematics of a spec (link COMs, foot spheres, potential energy)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from biped_bench.experiments.engines.accuracy.grid import FREE_WAIST_Z_M, LOCK_HALF_WIDTH_RAD, LOCK_POSE
from biped_bench.model.spec import DEFAULT_URDF, WalkerSpec, load_spec


def variant_urdf(folder: Path, name: str, spec: WalkerSpec, *, waist_z_m: float | None = None,
                 limits: dict[str, tuple[float, float]] | None = None) -> WalkerSpec:
    """The walker's URDF with the boom raised (``waist_z_m``: the waist origin's height at
    q = 0) and joint limits replaced (``limits``: joint -> (lower, upper)), written to
    ``folder/name.urdf`` and read back as a spec."""
    tree = ET.parse(spec.urdf_path)
    joints = {j.get("name"): j for j in tree.getroot().iter("joint")}
    slide_z = spec.dof_joints[1]
    if waist_z_m is not None:
        origin = joints[slide_z].find("origin")
        x, y, _ = (float(v) for v in origin.get("xyz").split())
        origin.set("xyz", f"{x:g} {y:g} {waist_z_m!r}")
    for joint, (lo, hi) in (limits or {}).items():
        limit = joints[joint].find("limit")
        limit.set("lower", repr(float(lo)))
        limit.set("upper", repr(float(hi)))
    path = Path(folder) / f"{name}.urdf"
    tree.write(path)
    return load_spec(path)


@dataclass
class Variants:
    """The walker variants the tests use (see the module docstring)."""

    ground: WalkerSpec  # the stock walker
    airborne: WalkerSpec  # boom at 10 m, vertical range +-20 m
    free: WalkerSpec  # boom at 600 m, legs unlimited (+-1000 rad), 1000 m to fall
    locked: WalkerSpec  # on the ground, legs locked by limits around LOCK_POSE

    @classmethod
    def build(cls, folder: Path, spec: WalkerSpec | None = None) -> "Variants":
        spec = spec or load_spec(DEFAULT_URDF)
        slide_z, legs = spec.dof_joints[1], spec.leg_joints
        airborne = variant_urdf(folder, "airborne", spec, waist_z_m=10.0, limits={slide_z: (-20.0, 20.0)})
        free = variant_urdf(folder, "free", spec, waist_z_m=FREE_WAIST_Z_M,
                            limits={slide_z: (-1000.0, 20.0), **{j: (-1000.0, 1000.0) for j in legs}})
        locked = variant_urdf(folder, "locked", spec, limits={
            j: (a - LOCK_HALF_WIDTH_RAD, a + LOCK_HALF_WIDTH_RAD) for j, a in zip(legs, LOCK_POSE)})
        return cls(spec, airborne, free, locked)


class Kinematics:
    """Planar forward kinematics of a spec: link COMs and foot spheres in the world (m), and
    the potential energy; engine-free (the renderer's :class:`WalkerDrawing` chain)."""

    def __init__(self, spec: WalkerSpec) -> None:
        from biped_bench.render.frame import WalkerDrawing

        self.spec = spec
        self._drawing = WalkerDrawing(spec)
        self._links = [(name, spec.links[name]) for name in spec.moving_links]
        # The slider and boom move along x only: their weight is the stump's, not the walker's.
        self._weighed = set(spec.subtree(spec.waist_link))

    def _world(self, pose: tuple[float, float, float], local: tuple[float, float, float]) -> tuple[float, float]:
        x, z, p = pose
        c, s = math.cos(p), math.sin(p)
        return x + local[0] * c + local[2] * s, z - local[0] * s + local[2] * c

    def potential_J(self, q: np.ndarray, gravity_mps2: float) -> float:
        """Gravity's potential energy (J) of the links the vertical slider carries, zero at z = 0."""
        poses = self._drawing.link_poses(q)
        return float(sum(link.mass_kg * gravity_mps2 * self._world(poses[name], link.com_m)[1]
                         for name, link in self._links if name in self._weighed))

    def foot_clearance_m(self, q: np.ndarray) -> np.ndarray:
        """Height (m) of each foot sphere's lowest point above z = 0 (negative: in the ground)."""
        poses = self._drawing.link_poses(q)
        out = []
        for foot in self.spec.foot_links:
            out.append(min(self._world(poses[foot], centre)[1] - radius
                           for centre, radius in self.spec.links[foot].spheres))
        return np.array(out)

    def foot_x_m(self, q: np.ndarray) -> float:
        """Mean world x (m) of the foot spheres' centres: where the walker touches the ground."""
        poses = self._drawing.link_poses(q)
        return float(np.mean([self._world(poses[foot], centre)[0] for foot in self.spec.foot_links
                              for centre, _ in self.spec.links[foot].spheres]))
