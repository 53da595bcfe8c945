"""Algorithm presets over stable-baselines3: wrap it, do not rewrite it.

Presets are data (``presets.json``); :func:`resolve` merges a preset with command-line
overrides into one flat configuration, and :func:`build_model` turns that into an SB3
model. ``ddpg`` is the default algorithm; ``td3`` and ``sac`` are controls.
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any
from biped_bench.values import is_number

PRESETS_FILE = Path(__file__).with_name("presets.json")
ALGORITHMS = ("ddpg", "td3", "sac")
DEFAULT_ALGO = "ddpg"
DEFAULT_PRESET = "paper"
# Keys of a preset that are biped-bench's own; every other key goes to the SB3 constructor.
OWN_KEYS = {"policy", "net_arch", "activation", "noise", "reward", "env", "impl", "_doc"}
# Implementations: stable-baselines3 itself (torch), or SBX, its JAX sibling with the same API
# (optional: pip install 'biped-bench[sbx]'), which trains several times faster on a CPU.
IMPLEMENTATIONS = ("sb3", "sbx")
POLICIES = ("mlp", "paper")
ACTIVATIONS = ("relu", "tanh")
NOISE_TYPES = ("normal", "ou")
NOISE_KEYS = ("type", "sigma", "theta", "dt")
# Parameters of the SB3/SBX constructors that a preset may not set: biped-bench sets them
# itself (policy, env, seed, device, verbose, policy_kwargs, action_noise: from the keys of
# its own above), no JSON value can be one (replay_buffer_class), or they would write outside
# the run folder (tensorboard_log). Names starting with "_" are private and left out too.
NOT_SETTABLE = frozenset({"self", "policy", "env", "seed", "device", "verbose", "policy_kwargs",
                          "action_noise", "replay_buffer_class", "tensorboard_log"})
# Keys whose value is a JSON object: only these take a dotted --set (noise.sigma=0.3).
DICT_KEYS = ("noise", "env", "replay_buffer_kwargs")


class PresetError(ValueError):
    """An unknown algorithm, preset or preset field, or a field's value of the wrong type.

    For a bad value, ``field``, ``value`` and ``expected`` (text) say which and why."""

    def __init__(self, message: str, field: str | None = None, value: Any = None, expected: str | None = None):
        super().__init__(message)
        self.field, self.value, self.expected = field, value, expected


@lru_cache(maxsize=1)
def _presets() -> dict[str, dict[str, dict[str, Any]]]:
    data = json.loads(PRESETS_FILE.read_text())
    return {k: v for k, v in data.items() if not k.startswith("_")}


def presets(algo: str) -> dict[str, dict[str, Any]]:
    """The presets of ``algo`` (name -> fields)."""
    return _presets()[check_algo(algo)]


def check_algo(algo: str) -> str:
    key = str(algo).strip().lower()
    if key not in ALGORITHMS:
        raise PresetError(f"unknown algorithm {algo!r}: valid algorithms are {', '.join(ALGORITHMS)}")
    return key


def parse_overrides(items: list[str] | None, option: str = "--set") -> dict[str, Any]:
    """``["batch_size=128", "net_arch=[64, 64]"]`` -> dict; values are JSON where they parse,
    the text itself where they do not (``reward=shaped``). JSON nested deeper than
    :data:`biped_bench.store.io.MAX_JSON_DEPTH` is refused (PresetError naming ``option`` and the
    key): a 200,000-deep ``[[[...]]]`` raised RecursionError. NaN and Infinity parse, to be
    refused by the field's own check as not finite."""
    from biped_bench.store.io import parse_json

    out: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise PresetError(f"override {item!r} is not key=value")
        key, value = item.split("=", 1)
        key = key.strip()
        try:
            out[key] = parse_json(value, f"{option} {key}", allow_nan=True)
        except ValueError as exc:
            try:
                json.loads(value)
            except json.JSONDecodeError:  # not JSON at all: the text itself
                out[key] = value
                continue
            except RecursionError:  # JSON, too deep to parse: parse_json's message says so
                pass
            raise PresetError(str(exc), key, value) from None
    return out


def resolve(algo: str, preset: str, overrides: dict[str, Any] | None = None, check: bool = True) -> dict[str, Any]:
    """The preset ``algo/preset`` with ``overrides`` applied, validated (``check=False``: merged
    only, for a run's configuration, checked when the run was made: no SB3 import then).

    Every key must be one of biped-bench's own (:data:`OWN_KEYS`) or a parameter of the
    algorithm's constructor (SB3's, or SBX's for ``impl=sbx``: see :func:`constructor_fields`),
    and every value must fit: the constructor's own annotation and range for its parameters
    (:func:`check_constructor_value`), :func:`check_own_field` for biped-bench's. A bad one
    raises :class:`PresetError` naming the field, the value and what was expected, e.g.
    ``--set batch_size='abc': expected an integer``. Reads the constructor from
    stable-baselines3 (or SBX), imported on the first call.
    """
    algo = check_algo(algo)
    table = presets(algo)
    if preset not in table:
        raise PresetError(f"unknown preset {preset!r} for {algo}: valid presets are {', '.join(table)}")
    config = copy.deepcopy(table[preset])
    config.pop("_doc", None)
    overrides = dict(overrides or {})
    impl = overrides.get("impl", config.get("impl", "sb3"))
    if not (isinstance(impl, str) and impl in IMPLEMENTATIONS):
        expected = " or ".join(map(repr, IMPLEMENTATIONS))
        where = "--set impl" if "impl" in overrides else f"preset {algo}/{preset} field impl"
        raise PresetError(f"{where}={impl!r}: expected {expected}", "impl", impl, expected)
    if not check:
        return _merged(config, overrides)
    fields = constructor_fields(algo, impl)
    valid = (OWN_KEYS - {"_doc"}) | set(fields)
    given = _apply_overrides(config, overrides, algo, impl, valid)
    _check_fields(config, given, algo, preset, impl, fields, valid)
    if config.get("noise") is not None and algo == "sac":
        raise PresetError("noise is for ddpg and td3: SAC explores through its own entropy and would ignore it",
                          "noise", config["noise"])
    if config.get("policy") == "paper" and algo != "ddpg":
        raise PresetError("the 'paper' policy (batch-normalised actor) is for ddpg only")
    return config


def _merged(config: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """``config`` with ``overrides`` applied (``noise.sigma`` into ``noise``), nothing checked."""
    for key, value in overrides.items():
        head, _, sub = str(key).partition(".")
        if sub and isinstance(config.get(head), dict):
            config[head][sub] = value
        elif sub:
            config[head] = {sub: value}
        else:
            config[key] = value
    return config


def _apply_overrides(config: dict[str, Any], overrides: dict[str, Any], algo: str, impl: str,
                     valid: set[str]) -> dict[str, list[str]]:
    """Apply ``overrides`` to ``config`` in place, refusing unknown fields; field -> the --set
    items that changed it (for the messages of :func:`_check_fields`)."""
    given: dict[str, list[str]] = {}
    for key, value in overrides.items():
        head, _, sub = str(key).partition(".")
        if head not in valid:
            raise PresetError(f"unknown preset field {key!r} for {algo} (impl={impl}): "
                              f"valid fields are {', '.join(sorted(valid))}", head)
        if sub:  # noise.sigma=0.3
            if head not in DICT_KEYS:
                raise PresetError(f"--set {key}={value!r}: {head} is not a JSON object; "
                                  f"set it whole with --set {head}=VALUE", head, value)
            if config.get(head) is None:
                config[head] = {}
            if not isinstance(config[head], dict):
                raise PresetError(f"--set {key}={value!r}: {head} is {config[head]!r}, not a JSON object", head, value)
            config[head][sub] = value
        else:
            config[key] = value
        given.setdefault(head, []).append(f"--set {key}={_shown(value)}")
    return given


def _check_fields(config: dict[str, Any], given: dict[str, list[str]], algo: str, preset: str, impl: str,
                  fields: dict[str, Any], valid: set[str]) -> None:
    """Every value of ``config`` fits its field, or PresetError names where it came from."""
    for key, value in config.items():
        if key in OWN_KEYS:
            problem = check_own_field(key, value)
        elif key in fields:
            problem = check_constructor_value(key, value, fields[key])
        else:  # a preset of presets.json with a field this constructor lacks
            raise PresetError(f"preset {algo}/{preset} field {key!r}: {algo} (impl={impl}) has no such "
                              f"parameter: valid fields are {', '.join(sorted(valid))}", key)
        if problem:
            if key not in given:
                where = f"preset {algo}/{preset} field {key}={_shown(value)}"
            elif given[key] == [f"--set {key}={_shown(value)}"]:
                where = given[key][0]
            else:  # a dotted --set (noise.sigma=...): the items, then the whole value
                where = f"{', '.join(given[key])} (so {key}={_shown(value)})"
            raise PresetError(f"{where}: expected {problem}", key, value, problem)


def _shown(value: Any, limit: int = 120) -> str:
    """``repr(value)`` for a message, cut to about ``limit`` characters: a 60,000-item list is
    not echoed whole."""
    text = repr(value)
    if len(text) <= limit:
        return text
    items = f", {len(value):,} items" if isinstance(value, (list, dict, str)) else ""
    return f"{text[:limit]}... ({len(text):,} characters{items})"


# -- type checks of preset values -------------------------------------------------------------

def _finite_json(value: Any) -> bool:
    """A JSON value (as --set parses it) with no NaN or infinity anywhere inside."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, (list, tuple)):
        return all(_finite_json(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _finite_json(v) for k, v in value.items())
    return value is None or isinstance(value, (bool, int, str))


@lru_cache(maxsize=None)
def constructor_fields(algo: str, impl: str = "sb3") -> dict[str, Any]:
    """The constructor parameters of ``algo``'s class (SB3's, or SBX's for ``impl="sbx"``)
    that a preset or ``--set`` may give, name -> annotation, read from the real signature
    (``inspect.signature`` and ``typing.get_type_hints``), less :data:`NOT_SETTABLE`. Without
    SBX installed, SB3's signature stands in for SBX's (the same API); building the model
    then says that SBX is missing.
    """
    import inspect
    import typing

    try:
        cls = algorithm_class(algo, impl)
    except PresetError:
        if impl != "sbx":
            raise
        cls = algorithm_class(algo, "sb3")
    init = cls.__init__
    try:
        hints = typing.get_type_hints(init)
    except Exception:  # SB3 annotates env with a forward reference (VecEnv) that does not resolve
        hints = {}
    out: dict[str, Any] = {}
    for name, param in inspect.signature(init).parameters.items():
        if name in NOT_SETTABLE or name.startswith("_") or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        ann = hints.get(name, param.annotation)
        if isinstance(ann, str):  # a postponed annotation: evaluate it alone, where it was written
            try:
                ann = eval(ann, getattr(init, "__globals__", {}))  # the library's own annotation text
            except Exception:
                ann = typing.Any
        out[name] = typing.Any if ann is param.empty else ann
    return out


def _is_callable_ann(ann: Any) -> bool:
    import collections.abc
    import typing

    return ann is collections.abc.Callable or typing.get_origin(ann) is collections.abc.Callable


def _bare(text: str) -> str:
    return text.removeprefix("an ").removeprefix("a ")


def _describe(ann: Any) -> str:
    """An annotation in words: "an integer", "a number or null", "a list [integer, string]"."""
    import types
    import typing

    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if ann is typing.Any or ann is object:
        return "any JSON value (finite numbers)"
    if ann is type(None) or ann is None:
        return "null"
    if origin in (typing.Union, types.UnionType):
        parts = [_describe(a) for a in args if not _is_callable_ann(a)]
        return " or ".join(dict.fromkeys(parts)) or "a value the command line cannot give (a function)"
    if origin is typing.Literal:
        return " or ".join(repr(a) for a in args)
    words = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    if ann in words:
        return words[ann]
    if origin is tuple and args:
        return "a list [" + ", ".join(_bare(_describe(a)) for a in args) + "]"
    if origin is list or ann is list:
        return f"a list of {_bare(_describe(args[0]))}s" if args else "a list"
    if origin is dict or ann is dict:
        return "a JSON object"
    if _is_callable_ann(ann):
        return "a value the command line cannot give (a function)"
    return f"a {getattr(ann, '__name__', ann)}"


def _accepts(value: Any, ann: Any) -> bool:
    """Whether a JSON value fits an annotation of the shapes SB3 uses (see :func:`_describe`)."""
    import types
    import typing

    origin, args = typing.get_origin(ann), typing.get_args(ann)
    if ann is typing.Any or ann is object:
        return _finite_json(value)
    if ann is type(None) or ann is None:
        return value is None
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(value, a) for a in args)
    if origin is typing.Literal:
        return any(type(value) is type(a) and value == a for a in args)
    if ann is bool:
        return isinstance(value, bool)
    if ann is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if ann is float:  # an integer is a fine number
        return is_number(value) and math.isfinite(value)
    if ann is str:
        return isinstance(value, str)
    if origin is tuple and args:  # JSON has no tuples: a list of the right length
        if not isinstance(value, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_accepts(v, args[0]) for v in value)
        return len(value) == len(args) and all(_accepts(v, a) for v, a in zip(value, args))
    if origin is list or ann is list:
        return isinstance(value, list) and (not args or all(_accepts(v, args[0]) for v in value))
    if origin is dict or ann is dict:
        return (isinstance(value, dict) and all(isinstance(k, str) for k in value)
                and all(_accepts(v, args[1]) if len(args) == 2 else _finite_json(v) for v in value.values()))
    if _is_callable_ann(ann):  # a schedule: from JSON only the number beside it in the Union
        return False
    return isinstance(ann, type) and isinstance(value, ann) and _finite_json(value)


def _count(value: Any, low: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= low


def _count_to(value: Any, low: int, high: int) -> bool:
    return _count(value, low) and value <= high


# Upper bounds, beyond anything SB3's, SBX's and the RL Zoo's presets use (networks of 64 to
# 2,048 units in 2 or 3 layers; batches of 32 to 2,048; buffers of 1e4 to 1e6; gradient steps of
# -1 to a few hundred), so that a slip of the keyboard is refused at once instead of allocating
# 48 GB 77 s later (net_arch=[1000000000]) or running until killed (60,000 layers).
MAX_LAYERS = 16
MAX_UNITS = 4096  # per layer
MAX_HIDDEN_WEIGHTS = 2**25  # sum of width_i * width_(i+1): [4096, 4096, 4096] at most, about 134 MB of float32
MAX_BUFFER_SIZE = 10**7  # transitions: about 1.2 GB for this walker's 12 + 12 + 4 + 3 floats each
MAX_BATCH_SIZE = 65_536
MAX_GRADIENT_STEPS = 10_000  # per rollout
MAX_N_STEPS = 1_000  # n-step returns: the RL literature uses 1 to 10; an episode is at most 1,600 steps
BOUNDS_HELP = (f"Bounds: net_arch at most {MAX_LAYERS} layers of at most {MAX_UNITS:,} units and "
               f"{MAX_HIDDEN_WEIGHTS:,} weights between them; buffer_size <= {MAX_BUFFER_SIZE:,}; "
               f"batch_size <= {MAX_BATCH_SIZE:,}; gradient_steps <= {MAX_GRADIENT_STEPS:,}; "
               f"n_steps <= {MAX_N_STEPS:,}.")

# Ranges beyond the annotation, name -> (check, in words); each check sees a value of the right type.
_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "buffer_size": (lambda v: _count_to(v, 1, MAX_BUFFER_SIZE), f"an integer in [1, {MAX_BUFFER_SIZE:,}]"),
    "batch_size": (lambda v: _count_to(v, 1, MAX_BATCH_SIZE), f"an integer in [1, {MAX_BATCH_SIZE:,}]"),
    "learning_starts": (lambda v: _count(v, 0), "an integer >= 0"),
    "gradient_steps": (lambda v: _count_to(v, 1, MAX_GRADIENT_STEPS) or v == -1,
                       f"an integer in [1, {MAX_GRADIENT_STEPS:,}], or -1 (as many as the rollout's environment steps)"),
    "train_freq": (lambda v: _count(v, 1) or (isinstance(v, (list, tuple)) and len(v) == 2 and _count(v[0], 1)
                                              and v[1] in ("step", "episode")),
                   'an integer >= 1 or a list [integer >= 1, "step" or "episode"]'),
    "n_steps": (lambda v: _count_to(v, 1, MAX_N_STEPS), f"an integer in [1, {MAX_N_STEPS:,}]"),
    "policy_delay": (lambda v: _count(v, 1), "an integer >= 1"),
    "target_update_interval": (lambda v: _count(v, 1), "an integer >= 1"),
    "stats_window_size": (lambda v: _count(v, 1), "an integer >= 1"),
    "learning_rate": (lambda v: v > 0, "a number > 0"),
    "qf_learning_rate": (lambda v: v is None or v > 0, "a number > 0 or null"),
    "tau": (lambda v: 0 < v <= 1, "a number in (0, 1]"),
    "gamma": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
    "target_policy_noise": (lambda v: v >= 0, "a number >= 0"),
    "target_noise_clip": (lambda v: v >= 0, "a number >= 0"),
    "ent_coef": (lambda v: (isinstance(v, str) and (v == "auto" or v.startswith("auto_"))) or (is_number(v) and v > 0),
                 '"auto", "auto_<initial value>" or a number > 0'),
}


def check_constructor_value(name: str, value: Any, ann: Any) -> str | None:
    """None if ``value`` fits constructor parameter ``name`` (annotated ``ann``), else what
    was expected, in words."""
    if not _accepts(value, ann):
        expected = _describe(ann)
        if isinstance(value, float) and math.isfinite(value) and value.is_integer() and "integer" in expected:
            expected += f" ({value!r} is written as a decimal: write {int(value)})"
        elif isinstance(value, float) and not math.isfinite(value):
            expected += " (finite)"
        return expected
    check = _RANGES.get(name)
    if check is not None and not check[0](value):
        return check[1]
    return None


def check_own_field(key: str, value: Any) -> str | None:
    """None if ``value`` fits biped-bench's own preset key ``key``, else what was expected."""
    def one_of(names: tuple[str, ...]) -> str | None:
        return None if isinstance(value, str) and value in names else " or ".join(map(repr, names))

    if key == "policy":
        return one_of(POLICIES)
    if key == "impl":
        return one_of(IMPLEMENTATIONS)
    if key == "activation":
        return one_of(ACTIVATIONS)
    if key == "net_arch":
        return _check_net_arch(value)
    if key == "noise":
        return _check_noise(value)
    if key == "reward":
        from biped_bench.env.gym_env import RewardConfig

        if not isinstance(value, str):
            return "a reward name (a string)"
        try:
            RewardConfig.preset(value)
        except ValueError as exc:
            return f"a known reward ({exc})"
        return None
    if key == "env":
        return _check_env(value)
    return None


NET_ARCH_WANTED = (f"a non-empty list of positive integers (the layer widths), e.g. [256, 256]: at most "
                   f"{MAX_LAYERS} layers, each at most {MAX_UNITS:,} wide, and at most {MAX_HIDDEN_WEIGHTS:,} "
                   "weights between layers (the sum of each width times the next)")


def _check_net_arch(value: Any) -> str | None:
    """The layer widths, checked before anything is built (a 60,000-layer net trained until
    killed; a layer 1e9 wide failed 77 s later on a 48 GB allocation)."""
    if not (isinstance(value, list) and value and all(_count(v, 1) for v in value)):
        return NET_ARCH_WANTED
    if len(value) > MAX_LAYERS:
        return f"{NET_ARCH_WANTED}; this one has {len(value):,} layers"
    if max(value) > MAX_UNITS:
        return f"{NET_ARCH_WANTED}; this one has a layer {max(value):,} wide"
    weights = sum(a * b for a, b in zip(value, value[1:]))
    if weights > MAX_HIDDEN_WEIGHTS:
        return f"{NET_ARCH_WANTED}; this one has {weights:,}"
    return None


def _check_noise(value: Any) -> str | None:
    want = (f"null or a JSON object of {', '.join(NOISE_KEYS)}: type {' or '.join(map(repr, NOISE_TYPES))}, "
            "sigma >= 0, theta >= 0, dt > 0 (finite numbers)")
    if value is None:
        return None
    if not isinstance(value, dict) or any(k not in NOISE_KEYS for k in value):
        return want
    if value.get("type", "normal") not in NOISE_TYPES:
        return want
    for k, ok in (("sigma", lambda v: v >= 0), ("theta", lambda v: v >= 0), ("dt", lambda v: v > 0)):
        if k in value and not (is_number(value[k]) and math.isfinite(value[k]) and ok(value[k])):
            return want
    return None


def _check_env(value: Any) -> str | None:
    """Extra env keyword arguments: BipedBenchEnv's own (backend aside) and the reward weights;
    physics through :func:`~biped_bench.backends.base.check_physics`."""
    import dataclasses
    import inspect

    from biped_bench.backends.base import check_physics
    from biped_bench.env.gym_env import BipedBenchEnv, RewardConfig

    if not isinstance(value, dict):
        return "a JSON object of env keyword arguments"
    from biped_bench.env.task import WalkerTask

    known = [n for n, p in inspect.signature(BipedBenchEnv.__init__).parameters.items()
             if n not in ("self", "backend") and p.kind is not p.VAR_KEYWORD]
    # The walker's task settings (the env passes them on to WalkerTask) and reward weights.
    known += [n for n, p in inspect.signature(WalkerTask.__init__).parameters.items()
              if n not in ("self", "urdf_path") and p.kind is p.KEYWORD_ONLY]
    known += [f.name for f in dataclasses.fields(RewardConfig)]
    bad = [k for k in value if k not in known]
    if bad:
        return f"env keyword arguments among {', '.join(known)} (not {', '.join(map(repr, bad))})"
    if not _finite_json(value):
        return "env keyword arguments with finite numbers"
    if "physics" in value:
        try:
            check_physics(value["physics"])
        except ValueError as exc:
            return f"valid physics settings ({exc})"
    return None


# XLA's CPU backend spreads even a 256x256 matmul over every core: slower for networks this
# small, and unfair to runs beside it. (The often-quoted extra "intra_op_parallelism_threads=1"
# is no XLA flag: XLA stops reading XLA_FLAGS at it. Its loops are still split by the number of
# allowed CPUs, which changes results: see biped_bench.process.placement.)
ONE_THREAD_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"


def one_thread_xla(environ: dict[str, str]) -> dict[str, str]:
    """``environ`` with XLA held to one thread (kept flags of its own); changes ``environ``."""
    flags = environ.get("XLA_FLAGS", "")
    if ONE_THREAD_XLA_FLAGS not in flags:
        environ["XLA_FLAGS"] = f"{flags} {ONE_THREAD_XLA_FLAGS}".strip()
    return environ


JAX_CACHE_ENV = "BIPED_BENCH_JAX_CACHE"  # a folder, or "off"
JAX_CACHE_MAX_BYTES = 2 * 1024**3


def jax_cache(environ: dict[str, str]) -> dict[str, str]:
    """``environ`` with XLA's persistent compilation cache on (changes ``environ``; read when jax
    starts). Every SBX run compiles the same few updates; from the cache a short run starts
    about 19 CPU-seconds sooner (a 300-step ddpg/paper-sbx run took 34 CPU-s cold and 15 warm here), and
    the weights are the same bit for bit (compiled once or loaded, the program is the same).

    The folder is $BIPED_BENCH_JAX_CACHE, else $XDG_CACHE_HOME/biped-bench/jax (~/.cache/...);
    "off" turns it off, and a JAX_COMPILATION_CACHE_DIR of the user's own is kept. The cache
    has a size limit because only then does JAX lock its folder (filelock) for every read and
    write: runs that share it never read an entry another is half-way through writing. It holds
    this machine's own compiled code, never a results folder's."""
    where = environ.get(JAX_CACHE_ENV, "")
    if "JAX_COMPILATION_CACHE_DIR" in environ or where.lower() == "off":
        return environ
    home = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    path = where or os.path.join(home, "biped-bench", "jax")
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:
        return environ  # a read-only home: compile every time, as without the cache
    environ["JAX_COMPILATION_CACHE_DIR"] = path
    environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(JAX_CACHE_MAX_BYTES))
    # Cache every compilation, not only those over 1 s: which ones are cached would otherwise
    # depend on how busy the machine is.
    environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    return environ


def prepare_jax(environ: dict[str, str]) -> dict[str, str]:
    """``environ`` as every biped-bench process starts jax: XLA on one thread, the compilation
    cache on (changes ``environ``)."""
    return jax_cache(one_thread_xla(environ))


def algorithm_class(algo: str, impl: str = "sb3", policy: str = "mlp"):
    """The stable-baselines3 (or SBX) class of ``algo``, imported now; for the ``paper`` policy
    on SBX, :class:`~biped_bench.agents.paper_jax.PaperJaxDDPG` (SBX's DDPG with its own update)."""
    if impl == "sbx":
        if "jax" not in sys.modules:  # the flags are read once, when jax starts
            prepare_jax(os.environ)
        try:
            from sbx import DDPG, SAC, TD3
        except ImportError as exc:
            raise PresetError(f"impl=sbx needs SBX ({exc}): pip install 'biped-bench[sbx]'") from exc
        if policy == "paper" and check_algo(algo) == "ddpg":
            from biped_bench.agents.paper_jax import PaperJaxDDPG

            return PaperJaxDDPG
    else:
        from stable_baselines3 import DDPG, SAC, TD3
    return {"ddpg": DDPG, "td3": TD3, "sac": SAC}[check_algo(algo)]


TENSORBOARD_INSTALL = "pip install 'biped-bench[tensorboard]'"


def require_tensorboard() -> None:
    """Raise :class:`PresetError` (a ValueError), saying how to install it, if the tensorboard
    package cannot be imported: ``--tensorboard`` without it is an input error, found before
    anything is made (here, where nothing heavy is imported, so the refusal is quick)."""
    try:
        import tensorboard  # noqa: F401
    except ImportError as exc:
        raise PresetError(f"--tensorboard needs the tensorboard package, which cannot be imported ({exc}): "
                          f"{TENSORBOARD_INSTALL}") from None


def quiet_logger():
    """An SB3 logger that writes nothing anywhere.

    Without a logger of its own, SB3's ``learn`` (SBX's too) configures one in a new
    ``SB3-<date>`` folder of the temp directory, left there empty by every run: a model made
    or loaded here always gets this one (or, with ``--tensorboard``, one that writes events)."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def load_model(algo: str, impl: str, path: Path | bytes, policy: str = "mlp", **kwargs: Any):
    """The SB3 (or SBX) model saved in ``path``, or held in the bytes ``path`` (a pickle: pass
    the bytes :func:`biped_bench.store.trust.read_trusted` checked, so that what is loaded is what
    was checked), on the CPU, with :func:`quiet_logger`; ``policy`` is the preset's (it picks
    the class for ``paper`` on SBX); ``kwargs`` go to ``load`` (e.g. ``env``)."""
    import io

    source = io.BytesIO(path) if isinstance(path, (bytes, bytearray)) else path  # SB3 takes a BufferedIOBase
    model = algorithm_class(algo, impl, policy).load(source, device="cpu", **kwargs)
    model.set_logger(quiet_logger())
    return model


def build_model(algo: str, config: dict[str, Any], env, seed: int, total_steps: int):
    """An SB3 model for ``env`` from a resolved preset ``config``, with :func:`quiet_logger`."""
    import numpy as np
    import torch
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    impl = config.get("impl", "sb3")
    cls = algorithm_class(algo, impl, config.get("policy", "mlp"))
    n_actions = env.action_space.shape[0]
    kwargs = {k: v for k, v in config.items() if k not in OWN_KEYS}
    # A buffer larger than the run never fills: same algorithm, a fraction of the memory.
    kwargs["buffer_size"] = int(min(kwargs.get("buffer_size", 1_000_000), max(total_steps, 1)))
    if isinstance(kwargs.get("train_freq"), list):
        kwargs["train_freq"] = tuple(kwargs["train_freq"])
    if impl == "sbx":
        import flax.linen

        activation = {"relu": flax.linen.relu, "tanh": flax.linen.tanh}[config.get("activation", "relu")]
        if algo in ("ddpg", "td3"):  # SBX gives the critic a learning rate of its own: the actor's, unless set
            kwargs.setdefault("qf_learning_rate", kwargs.get("learning_rate", 1e-3))
    else:
        activation = {"relu": torch.nn.ReLU, "tanh": torch.nn.Tanh}[config.get("activation", "relu")]
    policy_kwargs: dict[str, Any] = {"net_arch": list(config.get("net_arch", [256, 256])),
                                     "activation_fn": activation}
    policy: Any = "MlpPolicy"
    if config.get("policy") == "paper" and impl == "sbx":
        from biped_bench.agents.paper_jax import PaperJaxPolicy

        policy = PaperJaxPolicy
    elif config.get("policy") == "paper":
        from biped_bench.agents.paper_policy import PaperDDPGPolicy

        policy = PaperDDPGPolicy
    noise = config.get("noise")
    if noise and algo != "sac":
        sigma = float(noise.get("sigma", 0.1)) * np.ones(n_actions)
        if noise.get("type", "normal") == "ou":
            kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(
                np.zeros(n_actions), sigma, theta=float(noise.get("theta", 0.15)), dt=float(noise.get("dt", 0.01)))
        else:
            kwargs["action_noise"] = NormalActionNoise(np.zeros(n_actions), sigma)
    model = cls(policy, env, seed=seed, device="cpu", verbose=0, policy_kwargs=policy_kwargs, **kwargs)
    model.set_logger(quiet_logger())
    return model
