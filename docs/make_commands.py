"""Write docs/commands.md, the reference of every biped-bench command, from the typer app itself.

    .venv/bin/python docs/make_commands.py           # rewrite docs/commands.md
    .venv/bin/python docs/make_commands.py --check   # exit 1 (and say so) when it is stale

The page is built by click introspection of ``typer.main.get_command(biped_bench.cli.app)`` (the
click objects typer builds: typer 0.29 carries its own copy of click, so parameters are told apart
by their click attributes, ``param_type_name`` and ``is_flag``, not by isinstance), not by
scraping ``--help`` screens, so it does not depend on the terminal's width. Commands are grouped
by the help panel each registers in (Engines, Training, Comparison, Publishing), in the order
``biped-bench --help`` lists them; each has its help text and a table of its arguments and options
(name, type, default, help). ``tests/test_docs.py`` runs the check, so a changed option or help
text fails the tests until the page is regenerated.
"""

from __future__ import annotations

import argparse
import difflib
import inspect
import os
import re
import sys
from pathlib import Path
from typing import Any

PAGE = Path(__file__).resolve().parent / "commands.md"
PANELS = ("Engines", "Training", "Comparison", "Publishing")
OTHER_PANEL = "Other commands"
# Settings of the environment that some defaults read at import: cleared so that the page is the
# same on every machine and in every shell.
ENV_DEFAULTS = ("BIPED_BENCH_OUT",)


def load_group():
    """The CLI as a click group, imported with the environment-dependent settings cleared."""
    for name in ENV_DEFAULTS:
        os.environ.pop(name, None)
    import typer.main

    from biped_bench.cli import app

    group = typer.main.get_command(app)
    assert hasattr(group, "commands"), type(group)
    return group


def is_argument(param: Any) -> bool:
    """Whether a click parameter is a positional argument (not an option)."""
    return param.param_type_name == "argument"


def is_flag(param: Any) -> bool:
    """Whether a click parameter is an on/off flag."""
    return param.param_type_name == "option" and bool(getattr(param, "is_flag", False))


def arg_name(param: Any) -> str:
    """A positional argument's name as usage shows it: its metavar, or its name in capitals."""
    return str(param.metavar or param.name).upper()


def one_line(text: str | None) -> str:
    """Help text as one Markdown table cell: whitespace collapsed, pipes escaped."""
    text = re.sub(r"\s+", " ", (text or "").replace("\b", "")).strip()
    return text.replace("|", "\\|")


def paragraphs(text: str | None) -> str:
    """A command's help as Markdown paragraphs (typer's own line breaks joined, \\f cut)."""
    text = inspect.cleandoc((text or "").split("\f")[0].replace("\b", ""))
    return "\n\n".join(re.sub(r"\s+", " ", block).strip() for block in re.split(r"\n\s*\n", text) if block.strip())


def type_name(param: Any) -> str:
    """The parameter's type as ``--help`` shows it (typer's display_type, choices listed), flags as 'flag'."""
    if is_flag(param):
        return "flag"
    shown = param.display_type(None) if hasattr(param, "display_type") else getattr(param.type, "name", "")
    return shown.strip("<>").replace("|", " \\| ") + (" ..." if param.nargs == -1 else "")


def default_text(param: Any) -> str:
    """The default as it would be typed, or '' where there is none (required, or None)."""
    if param.required:
        return "required"
    default = param.default
    if callable(default):
        return "(computed)"
    if is_flag(param):
        if param.secondary_opts:
            return f"`{param.opts[0] if default else param.secondary_opts[0]}`"
        return "on" if default else "off"
    if default is None or default == () or default == []:
        return ""
    if isinstance(default, (list, tuple)):
        return ", ".join(f"`{d}`" for d in default)
    return f"`{default}`"


def param_name(param: Any) -> str:
    """How a parameter is written on the command line: its options, or its argument's name."""
    if is_argument(param):
        return arg_name(param) + (" ..." if param.nargs == -1 else "")
    names = " / ".join(f"`{o}`" for o in [*param.opts, *param.secondary_opts])
    return names


def param_rows(command: Any) -> list[str]:
    """The Markdown table rows of a command's arguments and options (hidden ones and --help left out)."""
    rows = []
    for param in command.params:
        if getattr(param, "hidden", False) or param.name == "help":
            continue
        help_text = getattr(param, "help", None)
        rows.append(f"| {param_name(param)} | {type_name(param)} | {default_text(param)} | {one_line(help_text)} |")
    return rows


def usage(name: str, command: Any) -> str:
    """The usage line: the command, [OPTIONS] and its arguments in order."""
    args = [arg_name(p) + ("..." if p.nargs == -1 else "")
            for p in command.params if is_argument(p)]
    return " ".join(["biped-bench", name, "[OPTIONS]", *args])


def command_section(name: str, command: Any) -> list[str]:
    """One command's section: heading, help, usage and its parameter table."""
    lines = [f"### `{name}`", "", paragraphs(command.help), "", f"```text\n{usage(name, command)}\n```", ""]
    rows = param_rows(command)
    if rows:
        lines += ["| argument / option | type | default | help |", "|---|---|---|---|", *rows, ""]
    return lines


def by_panel(group: Any) -> dict[str, list[tuple[str, Any]]]:
    """The group's visible commands per help panel, panels in PANELS' order, commands in the app's."""
    panels: dict[str, list[tuple[str, Any]]] = {p: [] for p in PANELS}
    for name, command in group.commands.items():
        if command.hidden:
            continue
        panel = getattr(command, "rich_help_panel", None) or OTHER_PANEL
        panels.setdefault(panel, []).append((name, command))
    return {p: cmds for p, cmds in panels.items() if cmds}


def render(group: Any) -> str:
    """The whole page."""
    panels = by_panel(group)
    lines = ["# Commands", "",
             "<!-- Generated by docs/make_commands.py from the typer app; do not edit by hand: run",
             "     .venv/bin/python docs/make_commands.py  (tests/test_docs.py checks it is current). -->", "",
             "[docs index](README.md) · [README](../README.md)", "",
             paragraphs(group.help), "",
             "`biped-bench COMMAND --help` prints the same help in the terminal.", ""]
    for panel, commands in panels.items():
        lines.append(f"- **{panel}**: " + ", ".join(f"[`{n}`](#{n})" for n, _ in commands))
    lines.append("")
    for panel, commands in panels.items():
        lines += [f"## {panel}", ""]
        for name, command in commands:
            lines += command_section(name, command)
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    """Rewrite the page, or with --check say whether it is current (exit 1 if not)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when docs/commands.md is stale; write nothing")
    args = parser.parse_args(argv)
    text = render(load_group())
    current = PAGE.read_text() if PAGE.exists() else ""
    if args.check:
        if current == text:
            return 0
        diff = difflib.unified_diff(current.splitlines(), text.splitlines(), "docs/commands.md", "generated", lineterm="", n=1)
        print("docs/commands.md is stale: run .venv/bin/python docs/make_commands.py", file=sys.stderr)
        print("\n".join(list(diff)[:60]), file=sys.stderr)
        return 1
    PAGE.write_text(text)
    print(f"wrote {PAGE.relative_to(Path.cwd()) if PAGE.is_relative_to(Path.cwd()) else PAGE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
