"""The Click group and the one place where library errors become one-line messages."""

from __future__ import annotations

import importlib
import sys

import click

from drotrack_annotate import __version__
from drotrack_annotate.errors import DroTrackError


#: Which module registers each command. A command's module (and what it imports: the tracker,
#: OpenCV's video I/O, the export formats, viser) is imported only when that command runs or
#: ``--help`` lists it, so ``info`` does not pay for ``review``'s imports (tests/test_cli_lazy.py
#: checks this map against what the modules register).
COMMAND_MODULES: dict[str, str] = {
    "ingest": "cmd_ingest", "info": "cmd_ingest",
    "track": "cmd_track",
    "queue": "cmd_session",
    "eval": "cmd_eval", "bench": "cmd_eval",
    "export": "cmd_export", "import": "cmd_export",
    "review": "cmd_review", "demo": "cmd_review",
}


class _Group(click.Group):
    """Turns every :class:`DroTrackError` (and OSError, Ctrl-C) into one line and exit != 0;
    loads each command's module on first use."""

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        module = COMMAND_MODULES.get(cmd_name)
        if module is not None and cmd_name not in self.commands:
            importlib.import_module(f"drotrack_annotate.cli.{module}")  # registers it on ``main``
        return super().get_command(ctx, cmd_name)

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(COMMAND_MODULES))

    def invoke(self, ctx: click.Context):  # type: ignore[override]
        try:
            return super().invoke(ctx)
        except DroTrackError as e:
            raise click.ClickException(str(e)) from None
        except OSError as e:
            # Disk full, permission denied, ...: name the file and the problem, no traceback.
            where = f"{e.filename}: " if getattr(e, "filename", None) else ""
            raise click.ClickException(f"{where}{e.strerror or e}") from None
        except KeyboardInterrupt:
            click.echo("interrupted", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="drotrack-annotate")
def main() -> None:
    """Semi-automatic labelling of drone video with the DroTrack tracker.

    Ingest a video into a session, track an object through it, review and correct the
    proposals in the browser, and export ground truth.
    """
