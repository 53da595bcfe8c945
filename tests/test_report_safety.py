"""``biped-bench report`` reads only regular files inside its folder, and links its figures.

A manifest.json is data from wherever the folder came from: an absolute path, a ``..``, a
symlink (to a file, or a symlinked folder on the way) in it must be refused, said so, and
never read; none of the bytes of such a file may reach report.md or report.html.
"""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import pytest

from biped_bench.experiments.publishing.report import report
from biped_bench.store.io import finish_out_dir, write_json
from tests.test_curves_report import fake_check, invoke, tiny_png

SECRET = b"SECRET-OUTSIDE-BYTES-7f3a9c"


def secret_png(tag: str) -> bytes:
    """A PNG (so that --embed would take it) carrying a marker that must never be copied."""
    return tiny_png() + SECRET + tag.encode()


def hostile_folder(tmp_path: Path) -> tuple[Path, Path, list[bytes]]:
    """results/ with a good check result whose manifest also lists hostile entries, and the
    files outside that they point to; returns (results, outside, secrets)."""
    results, outside = tmp_path / "results", tmp_path / "outside"
    outside.mkdir()
    (outside / "sub").mkdir()
    secrets = [secret_png("file"), secret_png("symlink"), secret_png("parent")]
    (tmp_path / "results_sibling.png").write_bytes(secrets[0])  # what "../../results_sibling.png" names
    (outside / "target.png").write_bytes(secrets[1])
    (outside / "sub" / "inner.png").write_bytes(secrets[2])
    fake_check(results / "check")
    check = results / "check"
    (check / "outside.png").symlink_to(outside / "target.png")  # a file symlinked out
    (check / "figs").symlink_to(outside / "sub", target_is_directory=True)  # a folder symlinked out
    manifest = json.loads((check / "manifest.json").read_text())
    manifest["files"] += ["/etc/hostname", "../../results_sibling.png", "outside.png", "figs/inner.png"]
    write_json(check / "manifest.json", manifest)
    return results, outside, secrets


def outputs(*pages: Path) -> bytes:
    return b"".join(p.read_bytes() for p in pages)


def assert_no_bytes_of(data: bytes, secrets: list[bytes]) -> None:
    for s in secrets:
        assert SECRET not in data
        assert base64.b64encode(s) not in data
        # Any aligned base64 window of the marker would show an embedding too.
        for k in range(3):
            assert base64.b64encode(s[k:]).rstrip(b"=")[-32:-4] not in data  # the tail: the marker


def img_sources(page: str) -> list[str]:
    return re.findall(r'<img src="([^"]*)"', page)


@pytest.mark.parametrize("embed", [False, True], ids=["link", "embed"])
def test_hostile_manifest_entries_are_refused_and_never_read(tmp_path, capsys, embed):
    results, outside, secrets = hostile_folder(tmp_path)
    host = Path("/etc/hostname").read_bytes() if Path("/etc/hostname").is_file() else b""
    res = report(results, tmp_path / "pages", embed=embed)
    md, page = res["md"].read_text(), res["html"].read_text()
    stderr = capsys.readouterr().err
    expected = [
        "check/manifest.json lists '/etc/hostname', which is an absolute path; not read",
        "check/manifest.json lists '../../results_sibling.png', which has a '..' component; not read",
        "check/manifest.json lists 'outside.png', which is a symlink; not read",
        "check/manifest.json lists 'figs/inner.png', which is inside a symlinked folder (check/figs); not read",
    ]
    assert res["refused"] == expected
    for text in expected:
        assert f"warning: {text}" in stderr
        assert f"**refused, not read:** {text}" in md
        assert f"<li><b>refused, not read:</b> {text.replace(chr(39), '&#x27;')}</li>" in page
    assert "4 entries refused" in md
    # The good figure is there, and only it.
    sources = img_sources(page)
    assert len(sources) == 1
    if embed:
        assert sources[0] == "data:image/png;base64," + base64.b64encode(tiny_png()).decode()
    else:
        assert sources[0] == "../results/check/replay.png"
        assert (tmp_path / "pages" / sources[0]).resolve() == (results / "check" / "replay.png").resolve()
    assert "](../results/check/replay.png)" in md
    assert md.count("![") == 1
    data = outputs(res["md"], res["html"])
    assert_no_bytes_of(data, secrets)
    if len(host.strip()) >= 6:  # a name short enough to occur by chance proves nothing
        assert base64.b64encode(host) not in data
    # The folder itself is unchanged: the pages went to --out.
    assert not (results / "report.md").exists() and not (results / "report.html").exists()


def test_symlinked_manifest_config_and_outside_runs_are_refused(tmp_path, capsys):
    results, outside, secrets = hostile_folder(tmp_path)
    # A manifest that is a symlink to one outside (listing an outside file by a relative name).
    (outside / "evil").mkdir()
    (outside / "evil" / "stolen.png").write_bytes(secrets[1])
    finish_out_dir(outside / "evil", "biped-bench evil " + SECRET.decode(), [outside / "evil" / "stolen.png"])
    (results / "evil").mkdir()
    (results / "evil" / "manifest.json").symlink_to(outside / "evil" / "manifest.json")
    (results / "evil" / "stolen.png").symlink_to(outside / "evil" / "stolen.png")
    # A run folder inside whose config.json is a symlink out; a run outside that a curves
    # manifest lists by its absolute path.
    run = results / "runs" / "r0"
    run.mkdir(parents=True)
    (outside / "config.json").write_text(json.dumps({"train": {"backend": SECRET.decode()}}))
    (run / "config.json").symlink_to(outside / "config.json")
    write_json(run / "status.json", {"state": "finished"})
    far = outside / "far-run"
    far.mkdir()
    write_json(far / "config.json", {"train": {"backend": SECRET.decode()}, "versions": {}})
    write_json(far / "status.json", {"state": "finished"})
    curves = results / "curves"
    curves.mkdir()
    finish_out_dir(curves, "biped-bench curves", [], {"runs": [str(far.resolve())]})

    res = report(results)
    md, page = (results / "report.md").read_text(), (results / "report.html").read_text()
    stderr = capsys.readouterr().err
    for text in ("evil/manifest.json is a symlink; not read",
                 "runs/r0/config.json is a symlink; not read",
                 f"curves/manifest.json lists 1 run folder outside {results} (or through a symlink), not read: "
                 f"{far.resolve()}"):
        assert any(r.startswith(text) for r in res["refused"]), (text, res["refused"])
        assert f"warning: {text}" in stderr and text in md
    assert "Runs: not in this folder" in md  # neither run counts: one is refused, one outside
    assert_no_bytes_of(outputs(res["md"], res["html"]), secrets)
    assert SECRET.decode() not in md and SECRET.decode() not in page
    assert img_sources(page) == ["check/replay.png"]  # the pages sit in the folder: links from there
    assert (results / img_sources(page)[0]).read_bytes() == tiny_png()


def test_embed_refuses_a_png_name_that_is_no_png(tmp_path, capsys):
    results = tmp_path / "results"
    fake_check(results / "check")
    (results / "check" / "replay.png").write_bytes(b"not an image at all " + SECRET)
    res = report(results, embed=True)
    assert res["refused"] == ["check/replay.png is not a PNG image; not embedded"]
    assert SECRET not in outputs(res["md"], res["html"]) and img_sources(res["html"].read_text()) == []
    assert "warning: check/replay.png is not a PNG image" in capsys.readouterr().err


def test_report_command_links_by_default_and_embeds_when_asked(tmp_path):
    results, _, secrets = hostile_folder(tmp_path)
    size = (results / "check" / "replay.png").stat().st_size
    code, stdout, stderr = invoke("report", str(results), "--out", str(results))
    assert code == 0, stdout + stderr
    page = (results / "report.html").read_text()
    assert img_sources(page) == ["check/replay.png"] and "base64" not in page
    assert "warning: check/manifest.json lists '/etc/hostname', which is an absolute path; not read" in stderr
    assert "warning: check/manifest.json lists 'outside.png', which is a symlink; not read" in stderr
    linked_size = len(page)
    code, stdout, stderr = invoke("report", str(results), "--embed", "--out", str(tmp_path / "mail"))
    assert code == 0, stdout + stderr
    mailed = (tmp_path / "mail" / "report.html").read_text()
    assert img_sources(mailed) == ["data:image/png;base64," + base64.b64encode(tiny_png()).decode()]
    assert len(mailed) > linked_size + size  # the figure's bytes, in base64, are inside
    assert_no_bytes_of(outputs(tmp_path / "mail" / "report.html", tmp_path / "mail" / "report.md"), secrets)


def test_bench_json_is_shown_and_a_symlinked_or_broken_one_is_not_read(tmp_path, capsys):
    """The bench's wall-clock comes from bench.json inside the folder: shown when it is a regular
    file, refused when it is a symlink out (its bytes never reach the pages), and said to be
    unreadable when it is broken."""
    results, outside = tmp_path / "results", tmp_path / "outside"
    fake_check(results / "check")
    outside.mkdir()
    sessions = [{"started_utc": "2026-12-16T10:00:00Z", "wall_s": 5400.0, "timings_s": {"sweep": 5300.0},
                 "ended": "interrupted"},
                {"started_utc": "2026-12-17T09:00:00Z", "wall_s": 1800.0, "timings_s": {"sweep": 1700.0, "report": 3.0},
                 "ended": "finished"}]
    write_json(results / "bench.json", {"plan": "full", "algo": "ddpg", "preset": "paper-jax", "seeds": "0-9",
                                        "steps": 250000, "total_s": 7200.0, "sessions": sessions})
    md = report(results)["md"].read_text()
    assert "2.00 h of wall-clock in all, over 2 sessions" in md and "| 1 | 2026-12-16T10:00:00Z | 90.0 |" in md

    (results / "bench.json").unlink()
    write_json(outside / "bench.json", {"total_s": 1.0, "sessions": [], "plan": SECRET.decode()})
    (results / "bench.json").symlink_to(outside / "bench.json")
    res = report(results)
    assert any("bench.json is a symlink" in r for r in res["refused"])
    assert SECRET not in outputs(res["md"], res["html"]) and "Wall-clock (bench)" not in res["md"].read_text()

    (results / "bench.json").unlink()
    (results / "bench.json").write_text('{"sessions": [')
    assert "bench.json cannot be read (JSONDecodeError)" in report(results)["md"].read_text()

    # One written before sessions were recorded is its one session.
    write_json(results / "bench.json", {"plan": "full", "timings_s": {"sweep": 3000.0}, "total_s": 3600.0})
    assert "1.00 h of wall-clock in all, over 1 session " in report(results)["md"].read_text()
