"""The engine-free renderer: one frame of a planar robot, drawn from its state alone.

Every engine's state is drawn by this one function, from the URDF's own geometry and the
canonical generalised coordinates (``spec.dof_joints``). The walker (:class:`WalkerDrawing`,
``q = (slide_x, slide_z, hipR, hipL, kneeR, kneeL)``) has its link lengths from the joint origins
and its feet from the collision spheres; any other planar robot (:class:`RobotDrawing`: Hopper,
Walker2d) is drawn as its collision shapes, capsules and spheres. The same state
gives the same pixels whichever engine produced it, so any difference between two engines'
videos is the physics. Headless: Pillow draws into memory, no display, no GL, no GPU.

The picture is a side view (x forward to the right, z up) that follows the waist: ground,
distance ticks every 0.1 m and labels every metre from the start, the goal line, the
waist's trail, the right (near, dark) and left (far, light) leg, the feet lit while the
engine reports them in contact, and time, distance and speed as text. Another robot's
picture follows its root link with a window a few of its heights wide (no goal: its task has
none), its contact links lit while in contact.
"""

from __future__ import annotations

import importlib.util
import math
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from biped_bench.model.spec import RobotSpec, ShapeSpec, WalkerSpec

# Colours (RGB). Legs are neutral, so that the engine colours (panel labels) stay the engines'.
SKY = (250, 250, 248)
GROUND = (222, 216, 204)
GROUND_LINE = (120, 112, 100)
TICK = (120, 112, 100)
NEAR_LEG = (52, 66, 82)  # right leg, nearer the camera
FAR_LEG = (150, 162, 175)  # left leg, behind
WAIST = (70, 70, 70)
BOOM = (175, 175, 175)
FOOT_OFF = (255, 255, 255)
FOOT_ON = (240, 180, 0)  # a foot the engine reports in contact
TRAIL = (0, 114, 178)
GOAL = (0, 158, 115)
TEXT = (30, 30, 30)
FELL = (213, 94, 0)
TORSO = WAIST  # another robot's root link
JOINT = (214, 218, 224)  # a small disc on each hinge of another robot, so that its segments read apart
HINGE_M = 0.016  # that disc's radius (m)

LIMB_WIDTH_M = 0.022  # drawn thickness of thighs and shanks (the URDF gives them no shape)
# The URDF gives the waist no shape either: it is drawn as a box around its COM.
WAIST_BOX_M = (0.11, 0.05)  # length along x, height (m)
TRAIL_S = 2.0  # the waist's trail shows this many seconds (s)
SUPERSAMPLE = 2  # drawn at twice the size and reduced: smooth edges without an anti-aliasing rasteriser


def hex_rgb(color: str) -> tuple[int, int, int]:
    """"#RRGGBB" as an (r, g, b) tuple."""
    c = color.lstrip("#")
    return int(c[0:2], 16), int(c[2:4], 16), int(c[4:6], 16)


@lru_cache(maxsize=8)
def font(size_px: int, bold: bool = False) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """DejaVu Sans (shipped with matplotlib) at ``size_px``; Pillow's own font if it is missing."""
    spec = importlib.util.find_spec("matplotlib")
    if spec is not None and spec.submodule_search_locations:
        name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
        path = Path(list(spec.submodule_search_locations)[0]) / "mpl-data" / "fonts" / "ttf" / name
        if path.is_file():
            return ImageFont.truetype(str(path), size_px, layout_engine=ImageFont.Layout.BASIC)
    return ImageFont.load_default(size_px)


@lru_cache(maxsize=1024)
def _text_image(text: str, size_px: int, bold: bool, color: tuple[int, int, int]
                ) -> tuple[Image.Image, int, int, float]:
    """``text`` drawn once on a transparent image, its offset from the text origin and its
    advance width (px)."""
    f = font(size_px, bold)
    left, top, right, bottom = f.getbbox(text)
    im = Image.new("RGBA", (max(1, right - left), max(1, bottom - top)), (*color, 0))
    ImageDraw.Draw(im).text((-left, -top), text, font=f, fill=(*color, 255))
    return im, left, top, f.getlength(text)


def text_width(text: str, size_px: int, bold: bool = False) -> float:
    """Advance width of ``text`` (px), from the cache of glyphs (no kerning)."""
    return sum(_glyph(c, size_px, bold)[1] for c in text)


def paste_text(img: Image.Image, xy: tuple[float, float], text: str, size_px: int,
               color: tuple[int, int, int], bold: bool = False, anchor: str = "la") -> None:
    """Draw ``text`` at ``xy`` like ``ImageDraw.text`` with anchor "la", "ra" or "mt" (left, right
    or middle of its top line), from a cache: static labels cost a paste, not a rasterisation."""
    im, left, top, width = _text_image(text, size_px, bold, color)
    x = xy[0] - {"l": 0.0, "r": width, "m": width / 2}[anchor[0]]
    box = (int(round(x + left)), int(round(xy[1] + top)))
    img.paste(im, box, im)


@lru_cache(maxsize=512)
def _glyph(char: str, size_px: int, bold: bool) -> tuple[np.ndarray, float]:
    """One character's coverage (line height x cell width, uint8) and its advance (px)."""
    f = font(size_px, bold)
    ascent, descent = f.getmetrics()
    advance = f.getlength(char)
    cell = Image.new("L", (int(math.ceil(advance)) + 2, ascent + descent), 0)
    ImageDraw.Draw(cell).text((0, 0), char, fill=255, font=f)
    return np.asarray(cell), advance


def paste_line(img: Image.Image, xy: tuple[float, float], text: str, size_px: int,
               color: tuple[int, int, int], bold: bool = False, anchor: str = "la") -> None:
    """Draw a line that changes every frame (numbers) from cached glyphs, put together in numpy
    and pasted once, instead of rasterising it anew each frame (no kerning: none is needed for
    digits and units). ``anchor``: "la" or "ra" (left or right end of the line's top)."""
    glyphs = [_glyph(c, size_px, bold) for c in text]
    if not glyphs:
        return
    x = np.cumsum([0.0] + [g[1] for g in glyphs])
    height = glyphs[0][0].shape[0]
    mask = np.zeros((height, int(math.ceil(x[-1])) + 2), np.uint8)
    for (cover, _), left in zip(glyphs, x):
        at = int(round(left))
        region = mask[:, at:at + cover.shape[1]]
        np.maximum(region, cover[:, :region.shape[1]], out=region)
    left = xy[0] - (x[-1] if anchor[0] == "r" else 0.0)
    img.paste(color, (int(round(left)), int(round(xy[1]))), Image.fromarray(mask))


@dataclass(frozen=True)
class _Limb:
    """A drawn part: a segment between two points of one link, or a sphere, in the link frame."""

    link: str
    start: tuple[float, float]  # (x, z) in the link frame (m)
    end: tuple[float, float] | None  # None: a sphere at start
    radius_m: float
    near: bool  # right leg (drawn in front) or not


def _tree(spec: RobotSpec) -> tuple[dict[str, list], list[str]]:
    """Each link's child joints, and the links no joint moves into (sorted)."""
    children: dict[str, list] = {}
    for joint in spec.joints.values():
        children.setdefault(joint.parent, []).append(joint)
    return children, sorted(set(children) - {j.child for j in spec.joints.values()})


def _link_poses(spec: RobotSpec, children: dict[str, list], roots: list[str], q: Sequence[float]
                ) -> dict[str, tuple[float, float, float]]:
    """World pose (x, z, pitch) of every link (m, m, rad) for coordinates ``q`` (``spec.dof_joints``).

    Pitch is the rotation about +y: a vector (vx, vz) in the link frame is
    (vx cos p + vz sin p, -vx sin p + vz cos p) in the world. Sliders along x or z and hinges
    about +-y move in the plane; other axes are out of it and move nothing in the picture.
    """
    value = dict(zip(spec.dof_joints, (float(v) for v in q)))
    poses: dict[str, tuple[float, float, float]] = {}
    stack = [(root, (0.0, 0.0, 0.0)) for root in roots]
    while stack:
        link, (x, z, p) = stack.pop()
        poses[link] = (x, z, p)
        c, s = math.cos(p), math.sin(p)
        for joint in children.get(link, ()):
            ox, oz = joint.origin_m[0], joint.origin_m[2]
            jx, jz, jp = x + ox * c + oz * s, z - ox * s + oz * c, p
            v = value.get(joint.name, 0.0)
            if joint.type == "prismatic":
                ax, az = joint.axis[0], joint.axis[2]
                jx, jz = jx + v * (ax * c + az * s), jz + v * (-ax * s + az * c)
            elif joint.type == "revolute":
                jp = p + v * joint.axis[1]
            stack.append((joint.child, (jx, jz, jp)))
    return poses


@dataclass
class WalkerDrawing:
    """The walker's planar kinematics and drawn parts, read once from a :class:`WalkerSpec`."""

    spec: WalkerSpec
    limbs: list[_Limb] = field(default_factory=list)
    _children: dict[str, list] = field(init=False, repr=False)
    _roots: list[str] = field(init=False, repr=False)
    # The camera: metres of the world in the frame's height, and how far ahead of the waist it looks (m).
    metres_high = 0.68
    lead_m = 0.12

    def __post_init__(self) -> None:
        spec = self.spec
        right = set(spec.subtree(spec.joints[spec.leg_joints[0]].child))
        legs = set(spec.subtree(spec.waist_link)) - {spec.waist_link}
        for joint in spec.joints.values():
            if joint.parent not in legs:
                continue  # the waist is drawn as a box, the boom as a stub
            end = (joint.origin_m[0], joint.origin_m[2])
            self.limbs.append(_Limb(joint.parent, (0.0, 0.0), end, LIMB_WIDTH_M / 2, joint.parent in right))
        for link in spec.foot_links:
            for centre, radius in spec.links[link].spheres:
                self.limbs.append(_Limb(link, (centre[0], centre[2]), None, radius, link in right))
        # The tree, once: each link's child joints, and the links no joint moves into.
        self._children, self._roots = _tree(spec)

    def link_poses(self, q: Sequence[float]) -> dict[str, tuple[float, float, float]]:
        """World pose (x, z, pitch) of every link (m, m, rad) for coordinates ``q``: see :func:`_link_poses`."""
        return _link_poses(self.spec, self._children, self._roots, q)


@dataclass(frozen=True)
class _Part:
    """One collision shape of another robot, in its link's frame: a capsule between the centres
    of its end spheres ``a`` and ``b`` (x, z in m), or a sphere at ``a`` (``b`` None)."""

    link: str
    a: tuple[float, float]
    b: tuple[float, float] | None
    radius_m: float
    near: bool  # drawn in front (the root and its first limb chain) or behind (the other chains)
    contact: int | None  # its index in spec.contact_links: lit while the engine reports contact


def _shape_ends(shape: ShapeSpec) -> tuple[tuple[float, float], tuple[float, float] | None]:
    """A shape's drawn end points (x, z) in the link frame (m): the capsule's two end-sphere
    centres, or the sphere's centre and None."""
    a, b = shape.end_points()
    if shape.kind != "capsule":
        return (float(a[0]), float(a[2])), None
    return (float(a[0]), float(a[2])), (float(b[0]), float(b[2]))


@dataclass
class RobotDrawing:
    """Any planar robot (a :class:`RobotSpec`: Hopper, Walker2d) as its collision shapes, read
    once: forward kinematics from ``spec.dof_joints``, each capsule a rounded thick segment,
    each sphere a disc, the contact links lit while in contact.

    Where a link has several child chains (Walker2d's two legs at the torso), the first is drawn
    in front, dark, and the others behind it, light, as the walker's right and left legs.
    ``metres_high`` (the world in view, m) and ``lead_m`` are 1.6 and 0.1 of the robot's height
    at q = 0, so that its camera window is a few metres wide.
    """

    spec: RobotSpec
    parts: list[_Part] = field(default_factory=list)
    metres_high: float = field(init=False)
    lead_m: float = field(init=False)
    hinges: list[tuple[str, bool]] = field(init=False)  # (child link, near) of every hinge below the root

    def __post_init__(self) -> None:
        spec = self.spec
        self._children, self._roots = _tree(spec)
        far = self._far_links()
        contact = {link: i for i, link in enumerate(spec.contact_links)}
        for name, link in spec.links.items():
            for shape in link.shapes:
                a, b = _shape_ends(shape)
                self.parts.append(_Part(name, a, b, shape.radius_m, name not in far, contact.get(name)))
        below = set(spec.subtree(spec.root_link)) - {spec.root_link}
        self.hinges = [(j.child, j.child not in far) for j in spec.joints.values()
                       if j.type == "revolute" and j.child in below]
        height = self._height()
        self.metres_high, self.lead_m = 1.6 * height, 0.1 * height

    def _far_links(self) -> set[str]:
        """The links of every child chain but the first at a link with several (drawn behind)."""
        far: set[str] = set()
        for joints in self._children.values():
            for joint in joints[1:]:
                far.update(self.spec.subtree(joint.child))
        return far

    def _height(self) -> float:
        """The robot's height at q = 0 (m): its shapes' lowest to highest point; 1 m without shapes."""
        poses = self.link_poses(np.zeros(self.spec.n_dof))
        zs = [z for part in self.parts for z in self._ends_z(part, poses[part.link])]
        return max(zs) - min(zs) if zs else 1.0

    @staticmethod
    def _ends_z(part: _Part, pose: tuple[float, float, float]) -> list[float]:
        """The world heights of a part's top and bottom (m) at a link pose."""
        x, z, p = pose
        c, s = math.cos(p), math.sin(p)
        ends = [part.a] if part.b is None else [part.a, part.b]
        centres = [z - ex * s + ez * c for ex, ez in ends]
        return [max(centres) + part.radius_m, min(centres) - part.radius_m]

    def link_poses(self, q: Sequence[float]) -> dict[str, tuple[float, float, float]]:
        """World pose (x, z, pitch) of every link (m, m, rad) for coordinates ``q``: see :func:`_link_poses`."""
        return _link_poses(self.spec, self._children, self._roots, q)


def drawing_for(spec: RobotSpec) -> "WalkerDrawing | RobotDrawing":
    """The drawing of ``spec``: :class:`WalkerDrawing` for the walker, :class:`RobotDrawing` otherwise."""
    return WalkerDrawing(spec) if isinstance(spec, WalkerSpec) else RobotDrawing(spec)


@dataclass(frozen=True)
class View:
    """Frame size and camera: ``width`` x ``height`` pixels, ``metres_high`` of the world in view
    (None: the drawing's own, 0.68 m for the walker, 1.6 of its height for another robot)."""

    width: int = 480
    height: int = 270
    metres_high: float | None = None
    ground_frac: float = 0.185  # the ground line is this fraction of the height above the bottom edge
    lead_m: float | None = None  # the camera looks this far ahead of the root (m); None: the drawing's own


@dataclass(frozen=True)
class FrameText:
    """What a frame says besides the walker: a label (top right) and a status badge."""

    label: str = ""
    label_color: tuple[int, int, int] = TEXT
    status: str = ""  # e.g. "fell at 3.24 s"; drawn as a badge under the label
    status_color: tuple[int, int, int] = FELL


def end_badge(end: str, t_s: float) -> str:
    """The badge of an episode that ended: ``"fell at 3.24 s"`` or ``"goal at 9.14 s"``; another
    robot's "unhealthy" end (Gymnasium's termination: it fell or tipped over) is a fall."""
    return f"{'goal' if end == 'goal' else 'fell'} at {t_s:.2f} s"


def draw_frame(drawing: "WalkerDrawing | RobotDrawing", q: Sequence[float], contacts: Sequence[float], t_s: float,
               trail: np.ndarray | None = None, *, step_s: float = 0.02, x_start_m: float = 0.0,
               goal_distance_m: float | None = 10.0, view: View = View(), text: FrameText = FrameText()) -> np.ndarray:
    """One frame, (height, width, 3) uint8: :func:`draw_image` as an array."""
    return np.asarray(draw_image(drawing, q, contacts, t_s, trail, step_s=step_s, x_start_m=x_start_m,
                                 goal_distance_m=goal_distance_m, view=view, text=text))


@dataclass(frozen=True)
class _Camera:
    """The supersampled canvas and where the world lands on it: ``k`` times the view's size,
    ``ppm`` pixels per metre, the camera's x (m) and the ground line's row (px)."""

    k: int
    w: int
    h: int
    ppm: float
    cam_x: float
    ground_y: int

    @classmethod
    def following(cls, view: View, waist_x: float, drawing: "WalkerDrawing | RobotDrawing") -> "_Camera":
        """The camera of ``view`` that follows a waist (or root link) at ``waist_x`` (m), looking
        ``lead_m`` ahead, ``metres_high`` of the world in view (the view's, or else the drawing's)."""
        k = SUPERSAMPLE
        h = view.height * k
        metres_high = drawing.metres_high if view.metres_high is None else view.metres_high
        lead_m = drawing.lead_m if view.lead_m is None else view.lead_m
        return cls(k, view.width * k, h, h / metres_high, waist_x + lead_m,
                   h - int(round(view.ground_frac * view.height)) * k)

    def px(self, x: float, z: float) -> tuple[float, float]:
        """World (x, z) in metres -> canvas (column, row) in pixels."""
        return (self.w / 2 + (x - self.cam_x) * self.ppm, self.ground_y - z * self.ppm)


def _draw_ground(d: ImageDraw.ImageDraw, cam: _Camera, x_start_m: float, goal_distance_m: float | None
                 ) -> tuple[list[tuple[float, str]], float, bool]:
    """Ground, distance ticks from the start (every 0.1 m, longer every metre) and the goal flag
    (none for ``goal_distance_m`` None); returns the metre labels to write (x at the final size,
    text), the goal's column and whether the goal is near enough to draw."""
    k, w, h, ppm, ground_y = cam.k, cam.w, cam.h, cam.ppm, cam.ground_y
    d.rectangle((0, ground_y, w, h), fill=GROUND)
    d.line((0, ground_y, w, ground_y), fill=GROUND_LINE, width=2 * k)
    half_m = w / 2 / ppm
    first = math.floor((cam.cam_x - half_m - x_start_m) * 10)
    last = math.ceil((cam.cam_x + half_m - x_start_m) * 10)
    labels: list[tuple[float, str]] = []
    for i in range(first, last + 1):
        xi = cam.px(x_start_m + i / 10, 0.0)[0]
        major = i % 10 == 0
        d.line((xi, ground_y, xi, ground_y + (10 if major else 5) * k), fill=TICK, width=(2 if major else 1) * k)
        if major and (goal_distance_m is None or i != round(goal_distance_m * 10)):
            labels.append((xi / k, f"{i // 10} m"))
    if goal_distance_m is None:
        return labels, 0.0, False
    gx = cam.px(x_start_m + goal_distance_m, 0.0)[0]
    goal_in_view = -w < gx < 2 * w
    if goal_in_view:
        d.line((gx, ground_y, gx, ground_y - 0.5 * ppm), fill=GOAL, width=3 * k)
        d.polygon([(gx, ground_y - 0.5 * ppm), (gx + 0.09 * ppm, ground_y - 0.47 * ppm),
                   (gx, ground_y - 0.44 * ppm)], fill=GOAL)
    return labels, gx, goal_in_view


def _draw_trail(d: ImageDraw.ImageDraw, cam: _Camera, trail: np.ndarray | None, step_s: float) -> None:
    """The waist's trail over the last :data:`TRAIL_S` seconds (a whole episode of stepping back
    and forth would be a scribble)."""
    if trail is not None and len(trail) > 1:
        recent = np.asarray(trail, float)[-int(round(TRAIL_S / step_s)) - 1:]
        points = np.column_stack([cam.w / 2 + (recent[:, 0] - cam.cam_x) * cam.ppm, cam.ground_y - recent[:, 1] * cam.ppm])
        d.line(points.ravel().tolist(), fill=TRAIL, width=max(1, cam.k))  # px() for every point, in numpy


def _draw_leg(d: ImageDraw.ImageDraw, cam: _Camera, drawing: WalkerDrawing, poses: dict, contacts: Sequence[float],
              near: bool) -> None:
    """The near (right, dark) or far (left, light) leg: capsule segments, and feet lit (with a
    mark on the ground under them) while in contact."""
    for limb in drawing.limbs:
        if limb.near != near:
            continue
        lx, lz, p = poses[limb.link]
        c, s = math.cos(p), math.sin(p)
        a = cam.px(lx + limb.start[0] * c + limb.start[1] * s, lz - limb.start[0] * s + limb.start[1] * c)
        r = limb.radius_m * cam.ppm
        color = NEAR_LEG if near else FAR_LEG
        if limb.end is None:  # a foot
            side = 0 if limb.link == drawing.spec.foot_links[0] else 1
            lit = float(contacts[side]) > 0
            if lit:  # and a mark on the ground under it, visible at any size
                d.line((a[0] - 2.5 * r, cam.ground_y, a[0] + 2.5 * r, cam.ground_y), fill=FOOT_ON, width=3 * cam.k)
            d.ellipse((a[0] - r, a[1] - r, a[0] + r, a[1] + r), fill=FOOT_ON if lit else FOOT_OFF,
                      outline=color, width=max(1, int(0.3 * r)))
            continue
        b = cam.px(lx + limb.end[0] * c + limb.end[1] * s, lz - limb.end[0] * s + limb.end[1] * c)
        d.line((*a, *b), fill=color, width=int(round(2 * r)))
        for e in (a, b):  # round ends: the segments meet as a capsule chain
            d.ellipse((e[0] - r, e[1] - r, e[0] + r, e[1] + r), fill=color)


def _draw_bodies(d: ImageDraw.ImageDraw, cam: _Camera, drawing: WalkerDrawing, poses: dict,
                 contacts: Sequence[float]) -> None:
    """The boom, the far leg, the waist (a box around its COM) and the near leg, back to front."""
    wx, wz, _ = poses[drawing.spec.waist_link]
    # The boom: the waist slides along it and never rotates (drawn as a stub going back).
    d.line((*cam.px(wx - 0.6, wz + 0.03), *cam.px(wx, wz + 0.03)), fill=BOOM, width=2 * cam.k)
    _draw_leg(d, cam, drawing, poses, contacts, near=False)
    (cx, cz, _), (bw, bh) = drawing.spec.links[drawing.spec.waist_link].com_m, WAIST_BOX_M
    x0, y0 = cam.px(wx + cx - bw / 2, wz + cz + bh / 2)
    x1, y1 = cam.px(wx + cx + bw / 2, wz + cz - bh / 2)
    d.rounded_rectangle((x0, y0, x1, y1), radius=4 * cam.k, fill=WAIST)
    _draw_leg(d, cam, drawing, poses, contacts, near=True)


def _capsule(d: ImageDraw.ImageDraw, a: tuple[float, float], b: tuple[float, float], r: float,
             fill: tuple[int, int, int]) -> None:
    """A rounded thick segment from ``a`` to ``b`` (canvas px), ``r`` px its half-thickness."""
    dx, dy = b[0] - a[0], b[1] - a[1]
    n = math.hypot(dx, dy)
    if n > 1e-9:  # the side band: a quadrilateral, exact at any angle (a wide line's ends are not)
        ox, oy = -dy / n * r, dx / n * r
        d.polygon([(a[0] + ox, a[1] + oy), (b[0] + ox, b[1] + oy), (b[0] - ox, b[1] - oy), (a[0] - ox, a[1] - oy)],
                  fill=fill)
    for e in (a, b):
        d.ellipse((e[0] - r, e[1] - r, e[0] + r, e[1] + r), fill=fill)


def _draw_part(d: ImageDraw.ImageDraw, cam: _Camera, drawing: RobotDrawing, part: _Part, pose: tuple,
               contacts: Sequence[float]) -> None:
    """One shape of another robot: the root link dark grey, the front chain dark, the others
    light; a contact link lit (with a mark on the ground under it) while in contact."""
    lx, lz, p = pose
    c, s = math.cos(p), math.sin(p)
    a = cam.px(lx + part.a[0] * c + part.a[1] * s, lz - part.a[0] * s + part.a[1] * c)
    b = a if part.b is None else cam.px(lx + part.b[0] * c + part.b[1] * s, lz - part.b[0] * s + part.b[1] * c)
    r = part.radius_m * cam.ppm
    color = TORSO if part.link == drawing.spec.root_link else NEAR_LEG if part.near else FAR_LEG
    if part.contact is not None and float(contacts[part.contact]) > 0:
        x0, x1 = min(a[0], b[0]) - 1.5 * r, max(a[0], b[0]) + 1.5 * r
        d.line((x0, cam.ground_y, x1, cam.ground_y), fill=FOOT_ON, width=3 * cam.k)
        _capsule(d, a, b, r, color)  # an outline in the limb's colour, the contact colour inside
        _capsule(d, a, b, max(1.0, r - max(cam.k, 0.3 * r)), FOOT_ON)
    else:
        _capsule(d, a, b, r, color)


def _draw_robot(d: ImageDraw.ImageDraw, cam: _Camera, drawing: RobotDrawing, poses: dict,
                contacts: Sequence[float]) -> None:
    """Another robot's shapes back to front: the chains behind, then the root and the front
    chain; a small disc on every hinge below the root."""
    for near in (False, True):
        for part in drawing.parts:
            if part.near == near:
                _draw_part(d, cam, drawing, part, poses[part.link], contacts)
        r = HINGE_M * cam.ppm
        for link, hinge_near in drawing.hinges:
            if hinge_near == near:
                x, y = cam.px(*poses[link][:2])
                d.ellipse((x - r, y - r, x + r, y + r), fill=JOINT)


def _draw_ground_labels(img: Image.Image, view: View, gy: float, size: int, labels: list[tuple[float, str]],
                        gx: float | None, goal_distance_m: float | None) -> None:
    """The metre labels under the ticks and the goal's label (``gx`` its column at the final
    size, None when not in view), each left out where the edge would cut it."""
    w = view.width
    for xi, label in labels:
        half = text_width(label, size - 2) / 2
        if half <= xi <= w - half:  # a label the edge would cut is left out
            paste_text(img, (xi, gy + 12), label, size - 2, TICK, anchor="mt")
    if gx is not None:
        label = f"goal {goal_distance_m:g} m"
        half = text_width(label, size - 2) / 2
        if half <= gx <= w - half:
            paste_text(img, (gx, gy + 12), label, size - 2, GOAL, anchor="mt")


def _draw_overlays(img: Image.Image, view: View, size: int, text: FrameText, t_s: float, distance: float,
                   speed: float) -> None:
    """Time, distance and speed (top left, as much as fits beside the label: small panels drop
    the speed), the label (top right) and the status badge under it."""
    w = view.width
    room = w - 20 - (text_width(text.label, size + 1, True) if text.label else 0)
    for line in (f"t {t_s:5.2f} s    x {distance:5.2f} m    v {speed:5.2f} m/s", f"t {t_s:5.2f} s   x {distance:5.2f} m",
                 f"t {t_s:5.2f} s"):
        if text_width(line, size) <= room:
            break
    paste_line(img, (7, 6), line, size, TEXT)
    if text.label:
        paste_text(img, (w - 7, 6), text.label, size + 1, text.label_color, bold=True, anchor="ra")
    if text.status:
        d = ImageDraw.Draw(img)
        at = (w - 12, 12 + 2 * size)
        box = d.textbbox(at, text.status, font=font(size, bold=True), anchor="ra")
        d.rounded_rectangle((box[0] - 5, box[1] - 3, box[2] + 5, box[3] + 3), radius=4, fill=text.status_color)
        paste_text(img, at, text.status, size, (255, 255, 255), bold=True, anchor="ra")


def draw_image(drawing: "WalkerDrawing | RobotDrawing", q: Sequence[float], contacts: Sequence[float], t_s: float,
               trail: np.ndarray | None = None, *, step_s: float = 0.02, x_start_m: float = 0.0,
               goal_distance_m: float | None = 10.0, view: View = View(), text: FrameText = FrameText()
               ) -> Image.Image:
    """One frame, a ``view.width`` x ``view.height`` RGB image, of the robot at coordinates ``q``.

    ``contacts`` are the contacts of ``spec.contact_links`` (the walker's right and left foot;
    lit when > 0); ``t_s`` the episode time (s); ``trail`` the root link's (the walker's waist's)
    past world (x, z) positions (m), shape (n, 2), one per control step of ``step_s`` seconds,
    the last one the current position: it gives the speed shown (mean over the last second).
    ``goal_distance_m`` None: no goal line (another robot's task has none).
    The camera follows the root link. The result depends on these arguments only.
    """
    poses = drawing.link_poses(q)
    wx = poses[drawing.spec.root_link][0]
    cam = _Camera.following(view, wx, drawing)
    # Shapes are drawn at k times the size and reduced; text is drawn after, at the final size
    # (FreeType smooths it already, and large text is the costliest part of a frame).
    img = Image.new("RGB", (cam.w, cam.h), SKY)
    d = ImageDraw.Draw(img)
    labels, gx, goal_in_view = _draw_ground(d, cam, x_start_m, goal_distance_m)
    _draw_trail(d, cam, trail, step_s)
    if isinstance(drawing, WalkerDrawing):
        _draw_bodies(d, cam, drawing, poses, contacts)
    else:
        _draw_robot(d, cam, drawing, poses, contacts)
    img = img.reduce(cam.k)
    size = max(9, round(view.height / 20))  # 13-14 px at the default size
    _draw_ground_labels(img, view, cam.ground_y / cam.k, size, labels, gx / cam.k if goal_in_view else None,
                        goal_distance_m)
    _draw_overlays(img, view, size, text, t_s, wx - x_start_m, _speed(trail, step_s))
    return img


def _speed(trail: np.ndarray | None, step_s: float, window_s: float = 1.0) -> float:
    """Mean forward speed (m/s) over the last ``window_s`` of the trail (one point a step)."""
    if trail is None or len(trail) < 2:
        return 0.0
    back = min(len(trail) - 1, max(1, int(round(window_s / step_s))))
    return float(trail[-1][0] - trail[-1 - back][0]) / (back * step_s)
