"""The panel of one tab and its keys: the command table (hotkeys and the help built from it),
each group of controls built and wired by one method, and the object / run dropdowns kept in
step with the session.

A part of :class:`~drotrack_annotate.ui.app.ReviewApp`; ``ReviewApp._build_gui`` lists the
groups top to bottom. Every handler goes through ``_guard`` (a refused action is a message on
that tab, never a crash) and calls the same app method a hotkey or a test calls.
"""

from __future__ import annotations

import contextlib
import re
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from drotrack_annotate.errors import InputError
from drotrack_annotate.types import FrameState
from drotrack_annotate.ui.display import IN_PANEL_UPDATE
from drotrack_annotate.ui.player import MAX_FPS
from drotrack_annotate.ui.state import int_in, run_id_of, validate_reviewer

if TYPE_CHECKING:
    from drotrack_annotate.ui.state import ClientView

#: (label, hotkey, modifier, help) of every command; the help panel is built from this.
COMMANDS: tuple[tuple[str, str, str | None, str], ...] = (
    ("Next frame", "arrowright", None, "→"),
    ("Previous frame", "arrowleft", None, "←"),
    ("Play / pause", "space", None, "Space"),
    ("First frame", "home", None, "Home"),
    ("Last frame", "end", None, "End"),
    ("Track forward", "T", None, "T"),
    ("Cancel tracking", "escape", None, "Esc"),
    ("Accept frame", "A", None, "A"),
    ("Correct (redraw)", "C", None, "C"),
    ("Re-track from here", "R", None, "R"),
    ("Re-track both ways between keyframes", "B", None, "B"),
    ("Interpolate between keyframes", "I", None, "I"),
    ("Mark absent", "X", None, "X"),
    ("Mark occluded", "O", None, "O"),
    ("Mark present", "P", None, "P"),
    ("Undo", "Z", "cmd/ctrl", "Ctrl+Z"),
    ("Redo", "Y", "cmd/ctrl", "Ctrl+Y"),
    ("Next in review queue", "Q", None, "Q"),
    ("Previous in review queue", "Q", "shift", "Shift+Q"),
    ("Previous keyframe", "pageup", None, "PgUp"),
    ("Next keyframe", "pagedown", None, "PgDn"),
    ("Save", "S", None, "S"),
    # Viewport. viser binds no + - = keys: the page turns them into Alt+Shift+↑/↓.
    ("Zoom in", "arrowup", "alt+shift", "+ or ="),
    ("Zoom out", "arrowdown", "alt+shift", "-"),
    ("Fit the frame", "0", None, "0"),
    ("Hide / show the panel", "H", None, "H"),
    ("Follow the box", "F", None, "F"),
    ("Pan left", "arrowleft", "shift", "Shift+←"),
    ("Pan right", "arrowright", "shift", "Shift+→"),
    ("Pan up", "arrowup", "shift", "Shift+↑"),
    ("Pan down", "arrowdown", "shift", "Shift+↓"),
    # Edit in place: each nudge is an ordinary (undoable) correction.
    ("Nudge box left", "arrowleft", "cmd/ctrl", "Ctrl+← (Ctrl+Shift: 10 px)"),
    ("Nudge box right", "arrowright", "cmd/ctrl", "Ctrl+→"),
    ("Nudge box up", "arrowup", "cmd/ctrl", "Ctrl+↑"),
    ("Nudge box down", "arrowdown", "cmd/ctrl", "Ctrl+↓"),
    ("Nudge box left 10 px", "arrowleft", "cmd/ctrl+shift", "Ctrl+Shift+←"),
    ("Nudge box right 10 px", "arrowright", "cmd/ctrl+shift", "Ctrl+Shift+→"),
    ("Nudge box up 10 px", "arrowup", "cmd/ctrl+shift", "Ctrl+Shift+↑"),
    ("Nudge box down 10 px", "arrowdown", "cmd/ctrl+shift", "Ctrl+Shift+↓"),
)
ZOOM_STEP = 1.5


def parse_track(value: str) -> int:
    """The object id in an "Object" dropdown entry ("object 3")."""
    m = re.fullmatch(r"object (\d{1,9})", value or "")
    if not m:
        raise InputError(f"unknown object {value!r}")
    return int(m.group(1))


class ControlPanel:
    """The widgets of one tab's panel and its key bindings (a ReviewApp part)."""

    def _actions(self, view: ClientView) -> dict[str, Callable[[], None]]:
        """What each command of :data:`COMMANDS` does on ``view`` (keys and buttons alike)."""
        w = view.w
        return {
            "Next frame": lambda: self.step(view, +1),
            "Previous frame": lambda: self.step(view, -1),
            "Play / pause": lambda: setattr(w.play, "value", not w.play.value),
            "First frame": lambda: self.goto(view, 0),
            "Last frame": lambda: self.goto(view, self.n - 1),
            "Track forward": lambda: self.track_forward(view),
            "Cancel tracking": self.cancel_tracking,
            "Accept frame": lambda: self.accept(view),
            "Correct (redraw)": lambda: self._notify(view, "Correct", "Drag the corrected box on the frame."),
            "Re-track from here": lambda: self.retrack_here(view),
            "Re-track both ways between keyframes": lambda: self.retrack_between(view),
            "Interpolate between keyframes": lambda: self.interpolate(view),
            "Mark absent": lambda: self.mark(view, FrameState.ABSENT),
            "Mark occluded": lambda: self.mark(view, FrameState.OCCLUDED),
            "Mark present": lambda: self.mark(view, FrameState.PRESENT),
            "Undo": lambda: self.undo(view),
            "Redo": lambda: self.redo(view),
            "Next in review queue": lambda: self.next_in_queue(view),
            "Previous in review queue": lambda: self.next_in_queue(view, -1),
            "Previous keyframe": lambda: self.keyframe_step(view, -1),
            "Next keyframe": lambda: self.keyframe_step(view, +1),
            "Save": lambda: self.save(view),
            "Zoom in": lambda: self.zoom(view, ZOOM_STEP),
            "Zoom out": lambda: self.zoom(view, 1 / ZOOM_STEP),
            "Fit the frame": lambda: self.zoom(view, 0.0),
            "Hide / show the panel": lambda: self.toggle_panel(view),
            "Follow the box": lambda: self.toggle_follow(view),
            "Pan left": lambda: self.pan(view, -1, 0),
            "Pan right": lambda: self.pan(view, +1, 0),
            "Pan up": lambda: self.pan(view, 0, -1),
            "Pan down": lambda: self.pan(view, 0, +1),
            "Nudge box left": lambda: self.nudge(view, -1, 0),
            "Nudge box right": lambda: self.nudge(view, +1, 0),
            "Nudge box up": lambda: self.nudge(view, 0, -1),
            "Nudge box down": lambda: self.nudge(view, 0, +1),
            "Nudge box left 10 px": lambda: self.nudge(view, -10, 0),
            "Nudge box right 10 px": lambda: self.nudge(view, +10, 0),
            "Nudge box up 10 px": lambda: self.nudge(view, 0, -10),
            "Nudge box down 10 px": lambda: self.nudge(view, 0, +10),
        }

    def _wire(self, view: ClientView, handle: Any, fn: Callable[[], None]) -> None:
        handle.on_click(lambda _ev: self._guard(view, fn))

    def _button(self, view: ClientView, label: str, command: str | None = None, **kw: Any) -> Any:
        """A button doing what the command ``command`` (default: its label) does."""
        handle = view.client.gui.add_button(label, **kw)
        self._wire(view, handle, self._actions(view)[command or label])
        return handle

    # -- the groups, top to bottom (ReviewApp._build_gui) ------------------------------------
    def _panel_status(self, view: ClientView) -> None:
        view.w.status = view.client.gui.add_markdown(self._status_md(view))

    def _panel_playback(self, view: ClientView) -> None:
        gui, w = view.client.gui, view.w
        with gui.add_folder("Playback"):
            w.slider = gui.add_slider("Frame", min=0, max=max(0, self.n - 1), step=1, initial_value=0)
            with gui.add_folder("Navigate", expand_by_default=True):
                self._button(view, "|◀ First", "First frame")
                self._button(view, "◀ Prev", "Previous frame")
                self._button(view, "Next ▶", "Next frame")
                self._button(view, "Last ▶|", "Last frame")
            w.play = gui.add_checkbox("Play", False)
            w.fps = gui.add_number("Playback fps", round(self.fps, 3), min=1, max=MAX_FPS, step=1)
            w.jump = gui.add_number("Jump to frame", 0, min=0, max=max(0, self.n - 1), step=1)
            self._wire(view, gui.add_button("Go to frame"),
                       lambda: self.goto(view, int_in(w.jump.value, 0, self.n - 1, "frame")))

        @w.slider.on_update
        def _(_ev: Any) -> None:
            if w.slider.value == view.frame or getattr(IN_PANEL_UPDATE, "view", None) is view:
                return  # the app moved it to the frame shown (also from inside a refresh)
            self._guard(view, lambda: self.goto(view, int_in(w.slider.value, 0, self.n - 1, "frame")))

        @w.play.on_update
        def _(_ev: Any) -> None:
            with view.lock:
                view.playing = bool(w.play.value)
                view.last_play_step = time.monotonic()
                view.play_pos = view.frame
                view.play_skipped, view.play_draft = 0.0, False  # a new run measures afresh
            if not view.playing:
                self._guard(view, lambda: self.refresh(view, force_panels=True))

    def _panel_label(self, view: ClientView) -> None:
        gui, w = view.client.gui, view.w
        with gui.add_folder("Label"):
            self._button(view, "Track forward", color="orange")
            self._button(view, "Cancel tracking", color="red")
            w.progress = gui.add_progress_bar(0.0, visible=False)
            w.track_info = gui.add_markdown("")
            self._button(view, "Accept frame", color="green")
            for label in ("Correct (redraw)", "Re-track from here", "Re-track both ways between keyframes",
                          "Interpolate between keyframes", "Mark absent", "Mark occluded", "Mark present",
                          "Undo", "Redo", "Save"):
                self._button(view, label)

    def _panel_review(self, view: ClientView) -> None:
        gui = view.client.gui
        with gui.add_folder("Review"):
            for label in ("Next in review queue", "Previous in review queue", "Previous keyframe",
                          "Next keyframe"):
                self._button(view, label)
            view.w.queue = gui.add_markdown("")

    def _panel_box(self, view: ClientView) -> None:
        gui, w = view.client.gui, view.w
        with gui.add_folder("Box (pixels)", expand_by_default=False):
            for k in ("x", "y", "w", "h"):
                w.box[k] = gui.add_number(k, 0.0, step=0.5)
            self._wire(view, gui.add_button("Apply box"), lambda: self.apply_box_fields(view))

    def _panel_tracker(self, view: ClientView) -> None:
        gui, w = view.client.gui, view.w
        with gui.add_folder("Tracker and view", expand_by_default=False):
            w.variant = gui.add_dropdown("Preset", self.engines, initial_value=self.default_variant)
            w.half = gui.add_checkbox("Half size (faster)", False)
            w.norc = gui.add_checkbox("No relative correction", False)
            w.run = gui.add_dropdown("Show run", self._run_options(), initial_value="latest")
            w.track = gui.add_dropdown("Object", self._track_options(), initial_value=self._track_value(view))
            self._wire(view, gui.add_button("New object (draw its box)"), lambda: self.new_track(view))
            # Off by default: the dots cover a small target (toggle to see what the tracker follows).
            w.show_corners = gui.add_checkbox("Show tracked corners", False)
            w.show_search = gui.add_checkbox("Show search area", False)
            w.show_segment = gui.add_checkbox("Show FCM segment", False)
            w.reviewer = gui.add_text("Reviewer", view.reviewer)

        @w.reviewer.on_update
        def _(_ev: Any) -> None:
            def set_name() -> None:
                try:
                    name = validate_reviewer(w.reviewer.value)
                except InputError:
                    w.reviewer.value = view.reviewer  # put the valid name back
                    raise
                with view.lock:
                    view.reviewer = name
                self.refresh(view, force_panels=True)  # the header names the new reviewer now

            self._guard(view, set_name)

        @w.run.on_update
        def _(_ev: Any) -> None:
            def set_run() -> None:
                value = w.run.value
                if value != "latest" and value not in {run_id_of(r) for r in self.session.runs()}:
                    raise InputError(f"unknown run {value!r}")
                with view.lock:
                    view.run_id = None if value == "latest" else value
                self.refresh(view, force_panels=True)

            self._guard(view, set_run)

        @w.track.on_update
        def _(_ev: Any) -> None:
            def set_track() -> None:
                value = w.track.value
                tid = None if value == "none" else int_in(parse_track(value), 0, 10**9, "object")
                if tid is not None and tid not in self._tracks():
                    raise InputError(f"unknown object {value!r}")
                with view.lock:
                    view.track_id = tid
                self.refresh(view, force_panels=True)

            self._guard(view, set_track)

        for cb in (w.show_corners, w.show_search, w.show_segment):
            cb.on_update(lambda _ev: self._guard(view, lambda: self.refresh(view)))

    def _panel_timeline_and_plot(self, view: ClientView) -> None:
        gui, w = view.client.gui, view.w
        w.timeline = gui.add_image(self._timeline(view.track_id), label="Timeline (click to seek)",
                                   format="png")  # PNG: the page script takes JPEG blobs for the frame
        w.plot = gui.add_uplot(
            *self._plot_args(view), title="confidence · keyframes · queue", aspect=2.2,
            scales={"x": {"time": False, "auto": True}, "y": {"auto": False, "range": (0.0, 1.2)}},
        )

    def _panel_diagnostics(self, view: ClientView) -> None:
        gui = view.client.gui
        with gui.add_folder("Diagnostics", expand_by_default=False):
            view.w.diag = gui.add_markdown("")

    def _panel_help(self, view: ClientView) -> None:
        gui = view.client.gui
        with gui.add_folder("Keyboard shortcuts", expand_by_default=False):
            gui.add_markdown(
                "Drag on the frame to draw a box (the first box starts the object; later boxes "
                "correct the current frame).\n\n| key | action |\n|---|---|\n"
                + "\n".join(f"| {k} | {lbl} |" for lbl, _h, _m, k in COMMANDS)
            )

    def _bind_keys(self, view: ClientView) -> None:
        actions = self._actions(view)
        for label, hotkey, modifier, _k in COMMANDS:
            cmd = view.client.gui.add_command(label, hotkey=hotkey, modifier=modifier)  # type: ignore[arg-type]
            cmd.on_trigger(lambda _ev, fn=actions[label]: self._guard(view, fn))

    # -- the dropdowns' options follow the session -------------------------------------------
    def _run_options(self) -> tuple[str, ...]:
        with contextlib.suppress(Exception):
            return ("latest",) + tuple(run_id_of(r) for r in self.session.runs())
        return ("latest",)

    def _track_options(self) -> tuple[str, ...]:
        return ("none",) + tuple(f"object {t}" for t in self._tracks())

    def _track_value(self, view: ClientView) -> str:
        return "none" if view.track_id is None else f"object {view.track_id}"

    def _refresh_track_options(self) -> None:
        opts = self._track_options()
        tracks = self._tracks()
        for v in self.views():
            with v.lock:
                if v.track_id is None and not v.new_object and tracks:
                    # Another reviewer started the first object: show it here too.
                    v.track_id = tracks[0]
            if v.w.track is not None and tuple(v.w.track.options) != opts:
                v.w.track.options = opts
                want = self._track_value(v)
                if v.w.track.value != want:
                    v.w.track.value = want
