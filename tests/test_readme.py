"""The README is the user's way in: it must document every command and keep its quick start true."""

from __future__ import annotations

import re

from drotrack_annotate.cli import main
from conftest import REPO


def _readme() -> str:
    return (REPO / "README.md").read_text()


def test_readme_documents_every_command() -> None:
    text = _readme()
    missing = [name for name in main.commands if not re.search(rf"drotrack-annotate {name}\b", text)]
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
    for name, cmd in main.commands.items():
        assert cmd.help and "Example" in cmd.help, f"`{name}` help has no example"
