"""Whether two checkouts track the six shared sequences identically, frame for frame.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/check_identical.py --baseline DIR
        [--shared ../shared] [--preset angular] [--seqs Gull2,car14] [--no-queue-signals]

Runs ``track_sequence`` (the loop `track`, sessions and the UI use) on each sequence from its
ground truth's first box, once with this checkout's code and once with ``--baseline``'s (a
subprocess with ``PYTHONPATH=DIR``), and compares every frame's box, status, confidence and
every diagnostic field (the dataclasses' values, recursively, with ``repr`` of floats: NaN equals
NaN, -0.0 differs from 0.0), timings aside (``timing``, the recovery's ``ms``). Prints one line
per sequence (frames, frames that differ, the first that differs and its first differing field)
and exits 1 when any frame differs: a speed change that claims identical boxes is checked here.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent


def _clock(name: str) -> bool:
    """A wall-clock field (different on every run): ``timing``, ``ms``, ``ms_nano``..."""
    return name in ("timing", "ms") or name.startswith("ms_")


def flatten(res: Any) -> dict[str, str]:
    """``{field path: repr}`` of a ``FrameResult`` (box, status, confidence, its diagnostics,
    recursively), the wall-clock figures left out (``timing``, the recovery's ``ms``, the
    hybrid's ``ms_*``). Defined
    here, not in the library, so that a baseline from before this script is flattened the same
    way (the baseline's process runs this file with its own package)."""
    dc = dataclasses
    out: dict[str, str] = {}
    if dc.is_dataclass(res) and not isinstance(res, type):
        for f in dc.fields(res):
            if not _clock(f.name):
                out.update({f"{f.name}.{k}" if k else f.name: v for k, v in flatten(getattr(res, f.name)).items()})
    elif isinstance(res, dict):
        for k in sorted(res, key=str):
            if not _clock(str(k)):
                out.update({f"{k}.{kk}" if kk else str(k): v for kk, v in flatten(res[k]).items()})
    elif isinstance(res, (list, tuple)):
        for i, v in enumerate(res):
            out.update({f"{i}.{kk}" if kk else str(i): vv for kk, vv in flatten(v).items()})
    elif hasattr(res, "tolist") and isinstance(res.tolist(), list):
        out.update(flatten(res.tolist()))
    else:
        out[""] = repr(res.tolist() if hasattr(res, "tolist") else res)
    return out


def dump(shared: Path, preset: str, seqs: list[str], queue_signals: bool) -> dict[str, list[dict[str, str]]]:
    """Every frame's flattened result per sequence, with the code on ``sys.path`` now."""
    from drotrack_annotate import boxio
    from drotrack_annotate.tracker.engines import make_engine
    from drotrack_annotate.tracker.run import track_sequence
    from drotrack_annotate.video import open_source

    out: dict[str, list[dict[str, str]]] = {}
    for name in seqs:
        gt = boxio.read_boxes(shared / "data" / name / f"{name}.txt")
        start = next(i for i, b in enumerate(gt) if b is not None)
        eng = make_engine(preset)
        if hasattr(eng, "queue_signals"):
            eng.queue_signals = queue_signals
        with open_source(shared / "data" / name / "img") as src:
            out[name] = [flatten(res) for _i, res in track_sequence(src, gt[start], preset, start=start, tracker=eng)]
    return out


def compare(a: list[dict[str, str]], b: list[dict[str, str]]) -> tuple[int, str]:
    """(frames that differ, the first difference in words)."""
    n, first = abs(len(a) - len(b)), "" if len(a) == len(b) else f"{len(a)} frames against {len(b)}"
    for k, (fa, fb) in enumerate(zip(a, b)):
        if fa != fb:
            n += 1
            if not first:
                key = next((x for x in sorted(set(fa) | set(fb)) if fa.get(x) != fb.get(x)), "?")
                first = f"frame {k}: {key} {fa.get(key)} != {fb.get(key)}"
    return n, first


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--baseline", type=Path, help="the other checkout (a `git archive` of the base)")
    ap.add_argument("--shared", type=Path, default=REPO.parent / "shared")
    ap.add_argument("--preset", default="angular")
    ap.add_argument("--seqs", default="Gull2,wakeboard10,boat1,truck4_1,car14,wakeboard4")
    ap.add_argument("--no-queue-signals", action="store_true", help="as folder `track` runs it (spill and edges off)")
    ap.add_argument("--dump-json", type=Path, help=argparse.SUPPRESS)  # the baseline's subprocess
    a = ap.parse_args()
    seqs = a.seqs.split(",")
    # `hybrid` / `nano` need NanoTrack's model files: the shared copy unless the user set theirs.
    os.environ.setdefault("DROTRACK_NANOTRACK_DIR", str(a.shared / "models" / "nanotrackv2"))
    if a.dump_json is not None:
        a.dump_json.write_text(json.dumps(dump(a.shared, a.preset, seqs, not a.no_queue_signals)))
        return 0
    if a.baseline is None:
        ap.error("--baseline DIR is required")
    with tempfile.TemporaryDirectory(prefix="check_identical-") as tmp:
        path = Path(tmp) / "base.json"
        args = [sys.executable, str(Path(__file__).resolve()), "--dump-json", str(path), "--shared", str(a.shared),
                "--preset", a.preset, "--seqs", a.seqs] + (["--no-queue-signals"] if a.no_queue_signals else [])
        env = {**os.environ, "PYTHONPATH": str(a.baseline.resolve())}
        p = subprocess.run(args, env=env, capture_output=True, text=True)
        if p.returncode != 0:
            print(f"baseline failed ({p.returncode}): {p.stderr[-1500:]}", file=sys.stderr)
            return 2
        base = json.loads(path.read_text())
    sys.path.insert(0, str(REPO))
    new = dump(a.shared, a.preset, seqs, not a.no_queue_signals)
    bad = 0
    for name in seqs:
        n, first = compare(base[name], new[name])
        digest = hashlib.sha256(json.dumps(new[name], sort_keys=True).encode()).hexdigest()[:12]
        print(f"{name:12s} {len(new[name]):4d} frames  {'identical' if n == 0 else f'{n} differ ({first})'}  sha256 {digest}")
        bad += n
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
