"""Thin Click commands over the library; each module registers its commands on ``main``."""

from drotrack_annotate.cli.app import main

# Importing a module registers its commands on ``main``. One module per area of the tool.
from drotrack_annotate.cli import (  # noqa: E402,F401
    cmd_ingest,  # ingest, info
    cmd_track,  # track, queue
    cmd_eval,  # eval, bench
    cmd_export,  # export, import
    cmd_review,  # review, demo
    cmd_session,  # queue (+ the session side of track)
)

__all__ = ["main"]
