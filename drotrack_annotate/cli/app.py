"""The Click group and the one place where library errors become one-line messages."""

from __future__ import annotations

import sys

import click

from drotrack_annotate import __version__
from drotrack_annotate.errors import DroTrackError


class _Group(click.Group):
    """Turns every :class:`DroTrackError` (and OSError, Ctrl-C) into one line and exit != 0."""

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
