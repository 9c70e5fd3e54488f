"""The review server is private by default: Host, Origin and token checked before viser sees a
request; the token kept in the session folder; refusals recorded in bounded memory.

Proved three ways: the pure check on a table of requests; a raw websocket/HTTP client against
a real server (refused with HTTP 403 before any upgrade, so viser never sends a byte); and a
real headless Chromium, from a page of another origin and from a rebinding host name."""

from __future__ import annotations

import http.client
import os
import shutil
import socket
import threading
from http.server import BaseHTTPRequestHandler, HTTPServer
from pathlib import Path

import pytest

from drotrack_annotate.errors import InputError
from drotrack_annotate.session import Session
from drotrack_annotate.ui.access import (
    REFUSAL_PATH_CHARS,
    REFUSAL_RING,
    TOKEN_FILE,
    AccessPolicy,
    check_request,
    load_or_create_token,
    tab_id,
)
from drotrack_annotate.ui.app import ReviewApp
from uikit import UI_WAIT_MS, UI_WAIT_S, FakeClient, make_ui_session, token_query, wait_for

CHROMIUM = Path("/usr/bin/chromium")
TOKEN = "T" * 24
P = AccessPolicy(bind_host="127.0.0.1", port=8080, token=TOKEN)
OK_PATH = f"/?token={TOKEN}"


# -- the pure check ----------------------------------------------------------------------------
@pytest.mark.parametrize("host, origin, path, ws, refused", [
    ("127.0.0.1:8080", "http://127.0.0.1:8080", OK_PATH, True, None),
    ("localhost:8080", "http://localhost:8080", OK_PATH, True, None),
    ("[::1]:8080", "http://[::1]:8080", OK_PATH, True, None),
    ("127.0.0.1:8080", None, OK_PATH, True, None),  # not a browser page: the token decides
    ("127.0.0.1:8080", None, "/", False, None),  # the static page itself
    ("rebind.evil.example:8080", "http://rebind.evil.example:8080", OK_PATH, True, "Host"),
    ("rebind.evil.example:8080", None, "/", False, "Host"),  # DNS rebinding, plain HTTP
    (None, None, OK_PATH, True, "Host"),
    ("127.0.0.1:9999", "http://127.0.0.1:9999", OK_PATH, True, "Host"),
    ("127.0.0.1:8080", "http://127.0.0.1:9999", OK_PATH, True, "Origin"),  # another local app
    ("127.0.0.1:8080", "http://evil.example", OK_PATH, True, "Origin"),
    ("127.0.0.1:8080", "null", OK_PATH, True, "Origin"),  # sandboxed iframe, file:// page
    ("127.0.0.1:8080", "https://127.0.0.1:8080", OK_PATH, True, "Origin"),
    ("127.0.0.1:8080", "http://127.0.0.1:8080", "/", True, "token"),
    ("127.0.0.1:8080", "http://127.0.0.1:8080", "/?token=" + "U" * 24, True, "token"),
    ("127.0.0.1:8080", "http://127.0.0.1:8080", "/?token=" + TOKEN[:-1], True, "token"),
    ("127.0.0.1:8080", "http://127.0.0.1:8080", "/?x=1&token=&token=" + TOKEN, True, "token"),
    ("127.0.0.1:8080", "http://127.0.0.1:8080", "/?websocket=x%3Ftoken%3D" + TOKEN, True, "token"),
])
def test_check_request(host, origin, path, ws, refused):
    reason = check_request(P, host=host, origin=origin, path=path, websocket=ws)
    if refused is None:
        assert reason is None
    else:
        assert reason is not None and refused in reason


def test_wildcard_bind_accepts_addresses_and_own_names_only():
    p = AccessPolicy(bind_host="0.0.0.0", port=80, token=None, extra_names=frozenset({"labhost"}))
    for host in ("192.168.1.7", "10.0.0.2:80", "labhost", "LABHOST.", "[fe80::1]"):
        assert check_request(p, host=host, origin=None, path="/", websocket=False) is None, host
    assert check_request(p, host="rebind.evil.example", origin=None, path="/", websocket=False)
    no_tok = AccessPolicy(bind_host="127.0.0.1", port=80, token=None)
    assert check_request(no_tok, host="localhost", origin="http://localhost", path="/", websocket=True) is None


def test_tab_ids_are_validated():
    assert tab_id("/?token=x&tab=0123abcd0123abcd") == "0123abcd0123abcd"
    for bad in ("/?tab=short", "/?tab=" + "a" * 41, "/?tab=../../etc", "/"):
        assert tab_id(bad) is None


def test_token_file_is_created_0600_reused_and_never_follows_links(tmp_path):
    tok = load_or_create_token(tmp_path)
    f = tmp_path / TOKEN_FILE
    assert f.read_text().strip() == tok and (f.stat().st_mode & 0o777) == 0o600
    assert load_or_create_token(tmp_path) == tok
    f.unlink()
    outside = tmp_path / "outside"
    f.symlink_to(outside)  # dangling: writing through it would create a file outside
    with pytest.raises(InputError, match="symbolic link"):
        load_or_create_token(tmp_path)
    assert not outside.exists()
    outside.write_text("precious")
    with pytest.raises(InputError, match="symbolic link"):
        load_or_create_token(tmp_path)
    assert outside.read_text() == "precious"
    f.unlink()
    f.write_text("A" * 30)
    os.chmod(f, 0o640)
    with pytest.raises(InputError, match="0600"):
        load_or_create_token(tmp_path)
    os.chmod(f, 0o600)
    assert load_or_create_token(tmp_path) == "A" * 30
    f.write_text("short")
    with pytest.raises(InputError, match="token"):
        load_or_create_token(tmp_path)


# -- a real server, raw clients ------------------------------------------------------------------
@pytest.fixture(scope="module")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("acc") / "a.session"
    make_ui_session(root, n=12)
    s = Session.open(root, autosave_s=None)
    app = ReviewApp(s, port=0, reviewer="alice").start()
    yield app
    app.stop()
    s.close()


def raw_handshake(port: int, path: str, headers: dict[str, str]) -> bytes:
    """Send a websocket upgrade by hand; return every byte the server sent until it closed."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=UI_WAIT_S)
    try:
        lines = [f"GET {path} HTTP/1.1", "Upgrade: websocket", "Connection: Upgrade",
                 "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version: 13",
                 "Sec-WebSocket-Protocol: viser-v1.1.1"]
        lines += [f"{k}: {v}" for k, v in headers.items()]
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        got = b""
        while True:
            chunk = sock.recv(65536)
            if not chunk:
                return got
            got += chunk
            if got.startswith(b"HTTP/1.1 101"):
                return got  # upgraded: the caller only needs to know it was let in
    finally:
        sock.close()


def test_raw_clients_are_refused_before_viser_sends_a_byte(served):
    app = served
    port, good = app.port, f"127.0.0.1:{app.port}"
    before = app.refusals.count
    for path, headers in (
        (f"/?token={app.token}", {"Host": good, "Origin": "http://evil.example"}),
        (f"/?token={app.token}", {"Host": good, "Origin": f"http://127.0.0.1:{port + 1}"}),
        (f"/?token={app.token}", {"Host": f"rebind.evil.example:{port}"}),
        (f"/?token={app.token}", {}),  # no Host at all
        ("/", {"Host": good, "Origin": f"http://{good}"}),
        ("/?token=" + "x" * 32, {"Host": good}),
    ):
        reply = raw_handshake(port, path, headers)
        head, _, body = reply.partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 403"), (headers, reply[:200])
        assert b"Upgrade" not in head and body.startswith(b"drotrack-annotate:"), reply[:300]
        assert len(body) < 100  # a short reason, and nothing from viser
    assert app.refusals.count == before + 6
    # The same handshake with Host, Origin and token right is let in.
    ok = raw_handshake(port, f"/?token={app.token}", {"Host": good, "Origin": f"http://{good}"})
    assert ok.startswith(b"HTTP/1.1 101")
    # Plain HTTP: the page for the right Host, 403 for a rebinding one.
    # (Without Accept-Encoding too, as curl asks: that once failed the handshake, HTTP 500.)
    for host, status, plain in ((good, 200, False), (good, 200, True), ("localhost", 200, False),
                                ("rebind.evil.example", 403, False)):
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=UI_WAIT_S)
        c.putrequest("GET", "/", skip_host=True, skip_accept_encoding=plain)
        c.putheader("Host", host)
        c.endheaders()
        r = c.getresponse()
        body = r.read()
        assert r.status == status, host
        if status == 200:
            assert b"drotrack-tab" in body  # the page script is in the page
        c.close()


def test_websocket_clients_with_bad_origin_host_or_token_get_nothing(served):
    app = served
    q = token_query(app)
    for kw in ({"query": ""}, {"query": "?token=" + "y" * 30},
               {"query": q, "headers": {"Origin": "http://evil.example"}}):
        c = FakeClient(app.port, **kw)
        assert c.closed.wait(UI_WAIT_S) and c.refused == 403 and c.received == 0, kw
    c = FakeClient(app.port, query=q, headers={"Origin": f"http://127.0.0.1:{app.port}"})
    try:
        wait_for(lambda: c.received > 0, what="the UI for the right origin and token")
    finally:
        c.close()


def test_the_refusal_record_stays_small(served):
    app = served
    before = app.refusals.count
    long_path = "/" + "a" * 7000 + "?token=nope"
    for _ in range(300):
        raw_handshake(app.port, long_path, {"Host": f"127.0.0.1:{app.port}"})
    assert app.refusals.count == before + 300
    assert len(app.refusals.recent) == REFUSAL_RING
    assert all(len(p) <= REFUSAL_PATH_CHARS and "token" not in p for _r, p in app.refusals.recent)


def test_another_port_is_another_origin_for_viser_clients(served):
    """--no-token on loopback still refuses other origins (only the token check is off)."""
    app2 = ReviewApp(served.session, port=0, reviewer="bob", no_token=True).start()
    try:
        assert app2.token is None and "token" not in app2.url
        c = FakeClient(app2.port, headers={"Origin": f"http://127.0.0.1:{served.port}"})
        assert c.closed.wait(UI_WAIT_S) and c.refused == 403
        ok = FakeClient(app2.port)
        wait_for(lambda: ok.received > 0, what="a client without a token, on loopback")
        ok.close()
    finally:
        app2.stop()
    with pytest.raises(InputError, match="loopback"):
        ReviewApp(served.session, host="0.0.0.0", port=0, no_token=True)


# -- real Chromium -----------------------------------------------------------------------------------
EVIL_PAGE = """<html><body><script>
window.result = {opened: false, closed: false, fetched: null};
const ws = new WebSocket("ws://127.0.0.1:%(port)d/?token=%(token)s", ["viser-v1.1.1"]);
ws.binaryType = "arraybuffer";
ws.onopen = () => { window.result.opened = true; };
ws.onmessage = () => { window.result.messages = (window.result.messages || 0) + 1; };
ws.onclose = () => { window.result.closed = true; };
fetch("http://127.0.0.1:%(port)d/").then(r => r.text()).then(
  t => { window.result.fetched = t.length; }, e => { window.result.fetched = "blocked"; });
</script></body></html>"""


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium")
def test_chromium_pages_of_other_origins_and_rebinding_names_are_refused(served):
    sync_api = pytest.importorskip("playwright.sync_api")
    app = served
    # The token leaked, even: a foreign origin must still be refused.
    page_html = (EVIL_PAGE % {"port": app.port, "token": app.token}).encode()

    class Evil(BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802
            self.send_response(200)
            self.send_header("Content-Type", "text/html")
            self.end_headers()
            self.wfile.write(page_html)

        def log_message(self, *a):
            pass

    evil = HTTPServer(("127.0.0.1", 0), Evil)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    views_before = len(app.views())
    refused_before = app.refusals.count
    try:
        with sync_api.sync_playwright() as p:
            b = p.chromium.launch(
                executable_path=str(CHROMIUM), headless=True,
                args=["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                      "--host-resolver-rules=MAP rebind.evil.example 127.0.0.1"])
            try:
                page = b.new_page()
                page.set_default_timeout(UI_WAIT_MS)
                page.set_default_navigation_timeout(UI_WAIT_MS)
                page.goto(f"http://localhost:{evil.server_address[1]}/evil.html")
                page.wait_for_function("window.result.closed && window.result.fetched !== null", timeout=UI_WAIT_MS)
                res = page.evaluate("window.result")
                assert res["opened"] is False and not res.get("messages"), res
                assert res["fetched"] == "blocked", res  # no CORS header: the page reads nothing
                # DNS rebinding: the attacker's name now resolves to 127.0.0.1.
                resp = page.goto(f"http://rebind.evil.example:{app.port}/")
                assert resp.status == 403
                assert "viser" not in page.content().lower()
                # The real page, as printed, still works in the same browser.
                page.goto(app.url)
                page.wait_for_selector("canvas", state="attached")
                wait_for(lambda: len(app.views()) > views_before, what="the real page to connect")
                # It keeps the token for a bare reload in this tab (sessionStorage).
                page.goto(f"http://127.0.0.1:{app.port}/")
                page.wait_for_selector("canvas", state="attached")
                assert f"token%3D{app.token}" in page.url or f"token={app.token}" in page.url
            finally:
                b.close()
    finally:
        evil.shutdown()
    assert app.refusals.count >= refused_before + 2
    reasons = {r for r, _p in app.refusals.recent}
    assert any("Origin" in r for r in reasons) and any("Host" in r for r in reasons)


def test_a_restarted_server_accepts_the_same_token(tmp_path):
    root = tmp_path / "r.session"
    make_ui_session(root, n=5)
    s = Session.open(root, autosave_s=None)
    app = ReviewApp(s, port=0).start()
    tok = app.token
    app.stop()
    s.close()
    s = Session.open(root, autosave_s=None)
    try:
        app = ReviewApp(s, port=0).start()
        try:
            assert app.token == tok
            c = FakeClient(app.port, query=f"?token={tok}")
            wait_for(lambda: c.received > 0, what="the old URL still works")
            c.close()
        finally:
            app.stop()
    finally:
        s.close()
    shutil.rmtree(root)
