"""Tracking engines: one interface, one factory, one list of presets.

An :class:`Engine` is what the frame loop, sessions, the UI and the bench drive:
``init(frame, box) -> FrameResult`` then ``update(frame) -> FrameResult`` (box, status,
confidence, diagnostics with ``to_dict()``). :func:`make_engine` builds one from a preset:

* every DroTrack preset of :func:`drotrack_annotate.params.preset_names` (``full``, ...);
* ``nano``: NanoTrack v2, its ONNX nets run by :mod:`.nanosearch` (:mod:`.nano`; needs its ONNX files);
* ``hybrid``: DroTrack on every frame, NanoTrack's search where DroTrack is unsure or on a
  schedule (:mod:`.hybrid`).

:func:`available_presets` lists the presets whose requirements are present on this machine
(what a UI should offer); :func:`require` checks one before any work starts.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Protocol

import numpy as np

from drotrack_annotate.errors import InputError
from drotrack_annotate.params import DEFAULT_PRESET, DroTrackParams, preset, preset_names
from drotrack_annotate.tracker.diagnostics import FrameResult
from drotrack_annotate.types import Box

#: Engines beyond DroTrack's own presets, and what each needs.
ENGINE_PRESETS = ("nano", "hybrid")
#: The DroTrack preset inside ``hybrid``: the cheapest variant, since NanoTrack carries the
#: appearance model there and the hybrid's budget is its speed (>= 1.5x NanoTrack's).
HYBRID_DROTRACK = "angular"


class Engine(Protocol):
    """A tracker the tool drives (DroTrack, NanoTrack, the hybrid)."""

    name: str

    @property
    def cnn_available(self) -> bool: ...

    @property
    def cnn_status(self) -> str: ...

    def init(self, frame: np.ndarray, box: Box) -> FrameResult: ...

    def update(self, frame: np.ndarray) -> FrameResult: ...


def all_presets() -> list[str]:
    """Every preset name ``track --preset`` accepts (available here or not)."""
    return [*preset_names(), *ENGINE_PRESETS]


def uses_nano(name: str) -> bool:
    return name in ENGINE_PRESETS


def check_preset(name: str) -> str:
    if not isinstance(name, str) or name not in all_presets():
        raise InputError(f"unknown preset {name!r}; valid: {', '.join(all_presets())}")
    return name


def engine_params(name: str) -> DroTrackParams | None:
    """The DroTrack parameters behind a preset (None for ``nano``, which has none). For
    ``hybrid``: its DroTrack's, named ``hybrid`` (runs record the preset by this name)."""
    check_preset(name)
    if name == "nano":
        return None
    if name == "hybrid":
        p = preset(HYBRID_DROTRACK)
        # The extent stage stays out of the hybrid's DroTrack: where NanoTrack is consulted its
        # box has the better size, and DroTrack's pulled size cost car14 its re-entry takeover
        # (AUC 0.676 -> 0.463) and Gull2 three corrections (2.95 -> 3.38 /100) in the merged
        # run (benchmarks/FAILURES.md, "after the merge").
        # The re-centring stays out too: in the hybrid its boxes are the same bit for bit on the
        # six (NanoTrack's checks already pull a box that slid off the truck back), and it cost
        # 12 % of the hybrid's CPU time (cpu x NanoTrack 1.19 -> 1.06; FAILURES.md, "fifth
        # round, after the merge").
        # And its DroTrack stays frame-counted (it is told the frame rate, ``rate`` is off): at
        # 3.3 fps (the UAV123@10fps clips every third frame) the rescaled constants gave the
        # hybrid 10.69 corrections /100 against 11.07 but car14 2.03 -> 3.38; at 5 fps 6.88 both
        # ways (car14 better, wakeboard4 worse): two clips better, one worse, not the four of six
        # (benchmarks/FAILURES.md, eighth round: fps). {"rate": {"enabled": true}} turns it on.
        return dataclasses.replace(
            p,
            name="hybrid",
            extent=dataclasses.replace(p.extent, enabled=False),
            recentre=dataclasses.replace(p.recentre, enabled=False),
            rate=dataclasses.replace(p.rate, enabled=False),
        )
    return preset(name)


def require(name: str, nano_dir: Path | str | None = None) -> None:
    """Raise the one-line reason when the preset cannot run here (before any work)."""
    check_preset(name)
    if uses_nano(name):
        from drotrack_annotate.tracker.nano import find_models

        find_models(nano_dir)


def available_presets(nano_dir: Path | str | None = None) -> list[str]:
    """The presets that can run on this machine now, default first: every DroTrack preset,
    then ``nano`` and ``hybrid`` when the NanoTrack models are found (:mod:`.nano`) and this
    OpenCV has ``cv2.TrackerNano``. What a UI offers in its engine list."""
    import cv2

    from drotrack_annotate.tracker.nano import NanoModelsMissing, find_models

    names = [DEFAULT_PRESET, *(p for p in preset_names() if p != DEFAULT_PRESET)]
    try:
        find_models(nano_dir)
        nano_ok = hasattr(cv2, "TrackerNano")
    except NanoModelsMissing:
        nano_ok = False
    return names + (list(ENGINE_PRESETS) if nano_ok else [])


def make_engine(
    name: str = DEFAULT_PRESET,
    *,
    params: DroTrackParams | None = None,
    weights: str | Path | None = None,
    nano_dir: Path | str | None = None,
    fps: float | None = None,
) -> Engine:
    """A ready-to-init engine for preset ``name``. ``params`` replaces the preset's DroTrack
    parameters (``--params``; DroTrack presets and ``hybrid``); ``weights`` the CNN weights;
    ``nano_dir`` the NanoTrack model folder; ``fps`` the clip's frame rate where known (DroTrack,
    also inside ``hybrid``, rescales its frame-counted constants below ``rate.reference``:
    :mod:`.framerate`; NanoTrack has none). Missing models raise the one-line reason.
    With ``params`` given, a name that is no engine preset means DroTrack on those params
    (a run's own parameter set, named after what it came from)."""
    if params is None or name in ENGINE_PRESETS:
        check_preset(name)
    if name == "nano":
        from drotrack_annotate.tracker.nano import NanoEngine

        return NanoEngine(nano_dir)
    p = params if params is not None else engine_params(name)
    if name == "hybrid":
        from drotrack_annotate.tracker.hybrid import HybridEngine

        return HybridEngine(p, weights, nano_dir, fps=fps)
    from drotrack_annotate.tracker.drotrack import DroTrack

    return DroTrack(p, weights, fps=fps)
