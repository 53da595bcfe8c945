"""transfer --train calls the sweep runner's Python API (no CLI subprocess): its refusals come
back as the command's own error, nothing written to --out."""

from __future__ import annotations

import ast
from pathlib import Path

import biped_bench
from tests.conftest import run_cli


def test_transfer_train_says_a_refused_grid_and_writes_nothing(tmp_path):
    out = tmp_path / "t"
    res = run_cli("transfer", str(tmp_path / "runs"), "--train", "--backends", "mujoco", "--seeds", "0",
                  "--preset", "fast", "--steps", "100", "--set", "no_such_field=1", "--out", str(out))
    assert res.returncode == 2, res.stderr
    assert "training the missing runs failed" in res.stderr and "no_such_field" in res.stderr
    assert f"nothing written to {out}" in " ".join(res.stderr.split())
    assert not (out / "manifest.json").exists() and not list((tmp_path / "runs").glob("*/status.json"))


def test_no_comparison_module_starts_the_cli_in_a_subprocess():
    root = Path(biped_bench.__file__).parent
    for path in [root / "cli" / "comparison.py", *sorted((root / "experiments" / "comparison").glob("*.py"))]:
        names = {n.id for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Name)}
        modules = {a.name for n in ast.walk(ast.parse(path.read_text())) if isinstance(n, ast.Import) for a in n.names}
        assert "subprocess" not in names | modules, path
