"""`track SESSION --replace-imported`: proposals replace imported ground truth only when asked.

A session ingested with `--gt` whose ground truth is wrong on frames 10-19 (shifted 15 px), as
imported labels from another tool often are; then `track` through the CLI with and without
the flag, the labels read back from the session files.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest
from click.testing import CliRunner

from drotrack_annotate import boxio
from drotrack_annotate.cli import main
from drotrack_annotate.session import Session
from drotrack_annotate.store.runs import read_run
from drotrack_annotate.types import Box, BoxSource
from tests.sessionkit import moving_square

N = 30
WRONG = range(10, 20)


@pytest.fixture()
def imported(tmp_path: Path) -> tuple[Path, list[Box | None]]:
    frames, truth = moving_square(N)
    folder = tmp_path / "clip"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"{i + 1:04d}.jpg"), f)
    gt: list[Box | None] = [Box(b.x + 15, b.y, b.w, b.h) if i in WRONG else b for i, b in enumerate(truth)]
    boxio.write_boxes(tmp_path / "gt.txt", gt)  # 1-based on disk, like UAV123 / OTB files
    root = tmp_path / "clip.session"
    r = CliRunner().invoke(main, ["ingest", str(folder), "--gt", str(tmp_path / "gt.txt"), "-o", str(root), "-q"])
    assert r.exit_code == 0, r.output
    with Session.open(root, read_only=True, autosave_s=None) as s:
        (t,) = s.tracks()
        assert all(lab.source is BoxSource.IMPORTED for lab in s.labels(t.track_id))
    return root, gt


def _track(root: Path, *flags: str) -> None:
    r = CliRunner().invoke(main, ["track", str(root), "--track", "1", "--from", "0", "--preset", "angular", *flags])
    assert r.exit_code == 0, r.output


def _run_boxes(root: Path) -> dict[int, Box | None]:
    (path,) = sorted((root / "runs").glob("*.mcap"))
    run = read_run(path)
    return {f: (None if p.get("box") is None else Box(*p["box"])) for f, p in run.proposals.items()}


def test_without_the_flag_the_imported_boxes_stay(imported) -> None:
    root, gt = imported
    _track(root)
    with Session.open(root, read_only=True, autosave_s=None) as s:
        labs = s.labels(1)
        assert [lab.source for lab in labs] == [BoxSource.IMPORTED] * N
        assert [lab.box for lab in labs] == gt, "every imported box kept exactly, the wrong ones too"
        assert s.summary()["tracks"][0]["imported"] == N
    assert len(_run_boxes(root)) == N - 1, "the proposals are in the run for `queue` to compare"


def test_with_the_flag_the_proposals_replace_them(imported) -> None:
    root, gt = imported
    _track(root, "--replace-imported")
    proposed = _run_boxes(root)
    assert sorted(proposed) == list(range(1, N))
    with Session.open(root, autosave_s=None) as s:
        labs = s.labels(1)
        assert labs[0].source is BoxSource.IMPORTED and labs[0].box == gt[0], "the start frame keeps its box"
        for lab in labs[1:]:
            assert lab.source is BoxSource.PROPOSAL and lab.run_id is not None
            assert lab.box is not None and lab.box.as_tuple() == pytest.approx(proposed[lab.frame].as_tuple(), abs=1e-6)
        # The tracker followed the real square, not the shifted imported boxes.
        assert all(abs(labs[f].box.x - (gt[f].x - 15)) < 4 for f in WRONG)
        assert s.summary()["tracks"][0]["imported"] == 1
        # One undoable edit: undo brings every imported box back.
        assert s.undo()
        assert [lab.box for lab in s.labels(1)] == gt
        assert all(lab.source is BoxSource.IMPORTED for lab in s.labels(1))
