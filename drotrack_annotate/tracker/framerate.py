"""The engine's frame-counted constants at another frame rate (``rate``, not in the paper).

DroTrack counts in frames: the re-centring's gate needs ``recentre.window`` frames of camera
estimates, the size changes at most ``scaling.max_step`` a frame, LK starts from an EMA of the
box's motion at ``flow.velocity_rate`` a frame. Each is really a time or a rate in time,
calibrated on clips at ``rate.reference`` fps. Told a lower frame rate, the target moves
``k = reference / fps`` times farther between the frames the engine sees, and
:func:`at_frame_rate` gives the parameters that keep the same times and rates:

* a window of ``n`` frames -> ``max(1, round(n / k))`` frames (``rate.windows``);
* a per-frame limit ``s`` on a relative change -> ``(1 + s) ** k - 1``, the same limit
  compounded over the ``k`` frames that are now one; a per-frame growth ``g`` -> ``g * k``
  (``rate.steps``);
* a per-frame EMA rate ``r`` -> ``1 - (1 - r) ** k``, the same time constant (``rate.emas``);
* ``dcf.ring`` (the filter's search about a box side away when LK loses every point) is
  turned on once ``k`` reaches ``rate.ring_from``: at low frame rates a target that outran LK
  is that far, at high ones the same sure peak a side away is the spray or the road
  (benchmarks/FAILURES.md, seventh round: robust10).

Pure: parameters in, parameters out. At ``fps`` unknown (None) or at or above the reference,
or with ``rate.enabled`` off, the parameters come back unchanged (the same object).
"""

from __future__ import annotations

import math
from dataclasses import replace

from drotrack_annotate.limits import check_fps
from drotrack_annotate.params import DroTrackParams, RateParams


def slowdown(fps: float | None, p: RateParams) -> float:
    """``k = reference / fps`` when the frame rate is known and below the reference, else 1."""
    if fps is None or not p.enabled:
        return 1.0
    fps = check_fps(fps, "engine frame rate")
    return p.reference / fps if fps < p.reference else 1.0


def window(n: int, k: float) -> int:
    """A window of ``n`` frames at ``k`` times the frame interval: the same time, at least one
    frame (0, "off", stays 0)."""
    return n if n <= 0 or k == 1.0 else max(1, round(n / k))


def step(s: float, k: float) -> float:
    """A per-frame limit ``s`` on a relative change, compounded over ``k`` frames (at most 1)."""
    return s if k == 1.0 else min(1.0, (1.0 + s) ** k - 1.0)


def ema(r: float, k: float) -> float:
    """A per-frame EMA rate ``r`` with the same time constant at ``k`` times the interval."""
    return r if k == 1.0 or r <= 0.0 else 1.0 - (1.0 - r) ** k


def at_frame_rate(params: DroTrackParams, fps: float | None) -> DroTrackParams:
    """``params`` with the frame-counted constants rescaled to ``fps`` (module docstring)."""
    rp = params.rate
    k = slowdown(fps, rp)
    if k == 1.0 or not math.isfinite(k):
        return params
    p = params
    if rp.windows:
        rc, fr, rv, ex, fc = p.recentre, p.fresh, p.recovery, p.extent, p.fcm
        p = replace(
            p,
            recentre=replace(rc, window=window(rc.window, k)),
            fresh=replace(fr, frames=window(fr.frames, k)),
            recovery=replace(rv, every_uncertain=window(rv.every_uncertain, k), sparse_after=window(rv.sparse_after, k),
                             sparse_every=window(rv.sparse_every, k)),
            extent=replace(ex, every=window(ex.every, k)),
            fcm=replace(fc, run_every=window(fc.run_every, k), min_interval=window(fc.min_interval, k)),
        )
    if rp.steps:
        p = replace(
            p,
            scaling=replace(p.scaling, max_step=step(p.scaling.max_step, k)),
            extent=replace(p.extent, max_step=step(p.extent.max_step, k)),
            hold=replace(p.hold, max_step=step(p.hold.max_step, k)),
            recovery=replace(p.recovery, growth=p.recovery.growth * k),
        )
    if rp.emas:
        p = replace(p, flow=replace(p.flow, velocity_rate=ema(p.flow.velocity_rate, k)))
    if rp.ring > 0 and rp.ring_from > 0 and k >= rp.ring_from and p.dcf.ring == 0:
        p = replace(p, dcf=replace(p.dcf, ring=rp.ring))
    return p
