"""Shared fixtures: real engines, built once per test session."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

from biped_bench.backends import BACKEND_NAMES, make_backend

ROOT = Path(__file__).resolve().parents[1]
ENGINE_PAIRS = list(itertools.combinations(BACKEND_NAMES, 2))


@pytest.fixture(scope="session")
def backends():
    """One backend per engine, default walker and physics."""
    made = {name: make_backend(name) for name in BACKEND_NAMES}
    yield made
    for b in made.values():
        b.close()


def run_cli(*args: str, cwd: Path | None = None, timeout: float = 600,
            env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the real ``biped-bench`` command line in a subprocess."""
    full_env = {**os.environ, "PYTHONHASHSEED": "0", **(env or {})}
    return subprocess.run([sys.executable, "-m", "biped_bench.cli", *args], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=timeout, env=full_env)
