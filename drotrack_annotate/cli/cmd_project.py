"""The project side of ``ingest``, ``info``, ``track``, ``queue``, ``export`` and ``bench``.

The commands themselves live with their single-session versions; each calls in here with a
few lines when its argument is a project (:func:`drotrack_annotate.project.is_project`) or a
project option is given. Nothing here imports Ray: :mod:`drotrack_annotate.parallel` does,
only when a job runs on more than one worker or on a cluster.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import click

from drotrack_annotate import project as prj
from drotrack_annotate.errors import InputError
from drotrack_annotate.project import is_project  # noqa: F401  (the commands' dispatch test)

_RAY_HELP = "Ray cluster to run on (ray://HOST:10001 or HOST:6379); default: an embedded local Ray when --workers > 1."


def _job_options(f: Callable[..., Any]) -> Callable[..., Any]:
    f = click.option("--resume", is_flag=True, help="Project: skip the sessions a previous (killed) run finished.")(f)
    f = click.option("--ray-address", metavar="ADDR", default=None, help=_RAY_HELP)(f)
    f = click.option("--workers", "-j", type=click.IntRange(min=1), default=None,
                     help="Project: sessions processed in parallel: this process and N-1 Ray workers of an embedded "
                          "Ray (default 1: in this process alone); with --ray-address: Ray tasks on the cluster "
                          "(default: as many as its CPUs).")(f)
    return f


def ingest_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``ingest --project`` and its job options."""
    f = _job_options(f)
    return click.option("--project", "as_project", is_flag=True,
                        help="SOURCE is a folder of videos or a dataset root; -o is a project folder, one session per clip.")(f)


def track_options(f: Callable[..., Any]) -> Callable[..., Any]:
    """``track PROJECT``'s options."""
    f = _job_options(f)
    return click.option("--boxes", "boxes_file", type=click.Path(exists=True, dir_okay=False, path_type=Path),
                        help="Project: first-frame boxes, one 'NAME x,y,w,h' line per clip (1-based) or JSON "
                             "{name: [x,y,w,h]}; clips not in it start from their imported ground truth.")(f)


def bench_options(f: Callable[..., Any]) -> Callable[..., Any]:
    f = click.option("--ray-address", metavar="ADDR", default=None, help=_RAY_HELP)(f)
    return click.option("--workers", "-j", type=click.IntRange(min=1), default=None,
                        help="(tracker, sequence) pairs run in parallel: this process and N-1 Ray workers of an "
                             "embedded Ray (default 1: in this process alone), or Ray tasks on --ray-address.")(f)


def _workers(workers: int | None, ray_address: str | None) -> int | None:
    return workers if workers is not None else (None if ray_address else 1)


class _Bar:
    """One tqdm bar for a whole job (frames), fed by increments from any worker."""

    def __init__(self, total: int, quiet: bool, desc: str) -> None:
        from drotrack_annotate.cli.cmd_ingest import progress_bar  # (cmd_ingest imports this module)

        self.bar, self._update = progress_bar(total, quiet, desc)
        self.total = total
        self.done = 0

    def add(self, k: int) -> None:
        self.done += k
        self._update(self.done, max(self.total, self.done))

    def say(self, line: str) -> None:
        """One line per finished session on stdout (flushed: scripts and tests follow it)."""
        if self.bar.disable:
            click.echo(line)
        else:
            self.bar.write(line)

    def close(self) -> None:
        self.bar.close()


def _fail(failed: list[prj.Outcome], total: int, what: str) -> None:
    if failed:
        lines = "; ".join(f"{o.name}: {o.error}" for o in failed[:10])
        more = f" (and {len(failed) - 10} more)" if len(failed) > 10 else ""
        raise InputError(f"{len(failed)} of {total} sessions not {what}: {lines}{more}")


# -- ingest ---------------------------------------------------------------------------------
def ingest_hook(source: Path, out: Path, *, quality: int, fps: float | None, quiet: bool, gt: Path | None,
                force: bool, as_project: bool, workers: int | None, ray_address: str | None, resume: bool) -> bool:
    """Run ``ingest --project`` and return True; False when the call is a one-session ingest."""
    if not as_project:
        if workers is not None or ray_address or resume:
            raise InputError("--workers, --ray-address and --resume need --project")
        return False
    if gt is not None or force:
        raise InputError("--gt and --force are for one session; a project takes ground truth from the dataset's layout")
    clips = prj.discover(source)
    m = prj.new_project(out, source, clips, resume)
    with prj.locked(out):
        prj.write_manifest(out, m)
        prj.clean_stale(out)
        tasks = prj.ingest_tasks(out, clips, m, quality=quality, fps=fps, resume=resume)
        total = sum(t.weight for t in tasks)
        bar = _Bar(total, quiet, "ingest")
        failed: list[prj.Outcome] = []
        state = {"m": m}

        def on_result(t: Any, o: prj.Outcome | None, error: str | None) -> None:
            o = o if o is not None else prj.Outcome(t.key, False, error=error or "failed")
            e = state["m"].entry(o.name)
            if o.ok:
                e = replace(e, frames=o.frames, status=e.status if e.status == prj.TRACKED else prj.INGESTED, error="")
            else:
                e = replace(e, status=prj.FAILED, error=o.error)
                failed.append(o)
            state["m"] = state["m"].with_entry(e)
            prj.write_manifest(out, state["m"])  # after each session: a killed job's manifest is current
            note = "already ingested" if o.skipped else (f"{o.frames} frames" if o.ok else f"failed: {o.error}")
            bar.say(f"{o.name}: {note}")

        from drotrack_annotate.parallel import run_tasks

        try:
            run_tasks(tasks, on_result, workers=_workers(workers, ray_address), ray_address=ray_address, progress=bar.add)
        finally:
            bar.close()
    ok = [e for e in state["m"].sessions if e.status in (prj.INGESTED, prj.TRACKED)]
    gt = sum(e.gt for e in ok)
    click.echo(f"{out}: {len(ok)} sessions, {sum(e.frames or 0 for e in ok)} frames, {gt} with ground truth")
    _fail(failed, len(tasks), "ingested")
    return True


# -- track ----------------------------------------------------------------------------------
def track_project(project: Path, *, preset: str, label: str, boxes_file: Path | None, quiet: bool,
                  workers: int | None, ray_address: str | None, resume: bool) -> None:
    """``track PROJECT``: pre-label every ingested session."""
    boxes = prj.read_first_boxes(boxes_file) if boxes_file is not None else {}
    with prj.locked(project):
        m = prj.read_manifest(project)  # under the lock: another job may just have changed it
        tasks = prj.track_tasks(project, m, boxes=boxes, preset=preset, label=label, resume=resume)
        bar = _Bar(sum(t.weight for t in tasks), quiet, "track")
        failed: list[prj.Outcome] = []
        state = {"m": m}

        def on_result(t: Any, o: prj.Outcome | None, error: str | None) -> None:
            o = o if o is not None else prj.Outcome(t.key, False, error=error or "failed")
            e = state["m"].entry(o.name)
            if o.ok:
                e = replace(e, status=prj.TRACKED, error="")
                d = o.detail
                note = "already tracked" if o.skipped else (
                    f"track {d['track']}: {d['proposed']} proposed, {d['lost']} lost ({len(d['runs'])} run(s))")
            else:
                e = replace(e, error=o.error)
                failed.append(o)
                note = f"failed: {o.error}"
            state["m"] = state["m"].with_entry(e)
            prj.write_manifest(project, state["m"])
            bar.say(f"{o.name}: {note}")

        from drotrack_annotate.parallel import run_tasks

        try:
            run_tasks(tasks, on_result, workers=_workers(workers, ray_address), ray_address=ray_address, progress=bar.add)
        finally:
            bar.close()
    done = len(tasks) - len(failed)
    click.echo(f"{project}: {done} of {len(tasks)} sessions pre-labelled; `drotrack-annotate queue {project}` lists what to check first")
    _fail(failed, len(tasks), "tracked")


# -- info / queue ---------------------------------------------------------------------------
def info_project(project: Path, as_json: bool) -> None:
    m = prj.read_manifest(project)
    rows = prj.session_rows(project)
    if as_json:
        click.echo(json.dumps({
            "project": str(project), "name": m.name, "source": m.source, "created": m.created,
            "sessions": [{"name": r.name, "status": r.status, "frames": r.frames, "tracks": r.tracks,
                          "proposed": r.proposed, "reviewed": r.reviewed, "queue": r.queue,
                          **({"error": r.error} if r.error else {})} for r in rows],
        }))
        return
    def cell(v: object) -> str:
        return "-" if v is None else str(v)

    header = ["session", "status", "frames", "tracks", "proposed", "reviewed", "queue"]
    table = [[r.name, r.status, *(cell(v) for v in (r.frames, r.tracks, r.proposed, r.reviewed, r.queue))] for r in rows]
    tot = ["total", f"{len(rows)} sessions", *(cell(sum(getattr(r, k) or 0 for r in rows))
                                               for k in ("frames", "tracks", "proposed", "reviewed", "queue"))]
    widths = [max(len(h), *(len(t[i]) for t in [*table, tot])) for i, h in enumerate(header)]
    line = lambda cells: "  ".join(c.ljust(w) if i < 2 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    click.echo(f"project {m.name}: {len(rows)} sessions from {m.source}")
    click.echo("\n".join([line(header), *(line(t) for t in table), line(tot)]))
    for r in rows:
        if r.error:
            click.echo(f"  {r.name}: {r.error}")


def review_pick(project: Path) -> Path:
    """Print the sessions with their progress and queue, pick the next one to review
    (:func:`project.next_to_review`) and return its folder."""
    rows = prj.session_rows(project)
    pick = prj.next_to_review(rows)
    for k, r in enumerate(rows, 1):
        frames = r.frames or 0
        done = f"{r.reviewed or 0}/{frames} reviewed" if r.tracks is not None else r.status
        mark = ">" if r is pick else " "
        click.echo(f"{mark} {k:>3}. {r.name}: {done}, queue {'-' if r.queue is None else r.queue}")
    click.echo(f"Opening {pick.name}; the panel's Project folder opens the others")
    return prj.session_path(project, pick.name)


def project_token(project: Path) -> str:
    """The project's review token (``PROJECT/.review-token``, made once): the printed URL then
    stays valid whichever session the server shows, across restarts."""
    from drotrack_annotate.ui.access import new_token, read_token, store_token

    token = read_token(project)
    if token is None:
        token = new_token()
        store_token(project, token)
    return token


def review_project(project: Path, serve: Callable[..., None], *, host: str, port: int, reviewer: str | None,
                   token: str | None, no_token: bool) -> None:
    """``review PROJECT``: serve the next session to review with the project's session list
    in the UI (:mod:`drotrack_annotate.ui.project_panel`), which opens the others in place."""
    from click.core import ParameterSource

    from drotrack_annotate.session import Session

    path = review_pick(project)
    if token is None and not no_token:
        token = project_token(project)
    strict = click.get_current_context().get_parameter_source("port") is ParameterSource.COMMANDLINE

    def attach(app: Any) -> Callable[[], None]:
        from drotrack_annotate.ui.project_panel import ProjectPanel

        def opened(where: Path, s: Any) -> None:
            click.echo(f"Reviewing {where} ({len(s)} frames)")

        return ProjectPanel(app, project, on_open=opened).attach().close

    s = Session.open(path)
    try:
        serve(s, host=host, port=port, strict_port=strict, reviewer=reviewer, token=token, where=path,
              no_token=no_token, attach=attach)
    except BaseException:
        s.close()  # idempotent: a session the panel replaced is closed already
        raise


def queue_project(project: Path, count: int, as_json: bool) -> None:
    items = prj.project_queue(project, count)
    if as_json:
        click.echo(json.dumps([{"session": it.session, "track": it.track_id, "frame": it.frame, "score": it.score,
                                "reasons": list(it.reasons)} for it in items]))
        return
    if not items:
        click.echo("nothing to review: no unreviewed proposal looks suspicious")
        return
    w = max(len("session"), *(len(it.session) for it in items))
    click.echo(f"{'rank':>4}  {'session':<{w}}  {'track':>5}  {'frame':>6}  {'score':>6}  reasons")
    for k, it in enumerate(items, 1):
        click.echo(f"{k:>4}  {it.session:<{w}}  {it.track_id:>5}  {it.frame:>6}  {it.score:>6.3f}  {'; '.join(it.reasons)}")


# -- export ---------------------------------------------------------------------------------
def export_project(project: Path, fmt: str, out: Path, *, track_ids: tuple[int, ...], only_reviewed: bool,
                   decimals: int, force: bool) -> None:
    if len(track_ids) > 1:
        raise InputError("export PROJECT: give at most one --track (the same id in every session)")
    done = prj.export_project(project, fmt, out, track_id=track_ids[0] if track_ids else None,
                              reviewed_only=only_reviewed, force=force, decimals=decimals)
    unreviewed = sum(s.unreviewed_total for _, _, s in done if s is not None)
    for name, path, s in done:
        if s is None:
            click.echo(f"warning: {name}: no track yet, not exported", err=True)
            continue
        click.echo(f"{name}: {s.boxes} boxes, {s.frames} frames -> {path}")
    click.echo(f"{out}: {fmt} dataset of {sum(s is not None for _, _, s in done)} sequences with frames")
    if unreviewed and not only_reviewed:
        click.echo(f"warning: {unreviewed} frames are unreviewed tracker proposals; --only-reviewed leaves them out", err=True)


# -- bench ----------------------------------------------------------------------------------
def bench_workers(seqs: list[Any], names: list[str], *, workers: int | None, ray_address: str | None,
                  progress: Callable[[int, int, str], None] | None, per_pair: int, **kw: Any) -> Any:
    """``bench --workers N``: the pairs as tasks; ``progress`` as the serial bench calls it."""
    from drotrack_annotate.bench_parallel import bench_parallel

    total = len(seqs) * len(names) * per_pair
    done = [0]

    def step(k: int) -> None:
        done[0] += k * per_pair
        if progress is not None:
            progress(done[0], total, "")

    return bench_parallel(seqs, names, workers=_workers(workers, ray_address), ray_address=ray_address,
                          progress=step, **kw)
