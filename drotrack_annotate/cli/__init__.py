"""Thin Click commands over the library; each module registers its commands on ``main``.

One module per area of the tool (``cmd_ingest``: ingest, info; ``cmd_track``: track;
``cmd_session``: queue and the session side of track; ``cmd_eval``: eval, bench;
``cmd_export``: export, import; ``cmd_review``: review, demo). They are imported when their
command is used (``app.COMMAND_MODULES``), not here.
"""

from drotrack_annotate.cli.app import main

__all__ = ["main"]
