"""CI says what it did not test: under DROTRACK_CI_NO_SKIP=1 (set by .ci/run) a skip fails."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from conftest import NO_SKIP_ENV, REPO

CASES = '''
import pytest
pytestmark = []

def test_runs():
    pass

def test_skips_inside():
    pytest.skip("no chromium here")

@pytest.mark.skipif(True, reason="no .venv-contrib")
def test_skipif():
    pass

@pytest.mark.xfail(reason="a known bug, not a skip", strict=True)
def test_xfails():
    assert False
'''


def _run(tmp_path: Path, no_skip: bool) -> subprocess.CompletedProcess[str]:
    shutil.copy(REPO / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_cases.py").write_text(CASES)
    env = {k: v for k, v in os.environ.items() if k != NO_SKIP_ENV}
    if no_skip:
        env[NO_SKIP_ENV] = "1"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", str(tmp_path)],
                          capture_output=True, text=True, cwd=tmp_path, env=env, timeout=300)


def test_skips_are_listed_with_their_reason_outside_ci(tmp_path: Path) -> None:
    r = _run(tmp_path, no_skip=False)
    assert r.returncode == 0, r.stdout
    assert "1 passed, 2 skipped, 1 xfailed" in r.stdout
    assert "no chromium here" in r.stdout and "no .venv-contrib" in r.stdout


def test_in_ci_every_skip_fails_with_its_reason(tmp_path: Path) -> None:
    r = _run(tmp_path, no_skip=True)
    assert r.returncode == 1, r.stdout
    # skip() in the test body fails the test; a skipif mark fails its setup; xfail stays xfail.
    assert "1 failed, 1 passed, 1 xfailed, 1 error" in r.stdout, r.stdout
    assert r.stdout.count("CI provides everything it needs") == 2
    assert "Skip reason: Skipped: no chromium here" in r.stdout and "Skip reason: Skipped: no .venv-contrib" in r.stdout


def test_ci_runs_pytest_with_no_skip_and_fails_on_no_tests() -> None:
    ci = (REPO / ".ci" / "run").read_text()
    assert f"export {NO_SKIP_ENV}=1" in ci
    assert "5) " in ci and "exit 5" in ci, "pytest's 'no tests collected' must fail CI"


FLAKY_CASES = '''
import pytest

def _first_try(tmp_path_factory, name):
    """True on a test's first try in this run (a file marks that it has tried)."""
    mark = tmp_path_factory.getbasetemp() / name
    first = not mark.exists()
    mark.touch()
    return first

@pytest.mark.browser
def test_browser_marked_fails_once(tmp_path_factory):
    assert not _first_try(tmp_path_factory, "marked"), "starved once"

def test_browser_fixture_fails_once(browser, tmp_path_factory):
    assert not _first_try(tmp_path_factory, "fixture"), "starved once"

@pytest.mark.browser
def test_browser_fails_twice():
    assert False, "a real defect"

def test_plain_fails_once(tmp_path_factory):
    assert not _first_try(tmp_path_factory, "plain"), "no rerun for me"

@pytest.fixture
def browser():  # the real one launches Chromium: its name is what counts here
    return None
'''


def test_only_browser_tests_get_one_rerun_and_each_rerun_is_listed(tmp_path: Path) -> None:
    shutil.copy(REPO / "tests" / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_flaky.py").write_text(FLAKY_CASES)
    env = {k: v for k, v in os.environ.items() if k != NO_SKIP_ENV}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rfEsR", "--rerun-show-tracebacks", "-p", "no:cacheprovider",
                        "-W", "ignore::pytest.PytestUnknownMarkWarning", str(tmp_path)], capture_output=True, text=True, cwd=tmp_path, env=env,
                       timeout=300)
    assert r.returncode == 1, r.stdout
    # Browser tests (by mark or by the fixture) pass on their one rerun; one failing twice fails
    # the run; a plain test is never rerun.
    assert re.search(r"^2 failed, 2 passed, .*3 rerun", r.stdout, flags=re.M), r.stdout
    for name in ("test_browser_marked_fails_once", "test_browser_fixture_fails_once"):
        assert f"RERUN test_flaky.py::{name}" in r.stdout and f"PASSED test_flaky.py::{name}" in r.stdout
    assert "FAILED test_flaky.py::test_browser_fails_twice" in r.stdout
    assert "FAILED test_flaky.py::test_plain_fails_once" in r.stdout and "RERUN test_flaky.py::test_plain" not in r.stdout
    assert "starved once" in r.stdout  # the failed try's traceback is in the log
