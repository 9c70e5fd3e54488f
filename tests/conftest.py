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
