"""biped_bench.agents.policy: an exported policy acts bit for bit like model.predict, and loads as data only."""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import pickle
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

import biped_bench  # noqa: F401  (registers BipedBench-v0)
from biped_bench import agents
from biped_bench.agents.policy import (FORMAT, POLICY_JSON, POLICY_NPZ, VERSION, PolicyFileError, export_policy,
                                       load_policy, sha256_file)
from tests.committed import committed
from tests.payloads import payload_object

torch.set_num_threads(1)  # two shared cores on the test machine

STEPS = 100  # learning_starts 50: 50 updates, so weights and batch-norm statistics have moved
# (algo, preset, overrides): every algorithm and implementation the project has.
CASES = {
    "sb3-ddpg": ("ddpg", "fast", {}),
    "sb3-td3": ("td3", "fast", {}),
    "sb3-sac": ("sac", "fast", {}),
    "sb3-ddpg-paper": ("ddpg", "paper", {}),  # batch-normalised actor
    # SAC with gSDE (an allowed preset field) clips its mean with Hardtanh; a smaller net for time
    "sb3-sac-sde": ("sac", "fast", {"use_sde": True, "net_arch": [64, 64]}),
    "sbx-ddpg": ("ddpg", "fast-sbx", {}),
    "sbx-td3": ("td3", "fast-sbx", {}),
    "sbx-sac": ("sac", "fast", {"impl": "sbx"}),  # no sac SBX preset: the fast one on SBX
    # batch-normalised flax actor, running statistics; fused 4 at a time so that STEPS is a multiple
    "sbx-ddpg-paper": ("ddpg", "paper-jax", {"train_freq": 4, "gradient_steps": 4}),
}


@contextlib.contextmanager
def no_unpickling(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Any unpickling (pickle, cloudpickle, torch.load) inside the block fails the test."""
    import cloudpickle

    def refuse(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("the policy loader unpickled something")

    with monkeypatch.context() as m:
        for owner, name in [(pickle, "load"), (pickle, "loads"), (pickle, "Unpickler"),
                            (cloudpickle, "load"), (cloudpickle, "loads"), (torch, "load")]:
            m.setattr(owner, name, refuse)
        yield


@pytest.fixture(scope="module")
def env() -> Iterator[gym.Env]:
    e = gym.make("BipedBench-v0", backend="mujoco")
    yield e
    e.close()


_MODELS: dict[str, tuple[Any, str]] = {}


def trained(name: str, env: gym.Env) -> tuple[Any, str]:
    """The model of case ``name`` after STEPS steps of learning, and its impl (built once per session)."""
    if name not in _MODELS:
        algo, preset, overrides = CASES[name]
        config = agents.resolve(algo, preset, {"learning_starts": STEPS // 2, **overrides})
        if config.get("impl") == "sbx":
            pytest.importorskip("sbx")
        model = agents.build_model(algo, config, env, seed=1, total_steps=STEPS)
        model.learn(STEPS)
        _MODELS[name] = (model, config.get("impl", "sb3"))
    return _MODELS[name]


@pytest.fixture(scope="module")
def observations(env: gym.Env) -> np.ndarray:
    """1,000 observations, float32, shape (1000, 12): 500 from walker rollouts under smooth
    random torques (the states a policy meets), 500 random over several scales (saturation)."""
    rng = np.random.default_rng(7)
    real: list[np.ndarray] = []
    episode = 0
    while len(real) < 500:
        obs, _ = env.reset(seed=100 + episode)
        episode += 1
        action = np.zeros(4)
        done = False
        while not done and len(real) < 500:
            real.append(obs)
            action = np.clip(0.8 * action + rng.normal(0, 0.4, 4), -1, 1)
            obs, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            done = terminated or truncated
    scale = rng.choice([0.01, 0.3, 1.0, 3.0, 30.0], size=(500, 1))
    rand = rng.standard_normal((500, 12)) * scale
    return np.concatenate([np.asarray(real, np.float32), rand.astype(np.float32)])


@pytest.mark.parametrize("name", list(CASES))
def test_exported_policy_is_bit_exact(name: str, env: gym.Env, observations: np.ndarray, tmp_path: Path,
                                      monkeypatch: pytest.MonkeyPatch) -> None:
    model, impl = trained(name, env)
    algo = CASES[name][0]
    assert model.num_timesteps == STEPS and model._n_updates > 0  # trained: not at init values
    written = export_policy(model, algo, impl, tmp_path)
    assert written == [tmp_path / POLICY_NPZ, tmp_path / POLICY_JSON]
    assert sorted(p.name for p in tmp_path.iterdir()) == [POLICY_JSON, POLICY_NPZ]  # no temporary left
    obs = observations
    assert obs.shape == (1000, 12) and len(np.unique(obs[:500], axis=0)) == 500  # real and distinct

    with no_unpickling(monkeypatch):
        policy = load_policy(tmp_path)
        batch = policy(obs)
        singles = np.stack([policy(o) for o in obs])
        batch64 = policy(obs.astype(np.float64) * (1 + 1e-7))  # float64 input: cast as SB3/SBX cast it

    expected, _ = model.predict(obs, deterministic=True)
    expected_singles = np.stack([model.predict(o, deterministic=True)[0] for o in obs])
    expected64, _ = model.predict(obs.astype(np.float64) * (1 + 1e-7), deterministic=True)
    assert batch.dtype == expected.dtype == np.float32 and batch.shape == (1000, 4)
    assert np.array_equal(batch, expected)  # to the last bit, not allclose
    assert np.array_equal(singles, expected_singles)
    assert np.array_equal(batch64, expected64)
    # Not a vacuous match: the actions differ between observations and are not all saturated.
    assert len(np.unique(batch, axis=0)) > 500
    assert (np.abs(batch) < 0.99).mean() > 0.1

    d = json.loads((tmp_path / POLICY_JSON).read_text())
    assert (policy.algo, policy.impl, policy.obs_size, policy.action_size) == (algo, impl, 12, 4)
    assert d["format"] == FORMAT and d["version"] == VERSION and d["squash"] == "tanh"
    assert d["weights"]["sha256"] == sha256_file(tmp_path / POLICY_NPZ) == policy.sha256
    assert d["action"]["low"] == [-1.0] * 4 and d["action"]["high"] == [1.0] * 4
    assert d["action"]["clip"] == ([-1.0, 1.0] if impl == "sbx" else None)
    widths = [layer["out"] for layer in d["layers"] if layer["type"] == "linear"]
    net_arch = agents.resolve(*CASES[name][:2], CASES[name][2])["net_arch"]
    assert widths == [*net_arch, 4]
    kinds = [layer["type"] for layer in d["layers"]]
    if name in ("sb3-ddpg-paper", "sbx-ddpg-paper"):
        # input BN, then (Linear, BN, ReLU) per hidden layer, then the output Linear
        assert kinds == ["batch_norm", "linear", "batch_norm", "relu", "linear", "batch_norm", "relu", "linear"]
        if impl == "sb3":
            stats = [(bn.running_mean.numpy(), bn.running_var.numpy())
                     for bn in model.actor.modules() if isinstance(bn, torch.nn.BatchNorm1d)]
        else:
            batch_stats = model.policy.actor_state.batch_stats
            stats = [(np.asarray(batch_stats[k]["mean"]), np.asarray(batch_stats[k]["var"])) for k in sorted(batch_stats)]
        with np.load(tmp_path / POLICY_NPZ, allow_pickle=False) as npz:
            bn_layers = [x for x in d["layers"] if x["type"] == "batch_norm"]
            assert len(bn_layers) == len(stats) == 3
            for layer, (run_mean, run_var) in zip(bn_layers, stats):
                assert (layer["eps"], layer["affine"]) == (1e-5, False)
                assert layer["momentum"] == pytest.approx(0.1)  # torch's sense: the new batch's weight
                mean, var = npz[layer["running_mean"]], npz[layer["running_var"]]
                assert np.array_equal(mean, run_mean) and np.array_equal(var, run_var)
                assert np.abs(mean).max() > 1e-3 and np.abs(var - 1).max() > 1e-3  # moved from init (0, 1)
    elif name == "sb3-sac-sde":
        assert kinds == ["linear", "relu", "linear", "relu", "linear", "hardtanh"]
    else:
        assert kinds == ["linear", "relu", "linear", "relu", "linear"]


# --------------------------------------------------------------------------- broken files


@pytest.fixture(scope="module")
def exported(env: gym.Env, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small exported paper policy (batch norm included), to be copied and broken."""
    config = agents.resolve("ddpg", "paper", {"net_arch": [8, 8], "learning_starts": 10})
    model = agents.build_model("ddpg", config, env, seed=0, total_steps=20)
    model.learn(20)
    folder = tmp_path_factory.mktemp("exported")
    export_policy(model, "ddpg", "sb3", folder)
    return folder


@pytest.fixture
def copy(exported: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "policy"
    shutil.copytree(exported, folder)
    return folder


def _json(folder: Path) -> dict[str, Any]:
    return json.loads((folder / POLICY_JSON).read_text())


def _rewrite(folder: Path, arrays: dict[str, np.ndarray] | None = None, **changes: Any) -> None:
    """Rewrite policy.npz (from ``arrays``) and/or policy.json (top-level ``changes``), re-hashing
    the npz: an attacker controls both files, so only the checks behind the hash count."""
    d = _json(folder)
    if arrays is not None:
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # an object array is pickled into it
        (folder / POLICY_NPZ).write_bytes(buf.getvalue())
        d["weights"]["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    d.update(changes)
    (folder / POLICY_JSON).write_text(json.dumps(d))


def _arrays(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / POLICY_NPZ, allow_pickle=False) as npz:
        return {k: npz[k] for k in npz.files}


def _refused(folder: Path, file: str, *fragments: str) -> str:
    with pytest.raises(PolicyFileError) as info:
        load_policy(folder)
    msg = str(info.value)
    assert str(folder / file) in msg, msg
    for f in fragments:
        assert f in msg, (f, msg)
    return msg


def test_the_small_export_loads_and_acts(copy: Path) -> None:
    policy = load_policy(copy)
    a = policy(np.zeros(12, np.float32))
    assert a.shape == (4,) and np.isfinite(a).all()
    assert policy(np.zeros((3, 12), np.float32)).shape == (3, 4)
    with pytest.raises(ValueError, match=r"shape \(11,\)"):
        policy(np.zeros(11, np.float32))


def test_missing_files(copy: Path) -> None:
    (copy / POLICY_NPZ).unlink()
    _refused(copy, POLICY_NPZ, "cannot read")
    (copy / POLICY_JSON).unlink()
    _refused(copy, POLICY_JSON, "file not found")


@pytest.mark.parametrize("text,fragment", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "not a JSON object"),
    ('{"format": "something-else", "version": 1}', "format 'something-else'"),
])
def test_unreadable_json(copy: Path, text: str, fragment: str) -> None:
    (copy / POLICY_JSON).write_text(text)
    _refused(copy, POLICY_JSON, fragment)


def test_json_faults(copy: Path) -> None:
    original = (copy / POLICY_JSON).read_text()

    def broken(change, *fragments: str) -> None:
        d = json.loads(original)
        change(d)
        (copy / POLICY_JSON).write_text(json.dumps(d))
        _refused(copy, POLICY_JSON, *fragments)

    broken(lambda d: d.update(version=2), "version 2")
    broken(lambda d: d.update(extra=1), "unknown keys ['extra']")
    broken(lambda d: d.pop("squash"), "missing keys ['squash']")
    broken(lambda d: d.update(algo="ppo"), "algo 'ppo'")
    broken(lambda d: (d.update(impl="sbx"), d["action"].update(clip=[-1.0, 1.0])), "impl sbx stores 'in,out'")  # torch's (out, in) weights
    broken(lambda d: d["action"].update(high=[1.0] * 3), "action high")
    broken(lambda d: d["action"].update(clip=[-1.0, 1.0]), "clip")  # SB3 does not clip
    broken(lambda d: d["weights"].update(file="../elsewhere.npz"), "weights file")
    broken(lambda d: d["weights"].update(sha256="0" * 63), "sha256")
    broken(lambda d: d["layers"][1].update({"in": 13}), "layers[1]", "width 12")
    broken(lambda d: d["layers"].append({"type": "gelu"}), "unknown layer")
    broken(lambda d: d["layers"].pop(), "gives 8 values, the action has 4")
    broken(lambda d: d["layers"][0].update(eps=-1), "layers[0]", "batch_norm")
    broken(lambda d: d["layers"][1].update(layout="in,out"), "layout")
    broken(lambda d: d["action"]["high"].__setitem__(0, float("inf")), "Infinity is not a JSON number")  # json.dumps writes it
    (copy / POLICY_JSON).write_text(original)
    assert load_policy(copy).algo == "ddpg"  # the original was fine all along


def test_npz_faults(copy: Path) -> None:
    original = _arrays(copy)
    assert set(original) == {"layer0.running_mean", "layer0.running_var", "layer1.weight", "layer1.bias",
                             "layer2.running_mean", "layer2.running_var", "layer4.weight", "layer4.bias",
                             "layer5.running_mean", "layer5.running_var", "layer7.weight", "layer7.bias"}
    npz_bytes = (copy / POLICY_NPZ).read_bytes()
    # One byte changed, policy.json left alone: the hash catches it.
    changed = bytearray(npz_bytes)
    changed[len(changed) // 2] ^= 1
    (copy / POLICY_NPZ).write_bytes(bytes(changed))
    _refused(copy, POLICY_NPZ, "sha256", "does not match")

    def broken(arrays: dict[str, np.ndarray], *fragments: str) -> None:
        _rewrite(copy, arrays)
        _refused(copy, POLICY_NPZ, *fragments)

    broken({**original, "layer1.weight": original["layer1.weight"].T.copy()}, "'layer1.weight'", "shape (12, 8)")
    broken({**original, "layer4.bias": original["layer4.bias"].astype(np.float16)}, "'layer4.bias'", "dtype float16")
    broken({**original, "layer4.bias": original["layer4.bias"].astype(np.float64)}, "dtype float64", "float32")
    nan = original["layer7.weight"].copy()
    nan[0, 0] = np.nan
    broken({**original, "layer7.weight": nan}, "'layer7.weight'", "non-finite")
    broken({**original, "layer0.running_var": -original["layer0.running_var"]}, "negative variances")
    broken({**original, "extra": np.zeros(3, np.float32)}, "unexpected ['extra']")
    broken({k: v for k, v in original.items() if k != "layer4.bias"}, "missing ['layer4.bias']")
    (copy / POLICY_NPZ).write_bytes(b"PK\x03\x04 not really a zip")
    d = _json(copy)  # the junk with a hash that fits it
    d["weights"]["sha256"] = sha256_file(copy / POLICY_NPZ)
    (copy / POLICY_JSON).write_text(json.dumps(d))
    _refused(copy, POLICY_NPZ, "not a plain npz")
    # An .npy with a real npz appended: zipfile finds the archive, np.load reads the .npy.
    npy = io.BytesIO()
    np.save(npy, np.zeros(3, np.float32))
    (copy / POLICY_NPZ).write_bytes(npy.getvalue() + npz_bytes)
    d["weights"]["sha256"] = sha256_file(copy / POLICY_NPZ)
    (copy / POLICY_JSON).write_text(json.dumps(d))
    _refused(copy, POLICY_NPZ, "not a plain npz", "zip")


def test_float64_policy_loads_in_float64(copy: Path) -> None:
    """The format allows float64 weights (impl sb3): the whole net in float64, consistently."""
    _rewrite(copy, {k: v.astype(np.float64) for k, v in _arrays(copy).items()}, dtype="float64")
    policy = load_policy(copy)
    assert policy.dtype == "float64"
    assert policy(np.ones(12, np.float32)).shape == (4,)


def test_object_array_is_refused_and_never_runs(copy: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    marker = tmp_path / "pwned-by-policy-npz"
    arrays = _arrays(copy)
    # The bias replaced by an object array holding the payload; the json's hash updated to fit.
    evil = np.empty(4, dtype=object)
    evil[:] = [payload_object(marker)] * 4
    _rewrite(copy, {**arrays, "layer7.bias": evil})
    with no_unpickling(monkeypatch):
        _refused(copy, POLICY_NPZ, "not a plain npz", "allow_pickle")
    assert not marker.exists()
    # The payload is real: numpy's own loader with pickles allowed runs it.
    with np.load(copy / POLICY_NPZ, allow_pickle=True) as npz:
        npz["layer7.bias"]
    assert marker.read_text() == "payload ran"


def test_export_refuses_what_the_format_cannot_describe(env: gym.Env, tmp_path: Path) -> None:
    config = agents.resolve("td3", "fast", {"net_arch": [8]})
    model = agents.build_model("td3", config, env, seed=0, total_steps=10)
    model.actor.mu[1] = torch.nn.LeakyReLU()  # a layer the loader could not rebuild
    with pytest.raises(ValueError, match="LeakyReLU"):
        export_policy(model, "td3", "sb3", tmp_path)
    assert not any(tmp_path.iterdir())  # nothing half-written
    with pytest.raises(ValueError, match="impl"):
        export_policy(model, "td3", "tf", tmp_path)


def test_a_policy_acts_the_same_on_any_number_of_torch_threads():
    """torch splits a product over its threads and the sums round in another order: the replay
    runs on one thread, so the actions (and the episodes) do not depend on the machine."""
    import torch

    from biped_bench.agents.policy import load_policy

    policy = load_policy(committed("reference/runs", "mujoco-ddpg-paper-s0"))
    obs = np.random.default_rng(0).normal(size=(300, 12)).astype(np.float32)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        two = np.stack([policy(o) for o in obs])
        assert torch.get_num_threads() == 2  # restored after each call
        torch.set_num_threads(1)
        one = np.stack([policy(o) for o in obs])
    finally:
        torch.set_num_threads(before)
    assert np.array_equal(one, two)
