"""The one test-only hook of the package: pause long work at a known frame until a signal.

Tests of Ctrl-C / SIGKILL during ``track``, ``ingest`` and ``export`` must interrupt the work
*in the middle*, whatever the machine's speed: on a loaded machine a 3000-frame run can end
before a test that watches its progress bar gets to send the signal. With
``DROTRACK_TEST_PAUSE_AFTER_FRAME=N`` in the environment, the frame loops of those commands
call :func:`pause_point` after every frame; after frame ``N`` (``N`` frames done) it writes
``drotrack-test: paused after frame N`` to stderr and blocks until a signal arrives, then lets
that signal act as it would have at that point (Ctrl-C raises KeyboardInterrupt there,
SIGKILL ends the process).

It cannot trigger by accident: the variable's name says what it is for, only a plain positive
integer arms it (anything else is ignored), and it pauses at most once per process, only in
the main thread (where Python runs signal handlers). Unset -- always, outside the tests -- it
costs one dictionary look-up per call.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time

ENV = "DROTRACK_TEST_PAUSE_AFTER_FRAME"
MARKER = "drotrack-test: paused after frame"
#: The signals a paused process waits for (what the tests send; SIGKILL needs no waiting).
_SIGNALS = {signal.SIGINT, signal.SIGTERM}
_paused = False


def _armed_frame() -> int | None:
    value = os.environ.get(ENV, "")
    return int(value) if value.isdigit() and int(value) > 0 else None


def pause_point(done: int) -> None:
    """Called by the frame loops after ``done`` frames; pauses once at the armed frame."""
    global _paused
    if _paused or ENV not in os.environ or done != _armed_frame():
        return
    if threading.current_thread() is not threading.main_thread():
        return
    _paused = True
    # Catch the signals with Python handlers, then say so, then wait. Not sigwait() under a
    # blocked mask: the mask is this thread's only, and a process-directed signal goes to any
    # thread that does not block it -- a frame-decode worker -- where sigwait never sees it
    # (ingest hung 120 s that way in CI). Python runs its handlers in the main thread whichever
    # thread the kernel picked, so the flag is set in every case; a signal sent the moment the
    # marker is read is caught too, as the handlers are in place before the marker is written.
    got: list[int] = []

    def note(signum: int, _frame: object) -> None:
        got.append(signum)

    old = {s: signal.signal(s, note) for s in _SIGNALS}
    try:
        sys.stderr.write(f"\n{MARKER} {done}\n")
        sys.stderr.flush()
        while not got:
            time.sleep(0.02)  # a handler interrupts the sleep when the main thread gets the signal
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
    signal.raise_signal(got[0])  # handled as if it had arrived here, e.g. KeyboardInterrupt
