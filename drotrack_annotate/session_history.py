"""Edit history and undo/redo of a session, per reviewer."""

from __future__ import annotations

import contextlib
import logging
from dataclasses import replace

from drotrack_annotate.errors import InputError
from drotrack_annotate.session_model import Change, Edit

#: How many changed cells the history keeps with their values, newest first (undo and redo edits
#: count too): undo and redo reach back that far, about 10 full re-tracks of a 5,000-frame clip
#: or 50,000 box edits. Older edits stay in the history (who, what, when, how many cells) but
#: cannot be undone. This bounds what every save writes and every open reads, whatever the
#: number of past runs.
HISTORY_CELLS = 50_000


class UndoBlocked(InputError):
    """An undo/redo refused because someone changed the edit's cells since (says who)."""

log = logging.getLogger(__name__)


class HistoryMixin:
    """The edit history and each reviewer's undo and redo (see :class:`Session`)."""

    # -- history ------------------------------------------------------------------------------
    def history(self, track_id: int | None = None, frame: int | None = None) -> list[Edit]:
        """Every edit (oldest first) touching ``track_id`` / ``frame`` (None: any)."""
        self._ensure_history()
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
        self._ensure_history()
        with self._lock:
            return self._find(self._undo, reviewer) is not None

    def can_redo(self, reviewer: str | None = None) -> bool:
        self._ensure_history()
        with self._lock:
            return self._find(self._redo, reviewer) is not None

    # -- undo / redo --------------------------------------------------------------------------
    def undo(self, reviewer: str | None = None) -> bool:
        """Undo the newest edit (of ``reviewer`` if given). False when there is nothing to undo.

        Only while nobody has changed its cells since: otherwise :class:`UndoBlocked` (an
        InputError the UI shows) says whose edit is in the way, and nothing changes (the edit
        stays undoable once that edit is undone). So an undo never takes back someone else's
        work, and never puts back a box its author withdrew.
        """
        with self._lock:
            eid = self._find(self._undo, reviewer)
            if eid is None:
                return False
            e = self._by_id[eid]
            self._commit("undo", reviewer or e.reviewer, self._inverse(e, "undo"), target=eid, force=True)
            return True

    def redo(self, reviewer: str | None = None) -> bool:
        """Redo the newest undone edit (of ``reviewer`` if given). False when there is none.

        Refused like :meth:`undo` (UndoBlocked) when someone changed those cells since the undo."""
        with self._lock:
            eid = self._find(self._redo, reviewer)
            if eid is None:
                return False
            e = self._by_id[eid]
            self._commit("redo", reviewer or e.reviewer, self._inverse(e, "redo"), target=eid, force=True)
            return True

    def _inverse(self, e: Edit, what: str) -> list[Change]:
        """The changes that take ``e`` back; UndoBlocked if a cell is no longer what ``e`` left."""
        out = []
        for c in e.changes:
            cur = self._cell(c.track_id, c.frame, c.layer)
            if cur != c.after:
                raise UndoBlocked(self._blocked_message(e, c, what))
            out.append(Change(c.track_id, c.frame, c.layer, cur, c.before))
        return out

    def _blocked_message(self, e: Edit, c: Change, what: str) -> str:
        later = next(
            (h for h in reversed(self._history) if h.seq > e.seq and any(
                (x.track_id, x.frame, x.layer) == (c.track_id, c.frame, c.layer) for x in h.changes)),
            None,
        )
        where = f"track {c.track_id}" + (f" frame {c.frame}" if c.frame >= 0 else "")
        mine = e.op if what == "undo" else f"undo of {self._by_id[e.target].op if e.target in self._by_id else 'an edit'}"
        if later is None:
            return f"cannot {what} {e.reviewer}'s {mine} on {where}: it was changed since"
        who = "you" if later.reviewer == e.reviewer else later.reviewer
        return (
            f"cannot {what} {e.reviewer}'s {mine} on {where}: {who} changed it since ({later.op}); "
            f"{'undo that first' if who == 'you' else f'ask {who} to undo it, or edit the frame'}"
        )

    def _find(self, stack: list[str], reviewer: str | None) -> str | None:
        for eid in reversed(stack):
            if reviewer is None or self._by_id[eid].reviewer == reviewer:
                return eid
        return None

    def _remember(self, e: Edit) -> None:
        """Add to the history and keep the undo/redo stacks (rebuilt the same way on open)."""
        self._history.append(e)
        self._by_id[e.edit_id] = e
        if e.forgotten and not e.changes:
            pass  # compacted: kept in the history, no longer undoable
        elif e.op == "undo":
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
        self._kept_cells += len(e.changes)
        self._compact()

    def _compact(self) -> None:
        """Forget the cell values of the oldest edits beyond :data:`HISTORY_CELLS` (never the
        newest edit): saves and opens then cost the same after 40 re-tracks as after 4."""
        while self._kept_cells > HISTORY_CELLS and self._compact_at < len(self._history) - 1:
            i = self._compact_at
            self._compact_at += 1
            old = self._history[i]
            if not old.changes:
                continue
            new = replace(old, changes=(), forgotten=old.forgotten + len(old.changes))
            self._history[i] = self._by_id[old.edit_id] = new
            self._edit_json.pop(old.edit_id, None)  # its record changed
            self._kept_cells -= len(old.changes)
            for stack in (self._undo, self._redo):
                with contextlib.suppress(ValueError):
                    stack.remove(old.edit_id)
