"""Atomic, durable file writes: the one place the tool creates output files.

Every output is written to a temporary sibling, fsynced, then renamed over the target, so an
interrupted write (Ctrl-C, kill, disk full) leaves the previous file intact and never a
half-written one.

Files inside a session folder go through the ``*_under`` helpers: a session is data from
elsewhere (a colleague's copy, an archive), so a symbolic link inside it is never followed
when writing. Each path component below the session folder is opened relative to its parent's
descriptor with ``O_NOFOLLOW``, so a link planted as ``.lock``, ``journal.jsonl`` or ``runs/``
is refused (:class:`SymlinkRefused`, naming the path) instead of truncating or writing a file
outside the folder. The session folder itself may be a link: the user named it.
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import IO

from drotrack_annotate.errors import InputError, StoreError


def check_output_path(path: Path, force: bool) -> None:
    """Refuse to overwrite an existing output unless ``force``; refuse a missing parent."""
    if path.exists() and not force:
        raise InputError(f"{path}: already exists (use --force to overwrite)")
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{path}: parent folder {parent} does not exist")


def fsync_dir(path: Path) -> None:
    """Make a rename inside ``path`` durable (POSIX: the directory entry must be synced)."""
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _read_umask() -> int:
    # os.umask can only be read by setting it; do it once, at import, before other threads.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _read_umask()


def _final_mode(path: Path) -> int:
    """The mode a normally created file would get (mkstemp's files are 0600)."""
    with contextlib.suppress(OSError):
        return path.stat().st_mode & 0o7777  # replacing a file keeps its permissions
    return 0o666 & ~_UMASK


@contextlib.contextmanager
def atomic_write(path: Path | str, mode: str = "wb") -> Iterator[IO]:
    """Open a temporary file next to ``path``; on success fsync and rename it into place.

    On any exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    tmp_path = Path(tmp)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fchmod(fh.fileno(), _final_mode(path))
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
        fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp_path.unlink()
        raise


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    with atomic_write(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: Path | str, text: str) -> None:
    with atomic_write(path, "w") as fh:
        fh.write(text)


# --------------------------------------------------------------------------------------------
# Inside a session folder: never through a symbolic link
# --------------------------------------------------------------------------------------------
class SymlinkRefused(StoreError):
    """A session file (or a folder on the way to it) is a symbolic link."""


def _refused(path: Path) -> SymlinkRefused:
    return SymlinkRefused(
        f"{path}: is a symbolic link; a session never writes through links (a received session may "
        "point them anywhere): replace it with a plain file or folder, or remove it"
    )


def _rel_parts(rel: str | Path) -> tuple[str, ...]:
    parts = Path(rel).parts
    if not parts or Path(rel).is_absolute() or any(p in ("", ".", "..") for p in parts):
        raise ValueError(f"not a plain relative path inside a session: {rel!r}")
    return parts


@contextlib.contextmanager
def _parent_fd(root: Path, rel: str | Path) -> Iterator[tuple[int, str]]:
    """A descriptor of ``rel``'s parent folder (walked from ``root`` without following links)
    and ``rel``'s last component."""
    parts = _rel_parts(rel)
    dfd = os.open(root, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    try:
        for i, name in enumerate(parts[:-1]):
            try:
                nfd = os.open(name, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC, dir_fd=dfd)
            except OSError as e:
                if e.errno in (errno.ELOOP, errno.ENOTDIR) and _is_link(dfd, name):
                    raise _refused(root.joinpath(*parts[: i + 1])) from None
                raise
            os.close(dfd)
            dfd = nfd
        yield dfd, parts[-1]
    finally:
        os.close(dfd)


def _is_link(dfd: int, name: str) -> bool:
    try:
        return stat.S_ISLNK(os.stat(name, dir_fd=dfd, follow_symlinks=False).st_mode)
    except OSError:
        return False


def open_under(root: Path, rel: str | Path, flags: int, mode: int = 0o644) -> int:
    """``os.open(root/rel, flags)`` that never follows a link below ``root`` (SymlinkRefused)."""
    with _parent_fd(root, rel) as (dfd, name):
        try:
            return os.open(name, flags | os.O_NOFOLLOW | os.O_CLOEXEC, mode, dir_fd=dfd)
        except OSError as e:
            # O_NOFOLLOW on a link: ELOOP (Linux); O_CREAT|O_EXCL on one: EEXIST.
            if e.errno in (errno.ELOOP, errno.EEXIST, errno.EMLINK) and _is_link(dfd, name):
                raise _refused(root / rel) from None
            raise


def read_under(root: Path, rel: str | Path) -> bytes:
    """The bytes of ``root/rel`` (FileNotFoundError if missing; SymlinkRefused if a link)."""
    fd = open_under(root, rel, os.O_RDONLY)
    with os.fdopen(fd, "rb") as fh:
        return fh.read()


def mkdir_under(root: Path, rel: str | Path) -> None:
    """``mkdir -p``-like for one level: create ``root/rel`` unless it is already a real folder."""
    with _parent_fd(root, rel) as (dfd, name):
        try:
            os.mkdir(name, 0o777, dir_fd=dfd)
        except FileExistsError:
            st = os.stat(name, dir_fd=dfd, follow_symlinks=False)
            if stat.S_ISLNK(st.st_mode):
                raise _refused(root / rel) from None
            if not stat.S_ISDIR(st.st_mode):
                raise StoreError(f"{root / rel}: exists and is not a folder") from None


def replace_under(root: Path, src: str | Path, dst: str | Path) -> None:
    """``os.replace`` of two paths inside ``root`` (their folders reached without links)."""
    with _parent_fd(root, src) as (sfd, sname), _parent_fd(root, dst) as (dfd, dname):
        os.replace(sname, dname, src_dir_fd=sfd, dst_dir_fd=dfd)


def unlink_under(root: Path, rel: str | Path, missing_ok: bool = True) -> None:
    """Remove ``root/rel`` (a link is removed itself, never its target)."""
    with _parent_fd(root, rel) as (dfd, name):
        try:
            os.unlink(name, dir_fd=dfd)
        except FileNotFoundError:
            if not missing_ok:
                raise


def fsync_dir_under(root: Path, rel: str | Path = ".") -> None:
    """fsync the folder ``root/rel`` (``"."``: root itself), reached without links."""
    with contextlib.suppress(OSError):
        if str(rel) == ".":
            fd = os.open(root, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
        else:
            fd = open_under(root, rel, os.O_RDONLY | os.O_DIRECTORY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def refuse_links(root: Path, names: Iterable[str]) -> None:
    """SymlinkRefused for the first of ``root/name`` (and, for folders, their entries) that is
    a symbolic link. A clear refusal at open, before anything is read or written; the
    ``*_under`` helpers still hold at every write (the folder can change after this check)."""
    for name in names:
        p = root / name
        try:
            st = os.lstat(p)
        except FileNotFoundError:
            continue
        if stat.S_ISLNK(st.st_mode):
            raise _refused(p)
        if stat.S_ISDIR(st.st_mode):
            with os.scandir(p) as it:
                for entry in it:
                    if entry.is_symlink():
                        raise _refused(p / entry.name)


@contextlib.contextmanager
def atomic_write_under(root: Path, rel: str | Path, mode: str = "wb", perms: int | None = None) -> Iterator[IO]:
    """:func:`atomic_write` for a file inside a session: the temporary file is created with
    ``O_EXCL | O_NOFOLLOW`` and renamed through folder descriptors, never through a link.
    ``perms``: the file's mode (e.g. 0o600 for a secret), else the umask's default."""
    rel = Path(rel)
    tmp = rel.with_name(f".{rel.name}.{os.urandom(6).hex()}.tmp")
    fd = open_under(root, tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fchmod(fh.fileno(), perms if perms is not None else 0o666 & ~_UMASK)
            os.fsync(fh.fileno())
        replace_under(root, tmp, rel)
        fsync_dir_under(root, rel.parent if str(rel.parent) != "." else ".")
    except BaseException:
        with contextlib.suppress(OSError):
            unlink_under(root, tmp)
        raise
