"""The committed results the tests read, by name: one map, so a folder that moves under results/
is renamed here once and not in every test.

    from tests.committed import committed
    runs = committed("time-to-walk/sprint-small/runs")

A name is the folder's path under results/ (results/README.md lists what each one answers)."""

from __future__ import annotations

from pathlib import Path

from tests.conftest import ROOT

RESULTS = ROOT / "results"

# name -> folder under results/. The top folders (one per question), then the study folders and
# the run folders that tests read by name.
COMMITTED: dict[str, Path] = {name: RESULTS / name for name in (
    # one folder per question
    "engines-agree", "accuracy", "speed", "learners", "reference", "statistics", "time-to-walk",
    "transfer", "gap-anatomy", "recipes", "leg-spheres", "video", "robots",
    # do the engines agree on the model
    "engines-agree/check",
    # how accurate is each engine, and at which step size
    "accuracy/engines", "accuracy/step-size",
    # how fast: each engine, four engines, the code's own benchmarks
    "speed/engines", "speed/four-engines", "speed/benchmarks", "speed/jax-benchmarks",
    # SB3 against SBX (JAX)
    "learners/jax-vs-sb3", "learners/sbx",
    # the reference benchmark (the paper's DDPG, 5 seeds per engine)
    "reference/runs", "reference/transfer", "reference/curves",
    # how many seeds a claim needs
    "statistics/reference-stats", "statistics/bench-full", "statistics/bench-full-power",
    # how long until a policy walks
    "time-to-walk/runs", "time-to-walk/sprint-small", "time-to-walk/sprint-small/runs",
    "time-to-walk/sprint-small/transfer", "time-to-walk/mujoco-stiff", "time-to-walk/mujoco-stiff/transfer",
    "time-to-walk/tuning", "time-to-walk/sprint10", "time-to-walk/sprint10-curves",
    # does a policy trained in one engine walk in another (four engines)
    "transfer/sprint4", "transfer/sprint4-curves", "transfer/four-engines",
    # what the gap between engines is made of
    "gap-anatomy/robustness",
    # training recipes that close the gap
    "recipes/all3", "recipes/loo", "recipes/randomized", "recipes/randomized/transfer", "recipes/randomized2",
    "recipes/compared", "recipes/cost", "recipes/ddpg-all3", "recipes/ddpg-compared",
    # the walker with hip and knee spheres (v2) against feet only (v1)
    "leg-spheres/link-collisions", "leg-spheres/link-collisions-dart", "leg-spheres/same-learning",
    # Gymnasium's Hopper and Walker2d in every engine
    "robots", "robots/gymnasium-equality", "robots/check", "robots/conformance", "robots/speed",
    "robots/hopper/runs", "robots/hopper/transfer", "robots/hopper/curves", "robots/hopper/armature",
    "robots/hopper/video", "robots/hopper/sac/runs", "robots/hopper/sac/transfer", "robots/hopper/sac/curves",
    "robots/hopper/ranking",
    "robots/walker2d/runs", "robots/walker2d/transfer", "robots/walker2d/curves", "robots/walker2d/armature",
    "robots/walker2d/video", "robots/walker2d/stiff-contact",
)}


def committed(name: str, *parts: str) -> Path:
    """The committed folder ``name`` (a key of COMMITTED), joined with ``parts`` (a run, a file)."""
    try:
        folder = COMMITTED[name]
    except KeyError:
        raise KeyError(f"no committed result named {name!r}; the names are: {', '.join(sorted(COMMITTED))}") from None
    return folder.joinpath(*parts)
