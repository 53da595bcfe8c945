"""Malicious files for tests: a model.zip and a replay_buffer.pkl whose loading runs code.

The code they run only writes ``marker`` (a path you choose), so a test can tell whether a
loader executed the payload: the marker exists afterwards if and only if it did. Both are
real attacks on the unpickling loaders (SB3's ``load``, ``pickle.load``), not imitations:
tests/test_trust.py proves each one creates its marker.
"""

from __future__ import annotations

import base64
import io
import json
import pickle
import zipfile
from pathlib import Path

__all__ = ["PAYLOAD_KEY", "malicious_model_zip", "malicious_pickle", "payload_object"]

# The extra key the payload hides under in model.zip's "data" JSON. SB3's load unpickles every
# ":serialized:" value in it, then sets the result as an attribute of the model.
PAYLOAD_KEY = "_extra_state"


class _RunCode:
    """Unpickling this runs ``code`` (pickle calls ``exec(code)`` to rebuild it)."""

    def __init__(self, code: str) -> None:
        self.code = code

    def __reduce__(self):
        # Pickled as a call to builtins.exec: the loader needs no test module to run it.
        return (exec, (self.code,))


def payload_object(marker: Path) -> _RunCode:
    """An object whose pickle, when loaded, writes ``marker`` (any pickler: pickle, cloudpickle, numpy)."""
    return _RunCode(f"import pathlib; pathlib.Path({str(marker)!r}).write_text('payload ran')")


def _real_model_zip() -> bytes:
    """The bytes of a real SB3 model.zip: a tiny DDPG on the project's env, saved by SB3."""
    import gymnasium as gym
    from stable_baselines3 import DDPG

    import biped_bench  # noqa: F401  (registers BipedBench-v0)

    env = gym.make("BipedBench-v0", backend="mujoco")
    try:
        model = DDPG("MlpPolicy", env, buffer_size=16, learning_starts=8, policy_kwargs={"net_arch": [8]},
                     device="cpu", seed=0)
        buf = io.BytesIO()
        model.save(buf)
    finally:
        env.close()
    return buf.getvalue()


def malicious_model_zip(path: Path, marker: Path, template: Path | None = None) -> Path:
    """Write an SB3-style model.zip at ``path`` whose ``DDPG.load`` writes ``marker``.

    The zip is a real saved model (``template``, or a tiny DDPG saved now) with one more
    ``:serialized:`` (cloudpickle, base64) value in its ``data`` JSON; every other entry
    (policy.pth, the optimizers, the versions) is kept as SB3 wrote it, so the model loads
    and works normally: nothing shows that code ran.
    """
    original = Path(template).read_bytes() if template is not None else _real_model_zip()
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(original)) as src, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as dst:
        names = src.namelist()
        if "data" not in names:
            raise ValueError(f"{template}: not an SB3 model.zip (no 'data' entry)")
        for name in names:
            content = src.read(name)
            if name == "data":
                data = json.loads(content)
                blob = base64.b64encode(pickle.dumps(payload_object(marker))).decode()
                data[PAYLOAD_KEY] = {":type:": "<class 'NoneType'>", ":serialized:": blob}
                content = json.dumps(data, indent=4).encode()
            dst.writestr(name, content)
    path = Path(path)
    path.write_bytes(out.getvalue())
    return path


def malicious_pickle(path: Path, marker: Path) -> Path:
    """Write ``path`` (say, a replay_buffer.pkl) whose ``pickle.load`` writes ``marker``."""
    path = Path(path)
    path.write_bytes(pickle.dumps(payload_object(marker), protocol=pickle.HIGHEST_PROTOCOL))
    return path
