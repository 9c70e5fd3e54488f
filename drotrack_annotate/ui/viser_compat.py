"""Every place the review UI reaches into viser 1.1.1 beyond its public API, in one module.

viser is pinned (``viser==1.1.1``); ``tests/test_ui_viser_compat.py`` fails when any attribute or
behaviour relied on here changes. What and why:

* :func:`start_server` — viser has no hook for its HTTP/websocket handshake. It calls
  ``websockets.asyncio.server.serve(..., process_request=...)`` from its server thread while
  ``ViserServer()`` waits for the bind; for exactly that window the function is wrapped so our
  gate runs first on every request (refusing with HTTP 403 before the upgrade, so viser never
  sends a byte to a refused client). The gate must be seen installed, or start fails (closed,
  not open).
* :func:`make_sends_thread_safe` — viser's ``AsyncMessageBuffer.push`` calls
  ``asyncio.Event.set()`` directly from whichever thread queues a message. ``Event.set`` walks
  the event's waiter deque, which the event loop thread changes in ``Event.wait``: under many
  clients this raised ``deque mutated during iteration`` in a worker thread. Each buffer's
  event is replaced by one whose ``set`` from another thread is handed to the loop thread
  (push already schedules a thread-safe set as well, so nothing is lost).
* :func:`send_jpeg` — an already-encoded JPEG is queued as a ``BackgroundImageMessage`` as it
  is; the public ``set_background_image`` would decode and re-encode an array.
* :func:`request_path` — the websocket request path of a client (its token and tab id).
* :func:`quiet_client_errors` — a client that sends a malformed message makes viser's
  consumer raise; websockets then logs "connection handler failed" with a traceback. Those
  records (and asyncio's "Task exception was never retrieved" from viser's message dispatch)
  become one line, rate-limited.
"""

from __future__ import annotations

import asyncio
import gzip
import logging
import os
import threading
import time
import warnings
from collections.abc import Callable
from typing import Any

import viser
import websockets.asyncio.server as ws_server
from viser import _messages

log = logging.getLogger("drotrack_annotate.ui")

#: (connection, request) -> a websockets Response to refuse, or None to let viser handle it.
Gate = Callable[[Any, Any], Any]

_start_lock = threading.Lock()
_VISER_DIR = os.path.dirname(viser.__file__)


#: Runs in the page before viser's client reads its URL. viser's client opens the websocket
#: given by the page's ``?websocket=`` parameter (with our token in it) and reconnects to it.
#: The script keeps that URL in sessionStorage (a reload or a bare URL in the same tab still
#: has the token) and adds a random per-tab id (``tab=``), kept for the tab's life, so each
#: tab is its own reviewer across reloads and server restarts.
PAGE_SCRIPT = (
    "<script>(function(){try{"
    "var K='drotrack-ws:'+location.host,T='drotrack-tab';"
    "var u=new URL(location.href),ws=u.searchParams.get('websocket')||sessionStorage.getItem(K);"
    "var w=new URL(ws||((location.protocol==='https:'?'wss://':'ws://')+location.host+'/'));"
    "var t=sessionStorage.getItem(T);"
    "if(!t){t=Array.from(crypto.getRandomValues(new Uint8Array(12)),function(b){"
    "return b.toString(16).padStart(2,'0')}).join('');sessionStorage.setItem(T,t);}"
    "w.searchParams.set('tab',t);sessionStorage.setItem(K,w.href);"
    "u.searchParams.set('websocket',w.href);history.replaceState(history.state,'',u.href);"
    "}catch(e){}})();</script>"
    # viser's client reconnects by itself but says so only in a small "Connecting..." line of
    # its panel. Its websocket lives in a web worker that posts {type: "connected"} and
    # {type: "closed"} to the page: the script listens to the worker (it wraps the page's
    # Worker constructor before viser's bundle runs). While closed, after the first
    # connection, a red banner says so and keys are stopped with a message instead of
    # vanishing unsent. (It used to poll the DOM for that line with an XPath every 250 ms:
    # 40 ms of the page's main thread each time, a sixth of it, which every frame waited on.)
    # An open websocket is not yet a page that can act: on "connected" viser wipes its GUI and
    # its hotkeys and binds them again only when it applies the server's replay, in a later
    # render frame (a key pressed in between did nothing; under load that took seconds). The
    # server sends the tab's frame after its whole GUI, and viser applies messages in order,
    # so the page is ready (``ready``; window.__drotrackReady()) one animation frame after the
    # first frame JPEG of the connection reaches the page (React has bound the keys by then):
    # until then the banner stays up and keys are refused with the message. viser's GUI reset
    # (``review PROJECT`` opening another session in the same tabs) unbinds the keys the same
    # way: it clears readiness until a frame sent after it is shown. The script reads the
    # worker's message batches for that ({type: "message_batch", messages}): a reset, each
    # frame JPEG's size in order (so that a frame sent before the reset but shown after it does
    # not count), and the uuid of the hidden text field "drotrack-page", its channel back to
    # the server: it posts {type: "send", message: GuiUpdateMessage} to the worker, as viser's
    # own inputs do, for the wheel over the frame (``wheel U V DY SEQ``: the cursor in 0..1 of
    # the frame's element, the accumulated deltaY in pixels, once per animation frame; viser's
    # camera then does not see it) and the tab's visibility (``hidden 0|1 SEQ``). Once the page
    # is ready, frame JPEGs are taken out of the batch before viser sees them and shown by the
    # frame script below: viser then never re-renders its WebGL scene for a frame (250 ms of
    # software-WebGL renders after each, in the GPU process every tab of the browser shares:
    # with a second tab playing, the tab in front showed 0.3 of the 20 frames a second it got).
    "<script>(function(){var up=false,ready=false,ever=false,gen=0,b=null,vw=null,jq=[],puid=null,"
    "pseq=0,wq=null,seen=new WeakSet();"
    "function post(v){if(vw&&puid)vw.postMessage({type:'send',message:{type:'GuiUpdateMessage',"
    "uuid:puid,updates:{value:v+' '+(++pseq)}}});}"
    "function batch(ms){for(var i=0;i<ms.length;i++){var m=ms[i];if(!m)continue;var t=m.type;"
    "if(t==='RemoveCommandMessage'||(t==='GuiRemoveMessage'&&puid&&m.uuid===puid)){"
    "if(t==='GuiRemoveMessage')puid=null;if(up){ready=false;gen++;}}"
    "else if(t==='GuiTextMessage'&&m.props&&m.props.label==='drotrack-page'){puid=m.uuid;"
    "post('hidden '+(document.hidden?1:0));}"
    "else if(t==='BackgroundImageMessage'&&m.format==='jpeg'&&m.rgb_data){"
    "if(ready&&window.__drotrackFrame){ms.splice(i,1);i--;"
    "window.__drotrackFrame(new Blob([m.rgb_data],{type:'image/jpeg'}));}"
    "else{jq.push([m.rgb_data.byteLength,gen]);if(jq.length>256)jq.shift();}}}}"
    "document.addEventListener('visibilitychange',function(){post('hidden '+(document.hidden?1:0));});"
    "window.addEventListener('wheel',function(e){var im=document.getElementById('drotrack-frame');"
    "if(!puid||!vw||!ready||!im||!im.parentNode||!im.parentNode.contains(e.target))return;"
    "var r=im.getBoundingClientRect();if(!(r.width>0&&r.height>0))return;"
    "e.preventDefault();e.stopImmediatePropagation();"
    "if(!wq){wq={d:0};requestAnimationFrame(function(){var q=wq;wq=null;"
    "post('wheel '+q.u.toFixed(5)+' '+q.v.toFixed(5)+' '+q.d.toFixed(1));});}"
    "wq.d+=e.deltaY*(e.deltaMode===1?40:e.deltaMode===2?800:1);"
    "wq.u=(e.clientX-r.left)/r.width;wq.v=(e.clientY-r.top)/r.height;},{capture:true,passive:false});"
    "function say(t){if(!b){b=document.createElement('div');b.id='drotrack-offline';"
    "b.setAttribute('role','alert');b.style.cssText='position:fixed;top:0;left:0;right:0;"
    "z-index:2147483647;padding:10px 16px;background:#b00020;color:#fff;font:600 16px sans-serif;"
    "text-align:center;pointer-events:none';document.body.appendChild(b);}"
    "b.textContent=t;b.style.display=t?'block':'none';}"
    "var W=window.Worker;if(W){var P=function(u,o){var w=new W(u,o);"
    "w.addEventListener('message',function(e){var t=e.data&&e.data.type;"
    "if(t==='message_batch'&&e.data.messages){vw=w;batch(e.data.messages);}"
    "else if(t==='connected'){up=true;ready=false;gen++;jq=[];vw=w;}"
    "else if(t==='closed'){var was=up;up=false;ready=false;if(ever&&was)say('Disconnected from the review "
    "server: reconnecting\u2026 Keys and drags do nothing until it is back.');}});return w;};"
    "P.prototype=W.prototype;window.Worker=P;}"
    "var cob=URL.createObjectURL;URL.createObjectURL=function(o){if(up&&!ready&&o instanceof Blob&&"
    "o.type==='image/jpeg'&&!seen.has(o)){seen.add(o);var g=gen,mine=!jq.length;while(jq.length){var q=jq.shift();"
    "if(q[0]===o.size){mine=q[1]===gen;break;}}"
    "if(mine)requestAnimationFrame(function(){if(up&&!ready&&g===gen){"
    "ready=true;ever=true;if(b)say('');}});}return cob.apply(URL,arguments);};"
    "window.__drotrackConnected=function(){return up;};window.__drotrackReady=function(){return ready;};"
    "window.addEventListener('keydown',function(e){if(ever&&!ready){e.preventDefault();"
    "e.stopImmediatePropagation();say(up?'Loading: \u201c'+e.key+'\u201d was not sent; "
    "press it again once the frame is shown.':'Not connected: \u201c'+e.key+'\u201d was not sent. "
    "Reconnecting\u2026');}},true);"
    # viser binds only letters, digits and named keys: + = - become Alt+Shift+Up/Down (the
    # app's zoom commands), except while typing in a field.
    "window.addEventListener('keydown',function(e){var z={'+':'ArrowUp','=':'ArrowUp','-':'ArrowDown'}[e.key];"
    "var t=e.target;if(!z||e.ctrlKey||e.metaKey||e.altKey||(t&&(t.isContentEditable||/^(INPUT|TEXTAREA|SELECT)$/"
    ".test(t.tagName))))return;e.preventDefault();e.stopImmediatePropagation();"
    "document.body.dispatchEvent(new KeyboardEvent('keydown',{key:z,code:z,altKey:true,shiftKey:true,"
    "bubbles:true}));},true);"
    # A click on the confidence plot or the timeline strip (the UI's only clickable blob:
    # image; the frame's is pointer-events:none) seeks:
    # the frame under the pointer goes into "Jump to frame" and "Go to frame" is pressed
    # (viser reports no clicks on plots or images to the server).
    "document.addEventListener('click',function(e){var o=e.target&&e.target.closest&&"
    "(e.target.closest('.u-over')||(e.target.tagName==='IMG'&&/^blob:/.test(e.target.src)&&e.target));"
    "if(!o)return;var r=o.getBoundingClientRect(),"
    "f=(e.clientX-r.left)/r.width;var lab=Array.from(document.querySelectorAll('label')).find("
    "function(l){return l.textContent.trim()==='Jump to frame';});var inp=lab&&document.getElementById"
    "(lab.htmlFor);var sl=document.querySelector('[role=slider]');var n=sl?Number(sl.getAttribute"
    "('aria-valuemax')):NaN;var go=Array.from(document.querySelectorAll('button')).find(function(b)"
    "{return b.textContent.trim()==='Go to frame';});if(!inp||!go||!(n>=0))return;"
    "var v=String(Math.max(0,Math.min(n,Math.round(f*n))));Object.getOwnPropertyDescriptor("
    "HTMLInputElement.prototype,'value').set.call(inp,v);inp.dispatchEvent(new Event('input',"
    "{bubbles:true}));setTimeout(function(){go.click();},50);},true);})();</script>"
    # The frame as an <img> over viser's WebGL canvas. viser shows the background as a WebGL
    # texture and then renders for 250 ms after every scene message; without a GPU (software
    # WebGL) each such frame cost ~40 ms of the page's main thread (the compositor reads the
    # canvas back), so a step waited 3-4 of them. The JPEG viser is handed (the one blob of type
    # image/jpeg it makes: the UI's panel images are PNG) is decoded off the main thread and
    # shown as an image stretched over the canvas exactly as viser stretches its background;
    # the canvas is hidden once the first frame is shown (its pointer events belong to the
    # element around it, so drawing, the wheel and rect-select work as before). A newer frame
    # than the one on screen is shown as soon as it is decoded, so fast playback never starves.
    # window.drotrackFrameOverlay = false (set before the page loads) turns it off (and frames
    # then go to viser's canvas as they come);
    # window.__drotrackOnFrame, if set, is called in the animation frame that paints a frame.
    "<script>(function(){if(window.drotrackFrameOverlay===false)return;"
    "var cob=URL.createObjectURL.bind(URL),rev=URL.revokeObjectURL.bind(URL),gls=new WeakSet(),"
    "gl=null,img=null,seq=0,shown=0,cur=null,gc=HTMLCanvasElement.prototype.getContext;"
    "HTMLCanvasElement.prototype.getContext=function(t,a){if(/webgl/.test(String(t)))gls.add(this);"
    "return gc.apply(this,arguments);};"
    # The decoded image element itself replaces the one on screen (no second decode).
    "function place(im,url,my){if(my<=shown){rev(url);return;}"
    "if(!gl||!gl.isConnected){gl=Array.prototype.find.call(document.querySelectorAll('canvas'),"
    "function(c){return gls.has(c);})||null;}"
    "if(!gl){rev(url);return;}"
    "im.id='drotrack-frame';im.alt='';im.draggable=false;"
    "im.style.cssText='position:absolute;left:0;top:0;width:100%;height:100%;pointer-events:none;"
    "user-select:none';gl.parentNode.insertBefore(im,gl.nextSibling);"
    "if(img&&img.parentNode)img.parentNode.removeChild(img);img=im;"
    "if(cur)rev(cur);cur=url;shown=my;gl.style.visibility='hidden';"
    "requestAnimationFrame(function(){if(window.__drotrackOnFrame)window.__drotrackOnFrame();});}"
    "function show(o){var my=++seq,url=cob(o),im=new Image();im.src=url;"
    "im.decode().then(function(){place(im,url,my);},function(){rev(url);});}window.__drotrackFrame=show;"
    "URL.createObjectURL=function(o){var u=cob(o);"
    "if(o instanceof Blob&&o.type==='image/jpeg')show(o);return u;};})();</script>"
).encode()
_PAGE_PATHS = ("/", "/index.html")


def _inject(body: bytes) -> bytes:
    i = body.find(b"<head>")
    return body if i < 0 else body[: i + 6] + PAGE_SCRIPT + body[i + 6:]


def start_server(host: str, port: int, gate: Gate) -> viser.ViserServer:
    """A started ``ViserServer`` whose every HTTP request and websocket handshake goes through
    ``gate`` first, and whose page carries :data:`PAGE_SCRIPT`. Raises RuntimeError when the
    gate could not be installed."""
    page_cache: dict[bytes, tuple[bytes, bytes]] = {}
    real_serve = ws_server.serve
    installed: list[bool] = []

    def serve(handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        inner = process_request

        def gated(connection: Any, request: Any) -> Any:
            refused = gate(connection, request)
            if refused is not None:
                return refused
            if inner is None:
                return None
            page = request.path.partition("?")[0] in _PAGE_PATHS and "Upgrade" not in request.headers
            if not page:
                return inner(connection, request)
            gzip_ok = "gzip" in request.headers.get("Accept-Encoding", "")
            if "Accept-Encoding" in request.headers:  # curl and scripts send none
                del request.headers["Accept-Encoding"]  # viser's page as is, to put our script in
            response = inner(connection, request)
            if response is None or response.status_code != 200:
                return response
            if response.body not in page_cache:
                plain = _inject(bytes(response.body))
                page_cache.clear()
                page_cache[bytes(response.body)] = (plain, gzip.compress(plain))
            plain, packed = page_cache[bytes(response.body)]
            body = packed if gzip_ok else plain
            for k in ("Content-Length", "Content-Encoding"):
                del response.headers[k]
            response.headers["Content-Length"] = str(len(body))
            response.headers["Content-Encoding"] = "gzip" if gzip_ok else "identity"
            response.headers["Cache-Control"] = "no-store"
            response.body = body
            return response

        installed.append(True)
        return real_serve(handler, *args, process_request=gated, **kwargs)

    with _start_lock:
        ws_server.serve = serve  # type: ignore[assignment, misc]
        try:
            server = viser.ViserServer(host=host, port=port, verbose=False)
        finally:
            ws_server.serve = real_serve  # type: ignore[misc]
    if not installed:
        server.stop()
        raise RuntimeError("viser no longer starts its server through websockets.serve: "
                           "the review server's access gate could not be installed")
    return server


class _LoopSafeEvent(asyncio.Event):
    """An asyncio.Event whose ``set`` may be called from any thread."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop

    def set(self) -> None:
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._home:
            super().set()
            return
        try:
            self._home.call_soon_threadsafe(super().set)
        except RuntimeError:  # the loop is closed: the server stopped, nobody waits
            pass


def _make_safe(buffer: Any) -> None:
    buffer.message_event = _LoopSafeEvent(buffer.event_loop)


def make_sends_thread_safe(server: viser.ViserServer) -> None:
    """Replace the broadcast buffer's event now (no client yet) and each client's on connect
    (before its producer starts waiting on it)."""
    ws = server._websock_server
    _make_safe(ws.get_message_buffer())

    async def on_connect(conn: Any) -> None:
        _make_safe(conn.get_message_buffer())

    ws.on_client_connect(on_connect)


def on_handshake(server: viser.ViserServer, cb: Callable[[int, str], None]) -> None:
    """``cb(client_id, request_path)`` for every websocket client, on the event loop, before
    viser sends it anything (its connect callbacks run before the producers start)."""
    ws = server._websock_server

    async def on_connect(conn: Any) -> None:
        cb(int(conn.client_id), request_path(server, int(conn.client_id)))

    ws.on_client_connect(on_connect)


def request_path(server: viser.ViserServer, client_id: int) -> str:
    raw = server._websock_server._live_connections.get(client_id)
    return str(getattr(getattr(raw, "request", None), "path", "") or "")


def send_jpeg(client: Any, jpg: bytes) -> None:
    """Show ``jpg`` (JPEG bytes) as ``client``'s background, without decoding it."""
    client.scene._websock_interface.queue_message(
        _messages.BackgroundImageMessage(format="jpeg", rgb_data=jpg, depth_data=None)
    )
    client.flush()


class _OneLine(logging.Filter):
    """Turn tracebacks that pass through viser's message handling into one rate-limited line."""

    def __init__(self) -> None:
        super().__init__()
        self._last: dict[str, float] = {}
        self._lock = threading.Lock()

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if exc is None and isinstance(getattr(record, "args", None), dict):
            exc = record.args.get("exception")  # asyncio's "Task exception was never retrieved"
        if exc is None or not _from_viser(exc):
            return True
        line = f"review server: ignored a malformed client message ({type(exc).__name__}: {exc})"[:300]
        now = time.monotonic()
        with self._lock:
            if now - self._last.get(line, -1e9) < 10.0:
                return False
            if len(self._last) > 256:
                self._last.clear()
            self._last[line] = now
        record.msg, record.args, record.exc_info, record.exc_text = line, (), None, None
        record.levelno, record.levelname = logging.WARNING, "WARNING"
        return True


def _from_viser(exc: BaseException) -> bool:
    tb = exc.__traceback__
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.startswith(_VISER_DIR):
            return True
        tb = tb.tb_next
    return False


_quiet_installed = False


def quiet_client_errors() -> None:
    """Install the one-line filter (once per process)."""
    global _quiet_installed
    if _quiet_installed:
        return
    _quiet_installed = True
    f = _OneLine()
    for name in ("websockets.server", "websockets", "asyncio"):
        logging.getLogger(name).addFilter(f)
    # viser warns about each mistyped field before failing on it: the failure is the one line.
    warnings.filterwarnings("ignore", message=r"\[viser\] .* does not match annotation")
