"""cef-worker's process settings."""

from services.worker.main import numba_threads


def test_pool_processes_split_the_cores_unless_configured():
    assert numba_threads(None, 1, 8) is None  # one process: numba's default, every core
    assert numba_threads(None, 2, 8) == 4
    assert numba_threads(None, 3, 2) == 1  # never fewer than one
    assert numba_threads(3, 2, 8) == 3  # CEF_NUMBA_THREADS wins
