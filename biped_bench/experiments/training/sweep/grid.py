"""A sweep's grid: its runs (engine x algorithm x preset x seed), their names, and the parsing of
the option texts that name them."""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

# A grid is trained run by run (a short one takes minutes): more seeds, or runs, than this is a
# typo (0-9999 for 0-9), which would otherwise train until killed.
MAX_SEEDS = 1_000


MAX_RUNS = 1_000


@dataclass(frozen=True)
class RunSpec:
    """One grid point: an engine, an algorithm, a preset and a seed."""

    backend: str
    algo: str
    preset: str
    seed: int

    @property
    def name(self) -> str:
        """The run folder's name: deterministic, so that a second sweep finds the same folder."""
        return f"{self.backend}-{self.algo}-{self.preset}-s{self.seed}"


def parse_seeds(text: str) -> list[int]:
    """``"0-4"`` -> [0, 1, 2, 3, 4]; ``"0,2,5"`` -> [0, 2, 5]; ``"3"`` -> [3]; ``"0-2,7"`` too.

    Seeds are non-negative integers; duplicates are dropped, the order is kept. Raises
    ValueError with the accepted forms for anything else.
    """
    forms = "seeds look like 0-4 (a range, both ends included), 0,2,5 (a list) or 3 (one seed)"
    seeds: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if lo > hi:
                    raise ValueError
                if hi - lo + 1 + len(seeds) > MAX_SEEDS:
                    raise ValueError(f"seeds {text!r} are {hi - lo + 1 + len(seeds):,} seeds: at most {MAX_SEEDS:,} "
                                     "(each seed is a training run)")
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError as exc:
            if "at most" in str(exc):
                raise
            raise ValueError(f"cannot parse seeds {text!r}: {forms}") from None
    if not seeds or min(seeds) < 0 or max(seeds) >= 2 ** 31 or len(seeds) > MAX_SEEDS:
        raise ValueError(f"cannot parse seeds {text!r}: {forms}, from 0 to {2 ** 31 - 1}, at most {MAX_SEEDS:,} of them")
    return list(dict.fromkeys(seeds))


def parse_names(text: str) -> list[str]:
    """``"ddpg,td3"`` -> ["ddpg", "td3"] (stripped, lower-cased, duplicates dropped)."""
    return list(dict.fromkeys(p.strip().lower() for p in str(text).split(",") if p.strip()))


def expand_grid(backends: Iterable[str], algos: Iterable[str], presets: Iterable[str],
                seeds: Iterable[int]) -> list[RunSpec]:
    """Every combination, seed-major, then engine, algorithm, preset (the order of sweep.csv
    and of training): a sweep stopped part-way has as many seeds of every engine and setup, so
    what it finished already compares like with like.

    Names are checked: an unknown engine raises ``UnknownBackendError``, an unknown algorithm or
    preset ``PresetError`` (both ValueErrors whose message lists the valid values); a grid of
    more than :data:`MAX_RUNS` runs a ValueError.
    """
    from biped_bench import agents
    from biped_bench.backends import parse_engine_set

    backends = [parse_engine_set(b) for b in backends]
    algos = [agents.check_algo(a) for a in algos]
    presets, seeds = list(presets), [int(s) for s in seeds]
    for algo, preset in itertools.product(algos, presets):
        agents.resolve(algo, preset, check=False)  # raises for a preset this algorithm does not have
    specs = list(dict.fromkeys(RunSpec(b, a, p, s) for s, b, a, p in itertools.product(seeds, backends, algos, presets)))
    if len(specs) > MAX_RUNS:
        raise ValueError(f"the grid is {len(specs):,} runs ({len(backends)} engines x {len(algos)} algorithms x "
                         f"{len(presets)} presets x {len(seeds)} seeds): at most {MAX_RUNS:,} (each is a training run)")
    return specs


def check_randomized(engines: Sequence[str], ranges: Sequence[Any], solver: str | None = None) -> None:
    """ValueError naming the engine (or set) of the grid that has none of a randomised setting,
    before any run starts (DART-only runs cannot randomise contact_timeconst_s; a set with one
    engine that has it can)."""
    from biped_bench.env.randomize import lacking

    for e in engines:
        problem = lacking(e.split("+"), ranges, solver)
        if problem:
            raise ValueError(f"{problem}; sweep {e} without it, apart")
