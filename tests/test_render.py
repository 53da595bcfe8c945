"""The engine-free renderer, the env's rgb_array mode and the side-by-side films."""

from __future__ import annotations

import warnings

import av
import gymnasium as gym
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the envs)
from biped_bench.backends import BACKEND_NAMES
from biped_bench.model.spec import load_spec
from biped_bench.render.film import GIF_TRIES, Film, FilmRow, Track, parting_step, write_gif_within, write_mp4
from biped_bench.render.frame import FOOT_ON, View, WalkerDrawing, draw_frame

ACTION = np.array([0.6, -0.6, 0.4, 0.1], np.float32)


def make(backend: str = "mujoco", **kw) -> gym.Env:
    return gym.make("BipedBench-v0", backend=backend, render_mode="rgb_array", **kw)


def decoded_frames(path) -> int:
    with av.open(str(path)) as container:
        return sum(1 for _ in container.decode(video=0))


def test_render_returns_a_frame_of_the_asked_size_at_the_control_rate():
    env = make(render_width=320, render_height=180)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (180, 320, 3) and frame.dtype == np.uint8
    assert env.metadata["render_fps"] == 50 and "rgb_array" in env.metadata["render_modes"]
    # A 100 Hz control rate films at 100 frames a second (so RecordVideo plays in real time).
    fast = gym.make("BipedBench-v0", render_mode="rgb_array", physics={"substeps": 10})
    assert fast.metadata["render_fps"] == 100
    env.close(), fast.close()


def test_render_mode_is_checked_and_render_without_it_warns():
    with pytest.raises(ValueError, match="unknown render_mode 'ansi'.*'rgb_array'"):
        gym.make("BipedBench-v0", render_mode="ansi")
    with pytest.raises(ValueError, match="render_width"):
        make(render_width=10)
    env = gym.make("BipedBench-v0")
    env.reset(seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert env.unwrapped.render() is None
    assert any("render_mode" in str(w.message) for w in caught)
    assert env.unwrapped._trail is None  # nothing kept for rendering without a render_mode
    env.close()


def test_frames_change_as_the_walker_moves_and_the_walker_is_in_view():
    env = make()
    env.reset(seed=0)
    first = env.render()
    for _ in range(15):
        env.step(ACTION)
    later = env.render()
    changed = np.any(first != later, axis=2)
    assert changed.mean() > 0.002  # the legs moved (and the time text changed)
    # The walker is drawn in the middle of the frame, not cut off at an edge.
    rows, cols = np.nonzero(np.all(later == (52, 66, 82), axis=2))  # the near (right) leg
    assert cols.min() > 50 and cols.max() < 430 and rows.min() > 30
    env.close()


def test_every_engine_gives_the_same_frame_for_the_same_state():
    frames, states = {}, {}
    for name in BACKEND_NAMES:
        env = make(name)
        env.reset(seed=7)
        frames[name], states[name] = env.render(), env.unwrapped.joint_state[0]
        env.close()
    first = frames[BACKEND_NAMES[0]]
    for name in BACKEND_NAMES[1:]:
        assert np.array_equal(states[name], states[BACKEND_NAMES[0]])
        assert np.array_equal(frames[name], first), name


def test_a_frame_rerendered_from_a_saved_state_equals_the_original():
    env = make("pybullet")
    env.reset(seed=3)
    for _ in range(20):
        env.step(ACTION)
    original = env.render()
    saved = env.unwrapped.get_state()
    for _ in range(10):
        env.step(-ACTION)
    assert not np.array_equal(env.render(), original)
    env.unwrapped.set_state(saved)
    assert np.array_equal(env.render(), original)
    env.close()


def test_the_drawing_stands_where_the_engine_puts_the_feet(backends):
    """The renderer's own kinematics (from the URDF) against MuJoCo's: foot sphere centres agree."""
    import mujoco

    spec = load_spec()
    drawing = WalkerDrawing(spec)
    mj = backends["mujoco"]
    spheres = [i for i in range(mj.model.ngeom) if mj.model.geom_type[i] == mujoco.mjtGeom.mjGEOM_SPHERE]
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = np.concatenate([[rng.uniform(-1, 1), rng.uniform(-0.1, 0.05)],
                            rng.uniform(spec.lower_limits, spec.upper_limits)])
        mj.set_state(q, np.zeros(6))
        poses = drawing.link_poses(q)
        engine = {("R" if mj.data.geom_xpos[i][1] < 0 else "L"): mj.data.geom_xpos[i] for i in spheres}
        for side, foot in zip("RL", spec.foot_links):
            (cx, _, cz), _r = spec.links[foot].spheres[0]
            x, z, p = poses[foot]
            drawn = (x + cx * np.cos(p) + cz * np.sin(p), z - cx * np.sin(p) + cz * np.cos(p))
            assert np.allclose(drawn, engine[side][[0, 2]], atol=1e-9), (side, q)


def test_feet_in_contact_are_lit():
    spec = load_spec()
    drawing = WalkerDrawing(spec)
    q = np.array([0.0, spec.standing_height_m - spec.waist_origin_m[1], 0.2, -0.2, 0.0, 0.0])
    off = draw_frame(drawing, q, (0, 0), 0.0)
    on = draw_frame(drawing, q, (1, 0), 0.0)
    lit = np.all(on == FOOT_ON, axis=2).sum()
    assert np.all(off == FOOT_ON, axis=2).sum() == 0 and lit > 20


def test_record_video_writes_a_playable_file(tmp_path):
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(make("dart", max_episode_steps=30), str(tmp_path), episode_trigger=lambda e: True,
                      disable_logger=True)
    env.reset(seed=0)
    done, steps = False, 0
    while not done:
        _, _, terminated, truncated, _ = env.step(np.zeros(4, np.float32))
        done, steps = terminated or truncated, steps + 1
    env.close()
    (video,) = tmp_path.glob("*.mp4")
    assert decoded_frames(video) == steps + 1 > 10  # the reset and every step


def _tracks(n: int, offset_from: int, labels=("pybullet", "mujoco", "dart")) -> list[Track]:
    """Tracks walking forward 1 cm a step; the last one drifts 1 cm a step further from
    step ``offset_from`` on."""
    spec = load_spec()
    base = np.zeros((n + 1, 6))
    base[:, 0] = np.arange(n + 1) * 0.01
    base[:, 1] = spec.standing_height_m - spec.waist_origin_m[1]
    out = []
    for j, label in enumerate(labels):
        q = base.copy()
        if j == len(labels) - 1:
            q[offset_from:, 0] += 0.01 * np.arange(1, n + 2 - offset_from)
        out.append(Track(label, q, np.zeros((n + 1, 2)), "fell" if j == 0 else ""))
    return out


def test_parting_step_is_the_first_step_past_5_cm():
    spec = load_spec()
    tracks = _tracks(40, offset_from=10)
    # Drift is 1 cm at step 10, so 6 cm (> 5 cm) at step 15.
    assert parting_step(tracks, spec) == 15
    assert parting_step(tracks[:2], spec) is None and parting_step(tracks[:1], spec) is None
    film = Film([FilmRow("a", tracks)], spec, panel=View(200, 112))
    events = {(e["engine"], e["event"]): e["step"] for e in film.events()}
    assert events[("", "parted")] == 15 and events[("pybullet", "fell")] == 40
    # The parting frame is framed in vermillion; the frame before is not.
    vermillion = lambda f: np.all(f == (213, 94, 0), axis=2).sum()  # noqa: E731
    assert vermillion(film.frame(15)) > vermillion(film.frame(14)) + 500


def test_mp4_decodes_to_every_frame_and_the_gif_stays_under_its_bound(tmp_path):
    spec = load_spec()
    film = Film([FilmRow("a", _tracks(60, 20)), FilmRow("b", _tracks(45, 5))], spec, panel=View(240, 135))
    n = write_mp4(film.frames(), tmp_path / "f.mp4", fps=50)
    assert n == film.n_frames == 61 + 50 and decoded_frames(tmp_path / "f.mp4") == n
    info = write_gif_within(film, tmp_path / "f.gif")
    assert info["gif_bytes"] == (tmp_path / "f.gif").stat().st_size <= 5_000_000
    every = GIF_TRIES[0][0]
    assert info["gif_frames"] == len(range(0, 61, every)) + (60 % every != 0)
    # A bound it cannot meet at first makes it coarser (fewer frames, smaller panels).
    small = write_gif_within(film, tmp_path / "g.gif", max_bytes=info["gif_bytes"] // 3)
    assert small["gif_frames"] < info["gif_frames"] or small["gif_size"][0] < info["gif_size"][0]
