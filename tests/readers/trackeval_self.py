"""Run by the readers' interpreter (.venv-readers, TrackEval installed), never by pytest.

``trackeval_self.py MOT_SEQ_FOLDER WORK``: lays out MOT_SEQ_FOLDER (our MOT export) as
TrackEval's MotChallenge2DBox expects (gt/mot_challenge/<BENCH>-train/<SEQ>/ + a seqmap),
submits the ground truth itself as the tracker's output, and prints the combined metrics
as JSON (MOTA, HOTA, IDF1, and the counts) with TrackEval's default configuration: MOT17's
class 1 (pedestrian) evaluated, classes 2, 7, 8, 12 distractors.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def main(seq_dir: Path, work: Path) -> dict:
    import trackeval

    seq = seq_dir.name
    bench, split = "DRO", "train"
    gt_root = work / "gt"
    dst = gt_root / f"{bench}-{split}" / seq
    (dst / "gt").mkdir(parents=True)
    shutil.copy(seq_dir / "gt" / "gt.txt", dst / "gt" / "gt.txt")
    shutil.copy(seq_dir / "seqinfo.ini", dst / "seqinfo.ini")
    seqmaps = gt_root / "seqmaps"
    seqmaps.mkdir()
    (seqmaps / f"{bench}-{split}.txt").write_text(f"name\n{seq}\n")
    trk = work / "trackers" / f"{bench}-{split}" / "self" / "data"
    trk.mkdir(parents=True)
    rows = []
    for line in (seq_dir / "gt" / "gt.txt").read_text().splitlines():
        f = line.split(",")
        rows.append(",".join(f[:6] + ["1", "-1", "-1", "-1"]))
    (trk / f"{seq}.txt").write_text("\n".join(rows) + "\n")
    eval_cfg = trackeval.Evaluator.get_default_eval_config()
    eval_cfg.update({"PRINT_RESULTS": False, "PRINT_CONFIG": False, "OUTPUT_SUMMARY": False,
                     "OUTPUT_DETAILED": False, "PLOT_CURVES": False, "TIME_PROGRESS": False,
                     "USE_PARALLEL": False, "DISPLAY_LESS_PROGRESS": True})
    ds_cfg = trackeval.datasets.MotChallenge2DBox.get_default_dataset_config()
    ds_cfg.update({"GT_FOLDER": str(gt_root), "TRACKERS_FOLDER": str(work / "trackers"),
                   "BENCHMARK": bench, "SPLIT_TO_EVAL": split, "TRACKERS_TO_EVAL": ["self"],
                   "SEQMAP_FOLDER": str(seqmaps), "PRINT_CONFIG": False, "DO_PREPROC": True})
    evaluator = trackeval.Evaluator(eval_cfg)
    metrics = [trackeval.metrics.HOTA(), trackeval.metrics.CLEAR(), trackeval.metrics.Identity()]
    res, _ = evaluator.evaluate([trackeval.datasets.MotChallenge2DBox(ds_cfg)], metrics)
    combined = res["MotChallenge2DBox"]["self"]["COMBINED_SEQ"]["pedestrian"]
    return {
        "MOTA": float(combined["CLEAR"]["MOTA"]),
        "HOTA": float(combined["HOTA"]["HOTA"].mean()),
        "IDF1": float(combined["Identity"]["IDF1"]),
        "gt_dets": int(combined["CLEAR"]["CLR_TP"] + combined["CLEAR"]["CLR_FN"]),
        "TP": int(combined["CLEAR"]["CLR_TP"]),
        "IDSW": int(combined["CLEAR"]["IDSW"]),
    }


if __name__ == "__main__":
    import contextlib

    with contextlib.redirect_stdout(sys.stderr):  # TrackEval prints its progress
        result = main(Path(sys.argv[1]), Path(sys.argv[2]))
    json.dump(result, sys.stdout)
