"""Edit history and undo/redo of a session, per reviewer."""

from __future__ import annotations

import contextlib
import logging

from drotrack_annotate.session_model import Change, Edit

log = logging.getLogger(__name__)


class HistoryMixin:
    """The edit history and each reviewer's undo and redo (see :class:`Session`)."""

    # -- history ------------------------------------------------------------------------------
    def history(self, track_id: int | None = None, frame: int | None = None) -> list[Edit]:
        """Every edit (oldest first) touching ``track_id`` / ``frame`` (None: any)."""
        with self._lock:
            out = []
            for e in self._history:
                if track_id is not None and track_id not in e.track_ids:
                    continue
                if frame is not None and not any(
                    c.frame == frame and (track_id is None or c.track_id == track_id) for c in e.changes
                ):
                    continue
                out.append(e)
            return out

    def can_undo(self, reviewer: str | None = None) -> bool:
        with self._lock:
            return self._find(self._undo, reviewer) is not None

    def can_redo(self, reviewer: str | None = None) -> bool:
        with self._lock:
            return self._find(self._redo, reviewer) is not None

    # -- undo / redo --------------------------------------------------------------------------
    def undo(self, reviewer: str | None = None) -> bool:
        """Undo the newest edit (of ``reviewer`` if given). False when there is nothing to undo.

        Cells changed since by another edit keep that edit's value (last writer wins).
        """
        with self._lock:
            eid = self._find(self._undo, reviewer)
            if eid is None:
                return False
            # Journalled even when every cell was overwritten since (empty inverse): one undo
            # always consumes exactly one edit, never silently reaching further back.
            self._commit("undo", reviewer or self._by_id[eid].reviewer, self._inverse(self._by_id[eid]), target=eid, force=True)
            return True

    def redo(self, reviewer: str | None = None) -> bool:
        """Redo the newest undone edit (of ``reviewer`` if given). False when there is none."""
        with self._lock:
            eid = self._find(self._redo, reviewer)
            if eid is None:
                return False
            self._commit("redo", reviewer or self._by_id[eid].reviewer, self._inverse(self._by_id[eid]), target=eid, force=True)
            return True

    def _inverse(self, e: Edit) -> list[Change]:
        out = []
        for c in e.changes:
            cur = self._cell(c.track_id, c.frame, c.layer)
            if cur == c.after:
                out.append(Change(c.track_id, c.frame, c.layer, cur, c.before))
        return out

    def _find(self, stack: list[str], reviewer: str | None) -> str | None:
        for eid in reversed(stack):
            if reviewer is None or self._by_id[eid].reviewer == reviewer:
                return eid
        return None

    def _remember(self, e: Edit) -> None:
        """Add to the history and keep the undo/redo stacks (rebuilt the same way on open)."""
        self._history.append(e)
        self._by_id[e.edit_id] = e
        if e.op == "undo":
            with contextlib.suppress(ValueError):
                self._undo.remove(e.target)  # type: ignore[arg-type]
            self._redo.append(e.edit_id)
        elif e.op == "redo":
            with contextlib.suppress(ValueError):
                self._redo.remove(e.target)  # type: ignore[arg-type]
            self._undo.append(e.edit_id)
        elif e.op == "import_gt":
            # The ingest's ground truth is not the reviewer's to undo; it is imported once.
            self._flags["gt_imported"] = True
        else:
            self._undo.append(e.edit_id)
            # A new edit ends the redo chain of its author (others keep theirs).
            self._redo = [r for r in self._redo if self._by_id[r].reviewer != e.reviewer]

