"""Regenerate the committed sample clip: ``sample.mp4`` + ``sample_gt.txt`` (+ ``sample_occluded.txt``).

    .venv/bin/python sample_data/make_sample.py

Deterministic (seed 7): the same OpenCV build gives the same files. The clip is checked to
decode back with the right frame count and size before the files are kept.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from drotrack_annotate import boxio
from drotrack_annotate.fileio import atomic_write_text
from drotrack_annotate.synth import make_sequence, write_video
from drotrack_annotate.video import open_source

HERE = Path(__file__).resolve().parent
N_FRAMES, WIDTH, HEIGHT, FPS, SEED = 240, 640, 360, 30.0, 7
MAX_BYTES = 10 * 1024 * 1024


def main() -> int:
    seq = make_sequence(N_FRAMES, WIDTH, HEIGHT, SEED, fps=FPS)
    video = HERE / "sample.mp4"
    # Write next to the target and rename only once it is verified.
    with tempfile.TemporaryDirectory(dir=HERE) as tmp:
        tmp_video = Path(tmp) / "sample.mp4"
        n = write_video(seq, tmp_video, FPS, "mp4v")
        with open_source(tmp_video) as src:
            if (len(src), src.width, src.height) != (N_FRAMES, WIDTH, HEIGHT):
                print(f"error: {tmp_video} decodes as {len(src)} frames {src.width}x{src.height}", file=sys.stderr)
                return 1
        size = tmp_video.stat().st_size
        if size > MAX_BYTES:
            print(f"error: clip is {size} bytes, over {MAX_BYTES}", file=sys.stderr)
            return 1
        tmp_video.replace(video)
    boxio.write_boxes(HERE / "sample_gt.txt", seq.boxes, one_based=True, decimals=2)
    atomic_write_text(HERE / "sample_occluded.txt", "".join(f"{int(o)}\n" for o in seq.occluded))
    occ = [i for i, o in enumerate(seq.occluded) if o]
    print(f"{video}: {n} frames {WIDTH}x{HEIGHT} at {FPS:g} fps, {size / 1e6:.2f} MB; "
          f"occluded frames {occ[0]}..{occ[-1]} ({len(occ)})" if occ else "no occlusion")
    return 0


if __name__ == "__main__":
    sys.exit(main())
