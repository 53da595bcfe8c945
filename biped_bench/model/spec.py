"""The walker as numbers: an engine-free reading of the URDF.

Every other module takes joint names, limits, masses, foot links and the standing height
from a :class:`WalkerSpec`, never from constants of its own, so that editing the URDF is
the only way to change the robot.

Joint roles are found from the kinematic structure, not from names: the forward slider is
the prismatic joint along x, the vertical slider the prismatic joint along z, the hips the
revolute joints on the waist (right = negative y), the knees the revolute joints below them,
and the feet the links that carry collision geometry.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

DEFAULT_URDF = Path(__file__).with_name("walker.urdf")
_LEG_SPHERE = re.compile(r'\s*<collision name="(hip|knee)[RL]_collision">.*?</collision>', re.S)


def feet_only_urdf(folder: Path, urdf: Path = DEFAULT_URDF) -> Path:
    """The walker without its hip and knee collision spheres (only the feet collide, as
    biped-bench's walker did before they were added), written into ``folder``: for comparisons
    (benchmarks/link_collisions.py) and to replay results made before."""
    text, n = _LEG_SPHERE.subn("", Path(urdf).read_text())
    if n != 4:
        raise SpecError(f"{urdf}: expected 4 hip and knee collision spheres, found {n}")
    path = Path(folder) / "walker_feet_only.urdf"
    path.write_text(text)
    return path


class SpecError(ValueError):
    """A URDF that is missing, malformed, or not a walker of the expected structure."""


@dataclass(frozen=True)
class LinkSpec:
    """One rigid body: mass (kg), COM in the link frame (m), inertia about the COM (kg m^2)."""

    name: str
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_diag: tuple[float, float, float]
    # Collision spheres, each as (centre in the link frame (m), radius (m)).
    spheres: tuple[tuple[tuple[float, float, float], float], ...] = ()


@dataclass(frozen=True)
class JointSpec:
    """One joint: type, parent and child link, origin in the parent (m), axis, limits."""

    name: str
    type: str
    parent: str
    child: str
    origin_m: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float = -np.inf
    upper: float = np.inf
    effort: float = 0.0


@dataclass(frozen=True)
class WalkerSpec:
    """The walker, read from its URDF.

    Canonical generalised coordinates, used by every backend and by the env:
    ``dof_joints = (slide_x, slide_z, hipR, hipL, kneeR, kneeL)``; the four leg joints
    (the actuated ones, in the paper's observation order) are ``dof_joints[2:]``.
    """

    urdf_path: Path
    links: dict[str, LinkSpec]
    joints: dict[str, JointSpec]
    dof_joints: tuple[str, ...]
    foot_links: tuple[str, str]  # (right, left)
    waist_link: str
    # Waist origin in the world at q = 0 (m): the slider joints' origins summed.
    waist_origin_m: tuple[float, float]  # (x, z)
    # Height of the waist origin above the ground when both straight legs touch it (m).
    standing_height_m: float

    @property
    def leg_joints(self) -> tuple[str, ...]:
        """The four actuated joints: hipR, hipL, kneeR, kneeL."""
        return self.dof_joints[2:]

    @property
    def moving_links(self) -> tuple[str, ...]:
        """Links that some joint moves: everything below the forward slider."""
        return tuple(self.subtree(self.joints[self.dof_joints[0]].child))

    @property
    def colliding_links(self) -> tuple[str, ...]:
        """Links with collision spheres (the feet, thighs and shanks), in the URDF's order."""
        return tuple(name for name, link in self.links.items() if link.spheres)

    @property
    def total_mass_kg(self) -> float:
        return float(sum(link.mass_kg for link in self.links.values()))

    @property
    def robot_mass_kg(self) -> float:
        """Mass of the five links and the feet: what the boom carries, boom excluded."""
        chain = self.subtree(self.waist_link)
        return float(sum(self.links[name].mass_kg for name in chain))

    @property
    def lower_limits(self) -> np.ndarray:
        return np.array([self.joints[j].lower for j in self.leg_joints])

    @property
    def upper_limits(self) -> np.ndarray:
        return np.array([self.joints[j].upper for j in self.leg_joints])

    def subtree(self, root: str) -> list[str]:
        """``root`` and every link below it."""
        out, stack = [], [root]
        while stack:
            link = stack.pop()
            out.append(link)
            stack.extend(j.child for j in self.joints.values() if j.parent == link)
        return out

    def link_groups(self) -> dict[str, tuple[str, ...]]:
        """The moving links by body part: ``waist`` (the waist and what is fixed to it),
        ``thigh`` (both thighs) and ``shank`` (both shanks with their feet); the boom's slider
        and boom are in none."""
        hips, knees = self.leg_joints[:2], self.leg_joints[2:]
        shanks = [link for j in knees for link in self.subtree(self.joints[j].child)]
        thighs = [link for j in hips for link in self.subtree(self.joints[j].child) if link not in shanks]
        legs = set(shanks) | set(thighs)
        waist = [link for link in self.subtree(self.waist_link) if link not in legs]
        return {"waist": tuple(waist), "thigh": tuple(thighs), "shank": tuple(shanks)}

    def waist_position(self, q: np.ndarray) -> tuple[float, float]:
        """World (x, z) of the waist origin (m) for generalised coordinates ``q``."""
        return self.waist_origin_m[0] + float(q[0]), self.waist_origin_m[1] + float(q[1])


def _floats(text: str | None, n: int, default: float, where: str) -> tuple[float, ...]:
    if text is None:
        return (default,) * n
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError as exc:
        raise SpecError(f"{where}: not numbers: {text!r}") from exc
    if len(values) != n:
        raise SpecError(f"{where}: expected {n} numbers, got {text!r}")
    return values


def _attr(el: ET.Element, key: str, where: str) -> float:
    try:
        return float(el.attrib[key])
    except KeyError as exc:
        raise SpecError(f"{where}: missing attribute {key!r}") from exc
    except ValueError as exc:
        raise SpecError(f"{where}: {key}={el.attrib[key]!r} is not a number") from exc


def _read_link(el: ET.Element, path: Path) -> LinkSpec:
    name = el.attrib.get("name", "?")
    where = f"{path}: link {name!r}"
    mass, com, inertia = 0.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    inertial = el.find("inertial")
    if inertial is not None:
        mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
        if mass_el is None or inertia_el is None:
            raise SpecError(f"{where}: <inertial> needs <mass> and <inertia>")
        mass = _attr(mass_el, "value", where)
        origin = inertial.find("origin")
        com = _floats(origin.attrib.get("xyz") if origin is not None else None, 3, 0.0, where)
        inertia = tuple(_attr(inertia_el, k, where) for k in ("ixx", "iyy", "izz"))
        if mass < 0 or min(inertia) < 0:
            raise SpecError(f"{where}: negative mass or inertia")
    spheres = []
    for coll in el.findall("collision"):
        origin = coll.find("origin")
        centre = _floats(origin.attrib.get("xyz") if origin is not None else None, 3, 0.0, where)
        sphere = coll.find("geometry/sphere")
        if sphere is None:
            raise SpecError(f"{where}: only sphere collision shapes are supported here")
        spheres.append((centre, _attr(sphere, "radius", where)))
    return LinkSpec(name, mass, com, inertia, tuple(spheres))  # type: ignore[arg-type]


def _read_joint(el: ET.Element, path: Path) -> JointSpec:
    name = el.attrib.get("name", "?")
    where = f"{path}: joint {name!r}"
    parent, child = el.find("parent"), el.find("child")
    if parent is None or child is None:
        raise SpecError(f"{where}: needs <parent> and <child>")
    origin = el.find("origin")
    xyz = _floats(origin.attrib.get("xyz") if origin is not None else None, 3, 0.0, where)
    rpy = _floats(origin.attrib.get("rpy") if origin is not None else None, 3, 0.0, where)
    if any(abs(a) > 0 for a in rpy):
        raise SpecError(f"{where}: rotated joint frames are not supported (rpy={rpy})")
    axis_el = el.find("axis")
    axis = _floats(axis_el.attrib.get("xyz") if axis_el is not None else None, 3, 0.0, where)
    lower, upper, effort = -np.inf, np.inf, 0.0
    limit = el.find("limit")
    jtype = el.attrib.get("type", "")
    if jtype in ("revolute", "prismatic"):
        if limit is None:
            raise SpecError(f"{where}: a {jtype} joint needs <limit>")
        lower, upper = _attr(limit, "lower", where), _attr(limit, "upper", where)
        effort = _attr(limit, "effort", where)
        if not lower < upper:
            raise SpecError(f"{where}: lower limit {lower} is not below upper {upper}")
    elif jtype != "fixed":
        raise SpecError(f"{where}: joint type {jtype!r} is not supported (revolute, prismatic, fixed)")
    return JointSpec(name, jtype, parent.attrib["link"], child.attrib["link"], xyz, axis,  # type: ignore[arg-type]
                     lower, upper, effort)


@lru_cache(maxsize=8)
def load_spec(urdf_path: str | Path = DEFAULT_URDF) -> WalkerSpec:
    """Read the walker URDF at ``urdf_path`` into a :class:`WalkerSpec`.

    Raises :class:`SpecError` naming the file and what is wrong with it.
    """
    path = Path(urdf_path).resolve()
    if not path.is_file():
        raise SpecError(f"{path}: URDF file not found")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SpecError(f"{path}: not valid XML ({exc})") from exc
    if root.tag != "robot":
        raise SpecError(f"{path}: root element is <{root.tag}>, expected <robot>")
    links = {el.attrib.get("name", "?"): _read_link(el, path) for el in root.findall("link")}
    joints = {el.attrib.get("name", "?"): _read_joint(el, path) for el in root.findall("joint")}
    for j in joints.values():
        for link in (j.parent, j.child):
            if link not in links:
                raise SpecError(f"{path}: joint {j.name!r} names unknown link {link!r}")

    def one(kind: str, pred) -> list[JointSpec]:
        return [j for j in joints.values() if j.type == kind and pred(j)]

    slide_x = one("prismatic", lambda j: tuple(j.axis) == (1.0, 0.0, 0.0))
    slide_z = one("prismatic", lambda j: tuple(j.axis) == (0.0, 0.0, 1.0))
    if len(slide_x) != 1 or len(slide_z) != 1:
        raise SpecError(f"{path}: expected one prismatic joint along x and one along z (the boom)")
    waist = slide_z[0].child
    hips = one("revolute", lambda j: j.parent == waist)
    if len(hips) != 2:
        raise SpecError(f"{path}: expected two revolute hip joints on link {waist!r}, found {len(hips)}")
    hip_r, hip_l = sorted(hips, key=lambda j: j.origin_m[1])  # right leg at negative y
    knees = []
    for hip in (hip_r, hip_l):
        below = one("revolute", lambda j, h=hip: j.parent == h.child)
        if len(below) != 1:
            raise SpecError(f"{path}: expected one knee joint below {hip.name!r}")
        knees.append(below[0])
    feet = []
    leg_length = []
    for knee in knees:
        fixed = [j for j in joints.values() if j.parent == knee.child and links[j.child].spheres]
        if len(fixed) != 1:
            raise SpecError(f"{path}: expected one foot link with a collision sphere below {knee.name!r}")
        foot = links[fixed[0].child]
        feet.append(foot.name)
        # Lowest point of the foot below its hip with every joint at zero.
        lowest = min(c[2] - r for c, r in foot.spheres)
        leg_length.append(-(knee.origin_m[2] + fixed[0].origin_m[2] + lowest))
    # The waist origin is the hip axis here; hips sit at waist z = hip origin z.
    standing = float(np.mean(leg_length)) - hip_r.origin_m[2]
    x0 = sum(j.origin_m[0] for j in joints.values() if j.type != "revolute" and j.child in
             _ancestors(joints, waist))
    z0 = sum(j.origin_m[2] for j in joints.values() if j.type != "revolute" and j.child in
             _ancestors(joints, waist))
    dof = (slide_x[0].name, slide_z[0].name, hip_r.name, hip_l.name, knees[0].name, knees[1].name)
    return WalkerSpec(path, links, joints, dof, (feet[0], feet[1]), waist, (x0, z0), standing)


def _ancestors(joints: dict[str, JointSpec], link: str) -> set[str]:
    """``link`` and every link above it in the tree."""
    parent_of = {j.child: j.parent for j in joints.values()}
    out = {link}
    while link in parent_of:
        link = parent_of[link]
        out.add(link)
    return out
