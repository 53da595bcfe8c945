"""The process pool of `transfer` and `robustness`: a child started after JAX is imported is a
fresh interpreter (a forked one can deadlock on JAX's threads), and gives the same episodes."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

SCRIPT = textwrap.dedent('''
    import json, sys

    def episode(seed):
        """The MuJoCo walker's last observation of up to 60 seeded random actions, and whether
        JAX is imported in the process that ran them."""
        import gymnasium as gym
        import numpy as np
        import biped_bench  # noqa: F401 (registers the envs)
        env = gym.make("BipedBench-v0", backend="mujoco")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        for _ in range(60):
            obs, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            if terminated or truncated:
                break
        env.close()
        return [float(x) for x in obs], "jax" in sys.modules

    if __name__ == "__main__":
        from biped_bench.process.pool import as_completed, start_method
        before = start_method()
        if sys.argv[1] == "jax":
            import jax  # noqa: F401
        pooled = dict(as_completed(episode, [(0,), (1,)], workers=2))
        here = {k: episode(k) for k in (0, 1)}
        print(json.dumps({"before": before, "after": start_method(), "pooled": pooled, "here": here}))
''')


def _run(tmp_path: Path, mode: str) -> dict:
    script = tmp_path / "pool_script.py"
    script.write_text(SCRIPT)
    done = subprocess.run([sys.executable, str(script), mode], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_pool_spawns_fresh_children_once_jax_is_imported(tmp_path: Path) -> None:
    out = _run(tmp_path, "jax")
    assert out["before"] == "fork" and out["after"] == "spawn"
    for k in ("0", "1"):
        obs, child_has_jax = out["pooled"][k]
        assert child_has_jax is False  # a forked child would hold the parent's JAX
        assert obs == out["here"][k][0]  # the same episode, to the last bit
        assert out["here"][k][1] is True
    assert out["pooled"]["0"][0] != out["pooled"]["1"][0]


def test_pool_forks_without_jax(tmp_path: Path) -> None:
    out = _run(tmp_path, "none")
    assert out["before"] == out["after"] == "fork"
    for k in ("0", "1"):
        assert out["pooled"][k] == out["here"][k]
