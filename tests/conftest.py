"""Fixtures shared by every test module."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import settings

# No hypothesis deadline (200 ms per example by default): a deadline is a wall-clock assert,
# and on a loaded 2-core machine an ordinary example can take longer (test_boxio failed so).
# print_blob: a failure prints the line that reproduces it.
settings.register_profile("drotrack", deadline=None, print_blob=True)
settings.load_profile("drotrack")

REPO = Path(__file__).resolve().parent.parent
#: The real drone sequences and models live beside the checkout (never copied into the repo).
SHARED = REPO.parent / "shared"
SAMPLE_DATA = REPO / "sample_data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = SHARED / "data"
    if not d.is_dir():
        pytest.skip(f"real sequences not found at {d}")
    return d


@pytest.fixture(scope="session")
def nanotrack_dir() -> Path:
    d = SHARED / "models" / "nanotrackv2"
    if not d.is_dir():
        pytest.skip(f"NanoTrack models not found at {d}")
    return d


CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]


class Chromium:
    """The browser tests' headless Chromium (Debian's): ``new_page`` opens a tab in a context of
    its own, as Playwright's ``Browser.new_page`` does. Launched on first use; after a test that
    failed it is closed, so a rerun (or the next test) never inherits a wedged browser."""

    def __init__(self, playwright: Any) -> None:
        self._pw = playwright
        self._b: Any = None

    @property
    def contexts(self) -> list[Any]:
        return list(self._b.contexts) if self._b is not None and self._b.is_connected() else []

    def new_page(self, **kw: Any) -> Any:
        if self._b is None or not self._b.is_connected():
            self._b = self._pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        return self._b.new_page(**kw)

    def close(self) -> None:
        if self._b is not None:
            with contextlib.suppress(Exception):
                self._b.close()
        self._b = None


@pytest.fixture(scope="module")
def browser():  # type: ignore[no-untyped-def]
    """A real headless Chromium, one per test module (see :class:`Chromium`)."""
    if not CHROMIUM.exists():
        pytest.skip(f"needs {CHROMIUM}")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = Chromium(p)
        yield b
        b.close()


@pytest.fixture(autouse=True)
def _close_the_tests_tabs(request: pytest.FixtureRequest):  # type: ignore[no-untyped-def]
    """Every tab a browser test opened is closed when it ends, passed or failed: a tab left
    open keeps rendering (software WebGL) and retrying its websocket, and on a 2-core machine
    the next tests' tabs starve behind it (one failure then became seven). A failed test also
    takes the browser down with it (see :class:`Chromium`), unless the module's own fixtures
    hold a tab in it."""
    if "browser" not in request.fixturenames:
        yield
        return
    b = request.getfixturevalue("browser")
    before = set(getattr(b, "contexts", ()))  # a module's own tabs (opened by its fixtures) stay
    yield
    if not isinstance(b, Chromium):
        return
    rep = getattr(request.node, "rep_call", None)
    if rep is not None and rep.failed and not before:
        b.close()
        return
    for ctx in b.contexts:
        if ctx not in before:
            with contextlib.suppress(Exception):
                ctx.close()


# --------------------------------------------------------------------------------------------
# One rerun for the tests that drive a real headless Chromium, and only for them: on a loaded
# 2-core machine the OS can starve Chromium's renderer for longer than any wait we would call a
# hang. The tests wait on what the page shows, not on time, so a failure is first a defect to
# fix; the rerun is a safety net on top. A test that fails twice fails the run, and every rerun
# is listed with its first failure's traceback (`-rsR`, --rerun-show-tracebacks) in CI's log.
BROWSER_RERUNS = 1


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if not config.pluginmanager.hasplugin("rerunfailures"):
        return
    for item in items:
        if item.get_closest_marker("browser") or "browser" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.flaky(reruns=BROWSER_RERUNS))


# --------------------------------------------------------------------------------------------
# CI says what it did not test. `.ci/run` installs or provides everything the suite needs
# (Chromium, npm's @mcap/core, .venv-contrib, ../shared) and sets DROTRACK_CI_NO_SKIP=1: there
# a skip means a test that CI is meant to run did not run, so it is reported as a failure with
# the skip's reason. Elsewhere (a laptop without Chromium) skips stay skips; `-rs` lists them.
NO_SKIP_ENV = "DROTRACK_CI_NO_SKIP"


def _no_skip() -> bool:
    import os

    return os.environ.get(NO_SKIP_ENV) == "1"


def _fail_skip(report: pytest.TestReport | pytest.CollectReport) -> None:
    if not (_no_skip() and report.skipped and not hasattr(report, "wasxfail")):
        return
    reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
    report.outcome = "failed"
    report.longrepr = (f"{NO_SKIP_ENV}=1: this test skipped, but CI provides everything it needs, so it must run.\n"
                       f"Skip reason: {reason}")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):  # type: ignore[no-untyped-def]
    outcome = yield
    report = outcome.get_result()
    _fail_skip(report)
    if report.when == "call":
        item.rep_call = report  # type: ignore[attr-defined]  # for _close_the_tests_tabs


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector):  # type: ignore[no-untyped-def]
    outcome = yield
    _fail_skip(outcome.get_result())
