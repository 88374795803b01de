"""Suite-wide hooks."""

from __future__ import annotations

import subprocess
import sys

import pytest

WARM_FROM_ITEMS = 200  # a whole-suite run, not a single file's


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
        config._cef_warm = subprocess.Popen(
            [sys.executable, "-m", "cefsim.warm", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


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
