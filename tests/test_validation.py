"""Input that would run, or be recorded, wrongly is refused at the door, naming what is wrong:
physics settings, preset fields (``--set``) and non-finite numbers in CSVs."""

from __future__ import annotations

import math
import subprocess
import sys
import typing
from pathlib import Path

import numpy as np
import pytest

from biped_bench import agents
from biped_bench.backends.base import PHYSICS_RANGES, PhysicsConfig, check_physics
from biped_bench.store.io import read_csv, write_csv
from tests.conftest import ROOT, run_cli

# -- physics -------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, message", [
    ({"friction": -1}, "friction=-1: out of range, accepted range [0, 10]"),
    ({"friction": math.nan}, "friction=nan: expected a finite number, accepted range [0, 10]"),
    ({"friction": math.inf}, "friction=inf: expected a finite number"),
    ({"friction": 11}, "friction=11: out of range, accepted range [0, 10]"),
    ({"friction": "1"}, "friction='1': expected a finite number"),
    ({"friction": True}, "friction=True: expected a finite number"),
    ({"gravity_mps2": -9.81}, "gravity_mps2=-9.81: out of range, accepted range (0, 100] m/s^2 (the downward "
                              "magnitude); 0 or upward gravity needs allow_upward_gravity=true"),
    ({"gravity_mps2": 0}, "gravity_mps2=0: out of range, accepted range (0, 100] m/s^2"),
    ({"gravity_mps2": 1e308}, "gravity_mps2=1e+308: out of range, accepted range (0, 100] m/s^2"),
    ({"gravity_mps2": -1e3, "allow_upward_gravity": True},
     "gravity_mps2=-1000.0: out of range, accepted range [-100, 100] m/s^2 (with allow_upward_gravity)"),
    ({"dt_s": 0}, "dt_s=0: out of range, accepted range (0, 0.05] s"),
    ({"dt_s": 0.06}, "dt_s=0.06: out of range, accepted range (0, 0.05] s"),
    ({"dt_s": True}, "dt_s=True: expected a finite number"),
    ({"dt_s": math.nan}, "dt_s=nan: expected a finite number"),
    ({"substeps": 0}, "substeps=0: out of range, accepted range [1, 1000]"),
    ({"substeps": 1001}, "substeps=1001: out of range, accepted range [1, 1000]"),
    ({"substeps": 20.0}, "substeps=20.0: must be a whole number"),
    ({"substeps": True}, "substeps=True: must be a whole number"),
    ({"ground_half_extent_m": 0}, "ground_half_extent_m=0: out of range, accepted range (0, 10000] m"),
    ({"ground_half_extent_m": math.inf}, "ground_half_extent_m=inf: expected a finite number"),
    ({"mujoco_contact_timeconst_s": math.nan}, "mujoco_contact_timeconst_s=nan: expected a finite number of seconds"),
    ({"mujoco_contact_timeconst_s": math.inf}, "mujoco_contact_timeconst_s=inf: expected a finite number"),
    ({"mujoco_contact_timeconst_s": True}, "mujoco_contact_timeconst_s=True: expected a finite number"),
    ({"mujoco_contact_timeconst_s": 0.001}, "mujoco_contact_timeconst_s must be at least 2 physics steps (0.002 s"),
    ({"allow_upward_gravity": 1}, "allow_upward_gravity=1: expected true or false"),
])
def test_physics_config_refuses_naming_field_value_and_range(kwargs, message):
    with pytest.raises(ValueError) as err:
        PhysicsConfig(**kwargs)
    assert message in str(err.value)


def test_physics_config_accepts_the_edges_and_stores_floats():
    p = PhysicsConfig(friction=0, gravity_mps2=100, dt_s=0.05, substeps=1, ground_half_extent_m=1e4)
    assert (p.friction, p.gravity_mps2, p.dt_s) == (0.0, 100.0, 0.05)
    assert all(type(v) is float for v in (p.friction, p.gravity_mps2, p.dt_s, p.ground_half_extent_m))
    assert type(PhysicsConfig(substeps=np.int64(10)).substeps) is int
    assert PhysicsConfig(friction=np.float64(0.6)).friction == 0.6
    # 0 and upward gravity are experiments, only when asked.
    assert PhysicsConfig(gravity_mps2=-9.81, allow_upward_gravity=True).gravity_mps2 == -9.81
    assert PhysicsConfig(gravity_mps2=0, allow_upward_gravity=True).gravity_mps2 == 0.0
    assert PhysicsConfig() == PhysicsConfig(dt_s=0.001, substeps=20, gravity_mps2=9.81, friction=1.0)
    assert PhysicsConfig.for_control_rate(50.0, 0.002).substeps == 10
    assert set(PHYSICS_RANGES) <= set(PhysicsConfig.field_names())


def test_check_physics_refuses_unknown_keys_and_bad_values():
    with pytest.raises(ValueError) as err:
        check_physics({"fricton": 0.5})
    assert str(err.value) == ("unknown physics setting 'fricton': valid settings are dt_s, substeps, gravity_mps2, "
                              "friction, ground_half_extent_m, mass_scale, waist_mass_scale, thigh_mass_scale, shank_mass_scale, "
                              "contact_timeconst_s, mujoco_contact_timeconst_s, "
                              "allow_upward_gravity, solver")
    with pytest.raises(ValueError, match=r"friction=-0.5: out of range"):
        check_physics({"friction": -0.5})
    with pytest.raises(ValueError, match="must be a JSON object"):
        check_physics([("friction", 0.5)])  # type: ignore[arg-type]
    # None is "the default" (as --physics KEY=null); the dict comes back as given.
    given = {"friction": 0.6, "mujoco_contact_timeconst_s": None}
    assert check_physics(given) == given and check_physics(given) is not given
    assert check_physics(None) == {} and check_physics({}) == {}
    # The interaction of two fields: a contact time constant shorter than 2 steps of a longer dt.
    with pytest.raises(ValueError, match="at least 2 physics steps"):
        check_physics({"dt_s": 0.002, "mujoco_contact_timeconst_s": 0.003})


def test_env_refuses_bad_physics_before_any_engine_is_imported():
    # A fresh interpreter: the engine module must not even be imported when the value is bad.
    code = (
        "import sys, gymnasium as gym, biped_bench\n"
        "for bad in ({'friction': -1}, {'gravity_mps2': 1e308}, {'frictoin': 1.0}, {'substeps': True}):\n"
        "    try:\n"
        "        gym.make('BipedBench-v0', backend='dart', physics=bad)\n"
        "    except ValueError as exc:\n"
        "        print('refused:', exc)\n"
        "    else:\n"
        "        print('ACCEPTED', bad)\n"
        "print('engine imported:', 'dartpy' in sys.modules or 'biped_bench.backends.dart_backend' in sys.modules)\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    assert lines[0].startswith("refused: friction=-1: out of range")
    assert lines[1].startswith("refused: gravity_mps2=1e+308: out of range")
    assert lines[2].startswith("refused: unknown physics setting 'frictoin'")
    assert lines[3].startswith("refused: substeps=True: must be a whole number")
    assert lines[4] == "engine imported: False"


def test_env_with_valid_physics_still_runs():
    import gymnasium as gym

    env = gym.make("BipedBench-v0", backend="mujoco", physics={"friction": 1, "gravity_mps2": 9.81})
    env.reset(seed=0)
    obs, *_ = env.step(np.zeros(4, dtype=np.float32))
    assert np.all(np.isfinite(obs)) and env.unwrapped.physics.friction == 1.0
    env.close()


# -- preset fields ------------------------------------------------------------------------

ALL = [(algo, preset) for algo in agents.ALGORITHMS for preset in agents.presets(algo)]


def test_every_preset_of_every_algorithm_resolves():
    assert len(ALL) >= 10
    for algo, preset in ALL:
        config = agents.resolve(algo, preset)
        assert config["net_arch"] and "_doc" not in config, (algo, preset)


@pytest.mark.parametrize("overrides, message", [
    ({"batch_size": "abc"}, "--set batch_size='abc': expected an integer"),
    ({"batch_size": 64.0}, "--set batch_size=64.0: expected an integer (64.0 is written as a decimal: write 64)"),
    ({"batch_size": 0}, "--set batch_size=0: expected an integer in [1, 65,536]"),
    ({"batch_size": True}, "--set batch_size=True: expected an integer"),
    ({"buffer_size": -5}, "--set buffer_size=-5: expected an integer in [1, 10,000,000]"),
    ({"learning_starts": -1}, "--set learning_starts=-1: expected an integer >= 0"),
    ({"gradient_steps": 0}, "--set gradient_steps=0: expected an integer in [1, 10,000], or -1"),
    ({"train_freq": 0}, '--set train_freq=0: expected an integer >= 1 or a list [integer >= 1, "step" or "episode"]'),
    ({"train_freq": [4, "steps"]}, "--set train_freq=[4, 'steps']: expected an integer >= 1 or a list"),
    ({"train_freq": [4, 5]}, "--set train_freq=[4, 5]: expected an integer or a list [integer, string]"),
    ({"tau": math.nan}, "--set tau=nan: expected a number (finite)"),
    ({"tau": 0}, "--set tau=0: expected a number in (0, 1]"),
    ({"gamma": math.inf}, "--set gamma=inf: expected a number (finite)"),
    ({"gamma": 1.5}, "--set gamma=1.5: expected a number in [0, 1]"),
    # A schedule (Callable) cannot come from the command line: only the number beside it.
    ({"learning_rate": "fast"}, "--set learning_rate='fast': expected a number"),
    ({"learning_rate": -1e-3}, "--set learning_rate=-0.001: expected a number > 0"),
    ({"optimize_memory_usage": 1}, "--set optimize_memory_usage=1: expected true or false"),
    ({"replay_buffer_kwargs": [1]}, "--set replay_buffer_kwargs=[1]: expected a JSON object or null"),
    ({"net_arch": [64, 0]}, "--set net_arch=[64, 0]: expected a non-empty list of positive integers"),
    ({"net_arch": "64,64"}, "--set net_arch='64,64': expected a non-empty list of positive integers"),
    ({"net_arch": []}, "--set net_arch=[]: expected a non-empty list"),
    ({"activation": "gelu"}, "--set activation='gelu': expected 'relu' or 'tanh'"),
    ({"policy": "cnn"}, "--set policy='cnn': expected 'mlp' or 'paper'"),
    ({"impl": "jax"}, "--set impl='jax': expected 'sb3' or 'sbx'"),
    ({"reward": "fast"}, "--set reward='fast': expected a known reward (unknown reward 'fast': valid rewards are "
                         "original, shaped)"),
    ({"noise.sigma": -0.1}, "--set noise.sigma=-0.1 (so noise={'type': 'normal', 'sigma': -0.1}): expected null or "
                            "a JSON object of type, sigma, theta, dt"),
    ({"noise.sigma": math.nan}, "--set noise.sigma=nan (so noise="),
    ({"noise.type": "pink"}, "--set noise.type='pink' (so noise={'type': 'pink', 'sigma': 0.2}): expected"),
    ({"noise.color": 1}, "--set noise.color=1 (so noise={'type': 'normal', 'sigma': 0.2, 'color': 1}): expected"),
    ({"noise": {"type": "ou", "sigma": 0.1, "dt": 0}}, "--set noise={'type': 'ou', 'sigma': 0.1, 'dt': 0}: expected"),
    ({"env": {"physics": {"friction": -1}}}, "--set env={'physics': {'friction': -1}}: expected valid physics "
                                             "settings (friction=-1: out of range, accepted range [0, 10])"),
    ({"env": {"goal_distance": 5}}, "--set env={'goal_distance': 5}: expected env keyword arguments among "),
    ({"env": {"torque_scale_nm": math.nan}}, "expected env keyword arguments with finite numbers"),
    ({"batch_size.x": 1}, "--set batch_size.x=1: batch_size is not a JSON object; set it whole with --set "
                          "batch_size=VALUE"),
    ({"bacth_size": 64}, "unknown preset field 'bacth_size' for ddpg (impl=sb3): valid fields are activation, "
                         "batch_size, buffer_size, env,"),
    ({"seed": 3}, "unknown preset field 'seed'"),  # biped-bench sets these itself
    ({"tensorboard_log": "/tmp/tb"}, "unknown preset field 'tensorboard_log'"),
    ({"_init_setup_model": False}, "unknown preset field '_init_setup_model'"),
])
def test_set_values_are_type_checked(overrides, message):
    with pytest.raises(agents.PresetError) as err:
        agents.resolve("ddpg", "fast", overrides)
    assert message in str(err.value), str(err.value)


def test_preset_error_carries_field_value_and_expected():
    with pytest.raises(agents.PresetError) as err:
        agents.resolve("td3", "fast", {"policy_delay": "2"})
    e = err.value
    assert (e.field, e.value, e.expected) == ("policy_delay", "2", "an integer")
    assert str(e) == "--set policy_delay='2': expected an integer"
    assert isinstance(e, ValueError)


def test_fields_come_from_the_real_constructor_signature():
    from stable_baselines3 import SAC, TD3

    td3 = agents.constructor_fields("td3")
    assert td3["batch_size"] is int and td3["tau"] is float
    assert {"policy_delay", "target_policy_noise", "n_steps", "stats_window_size"} <= set(td3)
    assert not set(td3) & (agents.NOT_SETTABLE | {"_init_setup_model"})
    assert set(agents.constructor_fields("sac")) - set(td3) >= {"ent_coef", "target_entropy", "use_sde",
                                                                 "target_update_interval"}
    import inspect
    for cls, algo in ((TD3, "td3"), (SAC, "sac")):
        params = set(inspect.signature(cls.__init__).parameters)
        assert set(agents.constructor_fields(algo)) == {p for p in params if not p.startswith("_")} \
            - agents.NOT_SETTABLE
    # Parameters the hand-kept list did not have are settable now, with their types checked.
    config = agents.resolve("td3", "fast", {"stats_window_size": 50, "n_steps": 3, "train_freq": [2, "episode"]})
    assert (config["stats_window_size"], config["n_steps"], config["train_freq"]) == (50, 3, [2, "episode"])
    # SAC's entropy settings take "auto" or a number, as SB3's own annotation says.
    config = agents.resolve("sac", "fast", {"ent_coef": "auto_0.1", "target_entropy": -2, "learning_rate": 3})
    assert (config["ent_coef"], config["target_entropy"], config["learning_rate"]) == ("auto_0.1", -2, 3)
    with pytest.raises(agents.PresetError, match=r"--set ent_coef=0: expected \"auto\", \"auto_<initial value>\" "
                                                 r"or a number > 0"):
        agents.resolve("sac", "fast", {"ent_coef": 0})
    with pytest.raises(agents.PresetError, match=r"--set use_sde='yes': expected true or false"):
        agents.resolve("sac", "fast", {"use_sde": "yes"})
    with pytest.raises(agents.PresetError, match="noise is for ddpg and td3"):
        agents.resolve("sac", "fast", {"noise": {"type": "normal", "sigma": 0.1}})
    # policy_delay is TD3's: DDPG's constructor has none.
    with pytest.raises(agents.PresetError, match="unknown preset field 'policy_delay' for ddpg"):
        agents.resolve("ddpg", "fast", {"policy_delay": 2})


def test_sbx_fields_come_from_sbx():
    pytest.importorskip("sbx")
    fields = agents.constructor_fields("td3", "sbx")
    assert "qf_learning_rate" in fields and "param_resets" in fields and "optimize_memory_usage" not in fields
    config = agents.resolve("td3", "sprint-small", {"qf_learning_rate": 3e-4, "param_resets": [1000]})
    assert config["qf_learning_rate"] == 3e-4
    with pytest.raises(agents.PresetError, match=r"--set param_resets=\[1.5\]: expected a list of integers or null"):
        agents.resolve("td3", "sprint-small", {"param_resets": [1.5]})
    with pytest.raises(agents.PresetError, match="unknown preset field 'qf_learning_rate' for td3 \\(impl=sb3\\)"):
        agents.resolve("td3", "fast", {"qf_learning_rate": 3e-4})
    with pytest.raises(agents.PresetError, match="unknown preset field 'optimize_memory_usage' for td3 \\(impl=sbx\\)"):
        agents.resolve("td3", "fast", {"impl": "sbx", "optimize_memory_usage": True})


def test_annotation_shapes():
    from collections.abc import Callable
    from typing import Any, Literal, Optional, Union

    check = agents.check_constructor_value
    assert check("x", 3, float) is None and check("x", 3.5, int) == "an integer"
    assert check("x", None, Optional[int]) is None and check("x", "a", Optional[int]) == "an integer or null"
    assert check("x", "auto", Union[Literal["auto"], float]) is None
    assert check("x", "other", Union[Literal["auto"], float]) == "'auto' or a number"
    assert check("x", [1, "step"], tuple[int, str]) is None
    assert check("x", [1, "step", 3], tuple[int, str]) == "a list [integer, string]"
    assert check("x", 0.1, Union[float, Callable[[float], float]]) is None
    assert check("x", "lambda p: p", Union[float, Callable[[float], float]]) == "a number"
    assert check("x", {"a": [1, 2]}, dict[str, Any]) is None
    assert check("x", {"a": math.nan}, dict[str, Any]) == "a JSON object"
    assert check("x", math.inf, Any) == "any JSON value (finite numbers) (finite)"
    assert check("x", "anything", typing.Any) is None


def test_bad_set_on_the_command_line_writes_no_run(tmp_path):
    res = run_cli("train", "--backend", "mujoco", "--steps", "10", "--out", str(tmp_path / "runs"),
                  "--set", "batch_size=abc", "--no-progress", timeout=300)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "--set batch_size='abc': expected an integer" in res.stderr
    assert not list(tmp_path.rglob("config.json"))


# -- non-finite numbers in CSVs -----------------------------------------------------------

COLUMNS = ("kind", "timesteps", "return", "eval_episodes")


def progress(tmp_path: Path, rows: list[dict]) -> Path:
    return write_csv(tmp_path / "progress.csv", rows, COLUMNS)


GOOD = [{"kind": "train", "timesteps": 10, "return": -1.5, "eval_episodes": ""},
        {"kind": "eval", "timesteps": 20, "return": 3.25, "eval_episodes": 5}]


def test_numeric_columns_parse_as_finite_numbers(tmp_path):
    path = progress(tmp_path, GOOD)
    rows = read_csv(path, COLUMNS, numeric=("timesteps", "return", "eval_episodes"), allow_empty=("eval_episodes",))
    assert [r["return"] for r in rows] == ["-1.5", "3.25"] and rows[0]["eval_episodes"] == ""
    assert read_csv(path) == rows  # without numeric, as before


@pytest.mark.parametrize("value, shown", [(math.nan, "'nan'"), (math.inf, "'inf'"), (-math.inf, "'-inf'"),
                                          ("abc", "'abc'"), ("", "'' is empty")])
def test_non_finite_value_names_file_line_column_and_value(tmp_path, value, shown):
    rows = [dict(GOOD[0]), dict(GOOD[1]), {"kind": "eval", "timesteps": 30, "return": value, "eval_episodes": 5}]
    path = progress(tmp_path, rows)
    with pytest.raises(ValueError) as err:
        read_csv(path, COLUMNS, numeric=("timesteps", "return", "eval_episodes"), allow_empty=("eval_episodes",))
    text = str(err.value)
    assert text.startswith(f"{path}: line 4, column 'return': {shown}")  # header = line 1
    if value != "":
        assert text.endswith("is not a finite number")


def test_empty_is_refused_unless_allowed_and_lines_count_quoted_newlines(tmp_path):
    path = progress(tmp_path, GOOD)
    with pytest.raises(ValueError, match=r"line 2, column 'eval_episodes': '' is empty"):
        read_csv(path, numeric=("eval_episodes",))
    # A quoted field over two lines: the error names the line the bad row ends on.
    path.write_text('kind,timesteps,return,eval_episodes\n"eval\nrow",10,1.0,5\neval,20,NaN,5\n')
    with pytest.raises(ValueError, match=r"progress.csv: line 4, column 'return': 'NaN' is not a finite number"):
        read_csv(path, numeric=("return",))
    with pytest.raises(ValueError, match=r"missing columns \['speed'\]"):
        read_csv(path, numeric=("speed",))  # a numeric column must be there
