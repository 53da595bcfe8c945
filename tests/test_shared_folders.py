"""A downloaded run folder touches nothing outside it, its pickles are loaded from the bytes
that were checked, and status.json tells the truth after a fault (issue 25).

Real engines, real SB3, the real CLI in subprocesses; faults are real (a full or read-only
tmpfs, signals sent through failpoints at fixed steps), never timing races."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest

from biped_bench.store import runs
from biped_bench.experiments.training.train import TERM_AT_STEP_ENV, TERM_IN_CHECKPOINT_ENV
from tests.conftest import assert_gap_free, run_cli
from tests.faults import needs_mount_namespace, run_on_small_fs

TINY = ["--preset", "fast", "--set", "learning_starts=50", "--set", "net_arch=[16,16]", "--set", "batch_size=32",
        "--eval-every", "100", "--eval-episodes", "1", "--checkpoint-every", "100", "--no-progress"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """One short finished run (300 steps, checkpoints every 100), shared by the tests: each
    copies it before changing anything."""
    out = tmp_path_factory.mktemp("shared")
    res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--seed", "3", "--out", str(out), "--name", "r",
                  *TINY)
    assert res.returncode == 0, res.stderr
    return out / "r"


def copy_run(src: Path, dest: Path) -> Path:
    subprocess.run(["cp", "-a", str(src), str(dest)], check=True)
    return dest


def resumable(finished: Path, dest: Path) -> Path:
    """A copy of ``finished`` made into a run interrupted at its last checkpoint."""
    run = copy_run(finished, dest)
    runs.set_status(run, "interrupted", timesteps=runs.resume_point(run))
    for name in ("model.zip", "policy.json", "policy.npz"):
        (run / name).unlink()
    return run


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (relative path -> bytes), links not followed."""
    return {str(p.relative_to(folder)): (b"-> " + os.readlink(p).encode() if p.is_symlink() else p.read_bytes())
            for p in sorted(folder.rglob("*")) if p.is_symlink() or p.is_file()}


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# -- 1. links in a run folder: nothing outside it is written, deleted or read ---------------

def test_a_lock_that_is_a_link_is_refused_and_its_target_kept(finished_run, tmp_path):
    run = resumable(finished_run, tmp_path / "r")
    target = tmp_path / "precious.txt"
    target.write_bytes(b"a user's file\n")
    (run / ".lock").symlink_to(target)
    res = run_cli("train", "--resume", str(run), "--no-progress")
    # Was: exit 0, the target truncated and rewritten with the lock's JSON.
    assert res.returncode == 2, res.stderr
    assert ".lock" in res.stderr and "symbolic link" in res.stderr, res.stderr
    assert target.read_bytes() == b"a user's file\n"
    assert (run / ".lock").is_symlink() and runs.read_status(run)["state"] == "interrupted"
    # The sweep's and the bench's locks are the same code.
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / ".sweep.lock").symlink_to(target)
    with pytest.raises(runs.RunError, match="symbolic link"):
        with runs.locked(tmp_path / "sweep", name=".sweep.lock", doing="swept"):
            pass
    assert target.read_bytes() == b"a user's file\n"
    assert runs.lock_holder(tmp_path / "sweep", ".sweep.lock") is None


def test_a_checkpoints_folder_that_is_a_link_is_refused_and_the_users_folder_kept(finished_run, tmp_path):
    users = tmp_path / "users-folder"
    (users / "step000000001").mkdir(parents=True)  # named as a checkpoint: pruning would delete it
    (users / "step000000001" / "notes.txt").write_text("years of work\n")
    (users / ".tmp-step000000002").mkdir()  # as a checkpoint write left it: cleaning would delete it
    (users / ".tmp-step000000002" / "draft.txt").write_text("draft\n")
    before = tree(users)
    for resume in (True, False):
        run = resumable(finished_run, tmp_path / f"r{resume}")
        shutil.rmtree(run / "checkpoints")
        (run / "checkpoints").symlink_to(users)
        if not resume:  # a run never checkpointed: it would start afresh and write checkpoints there
            runs.set_status(run, "created", timesteps=0)
        res = run_cli("train", "--resume", str(run), "--no-progress")
        assert res.returncode == 2, res.stderr
        assert "checkpoints" in res.stderr and "symbolic link" in res.stderr, res.stderr
        assert tree(users) == before, "nothing in the user's folder was written or deleted"
    # A checkpoint's own folder or file as a link: refused too.
    run = resumable(finished_run, tmp_path / "entry")
    latest = runs.latest_checkpoint(run)
    moved = tmp_path / "elsewhere"
    latest.rename(moved)
    latest.symlink_to(moved)
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 2 and latest.name in res.stderr and "link" in res.stderr, res.stderr
    (latest).unlink()
    latest.mkdir()
    for p in moved.iterdir():
        shutil.copy(p, latest / p.name)
    (latest / "replay_buffer.pkl").unlink()
    (latest / "replay_buffer.pkl").symlink_to(moved / "replay_buffer.pkl")
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 2 and "replay_buffer.pkl" in res.stderr and "link" in res.stderr, res.stderr


@pytest.mark.parametrize("name", ["policy.npz", "policy.json"])
def test_a_policy_file_that_is_a_link_is_refused_unread(finished_run, tmp_path, name):
    run = copy_run(finished_run, tmp_path / "r")
    secret = tmp_path / "secret.bin"
    secret.write_bytes(b"someone's private key\n")
    (run / name).unlink()
    (run / name).symlink_to(secret)
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(tmp_path / "e"))
    assert res.returncode == 2, res.stderr
    assert name in res.stderr and "symbolic link" in res.stderr, res.stderr
    # Was: "policy.npz: sha256 <the secret's> does not match": read, and its hash printed.
    assert sha256(secret) not in res.stderr + res.stdout
    assert not (tmp_path / "e").exists()


# -- 2. the trust gate: checked and loaded from the same bytes ------------------------------

@pytest.fixture
def swap_on_import(monkeypatch):
    """Swap a file for another at the moment the algorithm's class is imported: the window
    between the trust check and the load (seconds of SB3/SBX/JAX imports) of the code before."""
    from biped_bench import agents

    real = agents.algorithm_class
    swaps: list[tuple[Path, bytes]] = []

    def swapping(*args, **kwargs):
        while swaps:
            path, data = swaps.pop()
            path.write_bytes(data)
        return real(*args, **kwargs)

    monkeypatch.setattr(agents, "algorithm_class", swapping)
    return swaps


def test_a_model_zip_swapped_after_the_check_is_never_loaded(finished_run, tmp_path, swap_on_import):
    from biped_bench.experiments.training.evaluate import policy_actor
    from tests.payloads import malicious_model_zip

    run = copy_run(finished_run, tmp_path / "r")
    for name in ("policy.json", "policy.npz"):
        (run / name).unlink()
    marker = tmp_path / "payload-ran"
    crafted = malicious_model_zip(tmp_path / "crafted.zip", marker, template=run / "model.zip").read_bytes()
    swap_on_import.append((run / "model.zip", crafted))
    actor = policy_actor(run)  # the trusted model.zip, as checked
    assert not marker.exists(), "the file swapped in after the check was loaded"
    size = json.loads((finished_run / "policy.json").read_text())["observation"]["size"]
    obs = np.linspace(-1, 1, size, dtype=np.float32)
    from biped_bench.agents.policy import load_policy

    np.testing.assert_array_equal(actor(obs), load_policy(finished_run)(obs))  # it acts as the run's policy
    (run / "model.zip").write_bytes((finished_run / "model.zip").read_bytes())
    swap_on_import.append((run / "model.zip", crafted))
    policy = runs.export_run_policy(run)
    assert not marker.exists() and policy["files"] == ["policy.json", "policy.npz"]
    # The policy exported is the trusted model's: the same weights as the run's own export.
    assert (run / "policy.npz").read_bytes() == (finished_run / "policy.npz").read_bytes()


def test_a_replay_buffer_swapped_after_the_check_is_never_loaded(finished_run, tmp_path, swap_on_import):
    from biped_bench.experiments.training.train import train
    from tests.payloads import malicious_pickle

    run = resumable(finished_run, tmp_path / "r")
    marker = tmp_path / "payload-ran"
    crafted = malicious_pickle(tmp_path / "crafted.pkl", marker).read_bytes()
    swap_on_import.append((runs.latest_checkpoint(run) / "replay_buffer.pkl", crafted))
    final = train(run, resume=True)
    assert not marker.exists(), "the replay buffer swapped in after the check was loaded"
    assert final["timesteps"] == 300 and runs.read_status(run)["state"] == "finished"


def test_trust_names_each_foreign_pickle_it_opens_and_a_relative_state_dir_is_ignored(finished_run, tmp_path):
    run = copy_run(finished_run, tmp_path / "r")
    for name in ("policy.json", "policy.npz"):
        (run / name).unlink()
    digest = sha256(run / "model.zip")
    fresh = {"BIPED_BENCH_STATE_DIR": str(tmp_path / "empty-state"), "XDG_DATA_HOME": str(tmp_path / "xdg")}
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(tmp_path / "e"), "--trust", env=fresh)
    assert res.returncode == 0, res.stderr
    line = next(ln for ln in res.stderr.splitlines() if "did not write" in ln)
    assert "model.zip" in line and digest in line and "--trust" in line, res.stderr
    # A downloaded folder holding a record that trusts its own model.zip, worked on from inside:
    # a relative state folder would read that record. It is ignored, and said so.
    (run / "written.sha256").write_text(f"{digest}  model.zip\n")
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(tmp_path / "e2"), cwd=run,
                  env={**fresh, "BIPED_BENCH_STATE_DIR": "."})
    assert res.returncode == 2 and "--trust" in res.stderr and "did not write" in res.stderr, res.stderr
    assert "BIPED_BENCH_STATE_DIR='.' is relative and is ignored" in res.stderr, res.stderr
    assert not (tmp_path / "e2").exists()


# -- 3. status.json after faults -----------------------------------------------------------

@needs_mount_namespace
@pytest.mark.parametrize("fault", ["read-only", "full"])
def test_a_failure_status_json_cannot_take_is_not_said_to_be_recorded(finished_run, tmp_path, fault):
    run = resumable(finished_run, tmp_path / "r")
    mount, back = tmp_path / "mnt", tmp_path / "back"
    res = run_on_small_fs(["train", "--resume", str(mount / "r"), "--no-progress"], mount, copy_in=[run],
                          size_bytes=4 << 20, read_only=fault == "read-only", fill=fault == "full", copy_out=back)
    assert res.returncode == 1, res.stderr
    assert "training failed" in res.stderr
    assert "(recorded in" not in res.stderr and "not recorded" in res.stderr.lower(), res.stderr
    assert runs.read_status(back / "r")["state"] == "interrupted"  # as it was: nothing could be written


@needs_mount_namespace
def test_a_disk_that_fills_while_training_is_said_not_recorded(tmp_path):
    """The disk fills up at the first checkpoint: status.json, written before, says running;
    the message says that writing the failure failed too."""
    mount, back = tmp_path / "mnt", tmp_path / "back"
    res = run_on_small_fs(["train", "--backend", "mujoco", "--steps", "300", "--out", str(mount), "--name", "r",
                           *TINY], mount, size_bytes=96 << 10, copy_out=back)
    assert res.returncode == 1, res.stderr
    assert "No space left on device" in res.stderr
    assert "(recorded in" not in res.stderr and "NOT recorded: writing" in res.stderr, res.stderr
    assert runs.read_status(back / "r")["state"] == "running"  # what the file says, and the message admits


def test_sigterm_records_the_checkpoint_a_resume_starts_from(tmp_path):
    out = tmp_path / "runs"
    res = run_cli("train", "--backend", "mujoco", "--steps", "2000", "--out", str(out), "--name", "r", *TINY,
                  env={TERM_AT_STEP_ENV: "250"})
    assert res.returncode == 130, res.stderr
    run = out / "r"
    ckpt = runs.resume_point(run)
    assert 100 <= ckpt < 250
    status = runs.read_status(run)
    # Was: timesteps 250 (the steps reached), not the checkpoint a resume starts from.
    assert status["state"] == "interrupted" and status["timesteps"] == ckpt and status["steps_reached"] == 250
    assert f"a resume starts from step {ckpt} (its last checkpoint)" in res.stderr, res.stderr
    assert "resume with: biped-bench train --resume" in res.stderr
    # ... and `status` says the same (it showed the last progress row's steps).
    listed = json.loads(run_cli("status", str(run), "--json").stdout)
    assert [(r["state"], r["steps"]) for r in listed["runs"]] == [("interrupted", ckpt)], listed
    # Stopped before its first checkpoint: the message says a resume starts at 0.
    res = run_cli("train", "--backend", "mujoco", "--steps", "2000", "--out", str(out), "--name", "early", *TINY,
                  env={TERM_AT_STEP_ENV: "30"})
    assert res.returncode == 130, res.stderr
    assert "a resume starts from step 0: no checkpoint yet" in res.stderr, res.stderr
    assert runs.read_status(out / "early")["timesteps"] == 0 and runs.resume_point(out / "early") == 0


def test_sigterm_inside_a_checkpoint_write_waits_for_it_and_the_resume_goes_on_from_it(tmp_path):
    out = tmp_path / "runs"
    res = run_cli("train", "--backend", "mujoco", "--steps", "300", "--out", str(out), "--name", "r", *TINY,
                  env={TERM_IN_CHECKPOINT_ENV: "100"})
    # Was: a .tmp-stepN left, no checkpoint, "consistent up to its last checkpoint", a resume from 0.
    assert res.returncode == 130, res.stderr
    run = out / "r"
    assert not list((run / "checkpoints").glob(".tmp-*"))
    ckpt = runs.latest_checkpoint(run)
    assert ckpt is not None and all((ckpt / f).is_file() for f in runs.CHECKPOINT_FILES)
    steps = runs.resume_point(run)
    assert 100 <= steps < 200
    status = runs.read_status(run)
    assert status["state"] == "interrupted" and status["timesteps"] == steps == status["steps_reached"]
    assert f"a resume starts from step {steps} (its last checkpoint)" in res.stderr, res.stderr
    res = run_cli("train", "--resume", str(run), "--no-progress")
    assert res.returncode == 0, res.stderr
    assert runs.read_status(run)["state"] == "finished"
    with open(run / "progress.csv", newline="") as fh:
        assert_gap_free(list(csv.DictReader(fh)), 300)


# -- 4. crafted files: a message naming the file, not a traceback ---------------------------

def test_a_deeply_nested_policy_json_is_refused_with_a_message(finished_run, tmp_path):
    run = copy_run(finished_run, tmp_path / "r")
    (run / "policy.json").write_text("[" * 200_000 + "]" * 200_000)
    res = run_cli("eval", str(run), "--episodes", "1", "--out", str(tmp_path / "e"))
    assert res.returncode == 2, res.stderr
    assert "policy.json" in res.stderr and "nested" in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_an_npy_header_claiming_a_trillion_elements_is_refused_before_allocating(finished_run, tmp_path):
    from biped_bench.agents.policy import PolicyFileError, load_policy

    run = copy_run(finished_run, tmp_path / "r")
    with zipfile.ZipFile(run / "policy.npz") as zf:
        entries = {n: zf.read(n) for n in zf.namelist()}
    name = sorted(entries)[0]
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f4", "fortran_order": False, "shape": (10 ** 12,)})
    entries[name] = header.getvalue()  # the magic and a header, no data
    blob = io.BytesIO()
    with zipfile.ZipFile(blob, "w", zipfile.ZIP_STORED) as zf:
        for n, data in entries.items():
            zf.writestr(n, data)
    (run / "policy.npz").write_bytes(blob.getvalue())
    description = json.loads((run / "policy.json").read_text())
    description["weights"]["sha256"] = hashlib.sha256(blob.getvalue()).hexdigest()  # the hash matches
    (run / "policy.json").write_text(json.dumps(description))
    # Was: MemoryError, numpy allocating 4 TB for the header's shape.
    with pytest.raises(PolicyFileError, match=r"policy\.npz: array .* has shape \(1000000000000,\) in its header"):
        load_policy(run)


def test_status_refuses_a_nan_in_status_json_naming_the_file(finished_run, tmp_path):
    run = copy_run(finished_run, tmp_path / "r")
    status = (run / "status.json").read_text()
    (run / "status.json").write_text(status.replace('"timesteps": 300', '"timesteps": NaN', 1))
    assert "NaN" in (run / "status.json").read_text()
    res = run_cli("status", str(run))
    # Was: a traceback (int(NaN)). An unreadable run is a row naming its file and fault; the rest go on.
    assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
    assert "1 unreadable" in res.stdout
    # The table wraps a long path: the row itself, as --json gives it, names the file.
    (row,) = json.loads(run_cli("status", str(run), "--json").stdout)["runs"]
    assert row["state"] == "unreadable" and f"{run / 'status.json'}: NaN is not a JSON number" in row["error"], row
