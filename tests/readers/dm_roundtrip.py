"""Run by the readers' interpreter (.venv-readers, datumaro installed), never by pytest.

``dm_roundtrip.py read PATH FORMAT``: datumaro imports PATH as FORMAT; prints JSON: per item
its id, attributes, image file name / size / whether the file exists and the SHA-1 of its
bytes, and every bbox (x, y, w, h, label name, attributes).
``dm_roundtrip.py convert PATH FORMAT OUT OUT_FORMAT``: import, then export with datumaro.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys


def _load(path: str, fmt: str):
    import datumaro as dm

    return dm.Dataset.import_from(path, fmt)


def read(path: str, fmt: str) -> dict:
    from datumaro.components.annotation import AnnotationType

    ds = _load(path, fmt)
    labels = [c.name for c in ds.categories()[AnnotationType.label]]
    items = []
    for item in ds:
        media = item.media
        mpath = getattr(media, "path", None)
        exists = bool(mpath) and os.path.isfile(mpath)
        with open(mpath, "rb") if exists else open(os.devnull, "rb") as fh:
            digest = hashlib.sha1(fh.read()).hexdigest() if exists else None
        size = None
        try:
            size = list(media.size) if media is not None and media.size else None
        except Exception:  # noqa: BLE001 -- no file and no stated size: datumaro raises
            size = None
        boxes = [
            {"bbox": [a.x, a.y, a.w, a.h], "label": labels[a.label] if a.label is not None else None,
             "attributes": {k: v for k, v in a.attributes.items() if isinstance(v, (bool, int, float, str))}}
            for a in item.annotations if a.type == AnnotationType.bbox
        ]
        items.append({"id": str(item.id), "subset": item.subset, "attr": dict(item.attributes),
                      "image": os.path.basename(mpath) if mpath else None, "exists": exists,
                      "sha1": digest, "size": size, "boxes": boxes})
    return {"labels": labels, "items": items}


def convert(path: str, fmt: str, out: str, out_fmt: str) -> dict:
    ds = _load(path, fmt)
    if out_fmt.startswith("yolo"):  # datumaro's Ultralytics writer wants a train and a val subset
        ds = ds.transform("random_split", splits=[("train", 0.67), ("val", 0.33)], seed=0)
    ds.export(out, out_fmt, save_media=True)
    return {"exported": out}


if __name__ == "__main__":
    cmd, *args = sys.argv[1:]
    result = read(*args) if cmd == "read" else convert(*args)
    json.dump(result, sys.stdout)
