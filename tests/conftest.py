"""Fixtures shared by every test module."""

from __future__ import annotations

from pathlib import Path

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


@pytest.fixture(scope="module")
def browser():  # type: ignore[no-untyped-def]
    """A real headless Chromium (Debian's), one per test module."""
    if not CHROMIUM.exists():
        pytest.skip(f"needs {CHROMIUM}")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                              args=["--headless", "--no-sandbox", "--disable-gpu",
                                    "--disable-background-networking"])
        yield b
        b.close()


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
    _fail_skip(outcome.get_result())


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector: pytest.Collector):  # type: ignore[no-untyped-def]
    outcome = yield
    _fail_skip(outcome.get_result())
