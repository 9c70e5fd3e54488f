"""Helpers for the review-UI tests: a small real session, a scripted viser client, a real
tab opened until it can act, and how long a test waits for the UI.

The session is written through the same frames writer ``ingest`` uses, from the synthetic
generator (exact ground truth; ``stamp_index`` draws each frame's index as a binary strip so
a screenshot says which frame it shows). The fake client speaks viser 1.1.1's websocket
protocol (msgpack messages, ``viser-v1.1.1`` subprotocol) so callbacks run on the server's
thread pool exactly as for a browser, without one.
"""

from __future__ import annotations

import asyncio
import re
import threading
import time
import urllib.parse
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import msgspec
import viser
import websockets
import zstandard
from viser import _messages

from drotrack_annotate.store.frames import write_frames
from drotrack_annotate.synth import SyntheticSequence, make_sequence


def make_ui_session(root: Path, n: int = 40, width: int = 640, height: int = 360,
                    seed: int = 3) -> SyntheticSequence:
    """Write ``root/frames.mcap`` from a synthetic sequence; return the sequence (with boxes)."""
    root.mkdir(parents=True, exist_ok=True)
    seq = make_sequence(n, width, height, seed, stamp_index=True, occlusion=False)
    jpgs = (cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 92])[1].tobytes() for f in seq)
    write_frames(root / "frames.mcap", jpgs, fps=seq.fps, width=width, height=height, name="ui-test")
    return seq


#: How long a test waits for the UI to do or show something: a hang, not a speed. A loaded
#: 2-core machine (headless Chromium, the server and the suite on it) can take several seconds
#: to deliver a key to a page, to apply the server's messages or to paint a frame, and more
#: than 30 s to load the page (seen at load 20-30).
UI_WAIT_S = 60.0
UI_WAIT_MS = int(UI_WAIT_S * 1000)  # Playwright's unit
#: How long a test waits for a tracking job on a small synthetic clip (seconds unloaded).
JOB_WAIT_S = 180.0
#: True once the page can act: it has applied the server's GUI (its hotkeys are bound) and shown
#: a frame since its latest (re)connect (ui/viser_compat.py PAGE_SCRIPT). Keys pressed before
#: are refused with a message, or (on the first load) do nothing.
PAGE_READY_JS = "window.__drotrackReady && window.__drotrackReady()"


def wait_page_ready(page: Any) -> None:
    """Until the tab can act (:data:`PAGE_READY_JS`): keys and drags after it reach the server."""
    page.wait_for_function(PAGE_READY_JS, timeout=UI_WAIT_MS)


def wait_for(pred: Callable[[], Any], timeout: float = UI_WAIT_S, what: str = "condition") -> Any:
    """Poll ``pred`` until truthy (returns its value); fail the test with ``what`` on timeout."""
    end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g}s waiting for {what}")
        time.sleep(0.02)


def open_page(browser: Any, app: Any, outside: list[str], init_script: str | None = None,
              width: int = 1280, height: int = 720) -> tuple[Any, Any, dict[str, float]]:
    """A new tab on ``app`` (a started ReviewApp), once it can act: ``(page, its ClientView,
    the canvas's bounding box)``. Every request that leaves the server goes into ``outside``."""
    page = browser.new_page(viewport={"width": width, "height": height})
    page.set_default_timeout(UI_WAIT_MS)
    page.set_default_navigation_timeout(UI_WAIT_MS)
    if init_script:
        page.add_init_script(init_script)
    base = f"127.0.0.1:{app.port}"
    page.on("request", lambda r: outside.append(r.url) if base not in r.url
            and not r.url.startswith(("data:", "blob:")) else None)
    before = {v.client.client_id for v in app.views()}

    def mine() -> Any:  # the newest: a connection the page superseded may not be gone yet
        new = [v for v in app.views() if v.client.client_id not in before]
        return max(new, key=lambda v: v.client.client_id) if new else None

    page.goto(app.url)
    page.wait_for_selector("canvas", state="attached")
    wait_for(mine, what="the browser to connect")
    wait_page_ready(page)  # its keys bound and a frame shown: keys and drags from here on count
    view = mine()

    # The docked panel resizes the canvas after the first camera message: wait until the
    # letterbox in use matches the canvas the page shows now (measured again on every poll).
    def settled() -> Any:
        box = page.locator("canvas").first.bounding_box()
        ok = (box is not None and view.shown_key is not None and view.aspect is not None
              and abs(view.aspect - box["width"] / box["height"]) < 0.01)
        return box if ok else None

    try:
        box = wait_for(settled, what="layout to settle")
    except AssertionError:
        raise AssertionError(f"layout never settled: canvas {page.locator('canvas').first.bounding_box()}, "
                             f"view aspect {view.aspect}, shown {view.shown_key and view.shown_key[2]}") from None
    return page, view, box


def token_of(url: str) -> str | None:
    """The access token inside a printed review URL (``?websocket=ws://...?token=T``)."""
    ws = urllib.parse.parse_qs(urllib.parse.urlsplit(url).query).get("websocket")
    if not ws:
        return None
    m = re.search(r"[?&]token=([A-Za-z0-9_\-]+)", ws[0])
    return m.group(1) if m else None


def token_query(url_or_app: Any) -> str:
    """``?token=T`` for a printed URL or a ReviewApp ('' when it needs none)."""
    tok = getattr(url_or_app, "token", None) if not isinstance(url_or_app, str) else token_of(url_or_app)
    return f"?token={tok}" if tok else ""


class FakeClient:
    """A scripted viser client on its own thread. ``closed`` is set when the server hangs up
    (or refuses the handshake: ``refused`` then holds the HTTP status)."""

    def __init__(self, port: int, width: int = 1280, height: int = 720, query: str = "",
                 headers: dict[str, str] | None = None) -> None:
        self.url = f"ws://127.0.0.1:{port}/{query}"
        self.width, self.height = width, height
        self.headers = headers or {}
        self.closed = threading.Event()
        self.refused: int | None = None
        self.received = 0
        #: Frame images received. The server sends a tab its frame after its whole GUI, so a
        #: frame means the server has built this client's view.
        self.frames = 0
        self._lock = threading.Lock()
        self._zstd = zstandard.ZstdDecompressor()
        self._loop = asyncio.new_event_loop()
        self._ws: Any = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        if not self._ready.wait(UI_WAIT_S):
            raise AssertionError("fake client could not connect")

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_until_complete(self._main())

    async def _main(self) -> None:
        try:
            async with websockets.connect(self.url, subprotocols=[f"viser-v{viser.__version__}"],
                                          max_size=None, close_timeout=1,
                                          additional_headers=self.headers) as ws:
                self._ws = ws
                await self._send(self.camera_message())
                self._ready.set()
                async for msg in ws:
                    self.received += 1
                    self._note(msg)
        except websockets.InvalidStatus as e:  # refused by the access gate
            self.refused = e.response.status_code
        except Exception:  # closed by the server
            pass
        finally:
            self._ready.set()
            self.closed.set()

    def _note(self, raw: Any) -> None:
        """Count the frame images in one websocket frame (viser's wire format: raw and
        compressed msgpack sizes, zstd msgpack of ``{"messages": [...]}``, binary buffers).
        Never raises: a frame it cannot read is not counted (a wait on ``frames`` then says so)."""
        try:
            size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
            body = self._zstd.decompress(raw[16:16 + packed], max_output_size=size)
            messages = msgspec.msgpack.decode(body).get("messages", ())
        except Exception:
            return
        # viser's own replay clears the background (no image): not a frame.
        n = sum(1 for m in messages if isinstance(m, dict) and m.get("type") == "BackgroundImageMessage"
                and m.get("rgb_data") is not None)
        with self._lock:
            self.frames += n

    def camera_message(self) -> _messages.ViewerCameraMessage:
        return _messages.ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, -3.0), fov=1.0, near=0.01, far=100.0,
            image_height=self.height, image_width=self.width, look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, -1.0, 0.0),
        )

    async def _send(self, msg: _messages.Message) -> None:
        await self._ws.send(msgspec.msgpack.encode(msg.as_serializable_dict()))

    def send(self, msg: _messages.Message) -> None:
        if self._ws is None or self.closed.is_set():
            raise AssertionError("fake client is not connected")
        asyncio.run_coroutine_threadsafe(self._send(msg), self._loop).result(5)

    def resize(self, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.send(self.camera_message())

    def rect(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        """A rect-select drag between normalised screen points (as the browser reports them)."""
        self.send(_messages.ScenePointerMessage(event_type="rect-select", ray_origin=None,
                                                ray_direction=None, screen_pos=(a, b), modifier=None))

    def close(self) -> None:
        # Drop the TCP connection (like a closed tab): no close handshake to wait for.
        if self._ws is not None and not self.closed.is_set():
            self._loop.call_soon_threadsafe(self._ws.transport.abort)
        self._thread.join(5)
