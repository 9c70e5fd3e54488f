"""Commands are imported when used: ``info`` must not pay for the tracker, the export formats
or viser, and the name -> module map must match what the modules register."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import click

from drotrack_annotate.cli import main
from drotrack_annotate.cli.app import COMMAND_MODULES
from conftest import REPO


def test_the_command_map_matches_what_each_module_registers() -> None:
    for module in sorted(set(COMMAND_MODULES.values())):
        importlib.import_module(f"drotrack_annotate.cli.{module}")
    assert set(main.commands) == set(COMMAND_MODULES)
    for name, cmd in main.commands.items():
        assert cmd.callback is not None
        assert cmd.callback.__module__ == f"drotrack_annotate.cli.{COMMAND_MODULES[name]}", name
    ctx = click.Context(main)
    assert main.list_commands(ctx) == sorted(COMMAND_MODULES)


def test_info_loads_neither_the_tracker_nor_the_ui(tmp_path) -> None:
    """A fresh interpreter runs `info --help` through the real entry point and lists what it
    imported: the tracker engines, viser and the export formats stay out."""
    code = (
        "import sys, json\n"
        "from drotrack_annotate.cli import main\n"
        "try:\n    main(['info', '--help'])\nexcept SystemExit:\n    pass\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith(('drotrack_annotate', 'viser', 'torch')))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    mods = json.loads(out.stdout.strip().splitlines()[-1])
    assert "drotrack_annotate.cli.cmd_ingest" in mods  # the command itself did load
    for heavy in ("drotrack_annotate.cli.cmd_review", "drotrack_annotate.tracker.engines", "viser", "torch",
                  "drotrack_annotate.export"):
        assert heavy not in mods, f"`info` imported {heavy}"
