"""The engine-free renderer and ``biped-bench video`` for robots other than the walker: Hopper and Walker2d.

Frames are checked against the engine itself (MuJoCo's own world position of the foot's geom),
between engines (the same state, the same pixels) and through the real CLI (a short training
run of Hopper filmed in two engines).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import av
import gymnasium as gym
import mujoco
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the envs)
from biped_bench.model.robots import load_robot
from biped_bench.render.film import Film, FilmRow, Track
from biped_bench.render.frame import (FOOT_ON, NEAR_LEG, SKY, TORSO, RobotDrawing, View, draw_frame,
                                      drawing_for)

ENVS = {"hopper": "BipedBench-Hopper-v0", "walker2d": "BipedBench-Walker2d-v0"}
# An airborne pose (m, m, rad...): the torso pitched, every hinge bent, the feet well off the ground.
POSES = {"hopper": [0.3, 1.6, 0.1, 0.4, -0.6, 0.5],
         "walker2d": [0.3, 1.6, 0.1, 0.4, -0.6, 0.5, -0.3, -0.2, 0.2]}


def make(robot: str, backend: str = "mujoco", **kw) -> gym.Env:
    return gym.make(ENVS[robot], backend=backend, render_mode="rgb_array", **kw)


def to_pixel(env: gym.Env, x: float, z: float) -> tuple[int, int]:
    """World (x, z) in metres -> (column, row) of the env's frame, from the camera's definition:
    ``metres_high`` of the world in the frame's height, the ground line ``ground_frac`` of the
    height above the bottom, the root link at ``lead_m`` left of the middle."""
    base = env.unwrapped
    drawing, (width, height), view = base._drawing, base._render_size, View()
    ppm = height / drawing.metres_high
    root_x = base.backend.read()[0][0]
    ground_row = height - round(view.ground_frac * height)
    return (int(width / 2 + (x - root_x - drawing.lead_m) * ppm), int(ground_row - z * ppm))


def foot_centre(env: gym.Env, link: str = "foot") -> tuple[float, float]:
    """MuJoCo's own world (x, z) of ``link``'s geom centre (m), from its kinematics of the state."""
    backend = env.unwrapped.backend
    model, data = backend.model, backend.data
    mujoco.mj_kinematics(model, data)
    (geom,) = [i for i in range(model.ngeom) if model.body(model.geom_bodyid[i]).name == link]
    return float(data.geom_xpos[geom][0]), float(data.geom_xpos[geom][2])


@pytest.mark.parametrize("robot", ["hopper", "walker2d"])
def test_the_foot_is_drawn_where_the_engine_puts_it_and_lit_on_the_ground(robot):
    env = make(robot)
    env.reset(seed=0)
    n = len(POSES[robot])
    env.unwrapped.backend.set_state(np.array(POSES[robot]), np.zeros(n))
    frame = env.render()
    assert isinstance(env.unwrapped._drawing, RobotDrawing)
    col, row = to_pixel(env, *foot_centre(env))
    assert tuple(frame[row, col]) == NEAR_LEG  # the front foot, unlit in the air
    torso_col, torso_row = to_pixel(env, *foot_centre(env, "torso"))
    assert tuple(frame[torso_row, torso_col]) == TORSO
    assert tuple(frame[5 + 40, 5]) == SKY  # the top left, under the text: sky, no robot
    # Let it fall from its start onto the foot: lit where MuJoCo reports the contact.
    env.reset(seed=0)
    for _ in range(200):
        env.step(np.zeros(env.action_space.shape))
        if env.unwrapped.backend.read()[2][0] > 0:
            break
    assert env.unwrapped.backend.read()[2][0] > 0, "the foot never touched the ground"
    frame = env.render()
    col, row = to_pixel(env, *foot_centre(env))
    assert tuple(frame[row, col]) == FOOT_ON
    env.close()


@pytest.mark.parametrize("robot", ["hopper", "walker2d"])
def test_the_same_state_draws_the_same_pixels_in_mujoco_and_pybullet(robot):
    frames, states = [], []
    q = np.array(POSES[robot])
    for backend in ("mujoco", "pybullet"):
        env = make(robot, backend, render_width=320, render_height=180)
        env.reset(seed=3)
        env.unwrapped.backend.set_state(q, np.zeros(len(q)))
        states.append(env.unwrapped.backend.read()[0])
        frames.append(env.render())
        env.close()
    np.testing.assert_allclose(states[0], q, atol=1e-9)
    np.testing.assert_allclose(states[1], q, atol=1e-9)
    assert frames[0].shape == (180, 320, 3)
    assert np.array_equal(frames[0], frames[1])
    assert (frames[0] != SKY).any(axis=2).sum() > 2000  # something is drawn (ground, robot)


def test_the_camera_follows_a_hopper_that_travels_several_metres():
    spec = load_robot("hopper").spec
    drawing = drawing_for(spec)
    view = View(480, 270)
    ppm = 270 / drawing.metres_high
    column = int(240 - drawing.lead_m * ppm)  # the torso's column, wherever it is
    row = int(270 - round(0.185 * 270) - 1.25 * ppm)
    q = np.array([0.0, 1.25, 0.0, 0.0, 0.0, 0.0])
    frames = []
    for x in (0.0, 2.5, 6.0):
        q[0] = x
        trail = np.column_stack([np.linspace(0.0, x, 126), np.full(126, 1.25)])
        frames.append(draw_frame(drawing, q, (0,), x, trail, step_s=0.008, goal_distance_m=None, view=view))
        assert tuple(frames[-1][row, column]) == TORSO
    # Above the ground the picture is the same (the robot, its trail across the view), the ground's
    # labels are not: they move by.
    ground = 270 - round(0.185 * 270)
    assert np.array_equal(frames[1][40:ground - 3], frames[2][40:ground - 3])
    assert not np.array_equal(frames[1][ground:], frames[2][ground:])
    # A film of it: one panel per engine, its own 125 Hz steps, no goal.
    track = Track("mujoco", np.array([[x, 1.25, 0, 0, 0, 0] for x in np.linspace(0, 6, 101)]), np.zeros((101, 1)))
    film = Film([FilmRow("hopper", [track, Track("pybullet", track.q, track.contacts, "fell")])], spec,
                step_s=0.008, goal_distance_m=None, panel=View(320, 180))
    assert film.n_frames == 101 + 125 and film.parted == [None]
    last = film.frame(100)
    assert last.shape == (film.size[1], film.size[0], 3)


@pytest.fixture(scope="module")
def hopper_run(tmp_path_factory) -> Path:
    """A 300-step TD3 run of Hopper in MuJoCo, trained through the CLI (about 20 s)."""
    out = tmp_path_factory.mktemp("hopper-run")
    subprocess.run([sys.executable, "-m", "biped_bench.cli", "train", "--robot", "hopper", "--backend", "mujoco",
                    "--algo", "td3", "--preset", "zoo-sprint", "--steps", "300", "--set", "learning_starts=100",
                    "--out", str(out), "--no-progress"], check=True, capture_output=True, text=True, timeout=300)
    (run,) = [p for p in out.iterdir() if p.is_dir()]
    return run


def test_video_films_a_hopper_run_in_two_engines_through_the_cli(hopper_run, tmp_path):
    out = tmp_path / "video"
    done = subprocess.run([sys.executable, "-m", "biped_bench.cli", "video", str(hopper_run), "--backends",
                           "mujoco,pybullet", "--max-steps", "60", "--panel-width", "320", "--out", str(out),
                           "--no-progress"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "Events (torsos more than 5 cm apart" in " ".join(done.stdout.split())  # the hopper's root, not waists
    manifest = json.loads((out / "manifest.json").read_text())
    (film,) = manifest["films"]
    events = [e for e in (out / "events.csv").read_text().splitlines()[1:] if ",mujoco," in e or ",pybullet," in e]
    assert len(events) == 2
    steps = [int(e.split(",")[5]) for e in events]
    assert all(1 <= s <= 60 for s in steps)
    with av.open(str(out / film["mp4"])) as container:
        stream = container.streams.video[0]
        assert stream.average_rate == 125  # the hopper's control rate: real time
        decoded = [f for f in container.decode(video=0)]
    assert len(decoded) == film["frames"] == max(steps) + 1 + 125  # every step, and a second's hold
    assert [decoded[0].width, decoded[0].height] == film["size"] == [2 * 320 + 3 * 6, film["size"][1]]
    assert (out / film["gif"]).stat().st_size == film["gif_bytes"] > 0
