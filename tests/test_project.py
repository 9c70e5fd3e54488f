"""Projects (issue 15): a dataset as many sessions; ingest / info / track / queue / export on it,
serially, on an embedded Ray and on a real two-node Ray cluster; resume after a killed job.

Datasets are synthetic (exact ground truth, drotrack_annotate.synth) written in each layout
datasets.py reads; the exports are read back by the got10k toolkit's loaders where they are
generic (DTB70, GOT-10k) and by our own dataset reader otherwise.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from drotrack_annotate import boxio, synth
from drotrack_annotate.cli import main
from drotrack_annotate.datasets import load_dataset
from drotrack_annotate.project import read_manifest, session_path
from drotrack_annotate.session import Session
from drotrack_annotate.store.frames import FrameStore, read_imported_gt

REPO = Path(__file__).resolve().parent.parent
PRESET = "angular"  # the fastest DroTrack variant: the tests are about the project, not the tracker


def run(*args: object) -> "click.testing.Result":  # type: ignore[name-defined]  # noqa: F821
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def cli(*args: object, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    """The real command in a fresh interpreter (what a user runs; Ray tests need a clean process)."""
    p = subprocess.run([sys.executable, "-m", "drotrack_annotate", *map(str, args)], capture_output=True,
                       text=True, timeout=timeout, env=_env())
    if check:
        assert p.returncode == 0, p.stdout + p.stderr
    return p


def _env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [env.get("PYTHONPATH")])])
    return env


# -- synthetic datasets in every layout ------------------------------------------------------
def _seq(n: int, seed: int) -> synth.SyntheticSequence:
    return synth.make_small(n, seed=seed)


def write_folder_dataset(root: Path, lengths: list[int], no_gt: int = 0) -> Path:
    """``<seq>/img/000001.jpg`` + ``<seq>/<seq>.txt`` (the shared data's layout)."""
    for k, n in enumerate(lengths):
        s = _seq(n, k)
        d = root / f"seq{k}"
        synth.write_folder(iter(s), d / "img", ext=".jpg")
        boxio.write_boxes(d / f"seq{k}.txt", s.boxes)
    for k in range(no_gt):
        synth.write_folder(iter(_seq(10, 50 + k)), root / f"raw{k}", ext=".jpg")
    return root


def write_layout(root: Path, layout: str) -> dict[str, list]:
    """Two short sequences in ``layout``; returns name -> ground truth (None = absent)."""
    truth: dict[str, list] = {}
    for k, name in enumerate(["alpha", "bravo"]):
        s = _seq(8 + 2 * k, 10 + k)
        gt: list = list(s.boxes)
        if layout == "otb":
            d = root / name
            synth.write_folder(iter(s), d / "img", ext=".jpg", digits=4)
            boxio.write_boxes(d / "groundtruth_rect.txt", gt)
        elif layout == "got10k":
            d = root / name
            synth.write_folder(iter(s), d, ext=".jpg", digits=8)
            boxio.write_boxes(d / "groundtruth.txt", gt)
            absence = [0] * len(gt)
            absence[3] = 1
            (d / "absence.label").write_text("".join(f"{a}\n" for a in absence))
            (d / "cover.label").write_text("".join(f"{0 if a else 8}\n" for a in absence))
            gt[3] = None
        elif layout == "lasot":
            name = f"car-{k + 1}"
            d = root / "car" / name
            synth.write_folder(iter(s), d / "img", ext=".jpg", digits=8)
            boxio.write_boxes(d / "groundtruth.txt", gt)
            occ = [0] * len(gt)
            occ[2] = 1
            (d / "full_occlusion.txt").write_text(",".join(map(str, occ)))
            (d / "out_of_view.txt").write_text(",".join("0" for _ in gt))
            gt[2] = None
        elif layout == "uav123":
            synth.write_folder(iter(s), root / "data_seq" / "UAV123" / name, ext=".jpg")
            (root / "anno" / "UAV123").mkdir(parents=True, exist_ok=True)
            boxio.write_boxes(root / "anno" / "UAV123" / f"{name}.txt", gt)
        elif layout == "video":
            root.mkdir(parents=True, exist_ok=True)
            synth.write_video(iter(s), root / f"{name}.avi", fourcc="MJPG")
            if k == 0:
                boxio.write_boxes(root / f"{name}_gt.txt", gt)
            else:
                gt = None  # a video without ground truth: a clip to label from scratch
        truth[name] = gt
    return truth


def _close(a, b) -> bool:  # noqa: ANN001
    if a is None or b is None:
        return a is None and b is None
    return bool(np.allclose(a.as_tuple(), b.as_tuple(), atol=1e-3))


@pytest.mark.parametrize("layout", ["otb", "got10k", "lasot", "uav123", "video"])
def test_ingest_project_reads_every_layout(tmp_path: Path, layout: str) -> None:
    truth = write_layout(tmp_path / "ds", layout)
    r = run("ingest", tmp_path / "ds", "-o", tmp_path / "p", "--project", "-q")
    assert r.exit_code == 0, r.output
    m = read_manifest(tmp_path / "p")
    assert [e.name for e in m.sessions] == list(truth)
    for e in m.sessions:
        gt = truth[e.name]
        with FrameStore.open(session_path(tmp_path / "p", e.name)) as fs:
            assert len(fs) == e.frames == (len(gt) if gt is not None else 10)
        stored = read_imported_gt(session_path(tmp_path / "p", e.name))
        assert e.gt == (gt is not None)
        if gt is None:
            assert stored is None
        else:
            want = [None if b is None else boxio.parse_boxes(boxio.format_box(b))[0] for b in gt]
            assert all(_close(a, b) for a, b in zip(stored, want, strict=True))


def test_ingest_project_refuses_bad_input(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    r = run("ingest", tmp_path / "empty", "-o", tmp_path / "p", "--project")
    assert r.exit_code != 0 and "Error:" in r.output and "no clips" in r.output
    write_folder_dataset(tmp_path / "ds", [6])
    assert run("ingest", tmp_path / "ds", "-o", tmp_path / "p", "--project", "-q").exit_code == 0
    r = run("ingest", tmp_path / "ds", "-o", tmp_path / "p", "--project")
    assert r.exit_code != 0 and "--resume" in r.output
    r = run("ingest", tmp_path / "ds" / "seq0" / "img", "-o", tmp_path / "s", "--workers", "2")
    assert r.exit_code != 0 and "need --project" in r.output
    # A clip whose ground truth does not match its frames fails alone; the others are ingested.
    write_folder_dataset(tmp_path / "ds2", [6, 7])
    (tmp_path / "ds2" / "seq1" / "seq1.txt").write_text("1,1,5,5\n")
    r = run("ingest", tmp_path / "ds2", "-o", tmp_path / "p2", "--project", "-q")
    assert r.exit_code != 0 and "seq1" in r.output
    # A dataset with a sequence's frames missing is an error, not a project without that clip.
    write_layout(tmp_path / "uav", "uav123")
    shutil.rmtree(tmp_path / "uav" / "data_seq" / "UAV123" / "bravo")
    r = run("ingest", tmp_path / "uav", "-o", tmp_path / "p3", "--project", "-q")
    assert r.exit_code != 0 and "bravo" in r.output and not (tmp_path / "p3").exists()
    # A dataset's frame list (UAV123) is checked like a folder: a frame of another size fails
    # that session, with the file named; the other session is ingested.
    write_layout(tmp_path / "uav2", "uav123")
    odd = sorted((tmp_path / "uav2" / "data_seq" / "UAV123" / "alpha").glob("*.jpg"))[2]
    cv2.imwrite(str(odd), np.zeros((20, 30, 3), np.uint8))
    r = run("ingest", tmp_path / "uav2", "-o", tmp_path / "p4", "--project", "-q")
    assert r.exit_code != 0 and "mixed frame sizes" in r.output and odd.name in r.output, r.output
    assert [e.status for e in read_manifest(tmp_path / "p4").sessions] == ["failed", "ingested"]


# -- the serial workflow on one project -------------------------------------------------------
@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_folder_dataset(tmp_path_factory.mktemp("ds") / "ds", [30, 24, 20], no_gt=1)


@pytest.fixture(scope="module")
def ingested(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An untouched ingested project (copy it before changing it)."""
    p = tmp_path_factory.mktemp("proj") / "p"
    r = run("ingest", dataset, "-o", p, "--project", "-q")
    assert r.exit_code == 0, r.output
    return p


@pytest.fixture(scope="module")
def tracked(ingested: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("tracked") / "p"
    shutil.copytree(ingested, p)
    boxes = p.parent / "boxes.txt"
    boxes.write_text("raw0 41,31,30,20   # the clip without ground truth\n")
    r = run("track", p, "--preset", PRESET, "--boxes", boxes, "--quiet")
    assert r.exit_code == 0, r.output
    return p


def proposals(project: Path) -> dict[str, list]:
    """Every session's proposals, exactly (boxes, state, confidence, status) per frame."""
    out = {}
    for e in read_manifest(project).sessions:
        with Session.open(session_path(project, e.name), read_only=True, autosave_s=None) as s:
            out[e.name] = [
                (t.track_id, f, None if p.box is None else p.box.as_tuple(), p.state, p.confidence, p.status)
                for t in s.tracks() for f in range(len(s)) if (p := s.proposal(t.track_id, f)) is not None
            ]
    return out


def test_info_project_table_and_json(tracked: Path) -> None:
    r = run("info", tracked, "--json")
    d = json.loads(r.output)
    rows = {s["name"]: s for s in d["sessions"]}
    assert list(rows) == ["seq0", "seq1", "seq2", "raw0"]
    assert [rows[n]["frames"] for n in rows] == [30, 24, 20, 10]
    assert all(rows[n]["tracks"] == 1 and rows[n]["reviewed"] in (0, 1) for n in rows)
    # Pre-labelling proposed every frame after the first box, also under imported ground truth.
    assert [rows[n]["proposed"] for n in rows] == [29, 23, 19, 9]
    assert all(set(s) >= {"name", "frames", "tracks", "reviewed", "proposed", "queue"} for s in d["sessions"])
    table = run("info", tracked).output.splitlines()
    assert table[1].split() == ["session", "status", "frames", "tracks", "proposed", "reviewed", "queue"]
    assert table[2].split()[:4] == ["seq0", "tracked", "30", "1"]
    assert table[-1].split()[:4] == ["total", "4", "sessions", "84"]


def test_track_project_proposes_from_first_boxes(tracked: Path) -> None:
    with Session.open(session_path(tracked, "raw0"), read_only=True, autosave_s=None) as s:
        assert s.keyframes(1) == [0]
        assert s.label(1, 0).box.as_tuple() == (40.0, 30.0, 30.0, 20.0)  # 1-based in the file
    with Session.open(session_path(tracked, "seq0"), read_only=True, autosave_s=None) as s:
        (t,) = s.tracks()
        assert len(s.runs(1)) == 1 and s.runs(1)[0].preset == PRESET
    assert {e.status for e in read_manifest(tracked).sessions} == {"tracked"}


def test_track_project_bad_boxes_file(ingested: Path, tmp_path: Path) -> None:
    p = tmp_path / "p"
    shutil.copytree(ingested, p)
    bad = tmp_path / "b.txt"
    bad.write_text("nosuchclip 1,1,5,5\n")
    r = run("track", p, "--boxes", bad)
    assert r.exit_code != 0 and "--boxes: no session named nosuchclip" in r.output
    bad.write_text("raw0 1,1,0,5\n")
    r = run("track", p, "--boxes", bad)
    assert r.exit_code != 0 and "Error:" in r.output and "b.txt:1" in r.output
    # A cluster address nothing listens on: one line at once (Ray itself would retry for minutes).
    r = run("track", p, "--ray-address", f"127.0.0.1:{_free_port()}")
    assert r.exit_code != 0 and "nothing answers there" in r.output
    # Without a box for the clip that has no ground truth: the others are tracked, it is named.
    r = run("track", p, "--preset", PRESET, "--quiet")
    assert r.exit_code != 0 and "1 of 4 sessions not tracked: raw0: no ground truth or box" in r.output
    assert [e.status for e in read_manifest(p).sessions] == ["tracked"] * 3 + ["ingested"]
    # Export skips (and names) the session nobody has labelled yet.
    r = CliRunner().invoke(main, ["export", str(p), "--format", "got10k", "-o", str(tmp_path / "g" / "val")])
    assert r.exit_code == 0 and "raw0: no track yet" in r.output
    assert (tmp_path / "g" / "val" / "list.txt").read_text().split() == ["seq0", "seq1", "seq2"]


def test_queue_project_merges_the_sessions_queues(tracked: Path) -> None:
    got = json.loads(run("queue", tracked, "-n", "1000", "--json").output)
    want = []
    for order, e in enumerate(read_manifest(tracked).sessions):
        for it in json.loads(run("queue", session_path(tracked, e.name), "-n", "1000", "--json").output):
            want.append((-it["score"], order, it["track"], it["frame"], e.name))
    want.sort()
    assert [(g["session"], g["frame"]) for g in got] == [(w[4], w[3]) for w in want]
    assert len({g["session"] for g in got}) > 1
    top = json.loads(run("queue", tracked, "-n", "3", "--json").output)
    assert top == got[:3]
    assert run("queue", tracked, "-n", "3").output.splitlines()[0].split()[:3] == ["rank", "session", "track"]


def _session_boxes(project: Path, name: str) -> list:
    with Session.open(session_path(project, name), read_only=True, autosave_s=None) as s:
        return [lab.box for lab in s.labels(1)]


def _jpeg(project: Path, name: str, i: int) -> bytes:
    with FrameStore.open(session_path(project, name)) as fs:
        return fs.jpeg(i)


def _same_boxes(a: np.ndarray, boxes: list) -> None:
    for row, b in zip(a, boxes, strict=True):
        if b is None:
            assert np.all(np.isnan(row)) or row[2] <= 0
        else:
            assert np.allclose(row, [b.x + 1, b.y + 1, b.w, b.h], atol=1e-3)


def test_export_project_layouts_read_back(tracked: Path, tmp_path: Path) -> None:
    from got10k.datasets import DTB70, GOT10k

    names = [e.name for e in read_manifest(tracked).sessions]
    # OTB / DTB70: one sequence folder per session; the toolkit's DTB70 loader reads them.
    assert run("export", tracked, "--format", "dtb70", "-o", tmp_path / "dtb").exit_code == 0
    ds = DTB70(str(tmp_path / "dtb"))
    assert sorted(ds.seq_names) == sorted(names)
    for k, name in enumerate(ds.seq_names):
        files, anno = ds[k]
        _same_boxes(anno, _session_boxes(tracked, name))
        assert Path(files[0]).read_bytes() == _jpeg(tracked, name, 0)
    # GOT-10k: <split>/<seq>/ + <split>/list.txt, read by the toolkit as that split.
    assert run("export", tracked, "--format", "got10k", "-o", tmp_path / "g" / "val").exit_code == 0
    ds = GOT10k(str(tmp_path / "g"), subset="val")
    assert ds.seq_names == names
    for k, name in enumerate(names):
        files, anno = ds[k]
        assert len(files) == len(anno) == len(_session_boxes(tracked, name))
        _same_boxes(anno, _session_boxes(tracked, name))
    # UAV123 (anno/ + data_seq/) and LaSOT (class folders): read back as datasets.
    for fmt in ("uav123", "lasot"):
        out = tmp_path / fmt
        assert run("export", tracked, "--format", fmt, "-o", out).exit_code == 0
        seqs = load_dataset(out)
        assert {s.layout for s in seqs} == {fmt} and len(seqs) == 4
        assert sorted(len(s) for s in seqs) == sorted(len(_session_boxes(tracked, n)) for n in names)
    seqs = {s.name: s for s in load_dataset(tmp_path / "uav123")}
    for name in names:
        assert all(_close(a, b) for a, b in zip(seqs[name].gt, _session_boxes(tracked, name), strict=True))
        assert seqs[name].frame_paths[0].read_bytes() == _jpeg(tracked, name, 0)
    assert sorted(p.name for p in (tmp_path / "lasot" / "object").iterdir()) == [f"object-{k}" for k in (1, 2, 3, 4)]
    # MOT: train/<seq>/ with gt/gt.txt and img1/.
    assert run("export", tracked, "--format", "mot", "-o", tmp_path / "mot").exit_code == 0
    from drotrack_annotate.export import read_tracks

    for name in names:
        seq = tmp_path / "mot" / "train" / name
        assert (seq / "img1" / "000001.jpg").read_bytes() == _jpeg(tracked, name, 0)
        (t,) = read_tracks("mot", seq).tracks
        got = {lab.frame: lab.box for lab in t.labels}
        assert all(_close(got.get(i), b) for i, b in enumerate(_session_boxes(tracked, name)))
    r = run("export", tracked, "--format", "mot", "-o", tmp_path / "mot")
    assert r.exit_code != 0 and "--force" in r.output


def test_single_session_commands_do_not_import_ray(tracked: Path, tmp_path: Path) -> None:
    shutil.copytree(tracked, tmp_path / "p")
    code = (
        "import sys\n"
        "import drotrack_annotate.cli as c\n"
        "assert 'ray' not in sys.modules, 'import'\n"
        "for args in (['info', sys.argv[1]], ['info', sys.argv[2]], ['queue', sys.argv[2]],\n"
        "             ['track', sys.argv[3], '--workers', '1', '--resume', '--preset', 'angular', '--quiet']):\n"
        "    try:\n"
        "        c.main(args)\n"
        "    except SystemExit as e:\n"
        "        assert e.code in (0, None), (args, e.code)\n"
        "    assert 'ray' not in sys.modules, args\n"
    )
    p = subprocess.run([sys.executable, "-c", code, str(session_path(tracked, "seq0")), str(tracked), str(tmp_path / "p")],
                       capture_output=True, text=True, env=_env(), timeout=300)
    assert p.returncode == 0, p.stderr


# -- resume after a killed job ---------------------------------------------------------------
def _kill_after_first_session(args: list[str]) -> str:
    """Start the job, wait for its first finished-session line (an observable point), SIGKILL it."""
    p = subprocess.Popen([sys.executable, "-m", "drotrack_annotate", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.DEVNULL, text=True, env=_env())
    try:
        first = p.stdout.readline()  # type: ignore[union-attr]
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == -signal.SIGKILL, "the job ended before it was killed"
    return first


@pytest.fixture(scope="module")
def long_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_folder_dataset(tmp_path_factory.mktemp("lds") / "ds", [20, 90, 90, 90])


def test_ingest_resume_after_kill(long_dataset: Path, tmp_path: Path) -> None:
    ref = tmp_path / "ref"
    cli("ingest", long_dataset, "-o", ref, "--project", "-q")
    p = tmp_path / "p"
    first = _kill_after_first_session(["ingest", str(long_dataset), "-o", str(p), "--project", "-q"])
    assert first.startswith("seq0:")
    m = read_manifest(p)
    assert m.sessions[0].status == "ingested" and "pending" in {e.status for e in m.sessions}
    r = cli("ingest", long_dataset, "-o", p, "--project", "--resume", "-q")
    assert "seq0: already ingested" in r.stdout
    assert [e.status for e in read_manifest(p).sessions] == ["ingested"] * 4
    assert not [q for q in (p / "sessions").iterdir() if q.name.startswith(".")]  # no half-built session left
    for e in read_manifest(ref).sessions:
        with FrameStore.open(session_path(ref, e.name)) as a, FrameStore.open(session_path(p, e.name)) as b:
            assert len(a) == len(b) and all(a.jpeg(i) == b.jpeg(i) for i in range(len(a)))
        assert read_imported_gt(session_path(ref, e.name)) == read_imported_gt(session_path(p, e.name))


def test_track_resume_after_kill(long_dataset: Path, tmp_path: Path) -> None:
    base = tmp_path / "base"
    cli("ingest", long_dataset, "-o", base, "--project", "-q")
    ref, p = tmp_path / "ref", tmp_path / "p"
    shutil.copytree(base, ref)
    shutil.copytree(base, p)
    cli("track", ref, "--preset", PRESET, "--quiet")
    first = _kill_after_first_session(["track", str(p), "--preset", PRESET, "--quiet"])
    assert first.startswith("seq0: track 1:")
    statuses = [e.status for e in read_manifest(p).sessions]
    assert statuses[0] == "tracked" and "ingested" in statuses
    r = cli("track", p, "--preset", PRESET, "--quiet", "--resume")
    assert "seq0: already tracked" in r.stdout
    assert r.stdout.count("already tracked") < 4
    assert proposals(p) == proposals(ref)
    with Session.open(session_path(p, "seq0"), read_only=True, autosave_s=None) as s:
        assert len(s.runs(1)) == 1  # not tracked twice
    r = cli("track", p, "--preset", PRESET, "--quiet", "--resume")
    assert r.stdout.count("already tracked") == 4


# -- Ray: embedded, and a real two-node cluster ----------------------------------------------
@pytest.mark.slow
def test_workers_on_embedded_ray_equal_the_serial_path(dataset: Path, ingested: Path, tracked: Path,
                                                       tmp_path: Path) -> None:
    # ingest: the same frames and ground truth as the serial ingest
    p = tmp_path / "p"
    r = cli("ingest", dataset, "-o", p, "--project", "--workers", "2", "-q")
    assert "ray" not in r.stderr.lower() or "Error" not in r.stderr
    for e in read_manifest(ingested).sessions:
        with FrameStore.open(session_path(ingested, e.name)) as a, FrameStore.open(session_path(p, e.name)) as b:
            assert [a.jpeg(i) for i in range(len(a))] == [b.jpeg(i) for i in range(len(b))]
        assert read_imported_gt(session_path(ingested, e.name)) == read_imported_gt(session_path(p, e.name))
    assert read_manifest(p).sessions == read_manifest(ingested).sessions
    # track: bit-for-bit the serial proposals
    (tmp_path / "boxes.txt").write_text("raw0 41,31,30,20\n")
    cli("track", p, "--preset", PRESET, "--boxes", tmp_path / "boxes.txt", "--workers", "2", "--quiet")
    assert proposals(p) == proposals(tracked)
    # bench: the pairs on two workers give the serial bench's boxes and figures
    args = ["bench", dataset, "-t", "drotrack-angular,drotrack-fcm", "--max-frames", "12", "--quiet", "--force"]
    cli(*args, "-o", tmp_path / "b1")
    cli(*args, "-o", tmp_path / "b2", "--workers", "2")
    files = sorted(q.relative_to(tmp_path / "b1") for q in (tmp_path / "b1" / "results").rglob("*.txt"))
    assert len(files) == 2 * 3
    assert all((tmp_path / "b1" / f).read_bytes() == (tmp_path / "b2" / f).read_bytes() for f in files)
    j1, j2 = (json.loads((tmp_path / b / "results.json").read_text()) for b in ("b1", "b2"))
    strip = lambda d: {k: {m: v for m, v in x.items() if "fps" not in m and "time" not in m and m != "stage_ms"} for k, x in d.items()}  # noqa: E731
    assert strip(j1["per_sequence"]) == strip(j2["per_sequence"])
    assert j1["effort"] == j2["effort"] and j1["status"] == j2["status"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _sessions_pids(sids: set[int]) -> dict[int, str]:
    """pid -> command of every process in the given sessions (the Ray processes a command
    started: ``start_new_session`` puts them all in the session of its process)."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            fields = stat[stat.rindex(")") + 2:].split()  # after "(comm) ": state ppid pgrp session
            if int(fields[3]) in sids:
                out[int(d.name)] = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")[:300]
        except (OSError, ValueError, IndexError):
            continue
    return out


def _proc_addr(hexaddr: str) -> tuple[str, int]:
    """/proc/net/tcp's ``0100007F:1F90`` as ("127.0.0.1", 8080) (tcp6: 4 little-endian words)."""
    ip, port = hexaddr.split(":")
    raw = bytes.fromhex(ip)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1]), int(port, 16)
    return socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))), int(port, 16)


def listening_sockets(pids: dict[int, str]) -> list[tuple[int, str, str, int]]:
    """(pid, command, address, port) of every listening TCP socket the processes hold."""
    listen: dict[str, tuple[str, int]] = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with __import__("contextlib").suppress(FileNotFoundError):
            for line in Path(table).read_text().splitlines()[1:]:
                f = line.split()
                if f[3] == "0A":  # TCP_LISTEN
                    listen[f[9]] = _proc_addr(f[1])
    out = []
    for pid, cmd in pids.items():
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:[") and target[8:-1] in listen:
                out.append((pid, cmd, *listen[target[8:-1]]))
    return out


def _loopback(ip: str) -> bool:
    a = __import__("ipaddress").ip_address(ip)
    return a.is_loopback or bool(getattr(a, "ipv4_mapped", None) and a.ipv4_mapped.is_loopback)


@dataclasses.dataclass(frozen=True)
class RayCluster:
    address: str
    sids: frozenset[int]  # the sessions of its `ray start` processes (and of all they started)


@pytest.fixture
def ray_cluster() -> "Iterator[RayCluster]":
    """A head and a second node, separate ``ray start`` processes on this machine, every port
    on loopback (the recipe of docs/SCALING.md): the head in Ray's single-machine mode on
    127.0.0.1 (Ray binds its servers to loopback only for exactly that node address), the
    second node joining ``LOCALHOST:PORT`` without --node-ip-address, so that it takes its
    address from the route to the head: 127.0.0.1. (Multi-node mode rewrites the spellings
    ``127.0.0.1`` and ``localhost`` to the machine's network address; not the upper-case one.)"""
    ray = Path(sys.executable).with_name("ray")
    port = _free_port()
    tmp = tempfile.mkdtemp(prefix="rayt", dir="/tmp")  # short: Ray's unix sockets live under it
    common = ["--num-cpus=1", f"--temp-dir={tmp}", "--object-store-memory=100000000", "--disable-usage-stats", "--block"]
    procs: list[subprocess.Popen] = []
    try:
        for extra, single in ((["--head", f"--port={port}", "--node-ip-address=127.0.0.1", "--include-dashboard=false"], "0"),
                              ([f"--address=LOCALHOST:{port}"], "1")):
            p = subprocess.Popen([str(ray), "start", *extra, *common], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                 text=True, env=_env(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=single), start_new_session=True)
            procs.append(p)
            # A node that cannot reach the head retries for ever: give up after two minutes.
            watchdog = threading.Timer(120, lambda pid=p.pid: os.killpg(pid, signal.SIGTERM))
            watchdog.start()
            lines = []
            for line in p.stdout:  # type: ignore[union-attr]
                lines.append(line)
                if "Ray runtime started" in line:
                    break
            else:
                pytest.fail(f"ray start {extra[0]} exited: rc {p.wait()}: {''.join(lines[-5:])}")
            watchdog.cancel()
        address = f"127.0.0.1:{port}"
        code = ("import ray, sys, time\nray.init(address=sys.argv[1], logging_level='ERROR')\n"
                "while sum(n['Alive'] for n in ray.nodes()) < 2: time.sleep(0.2)\n"
                "print(sorted(n['NodeManagerAddress'] for n in ray.nodes() if n['Alive']))\n")
        out = subprocess.run([sys.executable, "-c", code, address], capture_output=True, text=True,
                             env=_env(RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0"), timeout=120)
        assert out.stdout.strip() == "['127.0.0.1', '127.0.0.1']", out.stdout + out.stderr
        yield RayCluster(address, frozenset(p.pid for p in procs))
    finally:
        for p in reversed(procs):  # only the processes this fixture started (their groups)
            with __import__("contextlib").suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        shutil.rmtree(tmp, ignore_errors=True)


@pytest.mark.slow
def test_ray_cluster_and_embedded_ray_listen_on_loopback_only(ray_cluster: RayCluster) -> None:
    # The test's cluster: every listening socket of every process of both nodes.
    pids = _sessions_pids(set(ray_cluster.sids))
    socks = listening_sockets(pids)
    port = int(ray_cluster.address.rsplit(":", 1)[1])
    assert any(p == port for _, _, _, p in socks), socks  # the head's GCS is among them: not vacuous
    assert len({pid for pid, cmd, _, _ in socks if "raylet" in cmd}) == 2, socks  # both nodes
    assert all(_loopback(ip) for _, _, ip, _ in socks), [s for s in socks if not _loopback(s[2])]
    # Embedded Ray as `--workers 2` starts it, with a task run (a worker process up).
    code = ("import sys\nfrom drotrack_annotate.parallel import start_ray\nray = start_ray(2, None)\n"
            "ray.get(ray.remote(lambda: 1).remote())\nprint('up', flush=True)\nsys.stdin.readline()\nray.shutdown()\n")
    p = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                         env=_env(), start_new_session=True)
    try:
        assert p.stdout.readline().strip() == "up"  # type: ignore[union-attr]
        socks = listening_sockets(_sessions_pids({p.pid}))
        assert any("gcs_server" in cmd for _, cmd, _, _ in socks) and any("raylet" in c for _, c, _, _ in socks), socks
        assert any("ray::" in cmd for _, cmd, _, _ in socks), socks  # the worker's own server
        assert all(_loopback(ip) for _, _, ip, _ in socks), [s for s in socks if not _loopback(s[2])]
    finally:
        p.communicate("\n", timeout=120)
    assert p.returncode == 0


@pytest.mark.slow
def test_project_job_on_a_two_node_ray_cluster(dataset: Path, ingested: Path, tracked: Path, tmp_path: Path,
                                               ray_cluster: RayCluster) -> None:
    p = tmp_path / "p"
    cli("ingest", dataset, "-o", p, "--project", "--ray-address", ray_cluster.address, "-q")
    assert read_manifest(p).sessions == read_manifest(ingested).sessions
    (tmp_path / "boxes.txt").write_text("raw0 41,31,30,20\n")
    r = cli("track", p, "--preset", PRESET, "--boxes", tmp_path / "boxes.txt", "--ray-address", ray_cluster.address, "--quiet")
    assert "4 of 4 sessions pre-labelled" in r.stdout
    assert proposals(p) == proposals(tracked)


def test_review_project_opens_the_next_session_to_review(tracked: Path, tmp_path: Path) -> None:
    from drotrack_annotate.cli.cmd_project import review_pick
    from drotrack_annotate.project import next_to_review, session_rows

    p = tmp_path / "p"
    shutil.copytree(tracked, p)
    rows = session_rows(p)
    assert rows[0].queue  # seq0's proposals disagree with its imported boxes somewhere
    assert review_pick(p) == session_path(p, "seq0")
    # Once seq0's queued frames are accepted, the next session with a queue comes first.
    with Session.open(session_path(p, "seq0"), autosave_s=None) as s:
        # Accepted frames become keyframes, which can queue the frames between them (a proposal
        # that disagrees with the interpolation): the reviewer goes on until nothing is left.
        for _ in range(5):
            items = s.queue(None, n=None)
            if not items:
                break
            for it in items:
                s.accept(it.track_id, it.frame, reviewer="t")
    rows = session_rows(p)
    assert rows[0].queue == 0 and next_to_review(rows).name == next(r.name for r in rows if r.queue)


def test_bench_pairs_reuse_a_tracker_per_process_and_rebuild_after_a_crash(monkeypatch: pytest.MonkeyPatch) -> None:
    """A worker builds each tracker once for its pairs (as the serial bench does), a fresh one
    after a crash, and closes what it kept at the end of the job."""
    from collections import namedtuple

    import drotrack_annotate.bench_parallel as bp

    built: list = []
    closed: list = []

    class Fake:
        def __init__(self, name: str) -> None:
            self.name = name
            built.append(self)

        def close(self) -> None:
            closed.append(self)

    def ope(trk, seq, valid_only=False):  # noqa: ANN001, ANN202
        if seq.name == "s2":
            raise RuntimeError("boom")
        return f"{trk.name}/{seq.name}"

    monkeypatch.setattr(bp, "make_tracker", lambda name, **kw: Fake(name))
    monkeypatch.setattr(bp, "run_ope", ope)
    monkeypatch.setattr(bp, "_BUILT", {})
    seq = namedtuple("seq", "name")
    got = [bp.run_pair(t, seq(s), effort=False) for t, s in (("a", "s1"), ("b", "s1"), ("a", "s2"), ("a", "s3"), ("b", "s3"))]
    assert [p.status for p in got] == ["ok", "ok", "failed: s2: RuntimeError: boom", "ok", "ok"]
    assert [p.run for p in got if p.run] == ["a/s1", "b/s1", "a/s3", "b/s3"]
    assert [t.name for t in built] == ["a", "b", "a"] and closed == [built[0]]  # a rebuilt after its crash
    bp.close_built()
    assert sorted(map(id, closed)) == sorted(map(id, built)) and not bp._BUILT
