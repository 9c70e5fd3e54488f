"""The peer trackers behind the one interface: NanoTrack, in-process OpenCV, the contrib worker."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from drotrack_annotate.datasets import load_dataset
from drotrack_annotate.errors import InputError
from drotrack_annotate.metrics import evaluate
from drotrack_annotate.peers import (
    REPO,
    SubprocessTracker,
    TrackerUnavailable,
    make_tracker,
    tracker_names,
)
from drotrack_annotate.types import Box


def synthetic(n: int = 15, step: int = 3) -> tuple[list[np.ndarray], list[Box]]:
    """A textured 40x40 patch moving ``step`` px/frame right over a static noise background."""
    rng = np.random.default_rng(3)
    bg = rng.integers(0, 120, (240, 320, 3), dtype=np.uint8)
    patch = rng.integers(120, 256, (40, 40, 3), dtype=np.uint8)
    frames, gt = [], []
    for i in range(n):
        f = bg.copy()
        x, y = 60 + step * i, 100
        f[y:y + 40, x:x + 40] = patch
        frames.append(f)
        gt.append(Box(x, y, 40, 40))
    return frames, gt


def run(tracker, frames: list[np.ndarray], gt: list[Box]):
    boxes: list[Box | None] = [gt[0]]
    times = [np.nan]
    tracker.init(frames[0], gt[0])
    for f in frames[1:]:
        boxes.append(tracker.update(f))
        times.append(tracker.last_time)
    return evaluate(boxes, gt, times=times)


def test_names() -> None:
    names = tracker_names()
    assert "drotrack-angular" in names and "drotrack-full-norc-hs" in names and "nano" in names and "csrt" in names
    with pytest.raises(InputError, match="unknown tracker 'foo'"):
        make_tracker("foo")
    with pytest.raises(InputError, match="DroTrack presets"):
        make_tracker("drotrack-nope")


def test_nano_on_real_drone_frames(shared_data: Path, nanotrack_dir: Path) -> None:
    (seq,) = load_dataset(shared_data, ["Gull2"])
    seq = seq.truncated(20)
    t = make_tracker("nano", nano_dir=nanotrack_dir)
    frames = [f for _, f in seq.iter_frames()]
    r = run(t, frames, list(seq.gt))
    assert r.mean_iou > 0.5 and r.fps is not None and r.fps > 0  # speed is for benchmarks (at load 30 < 5)
    assert t.last_confidence is not None and 0.0 <= t.last_confidence <= 1.0


def test_nano_missing_models_is_unavailable(tmp_path: Path) -> None:
    with pytest.raises(TrackerUnavailable, match="nanotrack_backbone_sim.onnx.*not found"):
        make_tracker("nano", nano_dir=tmp_path)


def test_mil_in_process_tracks_synthetic_patch() -> None:
    frames, gt = synthetic()
    t = make_tracker("mil")
    r = run(t, frames, gt)
    assert r.mean_iou > 0.6 and t.last_confidence is None


def test_missing_contrib_interpreter_is_unavailable(tmp_path: Path) -> None:
    with pytest.raises(TrackerUnavailable, match="not found"):
        make_tracker("csrt", contrib_python=tmp_path / "nope" / "python")


CONTRIB = REPO / ".venv-contrib" / "bin" / "python"


@pytest.mark.skipif(not CONTRIB.exists(), reason="no .venv-contrib (benchmarks/setup_contrib_env.sh)")
@pytest.mark.parametrize("name", ["kcf", "medianflow"])  # one new-API tracker, one cv2.legacy one
def test_contrib_worker_tracks_synthetic_patch(name: str) -> None:
    frames, gt = synthetic()
    t = make_tracker(name, contrib_python=CONTRIB)
    assert isinstance(t, SubprocessTracker)
    try:
        r = run(t, frames, gt)
        assert r.mean_iou > 0.7 and r.timed_frames == len(frames) - 1
        # re-init on another box works (the effort simulation does this)
        t.init(frames[5], gt[5])
        assert t.update(frames[6]) is not None
    finally:
        t.close()


def test_worker_crash_mid_sequence_is_tracker_crashed(tmp_path: Path) -> None:
    """A worker that dies after init (as OpenCV's Boosting segfaults) raises TrackerCrashed."""
    from drotrack_annotate.peers import TrackerCrashed

    fake = tmp_path / "python"
    # answers "create" and "init", then dies on the first update
    fake.write_text(
        "#!/bin/sh\n"
        "read line; echo '{\"ok\": true, \"cv2\": \"x\"}'\n"
        "read line; head -c 230400 >/dev/null; echo '{\"ok\": true, \"time\": 0.001}'\n"
        "kill -SEGV $$\n"
    )
    fake.chmod(0o755)
    frames, gt = synthetic(3)
    t = make_tracker("boosting", contrib_python=fake)
    t.init(frames[0], gt[0])
    with pytest.raises(TrackerCrashed, match="worker crashed"):
        t.update(frames[1])
    t.close()


def test_drotrack_adapter_reinit_and_confidence() -> None:
    frames, gt = synthetic(10)
    t = make_tracker("drotrack-angular")
    r = run(t, frames, gt)
    assert r.frames == 10 and r.mean_iou > 0.5
    assert t.last_confidence is not None and 0.0 <= t.last_confidence <= 1.0
    assert t.last_result is not None and t.last_result.diagnostics is not None
    t.init(frames[5], gt[5])  # a reviewer's correction: same instance, re-initialised
    b = t.update(frames[6])
    assert b is not None and abs(b.x - gt[6].x) < 10
