"""Worker process for OpenCV trackers that live in another interpreter (opencv-contrib).

Run by :mod:`drotrack_annotate.peers` as ``CONTRIB_PYTHON cv_worker.py``. It imports only the
standard library, numpy and cv2, because that interpreter (``.venv-contrib``) has
opencv-contrib-python-headless instead of this project's opencv-python-headless and does not
have the project installed.

Protocol on stdin/stdout, one request -> one reply:
request = one JSON line, followed for ``init``/``update`` by ``h*w*3`` raw BGR uint8 bytes;
reply = one JSON line.

- ``{"op": "create", "name": "csrt"}`` -> ``{"ok": true, "cv2": "5.1.0"}`` or ``{"ok": false, "error": ...}``
- ``{"op": "init", "shape": [h, w, 3], "box": [x, y, w, h]}`` + pixels -> ``{"ok": true, "time": s}``
- ``{"op": "update", "shape": [h, w, 3]}`` + pixels -> ``{"ok": true, "box": [x, y, w, h] | null, "time": s}``
- ``{"op": "quit"}``

``time`` is measured around the tracker call alone (not the pipe transfer).
"""

from __future__ import annotations

import json
import sys
import time

#: tracker name -> OpenCV class name stem (``Tracker<stem>``).
CLASSIC = {
    "csrt": "CSRT", "kcf": "KCF", "mosse": "MOSSE", "medianflow": "MedianFlow",
    "mil": "MIL", "boosting": "Boosting", "tld": "TLD",
}


def create_classic(cv2, name: str):  # type: ignore[no-untyped-def]
    """The OpenCV tracker for ``name`` from ``cv2`` or ``cv2.legacy`` (OpenCV >= 4.5 moved
    MOSSE, MedianFlow, Boosting and TLD there); ``(tracker, is_legacy)`` or raises LookupError."""
    stem = CLASSIC[name]
    for mod, legacy in ((cv2, False), (getattr(cv2, "legacy", None), True)):
        if mod is None:
            continue
        fn = getattr(mod, f"Tracker{stem}_create", None)
        if fn is None:
            cls = getattr(mod, f"Tracker{stem}", None)
            fn = getattr(cls, "create", None) if cls is not None else None
        if fn is not None:
            return fn(), legacy
    raise LookupError(f"cv2 {cv2.__version__} has no Tracker{stem} (needs opencv-contrib)")


def main() -> None:
    import cv2
    import numpy as np

    inp = sys.stdin.buffer
    out = sys.stdout.buffer
    tracker = None
    legacy = False
    name = ""

    def reply(obj: dict) -> None:
        out.write((json.dumps(obj) + "\n").encode())
        out.flush()

    def pixels(req: dict):  # type: ignore[no-untyped-def]
        h, w, c = req["shape"]
        data = inp.read(h * w * c)
        if len(data) != h * w * c:
            raise EOFError("short frame")
        return np.frombuffer(data, np.uint8).reshape(h, w, c)

    while True:
        line = inp.readline()
        if not line:
            return
        req = json.loads(line)
        op = req.get("op")
        try:
            if op == "quit":
                return
            if op == "create":
                name = req["name"]
                tracker, legacy = create_classic(cv2, name)
                reply({"ok": True, "cv2": cv2.__version__})
            elif op == "init":
                frame = pixels(req)
                # a fresh instance on every (re-)init: OpenCV 5's KCF asserts when re-inited
                tracker, legacy = create_classic(cv2, name)
                x, y, w, h = req["box"]
                # legacy trackers take Rect2d floats; the new API takes an integer Rect
                rect = (float(x), float(y), float(w), float(h)) if legacy else (
                    int(round(x)), int(round(y)), max(1, int(round(w))), max(1, int(round(h))))
                t0 = time.perf_counter()
                tracker.init(frame, rect)
                reply({"ok": True, "time": time.perf_counter() - t0})
            elif op == "update":
                frame = pixels(req)
                t0 = time.perf_counter()
                ok, rect = tracker.update(frame)
                dt = time.perf_counter() - t0
                box = [float(v) for v in rect] if ok else None
                reply({"ok": True, "box": box, "time": dt})
            else:
                reply({"ok": False, "error": f"unknown op {op!r}"})
        except (LookupError, cv2.error, KeyError, ValueError, TypeError, EOFError) as e:
            reply({"ok": False, "error": str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__})


if __name__ == "__main__":
    main()
