"""Settings that vary (contact softness, friction), domain randomisation, training across engines,
the robust walk and the robustness command: each does what it says, in every engine that has it."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import biped_bench  # noqa: F401  (registers the envs)
from biped_bench.backends import BACKEND_NAMES, PhysicsConfig
from biped_bench.env.perturb import Perturbations
from biped_bench.env.randomize import EpisodePlan, TrainingEnv, apply, parse_range, parse_ranges
from biped_bench.render.frame import WalkerDrawing
from biped_bench.store.runs import first_walk
from tests.committed import committed
from tests.conftest import assert_gap_free, run_cli, train_and_kill

G = 9.81
TINY = ["--algo", "ddpg", "--preset", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]",
        "--set", "batch_size=32", "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100",
        "--no-progress"]
REFERENCE_RUN = committed("time-to-walk/sprint-small/runs", "pybullet-td3-sprint-small-s0")


def read(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def standing_height_after(engine: str, physics: dict, steps: int = 100) -> float:
    """The waist's height (m) after standing still, zero torques, for ``steps`` control steps."""
    env = gym.make("BipedBench-v0", backend=engine, physics=physics, reset_noise_scale=0.0)
    env.reset(seed=0)
    for _ in range(steps):
        *_, info = env.step(np.zeros(4, np.float32))
    env.close()
    return info["z_position"]


# -- the settings reach the engines ------------------------------------------------------------

def test_contact_time_constant_softens_the_contacts_of_pybullet_and_mujoco_and_dart_refuses_it():
    stiff = {e: standing_height_after(e, {"contact_timeconst_s": 0.002}) for e in ("pybullet", "mujoco")}
    sink = {e: [stiff[e] - standing_height_after(e, {"contact_timeconst_s": tc}) for tc in (0.01, 0.02, 0.04)]
            for e in ("pybullet", "mujoco")}
    for engine, s in sink.items():
        assert 0 < s[0] < s[1] < s[2], (engine, s)  # softer contacts: the walker stands lower
    # PyBullet's spring is k = m / tc^2 per foot: two feet carry m g, so it sinks g tc^2 / 2.
    for tc, s in zip((0.01, 0.02, 0.04), sink["pybullet"]):
        assert s == pytest.approx(G * tc ** 2 / 2, rel=0.1), (tc, s)
    with pytest.raises(ValueError, match="dart: contact_timeconst_s is not available"):
        gym.make("BipedBench-v0", backend="dart", physics={"contact_timeconst_s": 0.02})
    # Randomised, it is left out for DART, not faked; the other settings still reach it.
    physics, _ = apply("dart", PhysicsConfig(), Perturbations(), {"contact_timeconst_s": 0.01, "friction": 0.7})
    assert physics.contact_timeconst_s is None and physics.friction == 0.7


@pytest.mark.parametrize("engine", BACKEND_NAMES)
def test_lower_friction_makes_a_pushed_walker_s_feet_slide_further(engine):
    slide = {}
    for friction in (0.1, 1.0):
        env = gym.make("BipedBench-v0", backend=engine, physics={"friction": friction}, reset_noise_scale=0.0,
                       perturb={"push_ns": 0.4, "push_at_s": 0.1})
        env.reset(seed=0)
        drawing, base = WalkerDrawing(env.unwrapped.spec_), env.unwrapped
        before = drawing.link_poses(base.joint_state[0])
        for _ in range(15):
            if env.step(np.zeros(4, np.float32))[2]:
                break  # fell: how far the feet slid by then
        after = drawing.link_poses(base.joint_state[0])
        slide[friction] = np.mean([abs(after[f][0] - before[f][0]) for f in base.spec_.foot_links])
    assert slide[0.1] > 0.04 and slide[0.1] > 1.8 * slide[1.0], slide


# -- ranges, plans, the training env -------------------------------------------------------------

@pytest.mark.parametrize("text, message", [
    ("friction=1.5:0.5", "LO (1.5) is above HI (0.5)"),
    ("friction=-1:1", "friction=-1"),
    ("bogus=0:1", "unknown setting 'bogus': valid are friction"),
    ("action_delay_steps=0.5:2", "whole numbers"),
    ("friction=0.5", "expected NAME=LO:HI"),
    ("contact_timeconst_s=0.0001:0.02", "at least 2 physics steps"),
])
def test_bad_ranges_are_refused_saying_what_is_wrong(text, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_range(text)
    with pytest.raises(ValueError, match="more than once"):
        parse_ranges(["friction=0.5:1", "friction=0.6:1"])
    assert parse_range("friction=0.4:1.6:7", grid=True).grid() == pytest.approx(np.linspace(0.4, 1.6, 7))
    assert parse_range("action_delay_steps=0:3:4", grid=True).grid() == [0, 1, 2, 3]


def test_the_plan_repeats_from_the_seed_draws_in_range_and_visits_every_engine():
    ranges = parse_ranges(["friction=0.5:1.5", "action_delay_steps=0:2", "contact_timeconst_s=0.005:0.03"])
    a, b = EpisodePlan(BACKEND_NAMES, ranges, seed=3), EpisodePlan(BACKEND_NAMES, ranges, seed=3)
    episodes = [a.episode(k) for k in range(60)]
    assert episodes == [b.episode(k) for k in range(60)]  # from the seed alone
    assert episodes != [EpisodePlan(BACKEND_NAMES, ranges, seed=4).episode(k) for k in range(60)]
    assert {e for e, _, _ in episodes} == set(BACKEND_NAMES)
    for engine, values, _ in episodes:
        assert 0.5 <= values["friction"] <= 1.5 and values["action_delay_steps"] in (0, 1, 2)
        assert ("contact_timeconst_s" in values) == (engine != "dart")
    assert a.engine_counts(60) == {e: sum(x == e for x, _, _ in episodes) for e in BACKEND_NAMES}


def test_the_training_env_applies_each_episode_s_settings_and_a_restart_goes_on_identically():
    ranges = parse_ranges(["friction=0.3:1.2", "mass_scale=0.8:1.2", "torque_noise_nm=0:0.05"])
    actions = (0.5 * np.random.default_rng(0).uniform(-1, 1, (20, 4))).astype(np.float32)

    def play(env: TrainingEnv, n: int) -> list[tuple]:
        out = []
        for _ in range(n):
            obs, info = env.reset()
            engine, physics = info["backend"], env.env.physics
            trace = [obs]
            for a in actions:
                obs, _, terminated, _, _ = env.step(a)
                trace.append(obs)
                if terminated:
                    break
            out.append((engine, physics.friction, physics.mass_scale, env.env.perturb.torque_noise_nm,
                        np.array(trace)))
        return out

    whole = TrainingEnv(EpisodePlan(BACKEND_NAMES, ranges, 7), {})
    first = play(whole, 8)
    plan = EpisodePlan(BACKEND_NAMES, ranges, 7)
    for k, (engine, friction, mass, noise, _) in enumerate(first):
        drawn_engine, values, _ = plan.episode(k)
        assert (engine, friction, mass, noise) == (drawn_engine, values["friction"], values["mass_scale"],
                                                   values["torque_noise_nm"])
    assert set(whole.visits) == set(BACKEND_NAMES) and sum(whole.visits.values()) == 8
    # A fresh env told to start at episode 4 (what a resumed run does) plays episodes 4-7 again, bit for bit.
    again = TrainingEnv(EpisodePlan(BACKEND_NAMES, ranges, 7), {})
    again.next_episode = 4
    for (e1, *s1, t1), (e2, *s2, t2) in zip(first[4:], play(again, 4)):
        assert (e1, s1) == (e2, s2) and np.array_equal(t1, t2)
    whole.close(), again.close()


def test_randomised_masses_reach_the_engine_s_mass_matrix():
    env = TrainingEnv(EpisodePlan(["mujoco"], parse_ranges(["mass_scale=0.5:2"]), 1), {})
    q = np.array([0.0, 0.0, 0.3, -0.2, 0.4, 0.1])
    nominal = gym.make("BipedBench-v0", backend="mujoco").unwrapped.backend.mass_matrix(q)
    for _ in range(3):
        env.reset()
        scale = env.settings["mass_scale"]
        assert np.allclose(env.env.backend.mass_matrix(q), scale * nominal, rtol=1e-12)
    env.close()


# -- training ------------------------------------------------------------------------------------

def test_a_randomised_multi_engine_run_killed_and_resumed_keeps_its_episode_sequence(tmp_path):
    out = tmp_path / "runs"
    randomize = ["--randomize", "friction=0.5:1.5", "--randomize", "mass_scale=0.9:1.1"]
    train_and_kill(["--backend", "pybullet,mujoco,dart", "--steps", "900", "--seed", "4", "--out", str(out),
                    "--name", "multi", *randomize, *TINY], out)
    run = out / "multi"
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr + res.stdout
    config = json.loads((run / "config.json").read_text())["train"]
    assert config["backend"] == "pybullet+mujoco+dart"
    assert config["randomize"] == ["friction=0.5:1.5", "mass_scale=0.9:1.1"]
    rows = read(run / "progress.csv")
    assert_gap_free(rows, 900)
    plan = EpisodePlan(BACKEND_NAMES, parse_ranges(config["randomize"]), 4)
    train = [r for r in rows if r["kind"] == "train"]
    # Every training episode, before the kill and after the resume, ran in the engine the plan drew for it.
    assert [r["backend"] for r in train] == [plan.episode(int(r["episode"]) - 1)[0] for r in train]
    status = json.loads((run / "status.json").read_text())
    assert status["state"] == "finished"
    assert status["episodes_by_backend"] == plan.engine_counts(int(status["episodes"]))
    assert all(n > 0 for n in status["episodes_by_backend"].values())
    evals = [r for r in rows if r["kind"] == "eval"]
    assert evals and all(r["eval_episodes"] == "3" and r["backend"] == "pybullet+mujoco+dart" for r in evals)
    # Its transfer matrix has a row for the engine set.
    res = run_cli("transfer", str(run), "--episodes", "1", "--perturb", "torque_noise_nm=0.01",
                  "--out", str(tmp_path / "transfer"))
    assert res.returncode == 0, res.stderr
    matrix = read(tmp_path / "transfer" / "transfer_matrix.csv")
    assert {(m["train_backend"], m["eval_backend"]) for m in matrix} == {("pybullet+mujoco+dart", e)
                                                                         for e in BACKEND_NAMES}
    assert json.loads((tmp_path / "transfer" / "manifest.json").read_text())["physics"] == {
        "perturb.torque_noise_nm": 0.01}


def test_a_robust_walk_is_tested_on_fresh_episodes_in_every_engine_and_stops_the_run(tmp_path):
    # A goal of 1 mm: an untrained policy reaches it, so the test sees runs that walk.
    res = run_cli("train", "--backend", "pybullet,dart", "--steps", "400", "--goal-distance", "0.001",
                  "--stop-on-success", "--success-rule", "robust", "--out", str(tmp_path), "--name", "r", *TINY)
    assert res.returncode == 0, res.stderr
    rows = read(tmp_path / "r" / "progress.csv")
    robust = [r for r in rows if r["kind"] == "robust"]
    assert robust, rows
    first = robust[0]
    evals = [r for r in rows if r["kind"] == "eval" and r["timesteps"] == first["timesteps"]]
    assert float(evals[0]["success_rate"]) == 1.0  # the robust test follows a perfect evaluation
    assert first["eval_episodes"] == "20"  # 10 fresh episodes in each of the two engines
    status = json.loads((tmp_path / "r" / "status.json").read_text())
    walked = float(first["success_rate"]) >= 0.9
    assert status["stopped_on_success"] == walked
    if walked:
        assert status["robust_walk_timesteps"] == int(first["timesteps"])
        assert int(rows[-1]["timesteps"]) == int(first["timesteps"])
    # curves reports it beside the first walk.
    res = run_cli("curves", str(tmp_path / "r"), "--metric", "success_rate", "--out", str(tmp_path / "curves"))
    assert res.returncode == 0, res.stderr
    final = read(tmp_path / "curves" / "final.csv")[0]
    assert final["group"] == "pybullet+dart ddpg/fast"
    assert final["robust"] == ("1/1" if walked else "0/1")
    if walked:
        assert float(final["median_robust_walk_steps"]) == float(first["timesteps"])
    # The rule, on rows: the first robust test with at least 9 of 10.
    made = [{"kind": "eval", "timesteps": 1, "success_rate": 1.0}, {"kind": "robust", "timesteps": 1, "success_rate": 0.8},
            {"kind": "eval", "timesteps": 2, "success_rate": 1.0}, {"kind": "robust", "timesteps": 2, "success_rate": 0.9}]
    assert first_walk(made)["timesteps"] == 1 and first_walk(made, "robust")["timesteps"] == 2
    # "strict": all 10 in every engine; a robust test at 9 of 10 does not end it.
    assert first_walk(made, "strict") is None
    made.append({"kind": "robust", "timesteps": 3, "success_rate": 1.0})
    assert first_walk(made, "strict")["timesteps"] == 3 and first_walk(made, "robust")["timesteps"] == 2


def test_a_strict_run_stops_only_at_a_robust_test_that_every_fresh_episode_passes(tmp_path):
    res = run_cli("train", "--backend", "pybullet,mujoco", "--steps", "400", "--goal-distance", "0.001",
                  "--stop-on-success", "--success-rule", "strict", "--out", str(tmp_path), "--name", "s", *TINY)
    assert res.returncode == 0, res.stderr
    rows = read(tmp_path / "s" / "progress.csv")
    robust = [float(r["success_rate"]) for r in rows if r["kind"] == "robust"]
    assert robust, rows
    status = json.loads((tmp_path / "s" / "status.json").read_text())
    assert status["stopped_on_success"] == (1.0 in robust)
    # every robust test before the last one failed the strict rule (it would have stopped the run)
    assert all(r < 1.0 for r in robust[:-1])
    if status["stopped_on_success"]:
        assert robust[-1] == 1.0 and int(rows[-1]["timesteps"]) == status["timesteps"]


@pytest.mark.parametrize("args, message", [
    (["train", "--randomize", "friction=1.5:0.5"], "LO (1.5) is above HI (0.5)"),
    (["train", "--randomize", "friction=-0.5:1"], "friction=-0.5"),
    (["train", "--randomize", "wind=0:1"], "unknown setting 'wind'"),
    (["train", "--backend", "pybullet,bullet"], "unknown backend 'bullet'"),
    (["train", "--success-rule", "often"], "unknown success rule 'often'"),
    (["train", "--backend", "dart", "--randomize", "contact_timeconst_s=0.01:0.02"], "not in dart (it is for pybullet"),
    (["train", "--backend", "drake", "--set", 'env={"physics": {"solver": "tamsi"}}', "--randomize",
      "contact_timeconst_s=0.01:0.02"], "not in drake with solver 'tamsi' (it is for pybullet, mujoco, drake; drake only"),
    (["robustness", str(REFERENCE_RUN), "--backends", "dart", "--param", "contact_timeconst_s=0.01:0.02:2"],
     "none of dart has any of the settings contact_timeconst_s"),
    (["sweep", "--randomize", "friction=2:1"], "LO (2) is above HI (1)"),
    (["sweep", "--backends", "mujoco,dart", "--randomize", "contact_timeconst_s=0.01:0.03"],
     "--randomize contact_timeconst_s: not in dart"),
    (["robustness", str(REFERENCE_RUN), "--param", "friction=0.5:1.5"], "expected NAME=LO:HI:N"),
    (["robustness", str(REFERENCE_RUN), "--param", "friction=1.5:0.5:3"], "LO (1.5) is above HI (0.5)"),
    (["robustness", str(REFERENCE_RUN), "--param", "gust=0:1:3"], "unknown setting 'gust'"),
])
def test_bad_settings_exit_2_before_anything_is_written(tmp_path, args, message):
    out = tmp_path / "out"
    res = run_cli(*args, "--out", str(out))
    assert res.returncode == 2 and message in res.stderr, res.stderr
    assert not out.exists()


# -- robustness ----------------------------------------------------------------------------------

def test_robustness_evaluates_each_point_on_fresh_episodes_and_leaves_out_what_an_engine_lacks(tmp_path):
    from biped_bench.experiments.comparison.robustness import point_seed

    out = tmp_path / "rob"
    res = run_cli("robustness", str(REFERENCE_RUN), "--param", "friction=0.6:1.0:2",
                  "--param", "contact_timeconst_s=0.01:0.02:2", "--backends", "pybullet,dart", "--episodes", "1",
                  "--workers", "1", "--no-progress", "--out", str(out))
    assert res.returncode == 0, res.stderr
    rows = read(out / "robustness.csv")
    points = [r for r in rows if r["kind"] == "point"]
    assert {(r["eval_backend"], r["param"], float(r["value"])) for r in points} == {
        ("pybullet", "friction", 0.6), ("pybullet", "friction", 1.0), ("dart", "friction", 0.6),
        ("dart", "friction", 1.0), ("pybullet", "contact_timeconst_s", 0.01),
        ("pybullet", "contact_timeconst_s", 0.02)}  # DART has no contact time constant: left out
    for r in points:
        assert float(r["success_low"]) <= float(r["success_rate"]) <= float(r["success_high"])
    # The nominal point (friction 1.0, the grid's second) is the plain evaluation of the same episodes.
    res = run_cli("eval", str(REFERENCE_RUN), "--backend", "pybullet", "--episodes", "1",
                  "--seed", str(point_seed(0, 1)), "--out", str(tmp_path / "eval"))
    assert res.returncode == 0, res.stderr
    episodes = read(tmp_path / "eval" / "eval.csv")
    nominal = next(r for r in points if r["eval_backend"] == "pybullet" and r["param"] == "friction"
                   and float(r["value"]) == 1.0)
    assert float(nominal["success_rate"]) == pytest.approx(np.mean([float(e["success"]) for e in episodes]))
    assert float(nominal["distance_m"]) == pytest.approx(np.mean([float(e["distance_m"]) for e in episodes]))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["params"] == ["friction=0.6:1:2", "contact_timeconst_s=0.01:0.02:2"]
    assert (out / "robustness.png").stat().st_size > 10_000
    # Each point is kept as it is made (data, written atomically), so an interrupted grid goes on
    # where it stopped: with one point lost and one broken, as a kill can leave them, a second
    # run makes those two again, reuses the other four untouched, and writes the same numbers.
    from biped_bench.experiments.comparison.robustness import point_cache

    kept = sorted((tmp_path / "default-out" / "robustness-cache").rglob("*.json"))
    assert len(kept) == 6
    lost = point_cache(REFERENCE_RUN, "dart", "friction", 0.6, 1, point_seed(0, 0))
    broken = point_cache(REFERENCE_RUN, "pybullet", "contact_timeconst_s", 0.02, 1, point_seed(0, 1))
    assert lost in kept and broken in kept
    lost.unlink()
    broken.write_text('{"success": [1.0')
    before = {p: p.stat().st_mtime_ns for p in kept if p not in (lost, broken)}
    res = run_cli("robustness", str(REFERENCE_RUN), "--param", "friction=0.6:1.0:2",
                  "--param", "contact_timeconst_s=0.01:0.02:2", "--backends", "pybullet,dart", "--episodes", "1",
                  "--workers", "1", "--no-progress", "--out", str(tmp_path / "rob2"))
    assert res.returncode == 0, res.stderr
    assert read(tmp_path / "rob2" / "robustness.csv") == rows
    assert {p: p.stat().st_mtime_ns for p in before} == before and lost.exists()
    assert json.loads(broken.read_text())["success"] == [float(r["success_rate"]) for r in rows if r["kind"] == "seed"
                                                         and r["eval_backend"] == "pybullet" and float(r["value"]) == 0.02]


def test_robustness_evaluates_the_point_that_changes_nothing_once_for_every_setting(tmp_path):
    # waist and shank scales of 1 are the run as trained: one evaluation serves both panels.
    from biped_bench.experiments.comparison.robustness import point_cache, point_seed

    out = tmp_path / "rob"
    res = run_cli("robustness", str(REFERENCE_RUN), "--param", "waist_mass_scale=1:1.5:2",
                  "--param", "shank_mass_scale=1:1.5:2", "--backends", "pybullet", "--episodes", "2",
                  "--workers", "1", "--no-progress", "--out", str(out))
    assert res.returncode == 0, res.stderr
    kept = sorted((tmp_path / "default-out" / "robustness-cache").rglob("*.json"))
    assert len(kept) == 3 and point_cache(REFERENCE_RUN, "pybullet", None, None, 2, point_seed(0, 0)) in kept
    seeds = {(r["param"], float(r["value"])): (r["success_rate"], r["distance_m"])
             for r in read(out / "robustness.csv") if r["kind"] == "seed"}
    assert seeds[("waist_mass_scale", 1.0)] == seeds[("shank_mass_scale", 1.0)]
    assert seeds[("waist_mass_scale", 1.5)] != seeds[("shank_mass_scale", 1.5)]  # two real changes


def test_recipes_compare_another_robot_on_its_mean_return(tmp_path):
    td3, sac = committed("robots/hopper/transfer"), committed("robots/hopper/sac/transfer")
    out = tmp_path / "ret"
    res = run_cli("recipes", f"td3={td3}", f"sac={sac}", "--backends", "all,drake,gymnasium", "--metric", "return",
                  "--out", str(out))
    assert res.returncode == 0, res.stderr
    summary = {r["recipe"]: r for r in read(out / "recipes_summary.csv")}
    returns = {(m["train_backend"], m["eval_backend"]): float(m["return"]) for m in read(sac / "transfer_matrix.csv")}
    assert summary["sac"]["metric"] == "return" and float(summary["sac"]["worst_value"]) == min(returns.values())
    assert summary["sac"]["worst_cell"] == "{} -> {}".format(*min(returns, key=returns.get))
    home = [v for (t, e), v in returns.items() if e in t.split("+")]
    assert float(summary["sac"]["mean_home"]) == pytest.approx(np.mean(home))
    assert "mean return" in res.stdout and "1,204" in res.stdout  # SAC's mean at home
    res = run_cli("recipes", f"td3={td3}", "--metric", "speed", "--out", str(tmp_path / "bad"))
    assert res.returncode == 2 and "unknown metric 'speed': valid are success_rate, return" in res.stderr
    assert not (tmp_path / "bad").exists()


def test_recipes_put_transfer_matrices_side_by_side_with_their_worst_cell(tmp_path):
    plain = committed("time-to-walk/sprint-small/transfer")
    stiff = committed("time-to-walk/mujoco-stiff/transfer")
    out = tmp_path / "recipes"
    res = run_cli("recipes", f"plain={plain}", f"stiff={stiff}", "--out", str(out))
    assert res.returncode == 0, res.stderr
    summary = {r["recipe"]: r for r in read(out / "recipes_summary.csv")}
    matrix = read(plain / "transfer_matrix.csv")
    rates = {(m["train_backend"], m["eval_backend"]): float(m["success_rate"]) for m in matrix}
    assert float(summary["plain"]["worst_success"]) == min(rates.values())
    assert float(summary["plain"]["mean_home"]) == pytest.approx(np.mean([rates[(e, e)] for e in BACKEND_NAMES]))
    assert float(summary["plain"]["mean_away"]) == pytest.approx(
        np.mean([v for (t, e), v in rates.items() if t != e]))
    assert summary["stiff"]["cells"] == "3" and len(read(out / "recipes.csv")) == 12
    # The target: 90 % pooled with the interval's lower end at 80 %; a cell at 90 % whose
    # interval reaches below 80 % does not meet it.
    lows = {(m["train_backend"], m["eval_backend"]): float(m["success_low"]) for m in matrix}
    assert float(summary["plain"]["worst_low"]) == min(lows.values())
    assert int(summary["plain"]["cells_on_target"]) == sum(rates[c] >= 0.9 and lows[c] >= 0.8 for c in rates)
    assert int(summary["plain"]["cells_on_target"]) < int(summary["plain"]["cells_at_90"])
    # One recipe from two folders: the rows of each, and a cell given twice is refused.
    randomized = committed("recipes/randomized/transfer")
    res = run_cli("recipes", f"joined={randomized},{stiff}", "--out", str(tmp_path / "joined"))
    assert res.returncode == 0, res.stderr
    joined = read(tmp_path / "joined" / "recipes.csv")
    assert sorted({r["train_backend"] for r in joined}) == ["mujoco", "pybullet"] and len(joined) == 6
    res = run_cli("recipes", f"twice={plain},{stiff}", "--out", str(tmp_path / "twice"))
    assert res.returncode == 2 and "both have the cell mujoco -> " in res.stderr, res.stderr
    assert not (tmp_path / "twice").exists()
    for bad, message in ((["plain"], "expected NAME=TRANSFER_FOLDER"),
                         ([f"a={tmp_path}"], "transfer_matrix.csv: file not found")):
        res = run_cli("recipes", *bad, "--out", str(tmp_path / "bad"))
        assert res.returncode == 2 and message in res.stderr, res.stderr
        assert not (tmp_path / "bad").exists()


def test_a_randomised_multi_engine_run_repeats_bit_for_bit_from_its_seed(tmp_path):
    curves = []
    for k in range(2):
        res = run_cli("train", "--backend", "pybullet,dart", "--steps", "300", "--seed", "6",
                      "--randomize", "friction=0.5:1.5", "--randomize", "torque_noise_nm=0:0.05",
                      "--out", str(tmp_path / str(k)), "--name", "r", *TINY)
        assert res.returncode == 0, res.stderr
        curves.append([{c: v for c, v in r.items() if c != "wall_s"} for r in read(tmp_path / str(k) / "r" / "progress.csv")])
    assert curves[0] == curves[1]
    assert {r["backend"] for r in curves[0] if r["kind"] == "train"} == {"pybullet", "dart"}


def test_a_setting_an_engine_has_only_with_some_solvers_is_left_out_with_the_others():
    # Drake's contact_timeconst_s is SAP's linear contact: with TAMSI it is left out of an
    # episode's draw, and the rest of the stream (friction, the reset seed) stays the same.
    from biped_bench.env.randomize import EpisodePlan, engine_has, parse_ranges

    assert engine_has("drake", "contact_timeconst_s") and engine_has("drake", "contact_timeconst_s", "sap")
    assert not engine_has("drake", "contact_timeconst_s", "tamsi") and engine_has("drake", "friction", "tamsi")
    assert engine_has("mujoco", "contact_timeconst_s", "rk4") and not engine_has("dart", "contact_timeconst_s")
    ranges = parse_ranges(["contact_timeconst_s=0.01:0.02", "friction=0.5:1.5"])
    sap, tamsi = EpisodePlan(["drake"], ranges, 3), EpisodePlan(["drake"], ranges, 3, {"drake": "tamsi"})
    for k in range(5):
        (_, a, seed_a), (_, b, seed_b) = sap.episode(k), tamsi.episode(k)
        assert set(a) == {"contact_timeconst_s", "friction"} and set(b) == {"friction"}
        assert a["friction"] == b["friction"] and seed_a == seed_b


def test_what_an_engine_has_its_backend_class_declares():
    # The capability lives on the class (a plugin's too), not in a list of names: the module-level
    # names other code imports are derived from the classes, and a subclass that declares
    # otherwise is answered by its own declaration.
    from biped_bench.backends import backend_class, engine_has, engines_with
    from biped_bench.backends.base import CONTACT_TIMECONST_ENGINES, CONTACT_TIMECONST_SOLVERS
    from biped_bench.backends.mujoco_backend import MujocoBackend

    assert backend_class("mujoco").contact_timeconst and backend_class("pybullet").contact_timeconst
    assert not backend_class("dart").contact_timeconst
    assert CONTACT_TIMECONST_ENGINES == ("pybullet", "mujoco", "drake")
    assert CONTACT_TIMECONST_SOLVERS == {"drake": (None, "sap")}
    assert engines_with("contact_timeconst_s") == {"pybullet": None, "mujoco": None, "drake": (None, "sap")}
    assert engines_with("friction") == {e: None for e in ("pybullet", "mujoco", "dart", "drake")}

    class RigidMujoco(MujocoBackend):
        contact_timeconst = False

    class EulerOnly(MujocoBackend):
        contact_timeconst_solvers = (None, "euler")

    assert MujocoBackend.has_setting("contact_timeconst_s", "rk4")
    assert not RigidMujoco.has_setting("contact_timeconst_s") and RigidMujoco.has_setting("friction")
    assert EulerOnly.has_setting("contact_timeconst_s") and not EulerOnly.has_setting("contact_timeconst_s", "rk4")
    assert engine_has("dart", "friction") and not engine_has("dart", "contact_timeconst_s")
