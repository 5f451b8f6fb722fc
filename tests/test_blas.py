"""One BLAS thread on the hot paths, unless the user set the thread count."""

import numpy as np  # noqa: F401  (loads the BLAS library threadpoolctl looks at)
from threadpoolctl import threadpool_info, threadpool_limits

from berry_edge.blas import one_blas_thread


def _blas_threads() -> list[int]:
    return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]


def test_one_blas_thread_inside_the_block_and_restored_after(monkeypatch):
    for name in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    with threadpool_limits(2, user_api="blas"):
        assert _blas_threads(), "numpy's BLAS is visible to threadpoolctl"
        with one_blas_thread():
            assert set(_blas_threads()) == {1}
        assert set(_blas_threads()) == {2}


def test_an_explicit_user_setting_wins(monkeypatch):
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")

    @one_blas_thread()
    def inside():
        return _blas_threads()

    with threadpool_limits(1, user_api="blas"):
        assert set(inside()) == {2}


def test_a_setting_for_another_library_leaves_this_one_at_one_thread(monkeypatch):
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "2")  # numpy's BLAS here is OpenBLAS
    with threadpool_limits(2, user_api="blas"), one_blas_thread():
        assert set(_blas_threads()) == {1}


def test_a_user_setting_made_after_numpy_loaded_is_applied(monkeypatch):
    """OPENBLAS_NUM_THREADS=1 set by a script after `import numpy` is not in force by
    itself: the BLAS still runs its two threads, unless the block applies it."""
    monkeypatch.setenv("OPENBLAS_NUM_THREADS", "1")
    with threadpool_limits(2, user_api="blas"), one_blas_thread():
        assert set(_blas_threads()) == {1}
