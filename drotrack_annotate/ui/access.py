"""Who may talk to the review server: Host, Origin and token checks, and the session's token.

The review server is private by default. Every HTTP request and websocket handshake is checked
before viser sees it (see :mod:`drotrack_annotate.ui.viser_compat` for where the check hooks in):

* ``Host`` must name the bound address or a localhost name. A page on ``rebind.evil.example``
  whose DNS record is switched to 127.0.0.1 (DNS rebinding) sends its own name, and is refused.
  On a wildcard bind (``0.0.0.0``) any IP literal and this machine's names are accepted:
  rebinding needs a DNS name, and beyond loopback the token is mandatory anyway.
* A websocket's ``Origin`` must be the server's own (``http://<allowed host>:<port>``): a page of
  another origin in the same browser (another local port included) cannot open it. A handshake
  without ``Origin`` does not come from a browser page and is left to the token.
* The token (``?token=`` on the websocket URL) is required unless the server runs with
  ``--no-token`` on loopback. It is random per session, kept in the session folder with mode
  0600 so a restarted server accepts the tabs still open, compared in constant time.

Everything here is pure (strings in, a reason out) except the token file.
"""

from __future__ import annotations

import collections
import errno
import ipaddress
import os
import re
import secrets
import socket
import stat
import threading
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from drotrack_annotate.errors import InputError

#: The token's file inside the session folder.
TOKEN_FILE = ".review-token"
#: Names that always mean "this machine" in a Host header.
LOCAL_NAMES = frozenset({"localhost", "127.0.0.1", "::1", "localhost.localdomain"})
#: How much of each refused path is kept, and how many are kept (memory stays bounded).
REFUSAL_PATH_CHARS = 120
REFUSAL_RING = 32


def new_token() -> str:
    return secrets.token_urlsafe(24)


def validate_token(token: object) -> str:
    """An access token: 16-128 URL-safe characters (a short one would be guessable)."""
    if not isinstance(token, str) or not re.fullmatch(r"[A-Za-z0-9_\-]{16,128}", token):
        raise InputError("token must be 16-128 characters of A-Z a-z 0-9 _ -")
    return token


def is_loopback(host: str) -> bool:
    """True when ``host`` only accepts connections from this machine."""
    if host.lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
        return True
    except ValueError:
        return False


@dataclass(frozen=True, slots=True)
class AccessPolicy:
    """What the gate accepts. ``token`` None means no token (loopback with ``--no-token``)."""

    bind_host: str
    port: int
    token: str | None
    extra_names: frozenset[str] = frozenset()  # this machine's names, for a wildcard bind

    @property
    def wildcard(self) -> bool:
        return self.bind_host in ("0.0.0.0", "::", "")

    def host_allowed(self, hostname: str) -> bool:
        h = hostname.lower().strip("[]").rstrip(".")
        if h in LOCAL_NAMES or h == self.bind_host.lower().strip("[]"):
            return True
        if _is_ip(h) and ipaddress.ip_address(h).is_loopback:
            return True
        return self.wildcard and (_is_ip(h) or h in self.extra_names)


def policy_for(bind_host: str, port: int, token: str | None) -> AccessPolicy:
    names: set[str] = set()
    if bind_host in ("0.0.0.0", "::", ""):
        for get in (socket.gethostname, socket.getfqdn):
            try:
                names.add(get().lower())
            except OSError:
                pass
    return AccessPolicy(bind_host=bind_host, port=int(port), token=token, extra_names=frozenset(names))


def split_host(value: str) -> tuple[str, int | None] | None:
    """``host[:port]`` (``[v6]:port`` too) as (host, port), None when it does not parse."""
    try:
        parts = urllib.parse.urlsplit("//" + value)
        return (parts.hostname or "", parts.port)
    except ValueError:
        return None


def check_request(policy: AccessPolicy, *, host: str | None, origin: str | None, path: str,
                  websocket: bool) -> str | None:
    """Why this request is refused, or None to let it through.

    ``host``/``origin``: the headers (None when absent); ``path``: the request target.
    """
    hp = split_host(host or "")
    if not host or hp is None or not policy.host_allowed(hp[0]):
        return "Host is not this server"
    if hp[1] is not None and hp[1] != policy.port:
        return "Host is not this server"
    if not websocket:
        return None  # the page itself is viser's static client: the websocket carries the data
    if origin is not None:
        try:
            o = urllib.parse.urlsplit(origin)
            o_port = o.port or (443 if o.scheme == "https" else 80)
        except ValueError:
            return "Origin is not this server"
        if o.scheme != "http" or not policy.host_allowed(o.hostname or "") or o_port != policy.port:
            return "Origin is not this server"
    if policy.token is not None:
        query = urllib.parse.parse_qs(urllib.parse.urlsplit(path).query, keep_blank_values=True)
        tokens = query.get("token") or []
        given = tokens[0] if len(tokens) == 1 else ""  # two tokens: ambiguous, refused
        if not secrets.compare_digest(given.encode(), policy.token.encode()):
            return "missing or wrong access token"
    return None


def tab_id(path: str) -> str | None:
    """The per-tab id the page adds to its websocket URL (``&tab=``), None if absent or odd."""
    query = urllib.parse.parse_qs(urllib.parse.urlsplit(path).query)
    t = (query.get("tab") or [""])[0]
    return t if 8 <= len(t) <= 40 and t.isalnum() else None


@dataclass
class RefusalLog:
    """Refused requests: a count and the last few paths, truncated (memory stays bounded
    whatever a client sends)."""

    count: int = 0
    recent: collections.deque = field(default_factory=lambda: collections.deque(maxlen=REFUSAL_RING))
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, reason: str, path: str) -> None:
        with self._lock:
            self.count += 1
            self.recent.append((reason, path.split("?")[0][:REFUSAL_PATH_CHARS]))

    def __len__(self) -> int:
        return self.count


def read_token(folder: Path) -> str | None:
    """The session's review token from ``folder/.review-token``; None when there is none yet.

    Never follows a symlink: the session may come from someone else. A token file that is not
    a regular file of ours with mode 0600 is refused (a secret others can read is no secret).
    """
    path = Path(folder) / TOKEN_FILE
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        if path.is_symlink():  # dangling
            raise InputError(f"{path}: is a symbolic link; refusing to use it (delete it)") from None
        return None
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise InputError(f"{path}: is a symbolic link; refusing to use it (delete it)") from None
        raise
    with os.fdopen(fd, "r") as f:
        st = os.fstat(f.fileno())
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
            raise InputError(f"{path}: must be a file of yours with mode 0600 (delete it to get a new token)")
        token = f.read(256).strip()
    return validate_token(token)


def store_token(folder: Path, token: str) -> None:
    """Write ``token`` to ``folder/.review-token`` (0600). ``O_EXCL|O_NOFOLLOW``: a file or link
    planted there meanwhile is never followed or overwritten."""
    path = Path(folder) / TOKEN_FILE
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError:
        raise InputError(f"{path}: appeared while starting; refusing to overwrite it") from None
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
        f.flush()
        os.fsync(f.fileno())


def load_or_create_token(folder: Path) -> str:
    """The session's token, created (and stored) on first use."""
    token = read_token(folder)
    if token is None:
        token = new_token()
        store_token(folder, token)
    return token


def _one(headers: Any, name: str) -> str | None:
    """The header's value; None when absent or given more than once (ambiguous: refused)."""
    values = headers.get_all(name)
    return values[0] if len(values) == 1 else None


def make_gate(policy: Callable[[], AccessPolicy | None], refusals: RefusalLog) -> Callable[[Any, Any], Any]:
    """A websockets ``process_request`` hook: HTTP 403 for a refused request (before any
    websocket upgrade), None to let it through. ``policy()`` is None until the port is known."""

    def gate(connection: Any, request: Any) -> Any:
        headers = request.headers
        is_ws = (headers.get_all("Upgrade") or [""])[0].lower() == "websocket"
        origins = headers.get_all("Origin")
        p = policy()
        if p is None:
            reason: str | None = "server starting"
        elif len(origins) > 1:
            reason = "Origin is not this server"
        else:
            reason = check_request(p, host=_one(headers, "Host"), origin=origins[0] if origins else None,
                                   path=request.path, websocket=is_ws)
        if reason is None:
            return None
        refusals.add(reason, request.path)
        return connection.respond(403, f"drotrack-annotate: {reason}\n")

    return gate
