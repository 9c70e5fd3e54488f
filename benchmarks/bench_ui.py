"""Review-UI speed in a real headless Chromium on a real 1280x720 drone sequence (DTB70 Gull2).

Measured from the browser's side of the websocket:
- step: press ArrowRight, time until the background-image message for the new frame reaches
  the page (the only websocket frames over 20 KB are frames; GUI updates are a few hundred
  bytes). Cold = first visit of each frame (decode + draw + JPEG); warm = a revisit (cache).
- jump: type a random frame into "Jump to frame" and click Go (includes Playwright's click).
- playback: frames received per second with Play on, against the video's fps.
- tracking: ``Track forward`` in the UI (live display) against ``Session.retrack`` alone.
Also the server-side cost of one render (decode, draw, letterbox, JPEG q80).

Step breakdown (``--breakdown``), the way the project measures it (../shared/notes/measuring.md):
keydown in the page (capture listener) to the new frame on screen, with the tab in front: the
animation frame that paints the page script's frame image (``window.__drotrackOnFrame``), or,
with it off, the first frame-sized WebGL texture upload (``texImage2D`` / ``texSubImage2D`` of a
texture >= 400 px wide). Both ends are stamped in the page and the server's points in Python,
all on the system's wall clock (same machine):
  key -> server   : the browser sends the hotkey, viser dispatches it to a pool thread
  server render   : the callback until the JPEG is queued (decode + draw + encode, or a cache hit)
  send -> shown   : viser's send window, the websocket, the client's JPEG decode, the display
"after" (the UI as it is) and "before" (as it was: viser's WebGL canvas shows the frame, the
panels update with every step, the page polls its DOM) alternate in fresh tabs, 3 rounds each,
each round on frames not visited yet (first visits, prefetch on as in use), on a 1280x720
sequence; then playback at 30 fps: distinct frames shown per second against frames sent.

Where the browser's time went before (Chromium devtools.timeline traces of ArrowRight steps on
Gull2, headless, --disable-gpu: SwiftShader WebGL and the software compositor, 2 cores):
- viser renders its scene for 250 ms after every scene message (its RENDER_SETTLE_MS), ~7-9
  frames per step, and without a GPU each frame cost ~30-40 ms of the page's main thread,
  nearly all of it GLES2::ReadPixels: the software compositor reads the WebGL canvas back from
  SwiftShader every frame (the GPU process spent ~35 ms/frame on it). The main thread was ~98%
  busy while stepping. A step's message waited for the frame in progress, was drained only at
  the start of the next frame, decoded, installed, and uploaded in the frame after that: 3-4
  frames, ~150-250 ms. (On software WebGL viser's adaptive DPR had also dropped the canvas to
  75%: 717x540 for a 956x720 canvas, so the frame was shown blurred.)
- The page script's connection check, an XPath over the whole DOM every 250 ms: ~40 ms each
  (70 ms under load), a sixth of the main thread.
- Panel updates sent with every step (status, slider, box fields, queue, diagnostics, plot):
  React work on the main thread in front of the next frame; dropping them all took a step from
  ~250 to ~160 ms in an A/B on the WebGL path.
- Small: the JPEG decode (3-9 ms for q80, 43-67 KiB at the canvas's 956x720, off the main
  thread), the texture upload, the server (0.1-0.3 ms for a prefetched frame, ~10-15 ms cold),
  viser's send loop (1-5 ms). JPEG size and quality are not where the time goes, so the frame
  stays q80 at the canvas's pixel width (which it already was).
The cuts: the page script shows the JPEG as an <img> over viser's canvas and hides the canvas
(no readback, decode off the main thread, a newer frame shown as soon as it is decoded);
connection state from viser's websocket worker instead of the DOM poll; the panels follow a
step when the reviewer pauses (0.25 s, at least every 0.6 s while stepping on).

Other tabs: "after, other tab playing / stepping" opens a second tab on the same session first
(headless Chromium keeps every page visible: document.hidden is false in both, as for two
windows side by side), which plays at 30 fps or steps 10 times a second (the latter from the
server side, as its keys would), and measures the tab opened after it, in front. The other
tab's frames share the socket stamps, so only the server's segments and the total are split.
Where the time went with the second tab playing (load 10-15): the tab in front showed 0.3 of
the 20 frames a second it received, and stepped at 258 / 524 ms. viser re-rendered its hidden
WebGL scene for 250 ms after every frame message in both tabs, in software, in the GPU process
both tabs share; and the server rendered playback on its ticker thread, one tab after the
other. The cuts: once a page is ready its frame JPEGs never reach viser's scene (the page
script shows them), playback renders ahead on two workers off the ticker (steps' prefetch
first) and skips the frames it cannot draw in time, drafts (half size) when full frames take
too long, when it keeps skipping frames, or while a reviewer acts in another tab (then also
at most 12 frames a second).

Usage (from the repository root):
    .venv/bin/python benchmarks/bench_ui.py [--steps 60] [--sequence /path/to/seq] [--preset full-hs]
"""

from __future__ import annotations

import argparse
import random
import shutil
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drotrack_annotate import boxio  # noqa: E402
from drotrack_annotate.ingest import ingest  # noqa: E402
from drotrack_annotate.session import Session  # noqa: E402
from drotrack_annotate.ui.app import ReviewApp  # noqa: E402
from drotrack_annotate.ui.layout import letterbox  # noqa: E402
from drotrack_annotate.ui.render import Overlay, render_jpeg  # noqa: E402

BIG = 20_000  # bytes: a websocket frame this large carries a background image


def pct(xs: list[float], p: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, max(0, round(p / 100 * (len(xs) - 1))))]


def row(name: str, xs: list[float], unit: str = "ms") -> str:
    return (f"| {name} | {len(xs)} | {statistics.median(xs):.1f} | {pct(xs, 95):.1f} | "
            f"{max(xs):.1f} | {unit} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequence", type=Path, default=REPO.parent / "shared" / "data" / "Gull2")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--preset", default="full")
    ap.add_argument("--breakdown", action="store_true",
                    help="only the keydown -> texture-upload step breakdown (fast)")
    args = ap.parse_args()
    if args.breakdown:
        step_breakdown(args.sequence, args.steps)
        return
    seq = args.sequence
    gt_file = next(seq.glob("*.txt"))
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="bench_ui_"))
    try:
        ingest(seq / "img", tmp / "s.session")
        s = Session.open(tmp / "s.session", autosave_s=None)
        info = s.info
        gt = boxio.read_boxes(gt_file)
        app = ReviewApp(s, port=0, reviewer="bench").start()
        import os

        print(f"{seq.name}: {len(s)} frames {info.width}x{info.height} @ {info.fps:g} fps; "
              f"{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start")

        # Server-side cost of one render, for reference.
        lb = letterbox(info.width, info.height, 956 / 720)
        ov = Overlay(box=gt[0])
        render_ms = []
        for i in range(20):
            img = s.frames.frame(i)
            t0 = time.perf_counter()
            render_jpeg(img, ov, lb)
            render_ms.append(1000 * (time.perf_counter() - t0))
        decode_ms = []
        for i in range(20, 40):
            t0 = time.perf_counter()
            s.frames.frame(i)
            decode_ms.append(1000 * (time.perf_counter() - t0))

        with sync_playwright() as p:
            b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                                  args=["--headless", "--no-sandbox", "--disable-gpu",
                                        "--disable-background-networking"])
            page = b.new_page(viewport={"width": 1280, "height": 720})
            arrivals: list[tuple[float, int]] = []

            def on_ws(ws):
                ws.on("framereceived", lambda payload: arrivals.append(
                    (time.perf_counter(), len(payload))) if len(payload) > BIG else None)

            page.on("websocket", on_ws)
            page.add_init_script(PROBE_JS)  # counts the frames shown (playback below)
            page.goto(app.url)
            page.wait_for_selector("canvas", state="attached")
            while not app.views() or app.views()[0].shown_key is None:
                time.sleep(0.05)
            view = app.views()[0]
            time.sleep(1.5)  # the docked panel settles the canvas size
            tid = s.add_track(reviewer="bench")
            s.set_box(tid, 0, gt[0], "bench")
            view.track_id = tid
            app.goto(view, 0)
            time.sleep(0.5)

            def wait_big(after: float, timeout: float = 5.0) -> float:
                end = time.perf_counter() + timeout
                while time.perf_counter() < end:
                    for t, _n in arrivals:
                        if t > after:
                            return 1000 * (t - after)
                    page.wait_for_timeout(1)
                raise RuntimeError("no frame arrived")

            sends: list[float] = []
            real_send = app._send_background
            app._send_background = lambda v, jpg: (sends.append(time.perf_counter()), real_send(v, jpg))
            server_ms: list[float] = []

            def step_series(n: int) -> list[float]:
                out = []
                for _ in range(n):
                    arrivals.clear()
                    sends.clear()
                    t0 = time.perf_counter()
                    page.keyboard.press("ArrowRight")
                    out.append(wait_big(t0))
                    if sends:
                        server_ms.append(1000 * (sends[0] - t0))
                    page.wait_for_timeout(30)
                return out

            cold = step_series(args.steps)
            page.keyboard.press("Home")
            page.wait_for_timeout(400)
            warm = step_series(min(args.steps, 40))  # frames 1..40: still in the caches

            # Far jumps by hotkey (Home / End alternately) with every cache dropped first: a
            # random-access visit without Playwright's click machinery in the way.
            far = []
            for k in range(20):
                app._jpegs.discard_where(lambda _k: True)
                app._frames.discard_where(lambda _k: True)
                arrivals.clear()
                t0 = time.perf_counter()
                page.keyboard.press("End" if k % 2 == 0 else "Home")
                far.append(wait_big(t0))
                page.wait_for_timeout(30)

            jump = page.get_by_label("Jump to frame")
            go = page.get_by_role("button", name="Go to frame")
            rng = random.Random(0)
            jumps, jump_server = [], []
            real_goto = app.goto
            goto_calls: list[float] = []
            app.goto = lambda v, f: (goto_calls.append(time.perf_counter()), real_goto(v, f))[1]
            for _ in range(20):
                f = rng.randrange(len(s))
                while f == view.frame:
                    f = rng.randrange(len(s))
                jump.fill(str(f))
                arrivals.clear()
                sends.clear()
                goto_calls.clear()
                t0 = time.perf_counter()
                go.click()
                jumps.append(wait_big(t0))
                if goto_calls and sends:
                    jump_server.append(1000 * (sends[0] - goto_calls[0]))
                page.wait_for_timeout(30)
            app.goto = real_goto

            # Playback for 4 s from frame 0.
            app.goto(view, 0)
            page.wait_for_timeout(300)
            arrivals.clear()
            view.w.fps.value = 30
            page.evaluate("window.__uploads = []")
            w0 = 1000 * time.time()
            view.w.play.value = True
            t0 = time.perf_counter()
            page.wait_for_timeout(4000)
            view.w.play.value = False
            t1 = time.perf_counter()
            w1 = 1000 * time.time()
            play_fps = len([t for t, _ in arrivals if t0 < t <= t1]) / (t1 - t0)
            play_shown = len([t for t in page.evaluate("window.__uploads") if w0 < t <= w1]) / (t1 - t0)

            # Tracking forward in the UI (owner follows, throttled display) vs the library.
            # The first run in a process is cold (imports, caches): warm up first, then
            # alternate UI and library runs (the machine is shared: medians of 3 each).
            s.retrack(tid, 0, preset=app._preset(view), direction="forward")
            ui_runs, lib_runs, shown_live = [], [], []
            for _ in range(3):
                app.goto(view, 0)
                page.wait_for_timeout(300)
                arrivals.clear()
                t0 = time.perf_counter()
                app.track_forward(view)
                job = app.job()
                while not job.finished:
                    page.wait_for_timeout(20)  # Playwright delivers websocket events only here
                ui_runs.append(time.perf_counter() - t0)
                if job.error:
                    raise RuntimeError(f"tracking in the UI failed: {job.error}")
                page.wait_for_timeout(100)
                shown_live.append(len([t for t, _ in arrivals if t0 < t <= t0 + ui_runs[-1]]))
                t0 = time.perf_counter()
                s.retrack(tid, 0, preset=app._preset(view), direction="forward")
                lib_runs.append(time.perf_counter() - t0)
            ui_s, lib_s = statistics.median(ui_runs), statistics.median(lib_runs)
            print("track forward runs, UI:", " ".join(f"{x:.2f}" for x in ui_runs),
                  "library:", " ".join(f"{x:.2f}" for x in lib_runs))
            shown_during = int(statistics.median(shown_live))
            b.close()
        app.stop()
        s.close()

        print()
        print("| measure | n | median | p95 | max | unit |")
        print("|---|---|---|---|---|---|")
        print(row("server: render one frame (draw + letterbox + JPEG q80)", render_ms))
        print(row("server: decode one stored JPEG", decode_ms))
        print(row("browser: ArrowRight -> frame received, first visit", cold))
        print(row("browser: ArrowRight -> frame received, revisit (cached)", warm))
        print(row("browser: Home/End far jump, caches dropped -> frame received", far))
        print(row("browser: Jump to frame (random; Playwright fill+click) -> received", jumps))
        print(row("  of which key press -> server sends the frame (all steps)", server_ms))
        print(row("  of which jump received by the server -> frame sent (random frame)", jump_server))
        print()
        n = len(s)
        print(f"playback at 30 fps: {play_fps:.1f} frames/s received, {play_shown:.1f} distinct frames/s "
              f"shown (video {info.fps:g} fps)")
        print(f"track forward ({app._preset(view)}, {n - 1} frames): UI {ui_s:.2f} s "
              f"({(n - 1) / ui_s:.1f} fps, {shown_during} frames shown live) vs library "
              f"{lib_s:.2f} s ({(n - 1) / lib_s:.1f} fps)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


#: Page-side probes: keydown time and frame-sized texture uploads, on the wall clock (ms).
PROBE_JS = """
(() => {
  const now = () => performance.timeOrigin + performance.now();
  window.__keys = []; window.__uploads = []; window.__decodes = [];
  const cob = URL.createObjectURL;
  URL.createObjectURL = function (o) { if (o && o.size > 20000) window.__decodes.push(now()); return cob.call(URL, o); };
  const cib = window.createImageBitmap;
  if (cib) window.createImageBitmap = function (o, ...a) { if (o && o.size > 20000) window.__decodes.push(now()); return cib.call(window, o, ...a); };
  window.addEventListener('keydown', () => window.__keys.push(now()), true);
  const shown = () => {
    window.__uploads.push(now());
    if (window.__onUpload && window.__keys.length) {
      const f = window.__onUpload; window.__onUpload = null; f();
    }
  };
  // The page script's <img> frame (viser_compat.PAGE_SCRIPT) calls this in the animation
  // frame that paints it; once it has, WebGL uploads are viser's hidden canvas, not the screen.
  window.__drotrackOnFrame = () => { window.__overlay = true; shown(); };
  for (const C of [window.WebGLRenderingContext, window.WebGL2RenderingContext]) {
    if (!C) continue;
    for (const name of ['texImage2D', 'texSubImage2D']) {
      const orig = C.prototype[name];
      C.prototype[name] = function (...a) {
        const src = a.find(x => x && typeof x === 'object' && 'width' in x);
        const w = src ? src.width : (typeof a[3] === 'number' ? a[3] : 0);
        if (w >= 400 && !window.__overlay) shown();
        return orig.apply(this, a);
      };
    }
  }
})();
"""


#: The page script's connection check before this change (an XPath over the whole DOM every
#: 250 ms), re-created in the page for the "before" rows.
OLD_POLL_JS = ("window.__oldPoll = setInterval(() => document.evaluate("
               "\"//*[normalize-space(text())='Connecting...']\", document, null, 9, null), 250)")


def _steps(page, n: int, stamps: tuple[list[float], list[float], list[float]]) -> list[tuple]:
    """``n`` ArrowRight steps; per step the segments (ms) between the five stamps."""
    cb_at, sent_at, wire_at = stamps
    rows = []
    for _ in range(n):
        page.evaluate("window.__keys = []; window.__uploads = []; window.__decodes = []")
        for xs in stamps:
            xs.clear()
        # One call that resolves on the upload (polling the page would load it).
        waiter = "new Promise(r => { window.__onUpload = r; setTimeout(r, 5000); })"
        page.evaluate(f"() => {{ window.__wait = {waiter}; }}")  # not returned: not awaited
        page.keyboard.press("ArrowRight")
        got = page.evaluate("window.__wait.then(() => [window.__keys[0], "
                            "window.__uploads.find(t => t > window.__keys[0]), "
                            "window.__decodes.find(t => t > window.__keys[0])])")
        if not (got and got[0] and got[1] and cb_at and sent_at and wire_at):
            continue
        key, up, dec_at = got
        dec_at = dec_at or up
        rows.append((cb_at[0] - key, sent_at[0] - cb_at[0], wire_at[0] - sent_at[0],
                     dec_at - wire_at[0], up - dec_at, up - key))
        page.wait_for_timeout(60)
    return rows


def _playback(app, page, seconds: float = 4.0) -> tuple[float, float]:
    """Distinct frames shown per second in the page (the page script's image, or frame-sized
    WebGL texture uploads) and frames the server sent per second, while the UI plays at 30 fps."""
    view = app.views()[-1]
    app.goto(view, 0)
    page.wait_for_timeout(400)
    view.w.fps.value = 30
    page.evaluate("window.__uploads = []")
    t0 = 1000 * time.time()
    sent0 = view.shown_count
    view.w.play.value = True
    page.wait_for_timeout(int(1000 * seconds))
    view.w.play.value = False
    t1 = 1000 * time.time()
    sent = view.shown_count - sent0
    ups = page.evaluate("window.__uploads")
    page.wait_for_timeout(400)
    return len([t for t in ups if t0 < t <= t1]) / ((t1 - t0) / 1000), sent / ((t1 - t0) / 1000)


def step_breakdown(seq: Path, steps: int) -> None:
    """Where a step's time goes: key -> server -> JPEG queued -> texture uploaded, for the
    UI as it is ("after") and as it was ("before": the panels updated with every step, and
    the page's old connection poll), interleaved in one run."""
    from playwright.sync_api import sync_playwright

    tmp = Path(tempfile.mkdtemp(prefix="bench_ui_"))
    try:
        ingest(seq / "img", tmp / "s.session")
        s = Session.open(tmp / "s.session", autosave_s=None)
        app = ReviewApp(s, port=0, reviewer="bench").start()
        cb_at: list[float] = []
        sent_at: list[float] = []
        real_step, real_send, real_refresh = app.step, app._send_background, app.refresh
        front: list = [None]  # the measured tab's view (another tab's sends are not its)
        app.step = lambda v, d: (cb_at.append(1000 * time.time()), real_step(v, d))[1]
        app._send_background = lambda v, jpg: (
            sent_at.append(1000 * time.time()) if v is front[0] else None, real_send(v, jpg))
        # When viser's producer hands a frame-sized message to the socket (benchmark-only hook).
        import websockets.asyncio.server as wss

        wire_at: list[float] = []
        real_ws_send = wss.ServerConnection.send

        async def stamped_send(self, message, *a, **k):
            if isinstance(message, (bytes, bytearray)) and len(message) > BIG:
                wire_at.append(1000 * time.time())
            return await real_ws_send(self, message, *a, **k)

        wss.ServerConnection.send = stamped_send
        import os

        print(f"{seq.name}: {len(s)} frames {s.info.width}x{s.info.height}; {os.cpu_count()} CPUs, "
              f"load average {os.getloadavg()[0]:.1f}")
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True,
                                  args=["--headless", "--no-sandbox", "--disable-gpu",
                                        "--disable-background-networking"])
            variants: dict[str, list] = {}
            playback: dict[str, list[tuple[float, float]]] = {}

            def other_tab(kind: str):
                """A second tab on the same session, opened first and left behind the measured
                one, that plays at 30 fps or steps 10 times a second (from the server side, as
                its keys would) until the returned event is set."""
                page = open_tab(False)
                view = app.views()[-1]
                stop = threading.Event()

                def busy() -> None:
                    while not stop.wait(0.1):
                        try:
                            if kind == "playing":
                                if not view.playing:
                                    real_goto(view, 0)
                                    view.w.fps.value = 30
                                    view.w.play.value = True
                            else:
                                real_goto(view, 0) if view.frame >= len(s) - 1 else real_step(view, 1)
                        except Exception:  # the tab closing at the end of the round
                            return

                t = threading.Thread(target=busy, daemon=True)
                t.start()
                return page, view, stop, t

            real_goto = app.goto

            def open_tab(before: bool):
                """A fresh tab in front. ``before``: the UI as it was: viser's WebGL canvas
                shows the frame, the panels update with every step, the page polls its DOM."""
                page = b.new_page(viewport={"width": 1280, "height": 720})
                if before:
                    page.add_init_script("window.drotrackFrameOverlay = false;")
                page.add_init_script(PROBE_JS)
                for attempt in range(3):  # a page load on the loaded machine now and then stalls
                    try:
                        page.goto(app.url)
                        page.wait_for_selector("canvas", state="attached", timeout=20000)
                        break
                    except Exception:
                        if attempt == 2:
                            raise
                        print("  (the page did not load in 20 s: reloading it)")
                wait = time.monotonic() + 30
                while time.monotonic() < wait and not any(v.shown_key for v in app.views()):
                    time.sleep(0.05)
                page.bring_to_front()
                page.wait_for_timeout(1500)  # the docked panel settles the canvas size
                canvas = page.locator("canvas").first.bounding_box()
                page.mouse.click(canvas["x"] + 5, canvas["y"] + canvas["height"] - 5)
                if before:
                    app.refresh = lambda v, force_panels=False, defer_panels=False, play=False: real_refresh(
                        v, force_panels, play=play)
                    page.evaluate(OLD_POLL_JS)
                else:
                    app.refresh = real_refresh
                page.wait_for_timeout(300)
                return page

            plan = ["after", "before", "after, other tab playing", "after, other tab stepping"] * 3
            per = steps // len(plan)
            loads = []
            for k, name in enumerate(plan):  # interleaved: the machine's load drifts
                other = other_tab(name.rsplit(" ", 1)[-1]) if "other tab" in name else None
                page = open_tab(name == "before")
                front[0] = app.views()[-1]
                # Each round on frames not visited yet (first visits: decode, draw, encode).
                app.goto(app.views()[-1], (k * (per + 2)) % (len(s) - per - 2))
                page.wait_for_timeout(400)
                variants.setdefault(name, []).extend(
                    _steps(page, per, (cb_at, sent_at, wire_at)))
                playback.setdefault(name, []).append(_playback(app, page, 3.0))
                loads.append(os.getloadavg()[0])
                if name == "after":
                    assert page.evaluate("window.__overlay === true"), "the page script's frame never showed"
                page.close()
                if other is not None:
                    other[2].set()
                    other[3].join(5)
                    other[1].playing = False
                    other[0].close()
                app.refresh = real_refresh
            page = open_tab(False)
            # The client's own JPEG decode of one such frame, for the last segment's share.
            jpg = app._jpegs.get_or_make(app.views()[-1].shown_key, lambda: b"")
            import base64

            dec = page.evaluate("""async (b64) => {
                const bytes = Uint8Array.from(atob(b64), c => c.charCodeAt(0));
                const out = [];
                for (let i = 0; i < 10; i++) {
                  const t = performance.now();
                  const bmp = await createImageBitmap(new Blob([bytes], {type: 'image/jpeg'}));
                  out.push(performance.now() - t); bmp.close();
                }
                return out; }""", base64.b64encode(jpg).decode())
            old_poll = page.evaluate("""() => { const out = [];
                for (let i = 0; i < 10; i++) { const t = performance.now();
                  document.evaluate("//*[normalize-space(text())='Connecting...']", document, null, 9, null);
                  out.push(performance.now() - t); }
                return out; }""")
            b.close()
        app.stop()
        s.close()
        print(f"\nstep = keydown -> new frame on screen, tab in front, JPEG {len(jpg) // 1024} KiB "
              f"per frame, load average {min(loads):.1f}-{max(loads):.1f} over the rounds "
              f"({os.getloadavg()[0]:.1f} at the end)")
        names = ("key -> server callback", "server: callback -> JPEG queued",
                 "server: JPEG queued -> handed to the socket (viser's send loop)",
                 "socket -> page has the JPEG (ws, client worker, main thread)",
                 "page has the JPEG -> on screen (decode, display)",
                 "step: keydown -> on screen")
        for vname, rows in variants.items():
            print(f"\n{vname}:\n")
            print("| segment | n | median | p95 | max | unit |")
            print("|---|---|---|---|---|---|")
            if "other tab" in vname:
                # The other tab's frames share the socket stamps: the server's part, then the rest.
                for i in (0, 1):
                    print(row(names[i], [r[i] for r in rows]))
                print(row("JPEG queued -> on screen (send loop, ws, page)", [r[5] - r[0] - r[1] for r in rows]))
                print(row(names[5], [r[5] for r in rows]))
                continue
            for i, name in enumerate(names):
                print(row(name, [r[i] for r in rows]))
        print()
        print("| step, keydown -> new frame on screen | n | p50 | p95 | p50 ratio after/before |")
        print("|---|---|---|---|---|")
        med = {k: statistics.median([r[5] for r in v]) for k, v in variants.items()}
        for vname, rows in variants.items():
            xs = [r[5] for r in rows]
            print(f"| {vname} | {len(xs)} | {statistics.median(xs):.0f} ms | {pct(xs, 95):.0f} ms | "
                  f"{med['after'] / med[vname]:.2f} |")
        print()
        for vname, xs in playback.items():
            print(f"playback at 30 fps, {vname}: {statistics.median(x for x, _ in xs):.1f} distinct "
                  f"frames shown/s of {statistics.median(y for _, y in xs):.1f} sent/s (runs, shown/sent: "
                  f"{' '.join(f'{x:.1f}/{y:.1f}' for x, y in xs)})")
        print()
        print("| page-side cost | n | median | p95 | max | unit |")
        print("|---|---|---|---|---|---|")
        print(row("client: createImageBitmap of one frame JPEG", dec))
        print(row("client: the old connection poll (XPath over the DOM), every 250 ms", old_poll))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
