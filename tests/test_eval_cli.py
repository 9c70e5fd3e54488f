"""`eval` and `bench` through Click's CliRunner, on hand-made files and 20 frames of real footage."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from drotrack_annotate.cli import main


def _write(p: Path, rows: list[str]) -> Path:
    p.write_text("".join(r + "\n" for r in rows))
    return p


def test_eval_json_hand_computed(tmp_path: Path) -> None:
    gt = _write(tmp_path / "gt.txt", ["11,21,10,10", "11,21,10,10", "NaN,NaN,NaN,NaN", "11,21,10,10"])
    res = _write(tmp_path / "res.txt", ["11,21,10,10", "16,21,10,10", "11,21,10,10", "NaN,NaN,NaN,NaN"])
    r = CliRunner().invoke(main, ["eval", str(res), str(gt), "--json"])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["frames"] == 4 and d["lost_frames"] == 1
    # frame 0 IoU 1, frame 1 IoU 1/3, frame 2 gt absent (0 in pysot mode), frame 3 lost (0)
    assert d["mean_iou"] == pytest.approx((1 + 1 / 3) / 4)
    # P@20: frames 0, 1 hit, frame 2 counts as hit (pysot), frame 3 lost
    assert d["precision_20"] == pytest.approx(3 / 4) and d["precision_100"] == pytest.approx(3 / 4)
    assert d["mean_center_error"] == pytest.approx(2.5)
    # AUC: frame 0 passes "IoU > tau" for the 20 thresholds below 1, frame 1 (IoU 1/3) for
    # tau = 0 .. 0.30 (7), frames 2 and 3 for none: (20 + 7) / (21 * 4).
    assert d["auc"] == pytest.approx(27 / 84)
    # Normalised precision at 0.2: frame 0 (0) and frame 2 (no gt) hit; frame 1 is 5 px off a
    # 10 px wide box (0.5) and frame 3 lost: 2 / 4.
    assert d["norm_precision"] == pytest.approx(0.5)
    v = json.loads(CliRunner().invoke(main, ["eval", str(res), str(gt), "--json", "--valid-only"]).output)
    assert v["frames"] == 3 and v["mean_iou"] == pytest.approx((1 + 1 / 3) / 3)
    table = CliRunner().invoke(main, ["eval", str(res), str(gt)])
    assert table.exit_code == 0 and "AUC" in table.output


def test_eval_errors_are_one_line(tmp_path: Path) -> None:
    gt = _write(tmp_path / "gt.txt", ["1,1,10,10"] * 3)
    res = _write(tmp_path / "res.txt", ["1,1,10,10"] * 2)
    r = CliRunner().invoke(main, ["eval", str(res), str(gt)])
    assert r.exit_code != 0 and "res.txt has 2 lines but" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["eval", str(tmp_path / "missing.txt"), str(gt)])
    assert r.exit_code != 0 and "missing.txt: no such file" in r.output
    bad = _write(tmp_path / "bad.txt", ["1,1,ten,10"] * 3)
    r = CliRunner().invoke(main, ["eval", str(bad), str(gt)])
    assert r.exit_code != 0 and "not a number" in r.output


def test_bench_two_real_sequences(tmp_path: Path, shared_data: Path, nanotrack_dir: Path) -> None:
    out = tmp_path / "out"
    args = ["bench", str(shared_data), "--trackers", "drotrack-angular,nano,csrt", "--max-frames", "20",
            "-o", str(out), "--nano-models", str(nanotrack_dir), "--contrib-python", str(tmp_path / "no-python")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    # paper-style table with both sequences, the effort table, CSRT reported unavailable (not zero)
    assert "P@100" in r.output and "Dist." in r.output and "Gull2" in r.output and "wakeboard10" in r.output
    assert "keyframes+interp" in r.output
    assert "csrt: unavailable" in r.output
    for name in ("success.png", "precision.png", "results.csv", "results.json", "report.txt"):
        assert (out / name).stat().st_size > 0
    assert (out / "success.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader((out / "results.csv").open()))
    by = {(row["tracker"], row["sequence"]): row for row in rows}
    assert by[("csrt", "*")]["status"].startswith("unavailable")
    assert int(by[("nano", "Gull2")]["frames"]) == 20
    doc = json.loads((out / "results.json").read_text())
    assert set(doc["mean"]) == {"drotrack-angular", "nano"} and "interpolation" in doc["effort"]
    assert doc["mean"]["nano"]["fps"] > 0
    # The figures against an independent derivation (got10k's IoU, the OTB success rule
    # "IoU > tau" over tau = 0, 0.05, ..., 1), from the results files bench wrote.
    got = pytest.importorskip("got10k.utils.metrics")
    aucs = []
    seqs = sorted(k.split("/", 1)[1] for k in doc["per_sequence"] if k.startswith("nano/"))
    assert {"Gull2", "wakeboard10"} <= set(seqs)
    for seq in seqs:
        res = np.loadtxt(out / "results" / "nano" / f"{seq}.txt", delimiter=",", ndmin=2)
        ref = np.loadtxt(shared_data / seq / f"{seq}.txt", delimiter=",", ndmin=2)[:20]
        ious = np.nan_to_num(got.rect_iou(res.copy(), ref.copy()), nan=0.0)
        auc = float(np.mean([(ious > tau).mean() for tau in np.linspace(0, 1, 21)]))
        assert doc["per_sequence"][f"nano/{seq}"]["auc"] == pytest.approx(auc, abs=1e-9)
        aucs.append(auc)
    assert doc["mean"]["nano"]["auc"] == pytest.approx(np.mean(aucs), abs=1e-9), "unweighted over sequences"
    assert 0.3 < doc["mean"]["nano"]["auc"] < 0.95, "NanoTrack on 20 real frames is neither lost nor perfect"
    # `eval` refuses a ground truth of another length rather than cutting it
    e = CliRunner().invoke(main, ["eval", str(out / "results" / "nano" / "Gull2.txt"),
                                  str(shared_data / "Gull2" / "Gull2.txt"), "--json"])
    assert e.exit_code != 0 and "20 lines but" in e.output  # full gt has 237 lines: refused, not cut
    # refusing to write into a non-empty folder without --force
    r2 = CliRunner().invoke(main, args)
    assert r2.exit_code != 0 and "--force" in r2.output


def test_bench_bad_input(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["bench", str(tmp_path / "nope"), "-t", "nano"])
    assert r.exit_code != 0 and "no such folder" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["bench", str(tmp_path), "-t", "foo"])
    assert r.exit_code != 0 and "unknown foo" in r.output


def test_bench_reports_a_crashing_tracker_and_keeps_the_others(tmp_path: Path) -> None:
    import cv2
    import numpy as np

    from drotrack_annotate.bench import bench, format_report
    from drotrack_annotate.datasets import load_dataset
    from drotrack_annotate.types import Box

    for name, value in (("a", 0), ("b", 255)):
        for i in range(6):
            p = tmp_path / name / "img" / f"{i + 1:04d}.png"
            p.parent.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(p), np.full((30, 40, 3), value, np.uint8))
        (tmp_path / name / f"{name}.txt").write_text("".join(f"{5 + i},5,10,10\n" for i in range(6)))
    seqs = load_dataset(tmp_path)

    class Fake:
        """Moves 1 px/frame like the target; ``crashy`` dies on bright frames (sequence b)."""

        def __init__(self, name: str) -> None:
            self.name = name
            self.last_time, self.last_confidence = 0.01, None
            self.box, self.k = Box(0, 0, 1, 1), 0

        def init(self, frame: np.ndarray, box: Box) -> None:
            self.box, self.k = box, 0

        def update(self, frame: np.ndarray) -> Box | None:
            self.k += 1
            if self.name == "crashy" and frame.mean() > 100:
                raise RuntimeError("worker crashed (killed by signal 11)")
            return Box(self.box.x + self.k, self.box.y, 10, 10)

        def close(self) -> None:
            pass

    res = bench(seqs, ["good", "crashy"], make=Fake)
    assert res.status["good"] == "ok" and res.mean["good"].frames == 12
    assert res.mean["good"].auc == pytest.approx(20 / 21) and res.mean["good"].fps == pytest.approx(100)
    assert res.status["crashy"].startswith("failed: b: RuntimeError")
    assert ("crashy", "a") in res.runs and ("crashy", "b") not in res.runs and "crashy" not in res.mean
    text = format_report(res)
    assert "crashy: failed: b: RuntimeError: worker crashed" in text


def test_bench_on_a_session_with_imported_gt(tmp_path: Path, shared_data: Path) -> None:
    """A session ingested with --gt is a dataset too: frames from frames.mcap, gt imported."""
    frames_mod = pytest.importorskip("drotrack_annotate.store.frames")
    from drotrack_annotate.boxio import read_boxes

    seq_dir = shared_data / "wakeboard10"
    jpegs = [p.read_bytes() for p in sorted((seq_dir / "img").iterdir())[:12]]
    gt = read_boxes(seq_dir / "wakeboard10.txt")[:12]
    sess = tmp_path / "wb.session"
    sess.mkdir()
    frames_mod.write_frames(sess / "frames.mcap", jpegs, fps=10, width=1280, height=720, name="wakeboard10", gt=gt)
    r = CliRunner().invoke(main, ["bench", str(sess), "-t", "drotrack-angular", "--no-effort", "-q"])
    assert r.exit_code == 0, r.output
    assert "wakeboard10" in r.output and "drotrack-angular" in r.output and "Labelling effort" not in r.output


def test_bench_runs_the_tools_engine_on_a_frame_cache(tmp_path: Path) -> None:
    """``run_benchmarks.py`` decodes each sequence once (``bench.FrameCache``) and benches the
    tool's engines on it: the cache carries the sequence's frame rate to them as the sequence
    does (it once lacked ``fps``, and every DroTrack engine failed there)."""
    import cv2
    import numpy as np

    from drotrack_annotate.bench import FrameCache, bench
    from drotrack_annotate.datasets import load_dataset

    for i in range(8):
        img = np.full((60, 80, 3), 40, np.uint8)
        cv2.rectangle(img, (10 + 2 * i, 20), (25 + 2 * i, 35), (200, 220, 240), -1)
        p = tmp_path / "s" / "img" / f"{i + 1:04d}.png"
        p.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(p), img)
    (tmp_path / "s" / "s.txt").write_text("".join(f"{11 + 2 * i},21,16,16\n" for i in range(8)))
    seq = dataclasses.replace(load_dataset(tmp_path)[0], fps=5.0)
    cache = FrameCache(seq)
    assert cache.fps == 5.0 and len(cache) == 8
    res = bench([cache], ["drotrack-angular"])  # type: ignore[list-item]
    assert res.status["drotrack-angular"] == "ok", res.status
    run = res.runs[("drotrack-angular", "s")]
    assert len(run.boxes) == 8 and run.ope.precision_20 > 0.5
