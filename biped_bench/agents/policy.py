"""A trained actor as data: export it to ``policy.npz`` + ``policy.json``, load it back without pickle.

SB3's ``model.zip`` is unpickled on load (cloudpickle values in its ``data`` entry), so a
crafted one runs code. The exported policy is plain arrays (``np.load(allow_pickle=False)``)
and a JSON description of the layers; :func:`load_policy` rebuilds the actor from them.

Bit-exact with ``model.predict(obs, deterministic=True)``: the loaded policy recomputes the
actor in the framework that trained it, with the same ops in the same order (torch modules
on the CPU for ``impl="sb3"``, flax ``Dense`` and ``BatchNorm`` layers under ``jax.jit`` for
``impl="sbx"``),
then applies the same numpy post-processing (SBX's clip, SB3's ``unscale_action``). Plain
numpy would not be exact: its matrix products sum in another order than torch's or XLA's.

Files (both in one folder):

- ``policy.npz``: every array the actor needs, float32 (or float64), uncompressed.
- ``policy.json``: format name and version, the algorithm and implementation, observation
  size and preprocessing, the layer list (naming the arrays), the output squashing, the
  action post-processing (clip, bounds, rescaling) and the sha256 of ``policy.npz``.

A policy comes from anyone: both files are opened without following a link (a link is
refused, naming it, before anything is read), policy.json is parsed with
:func:`biped_bench.store.io.parse_json` (no NaN, no crafted nesting), and every array's npy header
is checked against the shape policy.json gives it before its data is allocated.

Only numpy and the standard library are imported here; torch or jax when a policy is built.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from biped_bench.store.io import LinkedFileError, atomic_write_bytes, parse_json, read_regular_file
from biped_bench.values import is_number

__all__ = ["FORMAT", "VERSION", "POLICY_NPZ", "POLICY_JSON", "Policy", "PolicyFileError",
           "export_policy", "load_policy", "sha256_file"]

FORMAT = "biped-bench-policy"
VERSION = 1
POLICY_NPZ = "policy.npz"
POLICY_JSON = "policy.json"
DTYPES = ("float32", "float64")
# Ops each implementation's actor is made of (what SB3's and SBX's actors can contain).
OPS = {"sb3": {"linear", "batch_norm", "relu", "tanh", "hardtanh"},
       "sbx": {"linear", "batch_norm", "relu", "tanh"}}
# The weight layout each framework multiplies with natively: torch (out, in), flax (in, out).
# Kept as stored, since a transposed copy could take another matmul kernel and another order.
LAYOUT = {"sb3": "out,in", "sbx": "in,out"}
# SB3's BasePolicy.unscale_action, written out (the loader uses exactly this expression).
UNSCALE = "low + (0.5 * (a + 1.0) * (high - low))"
# A policy of this project is a few MB; refuse an npz that would inflate far past that.
MAX_NPZ_BYTES = 1 << 30
MAX_JSON_BYTES = 16 << 20  # policy.json is a few kB

_TOP_KEYS = {"format", "version", "algo", "impl", "dtype", "observation", "layers", "squash",
             "action", "weights", "source"}
_OBS_KEYS = {"size", "cast", "normalization"}
_ACTION_KEYS = {"size", "dtype", "low", "high", "clip", "unscale"}
_WEIGHTS_KEYS = {"file", "sha256"}
_LAYER_KEYS = {
    "linear": {"type", "in", "out", "weight", "bias", "layout"},
    "batch_norm": {"type", "size", "eps", "momentum", "affine", "running_mean", "running_var"},
    "relu": {"type"},
    "tanh": {"type"},
    "hardtanh": {"type", "min", "max"},
}
_BN_AFFINE_KEYS = {"weight", "bias"}


class PolicyFileError(ValueError):
    """A policy.npz / policy.json that is missing, malformed or inconsistent (the message names the file)."""


def sha256_file(path: Path) -> str:
    """The sha256 of the file at ``path``, as 64 lowercase hex digits."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


# --------------------------------------------------------------------------- export


def export_policy(model, algo: str, impl: str, folder: Path) -> list[Path]:
    """Write ``folder/policy.npz`` and ``folder/policy.json`` for ``model``'s deterministic actor.

    ``model`` is a stable-baselines3 (``impl="sb3"``) or SBX (``impl="sbx"``) DDPG, TD3 or SAC.
    Raises ``ValueError`` for an actor this format cannot describe (a features extractor other
    than flattening, a layer type it does not know, observation normalisation). Returns the
    written paths, npz first (the json, which holds its hash, is written after it).
    """
    from biped_bench.agents import IMPLEMENTATIONS, check_algo

    algo = check_algo(algo)
    if impl not in IMPLEMENTATIONS:
        raise ValueError(f"impl must be one of {', '.join(IMPLEMENTATIONS)}, got {impl!r}")
    obs_space, act_space = _exportable_spaces(model)
    low, high = np.asarray(act_space.low), np.asarray(act_space.high)
    if impl == "sb3":
        layers, arrays, source = _sb3_layers(model, algo)
    else:
        layers, arrays, source = _sbx_layers(model, algo)
    dtype = {str(a.dtype) for a in arrays.values()}
    if len(dtype) != 1 or not dtype <= set(DTYPES):
        raise ValueError(f"the actor's arrays have dtypes {sorted(dtype)}: need one of {DTYPES}")

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    blob = buf.getvalue()
    folder = Path(folder)
    npz_path = atomic_write_bytes(folder / POLICY_NPZ, blob)
    description = {
        "format": FORMAT,
        "version": VERSION,
        "algo": algo,
        "impl": impl,
        "dtype": dtype.pop(),
        # Both SB3 (preprocess_obs of a Box: .float()) and SBX (jax without x64) compute on
        # float32 observations; no running normalisation (export refuses VecNormalize).
        "observation": {"size": int(obs_space.shape[0]), "cast": "float32", "normalization": None},
        "layers": layers,
        "squash": "tanh",
        "action": {
            "size": int(act_space.shape[0]),
            "dtype": "float32",
            "low": [float(v) for v in low],  # float32 -> float -> JSON -> float32 is exact
            "high": [float(v) for v in high],
            # SBX's predict clips to [-1, 1] before rescaling; SB3's rescales the tanh output as is.
            "clip": [-1.0, 1.0] if impl == "sbx" else None,
            "unscale": UNSCALE,
        },
        "weights": {"file": POLICY_NPZ, "sha256": hashlib.sha256(blob).hexdigest()},
        "source": source,
    }
    json_path = atomic_write_bytes(folder / POLICY_JSON, (json.dumps(description, indent=2) + "\n").encode())
    return [npz_path, json_path]


def _exportable_spaces(model) -> tuple[Any, Any]:
    """The model's observation and action spaces, where the policy format can describe its actor:
    no observation normalisation, 1-D Box spaces, a squashed output, finite float32 action bounds."""
    if model.get_vec_normalize_env() is not None:
        raise ValueError("the model normalises observations (VecNormalize): not in the policy format")
    policy = model.policy
    obs_space, act_space = policy.observation_space, policy.action_space
    if len(getattr(obs_space, "shape", ()) or ()) != 1 or len(getattr(act_space, "shape", ()) or ()) != 1:
        raise ValueError(f"need 1-D Box observation and action spaces, got {obs_space} and {act_space}")
    if not policy.squash_output:
        raise ValueError("the policy does not squash its output: not in the policy format")
    low = np.asarray(act_space.low)
    high = np.asarray(act_space.high)
    if low.dtype != np.float32 or not (np.isfinite(low).all() and np.isfinite(high).all()):
        raise ValueError(f"need a float32 action space with finite bounds, got {act_space}")
    return obs_space, act_space


def _np(tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().copy()


def _sb3_layers(model, algo: str) -> tuple[list[dict[str, Any]], dict[str, np.ndarray], dict[str, str]]:
    """The SB3 actor as a layer list and its arrays (torch layout)."""
    import stable_baselines3
    import torch
    from stable_baselines3.common.torch_layers import FlattenExtractor
    from torch import nn

    actor = model.policy.actor
    if type(actor.features_extractor) is not FlattenExtractor:
        raise ValueError(f"features extractor {type(actor.features_extractor).__name__}: only flattening is in the format")
    if algo == "sac":
        # deterministic SAC action: tanh(mu(latent_pi(x))), log_std unused
        modules = [*actor.latent_pi, *(actor.mu if isinstance(actor.mu, nn.Sequential) else [actor.mu])]
    else:
        # TD3/DDPG: mu = Sequential(..., Linear, Tanh); the Tanh is the output squashing
        modules = list(actor.mu)
        if not modules or type(modules[-1]) is not nn.Tanh:
            raise ValueError("the TD3/DDPG actor does not end in Tanh")
        modules = modules[:-1]
    layers: list[dict[str, Any]] = []
    arrays: dict[str, np.ndarray] = {}
    for i, m in enumerate(modules):
        name = f"layer{i}"
        kind = type(m)
        if kind is nn.Linear:
            layers.append({"type": "linear", "in": m.in_features, "out": m.out_features,
                           "weight": f"{name}.weight", "bias": f"{name}.bias", "layout": LAYOUT["sb3"]})
            if m.bias is None:
                raise ValueError(f"{name}: Linear without bias is not in the format")
            arrays[f"{name}.weight"], arrays[f"{name}.bias"] = _np(m.weight), _np(m.bias)
        elif kind is nn.BatchNorm1d:
            if not m.track_running_stats or m.running_mean is None:
                raise ValueError(f"{name}: BatchNorm1d without running statistics cannot act in eval mode")
            layer = {"type": "batch_norm", "size": m.num_features, "eps": float(m.eps),
                     "momentum": None if m.momentum is None else float(m.momentum), "affine": bool(m.affine),
                     "running_mean": f"{name}.running_mean", "running_var": f"{name}.running_var"}
            arrays[f"{name}.running_mean"], arrays[f"{name}.running_var"] = _np(m.running_mean), _np(m.running_var)
            if m.affine:
                layer.update(weight=f"{name}.weight", bias=f"{name}.bias")
                arrays[f"{name}.weight"], arrays[f"{name}.bias"] = _np(m.weight), _np(m.bias)
            layers.append(layer)
        elif kind is nn.ReLU:
            layers.append({"type": "relu"})
        elif kind is nn.Tanh:
            layers.append({"type": "tanh"})
        elif kind is nn.Hardtanh:  # SAC with gSDE clips its mean (clip_mean)
            layers.append({"type": "hardtanh", "min": float(m.min_val), "max": float(m.max_val)})
        else:
            raise ValueError(f"{name}: layer {kind.__name__} is not in the policy format")
    source = {"library": f"stable-baselines3 {stable_baselines3.__version__}", "framework": f"torch {torch.__version__}",
              "policy_class": type(model.policy).__name__, "actor_class": type(actor).__name__}
    return layers, arrays, source


def _flax_activation(fn: Callable) -> str:
    """``"relu"`` or ``"tanh"`` for a flax/jax activation function (ValueError for others)."""
    import flax.linen
    import jax

    activations = {id(flax.linen.relu): "relu", id(jax.nn.relu): "relu",
                   id(flax.linen.tanh): "tanh", id(jax.numpy.tanh): "tanh"}
    act = activations.get(id(fn))
    if act is None and str(getattr(fn, "__module__", "")).startswith(("jax", "flax")) \
            and getattr(fn, "__name__", "") in ("relu", "tanh"):
        # A model loaded from its zip holds an unpickled copy of jax's function, not jax's own.
        act = fn.__name__
    if act is None:
        raise ValueError(f"SBX activation {fn!r} is not in the policy format")
    return act


def _source(model) -> dict[str, str]:
    import flax
    import jax
    import sbx

    return {"library": f"sbx {sbx.__version__}", "framework": f"jax {jax.__version__}, flax {flax.__version__}",
            "policy_class": type(model.policy).__name__, "actor_class": type(model.policy.actor).__name__}


def _paper_jax_layers(model) -> tuple[list[dict[str, Any]], dict[str, np.ndarray], dict[str, str]]:
    """The batch-normalised flax actor of ``ddpg/paper-jax`` (inference mode: running statistics)."""
    actor = model.policy.actor
    act = _flax_activation(actor.activation_fn)
    params = model.policy.actor_state.params["params"]
    stats = model.policy.actor_state.batch_stats
    n_hidden = len(actor.net_arch)
    n_bn = n_hidden + int(actor.bn_input)
    if set(params) - {f"BatchNorm_{j}" for j in range(n_bn)} != {f"Dense_{i}" for i in range(n_hidden + 1)} \
            or set(stats) != {f"BatchNorm_{j}" for j in range(n_bn)}:
        raise ValueError(f"paper-jax actor variables {sorted(params)}, {sorted(stats)}: not the network it builds")
    layers: list[dict[str, Any]] = []
    arrays: dict[str, np.ndarray] = {}
    bn_done = 0

    def batch_norm() -> None:
        nonlocal bn_done
        name, module = f"layer{len(layers)}", f"BatchNorm_{bn_done}"
        mean, var = np.array(stats[module]["mean"]), np.array(stats[module]["var"])
        # momentum in torch's sense (the new batch's weight), as the SB3 layers record it
        layer = {"type": "batch_norm", "size": int(mean.shape[0]), "eps": float(actor.bn_eps),
                 "momentum": round(1.0 - float(actor.bn_decay), 12), "affine": bool(actor.bn_affine),
                 "running_mean": f"{name}.running_mean", "running_var": f"{name}.running_var"}
        arrays[f"{name}.running_mean"], arrays[f"{name}.running_var"] = mean, var
        if actor.bn_affine:
            layer.update(weight=f"{name}.weight", bias=f"{name}.bias")
            arrays[f"{name}.weight"] = np.array(params[module]["scale"])
            arrays[f"{name}.bias"] = np.array(params[module]["bias"])
        layers.append(layer)
        bn_done += 1

    if actor.bn_input:
        batch_norm()
    for i in range(n_hidden + 1):
        name = f"layer{len(layers)}"
        kernel, bias = np.array(params[f"Dense_{i}"]["kernel"]), np.array(params[f"Dense_{i}"]["bias"])
        layers.append({"type": "linear", "in": int(kernel.shape[0]), "out": int(kernel.shape[1]),
                       "weight": f"{name}.weight", "bias": f"{name}.bias", "layout": LAYOUT["sbx"]})
        arrays[f"{name}.weight"], arrays[f"{name}.bias"] = kernel, bias
        if i < n_hidden:
            batch_norm()
            layers.append({"type": act})
    return layers, arrays, _source(model)


def _sbx_layers(model, algo: str) -> tuple[list[dict[str, Any]], dict[str, np.ndarray], dict[str, str]]:
    """The SBX (flax) actor as a layer list and its arrays (flax layout: kernel (in, out))."""
    from sbx.common.policies import SquashedGaussianActor
    from sbx.td3.policies import Actor

    from biped_bench.agents.paper_jax import PaperActor

    policy = model.policy
    actor = policy.actor
    if type(actor) is PaperActor:
        return _paper_jax_layers(model)
    # Exact classes: SBX's Simba actors (residual blocks, layer norm) are other networks.
    expected = SquashedGaussianActor if algo == "sac" else Actor
    if type(actor) is not expected:
        raise ValueError(f"SBX actor {type(actor).__name__}: expected {expected.__name__} for {algo}")
    act = _flax_activation(actor.activation_fn)
    params = policy.actor_state.params["params"]
    hidden = list(actor.net_arch)
    # Dense_0..Dense_{n-1} hidden, Dense_n the action (TD3) or the mean (SAC); SAC's
    # Dense_{n+1} is log_std, which the deterministic action does not use.
    want = {f"Dense_{i}" for i in range(len(hidden) + (2 if algo == "sac" else 1))}
    if set(params) != want:
        raise ValueError(f"SBX actor parameters {sorted(params)}: expected {sorted(want)}")
    layers: list[dict[str, Any]] = []
    arrays: dict[str, np.ndarray] = {}
    for i in range(len(hidden) + 1):
        kernel = np.array(params[f"Dense_{i}"]["kernel"])
        bias = np.array(params[f"Dense_{i}"]["bias"])
        name = f"layer{len(layers)}"
        layers.append({"type": "linear", "in": int(kernel.shape[0]), "out": int(kernel.shape[1]),
                       "weight": f"{name}.weight", "bias": f"{name}.bias", "layout": LAYOUT["sbx"]})
        arrays[f"{name}.weight"], arrays[f"{name}.bias"] = kernel, bias
        if i < len(hidden):
            layers.append({"type": act})
    return layers, arrays, _source(model)


# --------------------------------------------------------------------------- load


class Policy:
    """A loaded deterministic policy: ``policy(obs)`` -> action, as ``model.predict(obs, deterministic=True)``.

    ``obs`` is one observation, shape ``(obs_size,)``, or a batch ``(N, obs_size)``; the action
    has shape ``(action_size,)`` or ``(N, action_size)``, float32, in the action space's units.

    Attributes: ``folder``, ``algo``, ``impl``, ``obs_size``, ``action_size``, ``action_low``,
    ``action_high``, ``layers`` (the layer list of policy.json), ``squash``, ``sha256`` (of
    policy.npz) and ``description`` (all of policy.json).
    """

    def __init__(self, folder: Path, description: dict[str, Any], arrays: dict[str, np.ndarray]):
        self.folder = Path(folder)
        self.description = description
        self.algo: str = description["algo"]
        self.impl: str = description["impl"]
        self.dtype: str = description["dtype"]
        self.obs_size: int = description["observation"]["size"]
        self.action_size: int = description["action"]["size"]
        self.layers: list[dict[str, Any]] = description["layers"]
        self.squash: str = description["squash"]
        self.sha256: str = description["weights"]["sha256"]
        action = description["action"]
        self.action_low = np.asarray(action["low"], dtype=np.float32)
        self.action_high = np.asarray(action["high"], dtype=np.float32)
        self._clip = None if action["clip"] is None else tuple(float(v) for v in action["clip"])
        build = _torch_forward if self.impl == "sb3" else _jax_forward
        self._forward: Callable[[np.ndarray], np.ndarray] = build(self.layers, arrays, self.dtype)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        # np.array (a copy), reshape to a batch, as SB3's obs_to_tensor and SBX's prepare_obs do
        x = np.array(obs)
        if x.shape == (self.obs_size,):
            single = True
        elif x.ndim == 2 and x.shape[1] == self.obs_size:
            single = False
        else:
            raise ValueError(f"observation of shape {x.shape}: expected ({self.obs_size},) or (N, {self.obs_size})")
        a = self._forward(x.reshape((-1, self.obs_size))).reshape((-1, self.action_size))
        if self._clip is not None:  # SBX: "clip due to numerical instability"
            a = np.clip(a, self._clip[0], self._clip[1])
        low, high = self.action_low, self.action_high
        a = low + (0.5 * (a + 1.0) * (high - low))  # UNSCALE, SB3's unscale_action
        return a.squeeze(axis=0) if single else a

    def __repr__(self) -> str:
        sizes = [layer["out"] for layer in self.layers if layer["type"] == "linear"]
        return f"Policy({self.algo}/{self.impl}, {self.obs_size} -> {sizes}, {self.folder})"


def load_policy(folder: Path) -> Policy:
    """Load ``folder/policy.json`` and ``folder/policy.npz``, validated, without unpickling anything.

    Raises :class:`PolicyFileError` naming the file and the fault: missing file, bad JSON,
    unknown format or version, missing or unknown keys, a sha256 that does not match,
    arrays that are not plain float32/float64 (object arrays need pickle: refused), missing
    or extra arrays, shapes that disagree with the layer list, non-finite values.
    """
    folder = Path(folder)
    json_path = folder / POLICY_JSON
    description = _read_description(json_path)
    npz_path = folder / description["weights"]["file"]
    try:  # not through a link: its target's bytes (and their sha256) are no business of this folder
        blob = read_regular_file(npz_path, limit=MAX_NPZ_BYTES)
    except LinkedFileError as exc:
        raise PolicyFileError(str(exc)) from None
    except (OSError, ValueError) as exc:
        raise PolicyFileError(f"{npz_path}: cannot read the policy weights ({getattr(exc, 'strerror', None) or exc})") from exc
    digest = hashlib.sha256(blob).hexdigest()
    if digest != description["weights"]["sha256"]:
        raise PolicyFileError(f"{npz_path}: sha256 {digest} does not match {json_path} "
                              f"({description['weights']['sha256']}): the file was changed or belongs to another policy")
    shapes: dict[str, tuple[int, ...]] = {}
    for layer in description["layers"]:
        shapes.update(_array_shapes(layer, description["impl"]))
    arrays = _read_arrays(npz_path, blob, shapes)
    _check_arrays(npz_path, description, arrays)
    return Policy(folder, description, arrays)


def _read_description(path: Path) -> dict[str, Any]:
    """policy.json, parsed and checked on its own (the arrays are checked against it later)."""
    def fail(what: str) -> PolicyFileError:
        return PolicyFileError(f"{path}: {what}")

    d = _parse_description(path, fail)
    _check_header(fail, d)
    _check_observation(fail, d["observation"])
    _check_action(fail, d["action"], d["impl"])
    _check_weights(fail, d["weights"])
    _check_layers(fail, d["layers"], d["impl"], d["observation"]["size"], d["action"]["size"])
    return d


Fail = Callable[[str], PolicyFileError]  # makes the error for one problem, naming the file


def _parse_description(path: Path, fail: Fail) -> dict[str, Any]:
    """policy.json read as a regular file (no link) of bounded size and parsed as strict JSON."""
    try:
        text = read_regular_file(path, limit=MAX_JSON_BYTES)
    except FileNotFoundError as exc:
        raise fail("file not found") from exc
    except LinkedFileError as exc:
        raise PolicyFileError(str(exc)) from None
    except (OSError, ValueError) as exc:
        raise fail(f"cannot read ({exc})") from exc
    try:
        # Infinity/NaN are not JSON; refuse them here rather than meet them as bounds. A
        # crafted 200,000-deep file is refused too (json.loads would raise RecursionError).
        d = parse_json(text, str(path))
    except ValueError as exc:
        raise PolicyFileError(str(exc)) from None
    if not isinstance(d, dict):
        raise fail("not a JSON object")
    return d


def _check_header(fail: Fail, d: dict[str, Any]) -> None:
    """Format, version, the top-level keys, the algorithm, implementation, dtype and squash."""
    if d.get("format") != FORMAT:
        raise fail(f"format {d.get('format')!r} is not {FORMAT!r}")
    if d.get("version") != VERSION:
        raise fail(f"format version {d.get('version')!r} is not supported (this biped-bench reads version {VERSION})")
    _check_keys(fail, "policy.json", d, _TOP_KEYS)
    from biped_bench.agents import ALGORITHMS, IMPLEMENTATIONS

    if d["algo"] not in ALGORITHMS:
        raise fail(f"algo {d['algo']!r} is not one of {', '.join(ALGORITHMS)}")
    impl = d["impl"]
    if impl not in IMPLEMENTATIONS:
        raise fail(f"impl {impl!r} is not one of {', '.join(IMPLEMENTATIONS)}")
    if d["dtype"] not in DTYPES or (impl == "sbx" and d["dtype"] != "float32"):
        raise fail(f"dtype {d['dtype']!r}: expected float32{' or float64' if impl == 'sb3' else ''} for impl {impl}")
    if d["squash"] != "tanh":
        raise fail(f"squash {d['squash']!r}: only 'tanh' is in the format")
    if not isinstance(d["source"], dict) or not all(isinstance(v, str) for v in d["source"].values()):
        raise fail("source must be an object of strings")


def _check_observation(fail: Fail, obs: Any) -> None:
    _check_keys(fail, "observation", obs, _OBS_KEYS)
    if not _is_size(obs["size"]) or obs["cast"] != "float32" or obs["normalization"] is not None:
        raise fail(f"observation {obs}: expected a positive size, cast 'float32', normalization null")


def _check_action(fail: Fail, action: Any, impl: str) -> None:
    """Size, dtype, unscaling, finite bounds low < high, and the clip only SBX applies."""
    _check_keys(fail, "action", action, _ACTION_KEYS)
    n = action["size"]
    if not _is_size(n):
        raise fail(f"action size {n!r} is not a positive integer")
    if action["dtype"] != "float32" or action["unscale"] != UNSCALE:
        raise fail(f"action dtype {action['dtype']!r} / unscale {action['unscale']!r}: expected 'float32' / {UNSCALE!r}")
    for key in ("low", "high"):
        v = action[key]
        if not (isinstance(v, list) and len(v) == n and all(is_number(x, finite=True) for x in v)):
            raise fail(f"action {key} must be {n} finite numbers, got {v!r}")
    if not all(lo < hi for lo, hi in zip(action["low"], action["high"])):
        raise fail("action low must be below high in every dimension")
    clip = action["clip"]
    if clip is not None and not (isinstance(clip, list) and len(clip) == 2 and all(is_number(x, finite=True) for x in clip)
                                 and clip[0] < clip[1]):
        raise fail(f"action clip must be null or [lo, hi], got {clip!r}")
    if (clip is not None) != (impl == "sbx"):
        raise fail(f"action clip {clip!r}: impl {impl} {'clips to [-1, 1]' if impl == 'sbx' else 'does not clip'}")


def _check_weights(fail: Fail, weights: Any) -> None:
    _check_keys(fail, "weights", weights, _WEIGHTS_KEYS)
    if weights["file"] != POLICY_NPZ:  # no other name: nothing outside the folder is read
        raise fail(f"weights file {weights['file']!r} is not {POLICY_NPZ!r}")
    sha = weights["sha256"]
    if not (isinstance(sha, str) and len(sha) == 64 and all(c in "0123456789abcdef" for c in sha)):
        raise fail(f"weights sha256 {sha!r} is not 64 lowercase hex digits")


def _check_layers(fail: Fail, layers: Any, impl: str, obs_size: int, action_size: int) -> None:
    """Known layers of this implementation, each fitting the width before it, from the observation's
    size to the action's; distinct array names."""
    if not isinstance(layers, list) or not layers:
        raise fail("layers must be a non-empty list")
    width = obs_size  # the width flowing into each layer
    for i, layer in enumerate(layers):
        width = _check_layer(fail, f"layers[{i}]", layer, impl, width)
    if width != action_size:
        raise fail(f"the last layer gives {width} values, the action has {action_size}")
    names = _array_names(layers)
    if len(names) != len(set(names)) or not all(isinstance(a, str) and a for a in names):
        raise fail(f"array names {names} must be distinct non-empty strings")


def _check_layer(fail: Fail, where: str, layer: Any, impl: str, width: int) -> int:
    """One layer checked against the width flowing into it; the width flowing out."""
    if not isinstance(layer, dict) or layer.get("type") not in _LAYER_KEYS:
        raise fail(f"{where}: unknown layer {layer!r} (known: {', '.join(_LAYER_KEYS)})")
    kind = layer["type"]
    if kind not in OPS[impl]:
        raise fail(f"{where}: impl {impl} has no {kind} layers")
    extra = _BN_AFFINE_KEYS if kind == "batch_norm" and layer.get("affine") is True else set()
    _check_keys(fail, where, layer, _LAYER_KEYS[kind] | extra)
    if kind == "linear":
        if not (_is_size(layer["in"]) and _is_size(layer["out"])) or layer["in"] != width:
            raise fail(f"{where}: linear {layer['in']!r} -> {layer['out']!r} does not follow width {width}")
        if layer["layout"] != LAYOUT[impl]:
            raise fail(f"{where}: weight layout {layer['layout']!r}: impl {impl} stores {LAYOUT[impl]!r}")
        return layer["out"]
    if kind == "batch_norm":
        if layer["size"] != width or not is_number(layer["eps"], finite=True) or not layer["eps"] > 0 \
                or not (layer["momentum"] is None or is_number(layer["momentum"], finite=True)) \
                or not isinstance(layer["affine"], bool):
            raise fail(f"{where}: batch_norm {layer} does not fit width {width} (or bad eps/momentum/affine)")
    elif kind == "hardtanh":
        if not (is_number(layer["min"], finite=True) and is_number(layer["max"], finite=True) and layer["min"] < layer["max"]):
            raise fail(f"{where}: hardtanh needs numbers min < max, got {layer}")
    return width


def _check_keys(fail: Fail, where: str, d: Any, want: set[str]) -> None:
    if not isinstance(d, dict):
        raise fail(f"{where} must be a JSON object")
    missing, unknown = want - set(d), set(d) - want
    if missing or unknown:
        raise fail(f"{where}: missing keys {sorted(missing)}, unknown keys {sorted(unknown)}")


def _is_size(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def _array_names(layers: list[dict[str, Any]]) -> list[str]:
    keys = ("weight", "bias", "running_mean", "running_var")
    return [layer[k] for layer in layers for k in keys if k in layer]


def _array_shapes(layer: dict[str, Any], impl: str) -> dict[str, tuple[int, ...]]:
    """Array name -> the shape ``layer`` needs."""
    if layer["type"] == "linear":
        w = (layer["out"], layer["in"]) if LAYOUT[impl] == "out,in" else (layer["in"], layer["out"])
        return {layer["weight"]: w, layer["bias"]: (layer["out"],)}
    if layer["type"] == "batch_norm":
        keys = ("running_mean", "running_var", "weight", "bias")
        return {layer[k]: (layer["size"],) for k in keys if k in layer}
    return {}


def _read_arrays(path: Path, blob: bytes, shapes: dict[str, tuple[int, ...]] | None = None) -> dict[str, np.ndarray]:
    """The arrays of an npz held in ``blob``: np.load with allow_pickle=False (object arrays refused).
    ``shapes``: array name -> the shape policy.json gives it; each npy header is checked
    against it, and against the bytes its zip entry holds, before numpy allocates the array
    (a header claiming 10^12 elements would otherwise raise MemoryError)."""
    try:
        with zipfile.ZipFile(io.BytesIO(blob)) as zf:
            size = sum(info.file_size for info in zf.infolist())
            if size > MAX_NPZ_BYTES:
                raise PolicyFileError(f"{path}: unpacks to {size} bytes, more than a policy needs ({MAX_NPZ_BYTES})")
            for info in zf.infolist():
                _check_npy_header(path, zf, info, shapes)
        out: dict[str, np.ndarray] = {}
        # np.load goes by the first bytes: a zip may carry a prefix, e.g. an .npy, and then
        # np.load returns that one array instead of an archive.
        loaded = np.load(io.BytesIO(blob), allow_pickle=False)
        if not isinstance(loaded, np.lib.npyio.NpzFile):
            raise PolicyFileError(f"{path}: not a plain npz of numeric arrays (an npz archive is a zip)")
        with loaded as npz:
            for name in npz.files:
                out[name] = npz[name]  # raises ValueError for an object (pickled) array
    except PolicyFileError:
        raise
    except (ValueError, TypeError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise PolicyFileError(f"{path}: not a plain npz of numeric arrays ({exc})") from exc
    return out


def _check_npy_header(path: Path, zf: zipfile.ZipFile, info: zipfile.ZipInfo,
                      shapes: dict[str, tuple[int, ...]] | None) -> None:
    """Refuse an npz entry whose npy header gives a shape policy.json does not (``shapes``), or
    more data bytes than the entry holds, before numpy allocates it."""
    name = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
    with zf.open(info) as fh:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version == (2, 0):
            shape, _fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise PolicyFileError(f"{path}: array {name!r}: npy format version {version} is not read")
        header_bytes = fh.tell()
    if shapes is not None and name in shapes and tuple(shape) != tuple(shapes[name]):
        raise PolicyFileError(f"{path}: array {name!r} has shape {tuple(shape)} in its header, "
                              f"policy.json's layer list needs {tuple(shapes[name])}")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > info.file_size - header_bytes:
        raise PolicyFileError(f"{path}: array {name!r}: its header claims {nbytes} bytes of data "
                              f"(shape {tuple(shape)}), its entry holds {info.file_size - header_bytes}")


def _check_arrays(path: Path, d: dict[str, Any], arrays: dict[str, np.ndarray]) -> None:
    want: dict[str, tuple[int, ...]] = {}
    for layer in d["layers"]:
        want.update(_array_shapes(layer, d["impl"]))
    missing, extra = set(want) - set(arrays), set(arrays) - set(want)
    if missing or extra:
        raise PolicyFileError(f"{path}: arrays do not match policy.json's layers: missing {sorted(missing)}, "
                              f"unexpected {sorted(extra)}")
    for name, shape in want.items():
        a = arrays[name]
        if str(a.dtype) != d["dtype"]:
            raise PolicyFileError(f"{path}: array {name!r} has dtype {a.dtype}, policy.json says {d['dtype']}")
        if a.shape != shape:
            raise PolicyFileError(f"{path}: array {name!r} has shape {a.shape}, the layer list needs {shape}")
        if not np.isfinite(a).all():
            raise PolicyFileError(f"{path}: array {name!r} holds non-finite values")
    for layer in d["layers"]:
        if layer["type"] == "batch_norm" and (arrays[layer["running_var"]] < 0).any():
            raise PolicyFileError(f"{path}: array {layer['running_var']!r} holds negative variances")


# --------------------------------------------------------------------------- forward passes


@contextlib.contextmanager
def one_torch_thread():
    """Run torch on one thread inside the block (and restore the count after).

    A policy's actions must not depend on the machine: torch splits a matrix product over its
    threads, and the sums then round in another order, so the same policy gave actions a float32
    ulp apart on 2 threads and on 1, and a walking episode (chaotic) ended at another step. One
    thread is also the count training uses (``torch_threads``), so replays match the training
    run's own evaluations. For a single observation it is no slower.
    """
    import torch

    threads = torch.get_num_threads()
    if threads == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _torch_forward(layers: list[dict[str, Any]], arrays: dict[str, np.ndarray], dtype: str) -> Callable[[np.ndarray], np.ndarray]:
    """SB3's actor rebuilt from torch modules (CPU, eval mode, no grad): bit-exact with its predict."""
    import torch
    from torch import nn

    tdtype = getattr(torch, dtype)

    def tensor(name: str) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(arrays[name]))

    modules: list[nn.Module] = []
    with torch.no_grad():
        for layer in layers:
            kind = layer["type"]
            if kind == "linear":
                m = nn.Linear(layer["in"], layer["out"], dtype=tdtype)
                m.weight.copy_(tensor(layer["weight"]))
                m.bias.copy_(tensor(layer["bias"]))
            elif kind == "batch_norm":
                m = nn.BatchNorm1d(layer["size"], eps=layer["eps"], momentum=layer["momentum"],
                                   affine=layer["affine"], dtype=tdtype)
                m.running_mean.copy_(tensor(layer["running_mean"]))
                m.running_var.copy_(tensor(layer["running_var"]))
                if layer["affine"]:
                    m.weight.copy_(tensor(layer["weight"]))
                    m.bias.copy_(tensor(layer["bias"]))
            elif kind == "relu":
                m = nn.ReLU()
            elif kind == "tanh":
                m = nn.Tanh()
            else:  # hardtanh
                m = nn.Hardtanh(min_val=layer["min"], max_val=layer["max"])
            modules.append(m)
    # The output squashing: TD3's actor ends in nn.Tanh, SAC's mode() is th.tanh; the same kernel.
    net = nn.Sequential(*modules, nn.Tanh()).eval()  # eval: batch norm from running statistics
    for p in net.parameters():
        p.requires_grad_(False)

    def forward(x: np.ndarray) -> np.ndarray:
        # SB3: th.as_tensor(obs), then preprocess_obs casts a Box observation with .float()
        t = torch.as_tensor(x).float()
        if tdtype is not torch.float32:
            t = t.to(tdtype)
        with one_torch_thread(), torch.no_grad():
            return net(t).cpu().numpy()

    return forward


_FLAX_MLP = None


def _flax_mlp():
    """A flax module for a list of ops, built like SBX's actors (Flatten, Dense, activation, tanh)."""
    global _FLAX_MLP
    if _FLAX_MLP is None:
        import flax.linen as nn

        class ExportedActor(nn.Module):
            # (kind, width, eps, affine): ("linear", out, 0, False) | ("batch_norm", size, eps, affine)
            # | ("relu", 0, 0, False) | ("tanh", 0, 0, False)
            ops: tuple[tuple[str, int, float, bool], ...]

            @nn.compact
            def __call__(self, x):
                x = x.reshape((x.shape[0], -1))  # SBX's Flatten
                for kind, width, eps, affine in self.ops:
                    if kind == "linear":
                        x = nn.Dense(width)(x)
                    elif kind == "batch_norm":  # inference mode, as PaperActor acts
                        x = nn.BatchNorm(use_running_average=True, epsilon=eps, use_bias=affine, use_scale=affine)(x)
                    elif kind == "relu":
                        x = nn.relu(x)
                    else:
                        x = nn.tanh(x)
                return nn.tanh(x)  # the output squashing (TD3: nn.tanh; SAC mode(): the Tanh bijector)

        _FLAX_MLP = ExportedActor
    return _FLAX_MLP


def _jax_forward(layers: list[dict[str, Any]], arrays: dict[str, np.ndarray], dtype: str) -> Callable[[np.ndarray], np.ndarray]:
    """SBX's actor rebuilt from flax Dense layers under jax.jit: bit-exact with its predict."""
    if "jax" not in sys.modules:
        # As biped_bench.agents.algorithm_class does before SBX starts jax: XLA's results
        # depend on its threading flags, and they are read once, at jax's start.
        from biped_bench.agents import prepare_jax

        prepare_jax(os.environ)
    import jax
    import jax.numpy as jnp

    ops = tuple((layer["type"], layer.get("out", layer.get("size", 0)), float(layer.get("eps", 0.0)),
                 bool(layer.get("affine", False))) for layer in layers)
    module = _flax_mlp()(ops=ops)
    params: dict[str, dict[str, Any]] = {}
    stats: dict[str, dict[str, Any]] = {}
    n_dense = 0
    for layer in layers:
        if layer["type"] == "linear":
            params[f"Dense_{n_dense}"] = {"kernel": jnp.asarray(arrays[layer["weight"]]),
                                          "bias": jnp.asarray(arrays[layer["bias"]])}
            n_dense += 1
        elif layer["type"] == "batch_norm":
            name = f"BatchNorm_{len(stats)}"
            stats[name] = {"mean": jnp.asarray(arrays[layer["running_mean"]]),
                           "var": jnp.asarray(arrays[layer["running_var"]])}
            if layer["affine"]:
                params[name] = {"scale": jnp.asarray(arrays[layer["weight"]]), "bias": jnp.asarray(arrays[layer["bias"]])}
    variables = {"params": params, **({"batch_stats": stats} if stats else {})}
    apply = jax.jit(module.apply)

    def forward(x: np.ndarray) -> np.ndarray:
        # SBX passes the numpy batch to a jitted apply; jax (no x64) computes on float32.
        return np.array(apply(variables, x))

    return forward
