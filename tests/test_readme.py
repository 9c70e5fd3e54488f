"""The README is the user's way in: it must document every command and keep its quick start true."""

from __future__ import annotations

import re

import click

from drotrack_annotate.cli import main
from conftest import REPO


def _commands() -> dict[str, click.Command]:
    """Every command, its module loaded as the CLI loads it (commands are imported lazily)."""
    ctx = click.Context(main)
    cmds = {name: main.get_command(ctx, name) for name in main.list_commands(ctx)}
    assert cmds and all(cmds.values()), f"commands that do not load: {[n for n, c in cmds.items() if c is None]}"
    return cmds  # type: ignore[return-value]


def _readme() -> str:
    return (REPO / "README.md").read_text()


def test_readme_documents_every_command() -> None:
    text = _readme()
    missing = [name for name in _commands() if not re.search(rf"drotrack-annotate {name}\b", text)]
    assert not missing, f"README has no example for: {missing}"


def test_readme_test_command_is_what_ci_runs() -> None:
    ci = (REPO / ".ci" / "run").read_text()
    text = _readme()
    # The lines that run pytest (not comments, not echo'd text): `... python -m pytest ...`.
    cmds = re.findall(r"^\s*(\S*python\S* -m pytest\b.*?)\s*$", ci, flags=re.M)
    assert cmds, ".ci/run has no `python -m pytest` line: this test would check nothing"
    for cmd in cmds:
        assert cmd in text, f"CI runs {cmd!r} but the README does not say so"


def test_every_command_has_help_with_an_example() -> None:
    for name, cmd in _commands().items():
        assert cmd.help and "Example" in cmd.help, f"`{name}` help has no example"
