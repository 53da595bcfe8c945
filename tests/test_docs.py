"""The docs tell the truth about the CLI and the repository.

(a) docs/commands.md is what docs/make_commands.py generates from the typer app today;
(b) every ``biped-bench ...`` command line in README.md and docs/ (code blocks and inline code)
    names a real command and only options that command has, and the cheap ones (``--help`` of the
    app and of every command the docs name, ``biped-bench engines``) run for real with exit 0;
(c) every relative link in README.md and docs/ points to a file that exists (and a ``#anchor``
    into a Markdown page to one of its headings);
(d) README.md stays a front door: at most 220 lines.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
GENERATED = DOCS / "commands.md"  # generated from the app itself: not a claim to check in (b)
FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.M | re.S)
INLINE = re.compile(r"`([^`\n]+(?:\n[^`\n]+)*)`")
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
BIN = Path(sys.executable).parent / "biped-bench"  # the console script the docs call
SHELL_BREAKS = {"|", "||", "&&", ";", ">", ">>", "2>&1", "&"}


def pages() -> list[Path]:
    """README.md and every Markdown page under docs/."""
    return [README, *sorted(DOCS.rglob("*.md"))]


def command_snippets(text: str) -> list[str]:
    """Every shell snippet of a page that calls biped-bench: each logical line of a fenced block
    (backslash continuations joined) and each inline code span, whitespace collapsed."""
    snippets = []
    for block in FENCE.findall(text):
        snippets += block.replace("\\\n", " ").splitlines()
    for span in INLINE.findall(FENCE.sub("", text)):
        snippets.append(re.sub(r"\s+", " ", span))
    return [s for s in snippets if re.search(r"(^|[\s/])biped-bench(\s|$)", s)]


def invocation(snippet: str) -> list[str] | None:
    """The words after ``biped-bench`` in a snippet, up to a pipe or redirection, comments cut; None
    where biped-bench is only named (no words after it)."""
    try:
        words = shlex.split(snippet, comments=True)
    except ValueError:  # an unbalanced quote: inline code that is prose, e.g. `biped-bench[drake]'`
        words = snippet.split()
    starts = [i for i, w in enumerate(words) if w == "biped-bench" or w.endswith("/biped-bench")]
    if not starts:
        return None
    rest = words[starts[0] + 1:]
    for i, word in enumerate(rest):
        if word in SHELL_BREAKS:
            rest = rest[:i]
            break
    return rest or None


def load_group():
    """The CLI's click group, as typer builds it."""
    import typer.main

    from biped_bench.cli import app

    return typer.main.get_command(app)


def problems_of(words: list[str], group) -> list[str]:
    """What is wrong with one biped-bench invocation: an unknown command or option (empty: nothing)."""
    # `eval --physics/--perturb` is prose for either option: each is checked
    options = [o for w in words if w.startswith("--") for o in w.split("=", 1)[0].split("/")]
    positional = [w for w in words if not w.startswith("-")]
    if not positional:  # `biped-bench --help`: the app's own options
        return [f"no option {o} on biped-bench itself" for o in options if o != "--help"]
    name = positional[0]
    if name.isupper():  # a placeholder, `biped-bench COMMAND --help`
        return []
    command = group.commands.get(name)
    if command is None:
        return [f"no command {name!r}"]
    known = {"--help", *(o for p in command.params for o in [*p.opts, *p.secondary_opts])}
    return [f"{name} has no option {o}" for o in options if o not in known and o != "..."]


def short_calls(text: str, names: set[str]) -> list[str]:
    """Inline code that calls a command without naming biped-bench, such as `train --backend
    pybullet,mujoco,dart`: a command's name followed by an option."""
    spans = (re.sub(r"\s+", " ", s) for s in INLINE.findall(FENCE.sub("", text)))
    return [s for s in spans if re.match(r"([\w-]+) --", s) and s.split()[0] in names]


def documented_invocations(names: set[str] = frozenset()) -> list[tuple[str, str, list[str]]]:
    """(page, snippet, words after biped-bench) for every documented call, the generated page left
    out; with the commands' ``names``, the short calls too (`train --backend ...`)."""
    found = []
    for page in pages():
        if page == GENERATED:
            continue
        text = page.read_text()
        for snippet in command_snippets(text):
            words = invocation(snippet)
            if words is not None:
                found.append((str(page.relative_to(ROOT)), snippet, words))
        for snippet in short_calls(text, set(names)):
            found.append((str(page.relative_to(ROOT)), snippet, invocation("biped-bench " + snippet) or []))
    return found


def test_commands_page_is_current():
    """(a) Regenerating docs/commands.md from today's app changes nothing."""
    done = subprocess.run([sys.executable, str(DOCS / "make_commands.py"), "--check"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]


def test_commands_page_lists_every_command_and_option():
    """The generated page has a section per command and a row per option, grouped by help panel."""
    group = load_group()
    page = GENERATED.read_text()
    for panel in ("Engines", "Training", "Comparison", "Publishing"):
        assert f"\n## {panel}\n" in page
    for name, command in group.commands.items():
        section = page.split(f"### `{name}`\n", 1)
        assert len(section) == 2, f"no section for {name}"
        body = section[1].split("\n### ", 1)[0]
        for param in command.params:
            if param.param_type_name == "option" and param.name != "help":
                assert f"`{param.opts[0]}`" in body, f"{name}: {param.opts[0]} missing"


def test_the_checker_catches_a_wrong_command_line():
    """The parser of (b) can fail: a wrong option, a wrong command and a right line."""
    group = load_group()
    assert invocation("biped-bench check --backends all,drake   # the committed run") == ["check", "--backends", "all,drake"]
    assert invocation("`biped-bench[drake]`") is None
    assert short_calls("`train --backend a,b` and `train` and `make demo --x`", {"train"}) == ["train --backend a,b"]
    assert problems_of(["eval", "RUN", "--physics/--perturb"], group) == []
    assert problems_of(["eval", "RUN", "--physics/--nope"], group) == ["eval has no option --nope"]
    assert problems_of(["check", "--no-such-option"], group) == ["check has no option --no-such-option"]
    assert problems_of(["no-such-command"], group) == ["no command 'no-such-command'"]
    assert problems_of(["transfer", "out/runs", "--episodes", "10", "--out", "out/t"], group) == []


def test_documented_command_lines_name_real_commands_and_options():
    """(b) Every biped-bench call in README.md and docs/ is one the CLI accepts, by name and option."""
    group = load_group()
    calls = documented_invocations(set(group.commands))
    assert len(calls) > 50, len(calls)  # the pages hold about a hundred: the scanner finds them
    named = {next((w for w in words if not w.startswith("-")), "") for _, _, words in calls}
    assert {"train", "eval", "transfer", "bench", "check"} <= named
    wrong = [f"{page}: {snippet!r}: {p}" for page, snippet, words in calls for p in problems_of(words, group)]
    assert not wrong, "\n".join(wrong)


def run_console_script(args: list[str]) -> subprocess.CompletedProcess:
    """One real ``biped-bench`` process, through the console script the docs name (tests/conftest.py's
    run_cli runs ``python -m biped_bench.cli``, whose usage line names python), as a pipe sees it."""
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    return subprocess.run([str(BIN), *args], cwd=ROOT, capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.slow
def test_cheap_documented_commands_run():
    """(b) The cheap calls run for real: the app's and each documented command's --help, and engines."""
    group = load_group()
    named = sorted({words[0] for _, _, words in documented_invocations()
                    if words and not words[0].startswith("-") and words[0] in group.commands})
    calls = [["--help"], ["engines"], *[[name, "--help"] for name in named]]
    with ThreadPoolExecutor(2) as pool:
        results = list(pool.map(run_console_script, calls))
    for args, done in zip(calls, results):
        assert done.returncode == 0, (args, done.stderr[-2000:])
        if args[-1] == "--help":
            assert re.search(r"Usage: biped-bench " + (re.escape(args[0]) + " " if len(args) == 2 else ""), done.stdout), args
    engines = results[1].stdout
    assert all(name in engines for name in ("pybullet", "mujoco", "dart")), engines


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def broken_links(page: Path) -> list[str]:
    """The relative links of one page whose file (or heading) does not exist."""
    text = FENCE.sub("", page.read_text())
    broken = []
    for target in LINK.findall(text):
        if re.match(r"(https?|mailto):", target):
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        if not file.exists():
            broken.append(target)
        elif anchor and file.suffix == ".md":
            headings = re.findall(r"^#+ (.+)$", FENCE.sub("", file.read_text()), re.M)
            if anchor not in {slug(h) for h in headings}:
                broken.append(target)
    return broken


@pytest.mark.parametrize("page", pages(), ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_exist(page: Path):
    """(c) Every relative link (figures included) points to a file of the repository that exists."""
    assert not broken_links(page), broken_links(page)


def test_the_link_checker_sees_a_broken_link(tmp_path: Path):
    """(c) can fail: a missing file and a missing heading are both reported."""
    (tmp_path / "a.md").write_text("# Title\n\n[x](b.md) [y](a.md#title) [z](a.md#nowhere) [w](https://x.org/q)\n")
    assert broken_links(tmp_path / "a.md") == ["b.md", "a.md#nowhere"]


def test_readme_is_a_front_door():
    """(d) README.md is at most 220 lines and links the manual's pages."""
    text = README.read_text()
    assert len(text.splitlines()) <= 220, len(text.splitlines())
    for page in ("docs/getting-started.md", "docs/env.md", "docs/engines.md", "docs/commands.md", "docs/status.md"):
        assert f"]({page}" in text, page
