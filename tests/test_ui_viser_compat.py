"""What ui/viser_compat.py relies on in viser 1.1.1 beyond its public API: each test fails when
viser changes under it. Also: malformed client messages are one log line, and sends from many
threads never touch an asyncio.Event from outside its loop."""

from __future__ import annotations

import asyncio
import inspect
import logging
import threading

import msgspec
import pytest
import viser
import websockets
from viser import _messages
from viser.infra import _async_message_buffer, _infra

from drotrack_annotate.session import Session
from drotrack_annotate.ui import viser_compat
from drotrack_annotate.ui.app import ReviewApp
from uikit import FakeClient, make_ui_session, token_query, wait_for


def test_viser_is_the_pinned_version():
    assert viser.__version__ == "1.1.1"


def test_viser_starts_its_server_through_websockets_serve_with_process_request():
    src = inspect.getsource(_infra.WebsockServer._background_worker)
    assert "websockets.asyncio.server.serve(" in src and "process_request=" in src
    seen = []
    server = viser_compat.start_server("127.0.0.1", 0, lambda c, r: seen.append(r.path))
    try:
        import urllib.request

        urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}/?probe=1", timeout=10).read()
        assert seen == ["/?probe=1"]  # the gate saw the request before viser answered it
    finally:
        server.stop()


def test_private_attributes_relied_on_exist():
    server = viser_compat.start_server("127.0.0.1", 0, lambda c, r: None)
    try:
        ws = server._websock_server
        assert isinstance(ws, _infra.WebsockServer)
        assert isinstance(ws._live_connections, dict)
        buf = ws.get_message_buffer()
        assert isinstance(buf, _async_message_buffer.AsyncMessageBuffer)
        assert isinstance(buf.message_event, asyncio.Event) and buf.event_loop is not None
        assert "message_event.set()" in inspect.getsource(_async_message_buffer.AsyncMessageBuffer.push)
        assert "on_client_connect" in dir(ws)
        assert inspect.signature(_infra.WebsockClientConnection.get_message_buffer)
        fields = {f for f in inspect.signature(_messages.BackgroundImageMessage).parameters}
        assert fields == {"format", "rgb_data", "depth_data"}
        assert "_websock_interface" in inspect.getsource(viser._scene_api.SceneApi.__init__)
    finally:
        server.stop()


def test_the_messages_the_page_script_reads_and_sends_keep_their_names_and_fields():
    """The page script (viser_compat.PAGE_SCRIPT) reads viser's message batches in the page by
    type name and field, and sends GuiUpdateMessage itself: a rename fails here (the browser
    tests of the wheel and of a project switch fail too)."""
    params = lambda cls: set(inspect.signature(cls).parameters)  # noqa: E731
    assert {"uuid", "updates"} <= params(_messages.GuiUpdateMessage)
    assert {"uuid", "value", "props"} <= params(_messages.GuiTextMessage)
    assert "label" in params(_messages.GuiTextProps)
    assert "uuid" in params(_messages.GuiRemoveMessage)
    assert _messages.RemoveCommandMessage.__name__ == "RemoveCommandMessage"
    # gui.reset() (a project switch) unbinds the keys by removing the commands one by one.
    assert "_command_handle_from_uuid" in inspect.getsource(viser._gui_api.GuiApi.reset)
    # A value update of an invisible input still reaches its on_update (no visibility check).
    src = inspect.getsource(viser._gui_api.GuiApi._handle_gui_updates)
    assert "visible" not in src and "current_value != prop_value" in src
    for name in ("message_batch", "'send'", "drotrack-page", "RemoveCommandMessage", "GuiRemoveMessage",
                 "GuiTextMessage", "BackgroundImageMessage"):
        assert name.encode() in viser_compat.PAGE_SCRIPT, name


@pytest.fixture()
def app(tmp_path):
    root = tmp_path / "c.session"
    make_ui_session(root, n=10)
    s = Session.open(root, autosave_s=None)
    a = ReviewApp(s, port=0, reviewer="alice").start()
    yield a
    a.stop()
    s.close()


def test_every_buffer_event_is_loop_safe(app):
    c = FakeClient(app.port, query=token_query(app))
    try:
        view = wait_for(lambda: next(iter(app.views()), None), what="the client")
        ws = app._server._websock_server
        assert isinstance(ws.get_message_buffer().message_event, viser_compat._LoopSafeEvent)
        client_buf = ws._client_state_from_id[view.client.client_id].message_buffer
        assert isinstance(client_buf.message_event, viser_compat._LoopSafeEvent)
        # Many threads sending at once (as the ticker, the pool and the tracker do): no error,
        # and the client keeps receiving.
        errors: list[BaseException] = []

        def hammer() -> None:
            try:
                for i in range(150):
                    app.goto(view, i % app.n)
            except BaseException as e:  # noqa: BLE001
                errors.append(e)

        threads = [threading.Thread(target=hammer) for _ in range(6)]
        got = c.received
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        assert errors == []
        wait_for(lambda: c.received > got, what="messages still flowing")
    finally:
        c.close()


def test_malformed_client_messages_are_one_line_each(app, caplog, capfd):
    enc = msgspec.msgpack.encode
    cases = [
        b"\x00\xffgarbage", "a text frame", enc({"type": "Nope"}), enc({"x": 1}),
        enc({"type": "ViewerCameraMessage", "wxyz": "abc"}),
        enc({"type": "ScenePointerMessage", "event_type": "rect-select", "ray_origin": None,
             "ray_direction": None, "screen_pos": [[1]], "modifier": None}),
    ]
    caplog.set_level(logging.WARNING)

    async def send(payload) -> None:
        async with websockets.connect(f"ws://127.0.0.1:{app.port}/{token_query(app)}",
                                      subprotocols=["viser-v1.1.1"], max_size=None) as ws:
            await ws.send(payload)
            try:
                await asyncio.wait_for(ws.recv(), 2)
                await asyncio.sleep(0.3)
            except Exception:
                pass

    for payload in cases:
        asyncio.run(send(payload))
    wait_for(lambda: sum("malformed client message" in r.getMessage() for r in caplog.records) >= 5,
             what="one line per malformed message")
    err = capfd.readouterr().err
    assert "Traceback" not in err, err
    for r in caplog.records:
        if r.name.startswith(("websockets", "asyncio")):
            assert r.exc_info is None and "\n" not in r.getMessage(), r.getMessage()
    # The server still serves.
    c = FakeClient(app.port, query=token_query(app))
    wait_for(lambda: c.received > 0, what="a good client after the bad ones")
    c.close()
