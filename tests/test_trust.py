"""biped_bench.store.trust: this machine's record of the pickles it wrote; and the payloads are real."""

from __future__ import annotations

import os
import pickle
import stat
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from biped_bench.store import trust
from biped_bench.agents.policy import sha256_file
from biped_bench.store.trust import UntrustedFileError, is_trusted, record_path, record_written, require_trusted
from tests.payloads import PAYLOAD_KEY, malicious_model_zip, malicious_pickle

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def state_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test records into its own folder, never the user's."""
    state = tmp_path / "state"
    monkeypatch.setenv(trust.STATE_DIR_ENV, str(state))
    return state


def _file(path: Path, content: bytes = b"\x80\x04K\x01.") -> Path:
    path.write_bytes(content)
    return path


def test_record_path_precedence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, state_dir: Path) -> None:
    assert record_path() == state_dir / "written.sha256"
    monkeypatch.delenv(trust.STATE_DIR_ENV)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "xdg"))
    assert record_path() == tmp_path / "xdg" / "biped-bench" / "written.sha256"
    monkeypatch.setenv("XDG_DATA_HOME", "relative/xdg")  # invalid per the XDG spec: ignored
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert record_path() == tmp_path / "home" / ".local" / "share" / "biped-bench" / "written.sha256"
    monkeypatch.delenv("XDG_DATA_HOME")
    assert record_path() == tmp_path / "home" / ".local" / "share" / "biped-bench" / "written.sha256"


def test_recorded_file_is_trusted_and_a_changed_byte_is_not(tmp_path: Path, state_dir: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    model = _file(run / "model.zip", bytes(range(256)) * 4)
    other = _file(run / "replay_buffer.pkl", b"not written here")
    assert not is_trusted(model)
    digest = record_written(model)
    assert digest == sha256_file(model) and len(digest) == 64
    assert is_trusted(model) and not is_trusted(other)
    assert not is_trusted(run / "missing.zip")
    # The record is outside the run folder, one sha256sum-style line per file, private.
    record = record_path()
    assert record.parent == state_dir and run not in record.parents
    assert record.read_text() == f"{digest}  model.zip\n"
    assert stat.S_IMODE(record.stat().st_mode) == 0o600
    assert stat.S_IMODE(state_dir.stat().st_mode) == 0o700
    # One byte changed: untrusted; changed back: the same content, trusted again.
    data = bytearray(model.read_bytes())
    data[500] ^= 1
    model.write_bytes(bytes(data))
    assert not is_trusted(model)
    data[500] ^= 1
    model.write_bytes(bytes(data))
    assert is_trusted(model)
    # Trust follows content, not name: a copy under another name is the same bytes.
    copy = _file(tmp_path / "elsewhere.zip", model.read_bytes())
    assert is_trusted(copy)


def test_require_trusted_message_and_trust_flag(tmp_path: Path) -> None:
    pkl = _file(tmp_path / "replay_buffer.pkl", b"someone else's pickle")
    with pytest.raises(UntrustedFileError) as info:
        require_trusted(pkl)
    msg = str(info.value)
    assert isinstance(info.value, ValueError)
    for part in (str(pkl), "pickle", "did not write", "--trust", "policy.npz", "policy.json", sha256_file(pkl),
                 str(record_path())):
        assert part in msg, part
    assert require_trusted(pkl, trust=True) is None  # the user vouches for it
    record_written(pkl)
    assert require_trusted(pkl) is None
    with pytest.raises(FileNotFoundError, match="missing.pkl"):
        require_trusted(tmp_path / "missing.pkl")
    require_trusted(tmp_path / "missing.pkl", trust=True)


def test_garbled_record_lines_are_skipped(tmp_path: Path) -> None:
    good = _file(tmp_path / "model.zip", b"good")
    unrecorded = _file(tmp_path / "other.zip", b"other")
    record = record_path()
    record.parent.mkdir(parents=True)
    half = sha256_file(unrecorded)[:63]  # a torn line: one hex digit short
    record.write_bytes(b"\xff\xfe garbage\n\n   \n" + half.encode() + b"\nnot-a-hash  x\n"
                       + sha256_file(unrecorded).upper().encode() + b"  upper case is not ours\n")
    assert not is_trusted(unrecorded) and not is_trusted(good)
    record_written(good)
    assert is_trusted(good) and not is_trusted(unrecorded)
    assert trust.recorded_hashes() == {sha256_file(good)}


def test_two_processes_recording_at_once_lose_nothing(tmp_path: Path, state_dir: Path) -> None:
    n = 150
    go = tmp_path / "go"
    script = textwrap.dedent(f"""
        import sys, time
        from pathlib import Path
        from biped_bench.store.trust import record_written
        tag, folder = sys.argv[1], Path(sys.argv[2])
        files = []
        for i in range({n}):
            p = folder / f"{{tag}}-{{i}}.pkl"
            p.write_bytes(f"{{tag}} {{i}}".encode())
            files.append(p)
        while not Path({str(go)!r}).exists():  # both start appending at the same moment
            time.sleep(0.001)
        for p in files:
            record_written(p)
    """)
    env = {**os.environ, trust.STATE_DIR_ENV: str(state_dir), "PYTHONPATH": str(ROOT)}
    procs = []
    for tag in ("a", "b"):
        (tmp_path / tag).mkdir()
        procs.append(subprocess.Popen([sys.executable, "-c", script, tag, str(tmp_path / tag)], env=env))
    go.touch()
    for p in procs:
        assert p.wait(timeout=120) == 0
    lines = record_path().read_text().splitlines()
    assert len(lines) == 2 * n
    assert all(len(line.split("  ")[0]) == 64 and line.endswith(".pkl") for line in lines)
    want = {sha256_file(p) for tag in ("a", "b") for p in (tmp_path / tag).iterdir()}
    assert len(want) == 2 * n and trust.recorded_hashes() == want


def test_malicious_model_zip_runs_code_when_sb3_loads_it(tmp_path: Path) -> None:
    from stable_baselines3 import DDPG

    marker = tmp_path / "pwned-by-model-zip"
    path = malicious_model_zip(tmp_path / "model.zip", marker)
    assert not marker.exists()
    with zipfile.ZipFile(path) as zf:  # an SB3 model.zip in every other respect
        assert {"data", "policy.pth", "_stable_baselines3_version"} <= set(zf.namelist())
    model = DDPG.load(path, device="cpu")
    assert marker.read_text() == "payload ran"  # loading ran the payload's code
    assert hasattr(model, PAYLOAD_KEY) and model.policy is not None  # and the model looks normal
    # What the lead's check would say: this machine never recorded it.
    with pytest.raises(UntrustedFileError, match="--trust"):
        require_trusted(path)


def test_malicious_pickle_runs_code_when_loaded(tmp_path: Path) -> None:
    from stable_baselines3.common.save_util import load_from_pkl

    marker = tmp_path / "pwned-by-pickle"
    path = malicious_pickle(tmp_path / "replay_buffer.pkl", marker)
    assert not marker.exists()
    with open(path, "rb") as fh:
        pickle.load(fh)
    assert marker.read_text() == "payload ran"
    marker.unlink()
    load_from_pkl(path)  # what SB3's load_replay_buffer does
    assert marker.exists()
    with pytest.raises(UntrustedFileError):
        require_trusted(path)
