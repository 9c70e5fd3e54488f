"""What each browser tab holds: its view (frame, object, zoom, what it was last sent), the
handles of its widgets, and what a closed tab is remembered by; plus the checks every
client-sent value goes through.

Shared by every part of the review UI (:mod:`~drotrack_annotate.ui.app` composes them); no
viser here, so it is tested without a server.
"""

from __future__ import annotations

import getpass
import math
import re
import threading
from dataclasses import dataclass, field
from typing import Any

from drotrack_annotate.errors import InputError

_NAME_RE = re.compile(r"^[\w.@+\- ]{1,64}$")


@dataclass
class _Widgets:
    """The handles of one client's GUI."""

    status: Any = None
    slider: Any = None
    play: Any = None
    fps: Any = None
    jump: Any = None
    progress: Any = None
    track_info: Any = None
    box: dict[str, Any] = field(default_factory=dict)
    variant: Any = None
    half: Any = None
    norc: Any = None
    show_corners: Any = None
    show_search: Any = None
    show_segment: Any = None
    run: Any = None
    track: Any = None
    reviewer: Any = None
    plot: Any = None
    timeline: Any = None
    diag: Any = None
    queue: Any = None
    page: Any = None  # the hidden text field the page script sends its events through


@dataclass
class ClientView:
    """One browser tab's state. ``lock`` guards the fields; ``render_lock`` orders sends."""

    client: Any  # viser.ClientHandle (None only in tests driving the app without a browser)
    reviewer: str
    tab: str | None = None  # the page's per-tab id (None: a client without the page script)
    frame: int = 0
    track_id: int | None = None
    run_id: str | None = None  # None: the label's own run (newest proposal)
    aspect: float | None = None
    playing: bool = False
    last_play_step: float = 0.0
    play_checked: tuple | None = None  # (clock frame, renders) when playback last looked for a frame
    play_skipped: float = 0.0  # moving average of the frames playback skipped (a slow machine)
    play_draft: bool = False  # this run of playback draws drafts (it skipped too many frames)
    play_shown_at: float = 0.0  # time.monotonic() playback last showed a frame
    last_input: float = 0.0  # time.monotonic() of the reviewer's last action in this tab
    play_pos: int = 0  # the frame playback's clock is at (the frame shown may lag: frames skip)
    follow_tracking: bool = False
    new_object: bool = False  # "New object" pressed: the next box starts a track
    shown_key: tuple | None = None
    shown_count: int = 0  # backgrounds sent (tests and benchmarks read it)
    seen_change: int = -1  # the app's change count at this view's last refresh
    queue_pos: int = -1  # index (worst first) of the queue entry Q went to last
    zoom: float = 1.0  # 1: the whole frame fits the canvas
    centre: tuple[float, float] | None = None  # image point in the middle of a zoomed view
    orbit0: float | None = None  # the camera distance that reads as zoom 1 (the wheel zooms through it)
    camera_seen: float = 0.0  # time.monotonic() of the tab's last camera message
    follow: bool = False  # keep the current box in the middle while stepping, playing, tracking
    panel_hidden: bool = False  # H: the panel minimised to a strip, the frame takes the window
    page_hidden: bool = False  # the page says the tab is in the background (playback draws nothing)
    plot_key: tuple | None = None
    plot_sent: float = 0.0
    panel_key: tuple | None = None
    jump_frame: int = -1  # the frame last written into "Jump to frame"
    panels_due: float | None = None  # monotonic time the deferred panel update is due
    panels_late: float | None = None  # ...and the latest it may wait while stepping goes on
    w: _Widgets = field(default_factory=_Widgets)
    lock: threading.RLock = field(default_factory=threading.RLock)
    render_lock: threading.Lock = field(default_factory=threading.Lock)


@dataclass(frozen=True)
class _TabMemory:
    """What a tab showed when it went away: a reload (same tab id) resumes there."""

    reviewer: str
    frame: int
    track_id: int | None


def default_reviewer() -> str:
    """The OS user name, as a valid reviewer name (``reviewer`` when it cannot be read)."""
    try:
        name = getpass.getuser()
    except Exception:  # no passwd entry in a container, no env vars
        name = "reviewer"
    return name if _NAME_RE.match(name) else "reviewer"


def validate_reviewer(name: object) -> str:
    """A reviewer name as typed by a user: 1-64 letters, digits, spaces and ``.@+-_``."""
    if not isinstance(name, str) or not _NAME_RE.match(name.strip() or "!"):
        raise InputError(
            f"reviewer name {name!r}: use 1-64 letters, digits, spaces or . @ + - _"
        )
    return name.strip()


def int_in(v: object, lo: int, hi: int, what: str) -> int:
    """A client-sent number as an int in [lo, hi], or InputError naming it."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise InputError(f"{what} must be a number, got {v!r}")
    i = int(round(v))
    if not lo <= i <= hi:
        raise InputError(f"{what} {i} is outside {lo}..{hi}")
    return i


def run_id_of(run: Any) -> str:
    """A run's id, whether the session lists run records or bare ids."""
    return str(getattr(run, "run_id", run))
