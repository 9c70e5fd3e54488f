"""``review`` and ``demo`` as a user runs them: real processes, real ports, Ctrl-C / SIGTERM."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest

from drotrack_annotate.session import Session
from drotrack_annotate.types import BoxSource
from uikit import UI_WAIT_S, make_ui_session, token_of

EXE = [sys.executable, "-m", "drotrack_annotate"]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli") / "base.session"
    make_ui_session(root, n=20)
    return root


@pytest.fixture()
def sess(base, tmp_path):
    root = tmp_path / "c.session"
    shutil.copytree(base, root)
    return root


def run(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([*EXE, *args], capture_output=True, text=True, timeout=timeout)


def one_line_error(p: subprocess.CompletedProcess, *needles: str) -> None:
    assert p.returncode != 0
    err = p.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for n in needles:
        assert n in err, err


def start(*args: str) -> tuple[subprocess.Popen, str, list[str]]:
    """Start a serving command; return it, the URL it printed and its stdout lines so far."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([*EXE, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines: list[str] = []
    end = time.monotonic() + 300  # a hang, not a speed: demo ingests and tracks first
    while time.monotonic() < end:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line.rstrip())
        if line.startswith("Open "):
            return p, line.split(" ", 1)[1].strip(), lines
    p.kill()
    raise AssertionError(f"no URL printed: {lines} {p.stderr.read()}")


def cli(*args: str):
    """In-process (fast) for commands that fail before serving."""
    from click.testing import CliRunner

    from drotrack_annotate.cli import main

    return CliRunner().invoke(main, list(args))


def test_review_errors_are_one_line(sess, tmp_path):
    for args, needles in (
        (("review", str(tmp_path / "missing")), ("no such session folder",)),
        (("review", str(sess), "--token", "short"), ("token",)),
        (("review", str(sess), "--reviewer", "a\tb"), ("reviewer name",)),
        (("review", str(sess), "--host", "0.0.0.0", "--no-token"), ("--no-token", "loopback")),
        (("review", str(sess), "--no-token", "--token", "T" * 20), ("--no-token",)),
    ):
        r = cli(*args)
        assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
        err = r.stderr.strip()
        assert "Traceback" not in err and len(err.splitlines()) == 1, err
        assert all(n in err for n in needles), err
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        port = s.getsockname()[1]
        # A real process: the message is what a user sees on the terminal.
        one_line_error(run("review", str(sess), "--port", str(port)), f"port {port}", "in use")
    finally:
        s.close()
    # The failed starts left the session closed and unlocked.
    Session.open(sess).close()


def test_review_serves_and_ctrl_c_saves(sess):
    p, url, lines = start("review", str(sess), "--port", "0", "--reviewer", "dora")
    try:
        # Private by default, also on loopback: the URL carries the session's token, which is
        # kept in the session folder, readable by its owner only.
        assert url.startswith("http://127.0.0.1:")
        token = token_of(url)
        assert token and len(token) >= 24, url
        tok_file = sess / ".review-token"
        assert tok_file.read_text().strip() == token
        assert (tok_file.stat().st_mode & 0o777) == 0o600
        assert any("as dora" in ln for ln in lines)
        html = urllib.request.urlopen(url, timeout=UI_WAIT_S).read()
        assert b"<html" in html.lower()
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert "Saved" in out and "Traceback" not in err
    assert (sess / "annotations.mcap").is_file()
    # The lock is released: the session opens for writing again.
    Session.open(sess).close()
    # A restart of the same session keeps the token: open tabs reconnect with their URL.
    p, url2, _ = start("review", str(sess), "--port", "0")
    try:
        assert token_of(url2) == token
    finally:
        p.send_signal(signal.SIGTERM)
        _out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err


def test_review_no_token_on_loopback(sess):
    p, url, _ = start("review", str(sess), "--port", "0", "--no-token")
    try:
        assert "token" not in url and token_of(url) is None
        assert urllib.request.urlopen(url, timeout=UI_WAIT_S).status == 200
    finally:
        p.send_signal(signal.SIGTERM)
        _out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert not (sess / ".review-token").exists()


def test_review_refuses_a_symlinked_token_file(sess, tmp_path):
    target = tmp_path / "elsewhere.txt"
    target.write_text("precious\n")
    (sess / ".review-token").symlink_to(target)
    one_line_error(run("review", str(sess), "--port", "0"), ".review-token", "symbolic link")
    assert target.read_text() == "precious\n"
    (sess / ".review-token").unlink()
    (sess / ".review-token").write_text("A" * 30 + "\n")
    os.chmod(sess / ".review-token", 0o644)  # readable by others: not a secret any more
    one_line_error(run("review", str(sess), "--port", "0"), ".review-token", "0600")


def test_review_beyond_loopback_warns_and_needs_token(sess):
    p, url, _ = start("review", str(sess), "--host", "0.0.0.0", "--port", "0")
    try:
        assert "?websocket=" in url and "token%3D" in url
    finally:
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=120)
    assert p.returncode == 0 and "Saved" in out
    assert "warning: listening on 0.0.0.0" in err


def test_demo_ingests_tracks_and_serves(tmp_path):
    where = tmp_path / "demo.session"
    p, url, lines = start("demo", "--session", str(where), "--port", "0", "-q")
    try:
        assert any(str(where) in ln for ln in lines)  # says where the session is
        assert token_of(url) == (where / ".review-token").read_text().strip()
        assert urllib.request.urlopen(url, timeout=UI_WAIT_S).status == 200
    finally:
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    with Session.open(where, read_only=True) as s:
        tid = s.tracks()[0].track_id
        labs = s.labels(tid)
        assert labs[0].source is BoxSource.CORRECTED
        assert sum(lab.source is BoxSource.PROPOSAL for lab in labs) == len(s) - 1
    # A second run reuses the session (no re-ingest, no second track).
    p2 = run("demo", "--session", str(where), "--no-serve", "-q")
    assert p2.returncode == 0, p2.stderr
    assert "Ingesting" not in p2.stdout
    with Session.open(where, read_only=True) as s:
        assert len(s.tracks()) == 1
