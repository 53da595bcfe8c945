"""A robot as numbers: an engine-free reading of its URDF.

Every other module takes joint names, limits, masses, contact links and collision shapes from
a :class:`RobotSpec`, never from constants of its own, so that editing the URDF (and the robot's
``robot.toml``, for what URDF cannot say) is the only way to change the robot. The paper's
walker is a :class:`WalkerSpec`, a RobotSpec with its boom, legs and feet found by structure
(:func:`load_spec`); any other planar robot is read by :func:`load_robot_spec`.

The walker's joint roles:
they are found from the kinematic structure, not from names: the forward slider is
the prismatic joint along x, the vertical slider the prismatic joint along z, the hips the
revolute joints on the waist (right = negative y), the knees the revolute joints below them,
and the feet the links that carry collision geometry.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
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
class ShapeSpec:
    """One collision shape in its link's frame: a sphere, or a capsule (a cylinder of
    ``length_m`` capped by two hemispheres, its axis along the shape frame's z, as URDF and
    PyBullet define it) whose frame is turned by ``rpy`` (rad)."""

    kind: str  # "sphere" or "capsule"
    origin_m: tuple[float, float, float]
    radius_m: float
    length_m: float = 0.0
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def axis(self) -> np.ndarray:
        """The capsule's axis in the link frame (unit vector): the shape frame's z turned by rpy."""
        r, p, y = self.rpy
        return np.array([np.cos(y) * np.sin(p) * np.cos(r) + np.sin(y) * np.sin(r),
                         np.sin(y) * np.sin(p) * np.cos(r) - np.cos(y) * np.sin(r),
                         np.cos(p) * np.cos(r)])

    def end_points(self) -> tuple[np.ndarray, np.ndarray]:
        """The centres of the two end spheres in the link frame (m); both the centre for a sphere."""
        c = np.asarray(self.origin_m, float)
        half = 0.5 * self.length_m * self.axis
        return c - half, c + half


@dataclass(frozen=True)
class LinkSpec:
    """One rigid body: mass (kg), COM in the link frame (m), inertia about the COM (kg m^2)."""

    name: str
    mass_kg: float
    com_m: tuple[float, float, float]
    inertia_diag: tuple[float, float, float]
    # Collision spheres, each as (centre in the link frame (m), radius (m)).
    spheres: tuple[tuple[tuple[float, float, float], float], ...] = ()
    # Every collision shape, spheres and capsules, in the URDF's order.
    shapes: tuple[ShapeSpec, ...] = ()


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
    damping: float = 0.0  # viscous joint damping, N m s/rad (N s/m for a slider), URDF <dynamics>


@dataclass(frozen=True)
class RobotSpec:
    """A planar robot, read from its URDF (and the parts of its ``robot.toml`` that URDF cannot
    carry: rotor inertias, per-link friction, self-collision, MuJoCo-only contact parameters).

    Canonical generalised coordinates, used by every backend and by the tasks, are
    ``dof_joints``: the planar root's joints first (forward slider, vertical slider and, where
    the body may pitch, its hinge), then the others. ``actuated_joints`` take the torques, in
    action order; ``contact_links`` are the links whose ground contacts the engines report.
    """

    urdf_path: Path
    links: dict[str, LinkSpec]
    joints: dict[str, JointSpec]
    dof_joints: tuple[str, ...]
    actuated_joints: tuple[str, ...]
    contact_links: tuple[str, ...]
    # The body the task follows (the walker's waist, Hopper's torso): its world position is the
    # robot's position in rewards, falls and films.
    root_link: str
    name: str = "walker"
    # Reflected rotor inertia per joint (kg m^2; MuJoCo's armature): added to that joint's
    # diagonal of the mass matrix. Empty: none.
    armature: dict[str, float] = field(default_factory=dict)
    # The friction coefficient of each link's contact with the ground (the pair's value), times
    # PhysicsConfig.friction; None: PhysicsConfig.friction for every link (the walker).
    link_friction: dict[str, float] | None = None
    # Whether links that are not parent and child collide with each other (the walker's never do).
    self_collision: bool = False
    # MuJoCo-only contact parameters, kept for a model made to match a MuJoCo original, with
    # no counterpart in the other engines: geom_solimp, geom_margin, floor_solimp,
    # joint_limit_solref ("mujoco-default" keeps MuJoCo's soft limits).
    mujoco: dict[str, object] = field(default_factory=dict)

    @property
    def leg_joints(self) -> tuple[str, ...]:
        """The actuated joints (the walker's four legs: hipR, hipL, kneeR, kneeL)."""
        return self.actuated_joints

    @property
    def foot_links(self) -> tuple[str, ...]:
        """The links whose contacts are reported (the walker's feet: right, left)."""
        return self.contact_links

    @property
    def n_dof(self) -> int:
        return len(self.dof_joints)

    @property
    def moving_links(self) -> tuple[str, ...]:
        """Links that some joint moves: everything below the first joint."""
        return tuple(self.subtree(self.joints[self.dof_joints[0]].child))

    @property
    def colliding_links(self) -> tuple[str, ...]:
        """Links with collision shapes, in the URDF's order."""
        return tuple(name for name, link in self.links.items() if link.shapes)

    @property
    def total_mass_kg(self) -> float:
        return float(sum(link.mass_kg for link in self.links.values()))

    @property
    def robot_mass_kg(self) -> float:
        """Mass of the root link and everything below it (the walker's boom excluded)."""
        return float(sum(self.links[name].mass_kg for name in self.subtree(self.root_link)))

    @property
    def lower_limits(self) -> np.ndarray:
        """Lower limits of the actuated joints (rad or m)."""
        return np.array([self.joints[j].lower for j in self.actuated_joints])

    @property
    def upper_limits(self) -> np.ndarray:
        return np.array([self.joints[j].upper for j in self.actuated_joints])

    @property
    def dof_lower(self) -> np.ndarray:
        """Lower limits of every canonical coordinate (-inf where unlimited)."""
        return np.array([self.joints[j].lower for j in self.dof_joints])

    @property
    def dof_upper(self) -> np.ndarray:
        return np.array([self.joints[j].upper for j in self.dof_joints])

    def subtree(self, root: str) -> list[str]:
        """``root`` and every link below it."""
        out, stack = [], [root]
        while stack:
            link = stack.pop()
            out.append(link)
            stack.extend(j.child for j in self.joints.values() if j.parent == link)
        return out

    def link_groups(self) -> dict[str, tuple[str, ...]]:
        """The moving links by body part, for the body-part mass scales: none for a robot
        other than the walker (its mass_scale alone applies)."""
        return {}

    def friction_of(self, link: str, friction: float) -> float:
        """The ground contact friction coefficient of ``link`` with PhysicsConfig.friction ``friction``."""
        if self.link_friction is None:
            return friction
        return self.link_friction.get(link, 1.0) * friction

    def root_position(self, q: np.ndarray) -> tuple[float, float]:
        """World (x, z) of the root link's origin (m) for generalised coordinates ``q``: the
        root sliders' values (a planar robot's root frame starts at the world origin)."""
        return float(q[0]), float(q[1])


@dataclass(frozen=True)
class WalkerSpec(RobotSpec):
    """The paper's walker, read from its URDF.

    ``dof_joints = (slide_x, slide_z, hipR, hipL, kneeR, kneeL)``; the four leg joints
    (the actuated ones, in the paper's observation order) are ``dof_joints[2:]``.
    """

    # Waist origin in the world at q = 0 (m): the slider joints' origins summed.
    waist_origin_m: tuple[float, float] = (0.0, 0.0)  # (x, z)
    # Height of the waist origin above the ground when both straight legs touch it (m).
    standing_height_m: float = 0.0

    @property
    def waist_link(self) -> str:
        return self.root_link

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

    def root_position(self, q: np.ndarray) -> tuple[float, float]:
        return self.waist_position(q)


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
    shapes = []
    for coll in el.findall("collision"):
        origin = coll.find("origin")
        centre = _floats(origin.attrib.get("xyz") if origin is not None else None, 3, 0.0, where)
        rpy = _floats(origin.attrib.get("rpy") if origin is not None else None, 3, 0.0, where)
        sphere, capsule = coll.find("geometry/sphere"), coll.find("geometry/capsule")
        if sphere is not None:
            shapes.append(ShapeSpec("sphere", centre, _attr(sphere, "radius", where)))  # type: ignore[arg-type]
        elif capsule is not None:
            shapes.append(ShapeSpec("capsule", centre, _attr(capsule, "radius", where),  # type: ignore[arg-type]
                                    _attr(capsule, "length", where), rpy))  # type: ignore[arg-type]
        else:
            raise SpecError(f"{where}: only sphere and capsule collision shapes are supported here")
    spheres = tuple((sh.origin_m, sh.radius_m) for sh in shapes if sh.kind == "sphere")
    return LinkSpec(name, mass, com, inertia, spheres, tuple(shapes))  # type: ignore[arg-type]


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
    dynamics = el.find("dynamics")
    damping = _attr(dynamics, "damping", where) if dynamics is not None and "damping" in dynamics.attrib else 0.0
    if damping < 0:
        raise SpecError(f"{where}: negative damping {damping}")
    if jtype == "continuous":  # an unlimited hinge (a planar robot's pitch)
        jtype = "revolute"
        if limit is not None and "effort" in limit.attrib:
            effort = _attr(limit, "effort", where)
    elif jtype in ("revolute", "prismatic"):
        if limit is None:
            raise SpecError(f"{where}: a {jtype} joint needs <limit>")
        lower, upper = _attr(limit, "lower", where), _attr(limit, "upper", where)
        effort = _attr(limit, "effort", where)
        if not lower < upper:
            raise SpecError(f"{where}: lower limit {lower} is not below upper {upper}")
    elif jtype != "fixed":
        raise SpecError(f"{where}: joint type {jtype!r} is not supported (revolute, continuous, prismatic, fixed)")
    return JointSpec(name, jtype, parent.attrib["link"], child.attrib["link"], xyz, axis,  # type: ignore[arg-type]
                     lower, upper, effort, damping)


def _parse_urdf(urdf_path: str | Path) -> tuple[Path, dict[str, LinkSpec], dict[str, JointSpec]]:
    """The URDF's links and joints, checked; SpecError naming the file and what is wrong."""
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
    return path, links, joints


@lru_cache(maxsize=8)
def load_spec(urdf_path: str | Path = DEFAULT_URDF) -> WalkerSpec:
    """Read the walker URDF at ``urdf_path`` into a :class:`WalkerSpec`.

    Raises :class:`SpecError` naming the file and what is wrong with it.
    """
    path, links, joints = _parse_urdf(urdf_path)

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
    return WalkerSpec(path, links, joints, dof, dof[2:], (feet[0], feet[1]), waist,
                      waist_origin_m=(x0, z0), standing_height_m=standing)


def _ancestors(joints: dict[str, JointSpec], link: str) -> set[str]:
    """``link`` and every link above it in the tree."""
    parent_of = {j.child: j.parent for j in joints.values()}
    out = {link}
    while link in parent_of:
        link = parent_of[link]
        out.add(link)
    return out


def load_robot_spec(urdf_path: str | Path, *, dof_joints: tuple[str, ...], actuated_joints: tuple[str, ...],
                    contact_links: tuple[str, ...], root_link: str, name: str = "robot",
                    armature: dict[str, float] | None = None, link_friction: dict[str, float] | None = None,
                    self_collision: bool = False, mujoco: dict[str, object] | None = None,
                    where: str = "robot.toml") -> RobotSpec:
    """A planar robot other than the walker: its URDF, with the roles its ``robot.toml``
    (``where``, for the messages) gives the joints and links. SpecError naming the file and
    the field for a name the URDF lacks or a root that is not planar."""
    path, links, joints = _parse_urdf(urdf_path)
    movable = [j for j, spec in joints.items() if spec.type != "fixed"]
    for field_name, names, pool in (("dof_joints", dof_joints, movable), ("actuated_joints", actuated_joints, dof_joints),
                                    ("contact_links", contact_links, list(links)), ("root_link", (root_link,), list(links)),
                                    ("armature", tuple(armature or ()), dof_joints),
                                    ("link_friction", tuple(link_friction or ()), list(links))):
        bad = [n for n in names if n not in pool]
        if bad:
            raise SpecError(f"{where}: {field_name}: {', '.join(map(repr, bad))} not among "
                            f"{'the movable joints' if 'joint' in field_name or field_name == 'armature' else 'the links'} "
                            f"of {path.name} ({', '.join(pool)})")
    if sorted(dof_joints) != sorted(movable):
        raise SpecError(f"{where}: dof_joints must list every movable joint of {path.name} once: "
                        f"{', '.join(movable)}")
    first, second = joints[dof_joints[0]], joints[dof_joints[1]]
    if not (first.type == second.type == "prismatic" and tuple(first.axis) == (1.0, 0.0, 0.0)
            and tuple(second.axis) == (0.0, 0.0, 1.0)):
        raise SpecError(f"{where}: dof_joints must start with the planar root's forward slider (prismatic along "
                        f"x) and vertical slider (prismatic along z); {path.name} has {first.name!r} "
                        f"({first.type}, axis {first.axis}) and {second.name!r} ({second.type}, axis {second.axis})")
    for link in contact_links:
        if not links[link].shapes:
            raise SpecError(f"{where}: contact_links: {link!r} has no collision shape in {path.name}")
    for label, values in (("armature", armature or {}), ("link_friction", link_friction or {})):
        for key, value in values.items():
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 <= value < 1e6):
                raise SpecError(f"{where}: {label}.{key} = {value!r}: expected a number >= 0")
    return RobotSpec(path, links, joints, tuple(dof_joints), tuple(actuated_joints), tuple(contact_links),
                     root_link, name, dict(armature or {}), None if link_friction is None else dict(link_friction),
                     bool(self_collision), dict(mujoco or {}))
