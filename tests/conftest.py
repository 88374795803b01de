"""Suite-wide hooks."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

WARM_FROM_ITEMS = 200  # a whole-suite run, not a single file's
# cefsim.warm's progress file, named by the first pytest process (the xdist controller),
# inherited by its workers; it exists once warm has started, its first line warm's pid
WARM_PROGRESS = "CEF_TEST_WARM_PROGRESS"
WARM_WAIT_SECONDS = 900


def pytest_configure(config):
    if not hasattr(config, "workerinput") and WARM_PROGRESS not in os.environ:
        fd, path = tempfile.mkstemp(prefix="cef-warm-", suffix=".progress")
        os.close(fd)
        os.unlink(path)
        os.environ[WARM_PROGRESS] = path


def pytest_collection_modifyitems(session, config, items):
    # tests marked ``after_warm`` are the first to reach a kernel that cefsim.warm compiles
    # early (the A2 event kernels: 76 s cold); at the end of a whole-suite run they load it
    # from the cache instead of compiling it a second time beside warm
    if len(items) >= WARM_FROM_ITEMS:
        items[:] = [i for i in items if "after_warm" not in i.keywords] + [i for i in items if "after_warm" in i.keywords]


def _start_warm(config) -> None:
    # numba compiles a kernel on its first call (minutes in all on a fresh checkout, one
    # core busy); python -m cefsim.warm fills the on-disk cache beside the tests, mcu
    # event kernels first, so tests reaching them later load them instead. Once per run:
    # by pytest itself, or by the xdist controller for all its workers.
    if getattr(config, "_cef_warm", None) is None:
        progress = os.environ[WARM_PROGRESS]
        config._cef_warm = subprocess.Popen(
            [sys.executable, "-m", "cefsim.warm", "--quiet", "--progress", progress],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        with open(progress, "w") as f:
            f.write(f"{config._cef_warm.pid}\n")


def pytest_collection_finish(session):
    if len(session.items) >= WARM_FROM_ITEMS and not hasattr(session.config, "workerinput"):
        _start_warm(session.config)


@pytest.hookimpl(optionalhook=True)
def pytest_xdist_node_collection_finished(node, ids):
    if len(ids) >= WARM_FROM_ITEMS:
        _start_warm(node.config)


def pytest_sessionfinish(session):
    warm = getattr(session.config, "_cef_warm", None)
    if warm is not None and warm.poll() is None:
        warm.kill()
        warm.wait()
    if not hasattr(session.config, "workerinput"):
        Path(os.environ.get(WARM_PROGRESS, "")).unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return not Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z"


@pytest.fixture(scope="session")
def a2_event_kernels():
    """Wait, in a whole-suite run, until cefsim.warm has compiled the A2 event kernels
    (its first campaign; `box_register_phase1` alone is 126 s cold) instead of compiling
    them a second time beside it on a 2-core machine; at once when warm is not running."""
    path = Path(os.environ.get(WARM_PROGRESS, "/nonexistent"))
    deadline = time.monotonic() + WARM_WAIT_SECONDS
    while path.exists() and time.monotonic() < deadline:
        lines = path.read_text().splitlines()
        if len(lines) > 1 or (lines and lines[0].isdigit() and not _alive(int(lines[0]))):
            return  # A2's mcu campaign done (or warm gone: compile here)
        time.sleep(0.5)


# --- no skipping under CI ------------------------------------------------------------------
# With CI=true a skipped test fails the run: the project's own files install what the tests
# need (requirements/lock.txt, scripts/ensure-test-tools.sh), so a skip there means a missing
# install step that would otherwise pass as green. A skip that is right even under CI goes on
# this list, by node id prefix, with the reason.
UNDER_CI = os.environ.get("CI") == "true"
CI_ALLOWED_SKIPS: dict[str, str] = {}


def _allowed_under_ci(nodeid: str) -> bool:
    return any(nodeid.startswith(prefix) for prefix in CI_ALLOWED_SKIPS)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if UNDER_CI and report.skipped and not hasattr(report, "wasxfail") and not _allowed_under_ci(report.nodeid):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome, report.longrepr = "failed", f"skipped under CI=true (not in CI_ALLOWED_SKIPS): {reason}"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    report = outcome.get_result()
    if UNDER_CI and report.skipped and not _allowed_under_ci(report.nodeid):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome, report.longrepr = "failed", f"module skipped under CI=true (not in CI_ALLOWED_SKIPS): {reason}"
