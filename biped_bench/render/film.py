"""Side-by-side films: one panel per engine, one row per policy, in step, events marked.

A :class:`Track` is what one engine did in one episode (the generalised coordinates and
contacts at every control step, from the reset), of the walker or of any other planar robot
(Hopper, Walker2d: :func:`biped_bench.render.frame.drawing_for`). A :class:`Film` lays tracks out as a grid
(rows = policies, e.g. trained on each engine; columns = the engines they run in), draws
every panel with the engine-free renderer (:func:`biped_bench.render.frame.draw_frame`), and
marks, per row, the step at which the engines' waists (another robot's root links) first part by
more than ``part_threshold_m`` (5 cm) and each panel's fall. :func:`write_mp4` and :func:`write_gif`
encode it: MP4 (H.264) through PyAV, which ships the FFmpeg libraries it needs, and an
animated GIF through Pillow.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from biped_bench.analysis.style import engine_color
from biped_bench.model.spec import RobotSpec, WalkerSpec
from biped_bench.render.frame import (FELL, GOAL, TEXT, FrameText, RobotDrawing, View, WalkerDrawing, draw_image,
                                      drawing_for, end_badge, font, hex_rgb, paste_line, paste_text)

PART_THRESHOLD_M = 0.05  # waists further apart than this: the engines have parted
PART = FELL  # vermillion, as a fall: the parting mark
MUTED = (110, 110, 110)
BACKGROUND = (255, 255, 255)
HOLD_S = 1.0  # the last frame is held this long, so that the end can be read
FLASH_S = 0.6  # the row's panels are framed this long from the parting step
GAP = 6  # pixels between panels


@dataclass
class Track:
    """One engine's episode: ``q`` (n + 1, spec.n_dof) canonical coordinates and ``contacts``
    (n + 1, len(spec.contact_links)) at the reset and after every control step; ``end`` is "fell"
    or "goal" where the episode ended so, "" where it ran into its time limit or was cut short."""

    label: str
    q: np.ndarray
    contacts: np.ndarray
    end: str = ""

    @property
    def steps(self) -> int:
        return len(self.q) - 1

    def waist(self, spec: RobotSpec) -> np.ndarray:
        """World (x, z) of the waist (m) at every step, (n + 1, 2); another robot's root link's,
        whose frame is at the root sliders' values (its root frame starts at the world origin)."""
        return np.asarray(self.q, float)[:, :2] + np.asarray(getattr(spec, "waist_origin_m", (0.0, 0.0)))


def parted_links(spec: RobotSpec) -> str:
    """What the film compares between engines, in the plural: the walker's waists, another
    robot's root links (e.g. "torsos")."""
    return "waists" if isinstance(spec, WalkerSpec) else f"{spec.root_link}s"


def parting_step(tracks: Sequence[Track], spec: RobotSpec, threshold_m: float = PART_THRESHOLD_M) -> int | None:
    """The first step at which two tracks' waists are more than ``threshold_m`` apart (m, the
    distance in the x-z plane), a track that ended holding its last position; None if never
    (or fewer than two tracks)."""
    if len(tracks) < 2:
        return None
    n = max(t.steps for t in tracks) + 1
    paths = []
    for t in tracks:
        w = t.waist(spec)
        paths.append(np.concatenate([w, np.repeat(w[-1:], n - len(w), axis=0)]))
    far = np.zeros(n, bool)
    for a, b in itertools.combinations(paths, 2):
        far |= np.hypot(*(a - b).T) > threshold_m
    hits = np.flatnonzero(far)
    return int(hits[0]) if hits.size else None


@dataclass
class FilmRow:
    """One policy's tracks, one per engine, from the same start; ``title`` names the policy."""

    title: str
    tracks: list[Track]


@dataclass
class Film:
    """A synchronised grid of panels; ``frame(k)`` is the picture at control step ``k``."""

    rows: list[FilmRow]
    spec: RobotSpec
    step_s: float = 0.02
    goal_distance_m: float | None = 10.0  # None: no goal line (another robot's task has none)
    panel: View = View(360, 202)
    title: str = ""
    part_threshold_m: float = PART_THRESHOLD_M
    _drawing: WalkerDrawing | RobotDrawing = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.rows or not all(r.tracks for r in self.rows):
            raise ValueError("a film needs at least one row of at least one track")
        # Strips and text scale with the panel (sizes in pixels at the 225-pixel-high panel).
        self._u = self.panel.height / 225
        self.title_h, self.row_h = max(self._px(30), self._fs(15) + 8), max(self._px(24), self._fs(13) + 8)
        # The timeline strip: the bar (14 px down), tick labels under it, the legend under those.
        self.timeline_h = max(14, self._px(14)) + self._px(9) + 2 * self._fs(10) + 10
        self._drawing = drawing_for(self.spec)
        # Per row, the step at which its engines part (None: never).
        self.parted = [parting_step(r.tracks, self.spec, self.part_threshold_m) for r in self.rows]
        self.steps = max(t.steps for r in self.rows for t in r.tracks)
        cols = max(len(r.tracks) for r in self.rows)
        w = cols * self.panel.width + (cols + 1) * GAP
        h = self.title_h + len(self.rows) * (self.row_h + self.panel.height) + GAP + self.timeline_h
        self.size = (w + w % 2, h + h % 2)  # even sides, as H.264's 4:2:0 colour needs
        self._trails = [[t.waist(self.spec) for t in r.tracks] for r in self.rows]
        self._last_panels: dict[tuple[int, int], Image.Image] = {}  # an ended track's panel, drawn once
        self._background = self._draw_background()

    def _px(self, at_225: float) -> int:
        return int(round(at_225 * self._u))

    def _fs(self, at_225: float) -> int:
        """A font size: ``at_225`` pixels at the default panel height, never under 9."""
        return max(9, self._px(at_225))

    @property
    def hold_frames(self) -> int:
        return int(round(HOLD_S / self.step_s))

    @property
    def n_frames(self) -> int:
        """Frames of the film: the reset, every step of the longest track, and the hold."""
        return self.steps + 1 + self.hold_frames

    def events(self) -> list[dict]:
        """Every marked event: a row's parting step, each track's end (step and time in s)."""
        out = []
        for i, row in enumerate(self.rows):
            if self.parted[i] is not None:
                out.append({"row": i, "policy": row.title, "engine": "", "event": "parted",
                            "step": self.parted[i], "t_s": self.parted[i] * self.step_s})
            for t in row.tracks:
                out.append({"row": i, "policy": row.title, "engine": t.label, "event": t.end or "time_limit",
                            "step": t.steps, "t_s": t.steps * self.step_s})
        return out

    # -- layout ------------------------------------------------------------------------
    def _panel_origin(self, i: int, j: int) -> tuple[int, int]:
        return (GAP + j * (self.panel.width + GAP),
                self.title_h + i * (self.row_h + self.panel.height) + self.row_h)

    def _timeline_x(self, step: float) -> float:
        left, right = self._px(110), self.size[0] - self._px(20)
        return left + (right - left) * step / max(1, self.steps)

    def _draw_background(self) -> Image.Image:
        img = Image.new("RGB", self.size, BACKGROUND)
        d = ImageDraw.Draw(img)
        d.text((GAP + 2, self._px(7)), self.title, fill=TEXT, font=font(self._fs(15), bold=True))
        for i, row in enumerate(self.rows):
            y = self.title_h + i * (self.row_h + self.panel.height)
            d.text((GAP + 2, y + self._px(4)), row.title, fill=TEXT, font=font(self._fs(13), bold=True))
        # Timeline: the film's time axis with every event on it.
        y = self.size[1] - self.timeline_h + max(14, self._px(14))
        x0, x1 = self._timeline_x(0), self._timeline_x(self.steps)
        d.text((GAP + 2, y - self._px(8)), "timeline", fill=MUTED, font=font(self._fs(12)))
        d.line((x0, y, x1, y), fill=(200, 200, 200), width=4)
        seconds = self.steps * self.step_s
        every = next(e for e in (1, 2, 5, 10, 30, 60) if seconds <= 8 * e)  # at most 9 ticks
        for s in range(0, int(seconds) + 1, every):
            xs = self._timeline_x(s / self.step_s)
            d.line((xs, y + 3, xs, y + self._px(8)), fill=MUTED)
            d.text((xs, y + self._px(9)), f"{s} s", fill=MUTED, font=font(self._fs(10)), anchor="mt")
        for row, parted in zip(self.rows, self.parted):
            for t in row.tracks:
                if t.end:
                    xe = self._timeline_x(t.steps)
                    color = GOAL if t.end == "goal" else FELL
                    d.ellipse((xe - 5, y - 5, xe + 5, y + 5), fill=hex_rgb(engine_color(t.label)), outline=color, width=2)
            if parted is not None:
                xp = self._timeline_x(parted)
                d.polygon([(xp, y - 3), (xp - 5, y - 12), (xp + 5, y - 12)], fill=PART)
        parts = parted_links(self.spec)
        legend = (f"\u25b2 the engines part ({parts} > {self.part_threshold_m * 100:g} cm apart)     "
                  "\u25cf an episode ends (engine colour; red ring: a fall, green: the goal)")
        d.text((x0, self.size[1] - 3), legend, fill=MUTED, font=font(self._fs(10)), anchor="ld")
        return img

    # -- frames ------------------------------------------------------------------------
    def frame(self, k: int) -> np.ndarray:
        """The film's picture at step ``k`` (0 = the reset; past a track's end its last frame,
        with how it ended): (height, width, 3) uint8."""
        k = min(max(0, int(k)), self.steps)
        img = self._background.copy()
        d = ImageDraw.Draw(img)
        clock = f"t = {k * self.step_s:5.2f} s"
        size = self._fs(15)
        paste_line(img, (self.size[0] - GAP - 2, self._px(7)), clock, size, TEXT, bold=True, anchor="ra")
        flash = int(round(FLASH_S / self.step_s))
        for i, row in enumerate(self.rows):
            y = self.title_h + i * (self.row_h + self.panel.height) + self._px(5)
            step = self.parted[i]
            parted = step is not None and k >= step
            if len(row.tracks) > 1:
                note = (f"engines parted at {step * self.step_s:.2f} s" if parted
                        else f"engines within {self.part_threshold_m * 100:g} cm")
                paste_text(img, (self.size[0] - GAP - 2, y), note, self._fs(12), PART if parted else MUTED,
                           bold=parted, anchor="ra")
            for j, track in enumerate(row.tracks):
                panel = self._panel(i, j, min(k, track.steps))
                x, yp = self._panel_origin(i, j)
                img.paste(panel, (x, yp))
                if parted and k < step + flash:
                    d.rectangle((x - 3, yp - 3, x + self.panel.width + 2, yp + self.panel.height + 2),
                                outline=PART, width=3)
        y = self.size[1] - self.timeline_h + max(14, self._px(14))
        xc = self._timeline_x(k)
        d.line((xc, y - 9, xc, y + 6), fill=TEXT, width=2)
        return np.asarray(img)

    def _panel(self, i: int, j: int, s: int) -> Image.Image:
        """Row ``i``'s track ``j`` at its step ``s``; past its end, its last panel with how it ended."""
        track, trail = self.rows[i].tracks[j], self._trails[i][j]
        last = s == track.steps
        if last and (i, j) in self._last_panels:
            return self._last_panels[(i, j)]
        status = end_badge(track.end, track.steps * self.step_s) if last and track.end else ""
        text = FrameText(track.label, hex_rgb(engine_color(track.label)), status,
                         GOAL if track.end == "goal" else FELL)
        panel = draw_image(self._drawing, track.q[s], track.contacts[s], s * self.step_s, trail[:s + 1],
                           step_s=self.step_s, x_start_m=float(trail[0][0]), goal_distance_m=self.goal_distance_m,
                           view=self.panel, text=text)
        if last:
            self._last_panels[(i, j)] = panel
        return panel

    def resized(self, panel: View) -> "Film":
        """The same film with panels of another size (text and strips scale with them)."""
        return Film(self.rows, self.spec, self.step_s, self.goal_distance_m, panel, self.title, self.part_threshold_m)

    def frames(self) -> "itertools.chain[np.ndarray]":
        """Every frame in order (the last one repeated for the hold)."""
        last = [self.frame(self.steps)]
        return itertools.chain((self.frame(k) for k in range(self.steps)), last * (self.hold_frames + 1))


def write_mp4(frames, path: Path, fps: float, on_frame: Callable[[int], None] | None = None, crf: int = 28) -> int:
    """Encode RGB frames as H.264 MP4 (yuv420p, plays everywhere) at ``fps``; returns the count.
    ``on_frame(n)`` is called after the n-th frame."""
    import av

    path = Path(path)
    n = 0
    with av.open(str(path), mode="w") as container:
        stream = None
        for frame in frames:
            if stream is None:
                stream = container.add_stream("libx264", rate=int(round(fps)))
                stream.height, stream.width = frame.shape[:2]
                stream.pix_fmt = "yuv420p"
                # One thread: the encoding (and the file) is the same on any machine. CRF 28: flat
                # colours and thin lines stay sharp at half the bytes of x264's default 23.
                # veryfast with the quickest motion search: 25 % less time, the same size here.
                stream.options = {"crf": str(crf), "preset": "veryfast", "threads": "1",
                                  "x264-params": "me=dia:subme=1:rc-lookahead=10:trellis=0"}
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
            n += 1
            if on_frame is not None:
                on_frame(n)
        if stream is not None:
            for packet in stream.encode():
                container.mux(packet)
    return n


GIF_MAX_BYTES = 5_000_000  # a GIF to embed in a page or a README: a few MB at most
# (every how many control steps a frame, panel width in pixels), coarser and coarser: the first
# that fits GIF_MAX_BYTES is kept. At 50 Hz, every 4th step is 12.5 frames a second.
GIF_TRIES = ((4, 320), (6, 320), (6, 256), (8, 256), (8, 200), (12, 200))
GIF_TRIES_STEP_S = 0.02  # the control period GIF_TRIES count in (s): another robot's are scaled to its own


def _gif_every(film: Film, every: int) -> int:
    """Every how many of the film's steps a GIF frame: ``every`` for the walker (its GIFs as they
    always were), for another robot as many steps as make the same frame time (Hopper's 8 ms steps:
    every 10th for 4 of the walker's 20 ms ones)."""
    if isinstance(film.spec, WalkerSpec):
        return every
    return max(1, int(round(every * GIF_TRIES_STEP_S / film.step_s)))


def write_gif_within(film: Film, path: Path, max_bytes: int = GIF_MAX_BYTES) -> dict:
    """The film as a GIF under ``max_bytes``: its frames redrawn with smaller panels (text that
    stays readable, unlike a shrunk frame), every few steps, coarser until it fits. Returns how
    it was made."""
    for every, width in GIF_TRIES:
        every = _gif_every(film, every)
        width = min(width, film.panel.width)  # never larger than the film's own panels
        small = film.resized(View(width, int(round(width * 9 / 16))))
        steps = list(range(0, film.steps + 1, every))
        if steps[-1] != film.steps:
            steps.append(film.steps)
        size = write_gif([small.frame(k) for k in steps], path, every * film.step_s)
        if size <= max_bytes:
            break
    return {"gif_bytes": size, "gif_frames": len(steps), "gif_frame_s": every * film.step_s,
            "gif_size": list(small.size)}


def write_gif(frames: Sequence[np.ndarray], path: Path, frame_s: float, hold_s: float = HOLD_S,
              colors: int = 64) -> int:
    """An animated GIF of ``frames`` (each shown ``frame_s`` s, the last ``hold_s`` more), looping;
    returns its size (bytes).

    One palette of ``colors - 1`` colours (from the first and the last frame) and one transparent
    index: each frame after the first keeps only the pixels that changed, the others are
    transparent over the frame before (disposal 1). Sky and ground stay put while the walkers
    move, so that is about half the bytes of whole frames.
    """
    if not frames:
        raise ValueError("no frames")
    clear = colors - 1
    probe = Image.fromarray(np.concatenate([frames[0], frames[-1]], axis=0))
    palette = probe.quantize(colors=clear, method=Image.Quantize.MEDIANCUT)
    rgb = (palette.getpalette() or [])[:3 * clear]
    rgb += [0] * (3 * clear - len(rgb)) + [255, 0, 255]  # the transparent index, never shown
    images, previous = [], None
    for frame in frames:
        index = np.asarray(Image.fromarray(frame).quantize(palette=palette, dither=Image.Dither.NONE))
        shown = index.copy()
        if previous is not None:
            shown[index == previous] = clear
        previous = index
        image = Image.fromarray(shown)
        image.putpalette(rgb)
        images.append(image)
    ms = int(round(frame_s * 1000))
    durations = [ms] * (len(images) - 1) + [ms + int(round(hold_s * 1000))]
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=False,
                   disposal=1, transparency=clear)
    return Path(path).stat().st_size
