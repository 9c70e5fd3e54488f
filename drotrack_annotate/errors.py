"""The tool's exceptions. The CLI turns every :class:`DroTrackError` into a one-line message and
a non-zero exit (one place: :mod:`drotrack_annotate.cli`); anything else is a bug."""

from __future__ import annotations


class DroTrackError(Exception):
    """Base of every error the tool reports to a user as a one-line message."""


class InputError(DroTrackError, ValueError):
    """Bad user input: a box, a parameter, a file's content. The message names the problem."""


class SourceError(DroTrackError):
    """A video, a frame folder or a session that cannot be read (missing, corrupt, empty)."""


class StoreError(DroTrackError):
    """An MCAP file that is truncated, corrupt, or of a newer format version."""


class WeightsUnavailable(DroTrackError):
    """CNN weights are not on this machine (they are never downloaded)."""
