"""``review`` and ``demo``: serve a session in the browser review UI."""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path
from typing import Any

import click
from click.core import ParameterSource

from drotrack_annotate.cli.app import main
from drotrack_annotate.project import is_project
from drotrack_annotate.errors import InputError, SourceError
from drotrack_annotate.params import DEFAULT_PRESET

#: Where the sample clip lives in a checkout (the package is installed editable from it).
SAMPLE_DIR = Path(__file__).resolve().parent.parent.parent / "sample_data"
_VIDEO_EXT = {".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v"}


def demo_session_dir() -> Path:
    """The per-user place of the demo session: ``$XDG_DATA_HOME/drotrack-annotate/demo.session``."""
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "drotrack-annotate" / "demo.session"


def find_sample(sample_dir: Path = SAMPLE_DIR) -> tuple[Path, Path]:
    """The sample clip (a video file or a frame folder) and its ``sample_gt.txt``."""
    gt = sample_dir / "sample_gt.txt"
    if not gt.is_file():
        raise SourceError(f"{gt}: sample ground truth not found (is this a full checkout?)")
    videos = sorted(p for p in sample_dir.iterdir() if p.suffix.lower() in _VIDEO_EXT)
    folders = sorted(p for p in sample_dir.iterdir() if p.is_dir() and not p.name.startswith("."))
    if videos:
        return videos[0], gt
    if folders:
        return folders[0], gt
    raise SourceError(f"{sample_dir}: no sample clip (video file or frame folder) found")


def _serve(session: Any, *, host: str, port: int, strict_port: bool, reviewer: str | None,
           token: str | None, where: Path, no_token: bool = False,
           attach: Any = None) -> None:
    """Serve until Ctrl-C (or SIGTERM), then save and close the session (``attach(app)``:
    before serving, e.g. review PROJECT's session list, which may replace the session)."""
    from drotrack_annotate.ui.app import ReviewApp, is_loopback

    if not is_loopback(host):
        click.echo(
            f"warning: listening on {host}: anyone who can reach this machine and has the URL "
            "(token included) can edit this session; the traffic is not encrypted.",
            err=True,
        )
    app = ReviewApp(session, host=host, port=port, reviewer=reviewer, token=token,
                    no_token=no_token, strict_port=strict_port)
    detach = attach(app) if attach is not None else None
    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        # First Ctrl-C (or SIGTERM from a service manager): stop serving, then save. A second
        # Ctrl-C interrupts for real, should saving ever hang.
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)

    old_int = signal.signal(signal.SIGINT, on_signal)
    old_term = signal.signal(signal.SIGTERM, on_signal)
    try:
        app.start()
        if app.requested_port and app.port != app.requested_port:
            click.echo(f"port {app.requested_port} is busy; using {app.port}", err=True)
        who = app.reviewer if app.reviewer_given else f"{app.reviewer}-<tab> (one reviewer per browser tab)"
        click.echo(f"Reviewing {where} ({len(session)} frames) as {who}")
        click.echo(f"Open {app.url}")
        click.echo("Ctrl-C saves and exits.")
        while not stop.wait(0.5):
            pass
    finally:
        try:
            app.stop()
            if detach is not None:
                detach()
            app.session.close()  # saves: journal folded into annotations.mcap
        finally:
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)
    click.echo(f"Saved {Path(app.session.root) if attach is not None else where}")


def _open_session(path: Path) -> Any:
    from drotrack_annotate.session import Session

    return Session.open(path)


@main.command("review")
@click.argument("session", type=click.Path(path_type=Path))
@click.option("--port", type=click.IntRange(0, 65535), default=8080, show_default=True,
              help="TCP port (0: any free port). A busy port given here is an error.")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on. Beyond loopback the traffic is not encrypted.")
@click.option("--reviewer", help="Your name, recorded with every edit in every tab (default: the "
              "OS user name tagged per browser tab, so each tab has its own undo).")
@click.option("--token", envvar="DROTRACK_ANNOTATE_TOKEN",
              help="Access token clients must present (default: the session's own random token, "
              "kept in SESSION/.review-token and printed in the URL). Also read from "
              "$DROTRACK_ANNOTATE_TOKEN (not shown by ps).")
@click.option("--no-token", is_flag=True,
              help="No access token (loopback only): any local user's program can then connect.")
def review_cmd(session: Path, port: int, host: str, reviewer: str | None, token: str | None,
               no_token: bool) -> None:
    """Serve SESSION in the browser review UI; prints the URL to open.

    Draw the object's box on a frame, track forward, then step through, accept or correct
    proposals; several reviewers can work at once in separate browsers.

    \b
    Examples:
      drotrack-annotate review clip.session
      drotrack-annotate review clip.session --reviewer ana --port 8090
      drotrack-annotate review clip.session --host 0.0.0.0

    The printed URL carries the session's access token: open it as printed. Pages of other
    origins, and requests naming another host (DNS rebinding), are refused.
    """
    from drotrack_annotate.ui.access import is_loopback

    if no_token and token is not None:
        raise InputError("give either --token or --no-token, not both")
    if no_token and not is_loopback(host):
        raise InputError(f"--no-token is only allowed on loopback; {host} needs the access token")
    if is_project(session):  # a project: its session list in the UI, the next to review open
        from drotrack_annotate.cli.cmd_project import review_project

        return review_project(session, _serve, host=host, port=port, reviewer=reviewer, token=token,
                              no_token=no_token)
    ctx = click.get_current_context()
    strict = ctx.get_parameter_source("port") is ParameterSource.COMMANDLINE
    s = _open_session(session)
    try:
        _serve(s, host=host, port=port, strict_port=strict, reviewer=reviewer, token=token,
               where=session, no_token=no_token)
    except BaseException:
        s.close()
        raise


@main.command("demo")
@click.option("--session", "session_dir", type=click.Path(path_type=Path),
              help="Where to put the demo session (default: ~/.local/share/drotrack-annotate/demo.session).")
@click.option("--port", type=click.IntRange(0, 65535), default=8080, show_default=True,
              help="TCP port (0: any free port).")
@click.option("--preset", default=DEFAULT_PRESET, show_default=True, help="Tracker preset for the proposals.")
@click.option("--reviewer", help="Your name, recorded with every edit (default: the OS user name).")
@click.option("--fresh", is_flag=True, help="Rebuild the demo session from the sample clip.")
@click.option("--no-serve", is_flag=True, help="Prepare the session and exit (no browser UI).")
@click.option("-q", "--quiet", is_flag=True, help="No progress bar.")
def demo_cmd(session_dir: Path | None, port: int, preset: str, reviewer: str | None, fresh: bool,
             no_serve: bool, quiet: bool) -> None:
    """Ingest the sample clip, propose boxes from its first ground-truth box, and serve the UI.

    The session is created once (see --session) and reused on later runs.

    \b
    Example:
      drotrack-annotate demo
    """
    from drotrack_annotate import boxio
    from drotrack_annotate.cli.cmd_ingest import progress_bar
    from drotrack_annotate.ingest import ingest
    from drotrack_annotate.params import preset as get_preset

    get_preset(preset)  # a bad name fails before any work
    where = session_dir or demo_session_dir()
    clip, gt = find_sample()
    if fresh or not (where / "frames.mcap").is_file():
        where.parent.mkdir(parents=True, exist_ok=True)
        click.echo(f"Ingesting {clip} into {where}")
        bar, update = progress_bar(0, quiet, "ingest")
        try:
            ingest(clip, where, force=True, discard_labels=True, progress=update)  # --fresh asks for it
        finally:
            bar.close()
    s = _open_session(where)
    try:
        if not s.tracks():
            boxes = boxio.read_boxes(gt)
            first = next(((i, b) for i, b in enumerate(boxes) if b is not None), None)
            if first is None:
                raise InputError(f"{gt}: no box in the sample ground truth")
            i0, box = first
            tid = s.add_track(label="object", reviewer=reviewer)
            s.set_box(tid, i0, box, reviewer)
            click.echo(f"Tracking from frame {i0} with preset {preset}")
            bar, update = progress_bar(len(s) - i0, quiet, "track")
            try:
                s.retrack(tid, i0, preset=preset, direction="forward", progress=update)
            finally:
                bar.close()
        if no_serve:
            s.close()
            click.echo(f"Demo session ready: {where}")
            return
        strict = click.get_current_context().get_parameter_source("port") is ParameterSource.COMMANDLINE
        _serve(s, host="127.0.0.1", port=port, strict_port=strict, reviewer=reviewer, token=None,
               where=where)
    except BaseException:
        s.close()
        raise

