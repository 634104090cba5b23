"""Thread counts for the determinism tests: they compare 1 thread with 2, never 1 with 1.

numba's pool has as many threads as the machine has cores (``NUMBA_NUM_THREADS``); a determinism test needs at
least 2. With fewer it fails under CI (``CI`` set to true) and is skipped elsewhere, with the reason: set
``NUMBA_NUM_THREADS=2`` to run it on one core.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import numba
import numpy as np
import pytest


@numba.njit(parallel=True)
def _lane_threads(out: np.ndarray) -> None:
    for lane in numba.prange(out.shape[0]):
        out[lane] = numba.get_thread_id()


def _under_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


@contextlib.contextmanager
def numba_threads(count: int) -> Iterator[None]:
    """Run the block with exactly ``count`` numba threads and restore the caller's count afterwards.

    Checks that a parallel loop of ``count`` lanes really runs on ``count`` distinct threads (numba divides a
    prange statically, one block per thread), so a comparison of 1 thread with 2 cannot silently be 1 with 1."""
    pool = numba.config.NUMBA_NUM_THREADS
    if pool < count:
        reason = (f"numba's pool has {pool} thread(s) and this determinism test needs {count}; "
                  f"set NUMBA_NUM_THREADS={count}")
        if _under_ci():
            pytest.fail(reason)
        pytest.skip(reason)
    before = numba.get_num_threads()
    numba.set_num_threads(count)
    try:
        assert numba.get_num_threads() == count
        ids = np.full(count, -1, np.int64)
        _lane_threads(ids)
        assert len(set(ids.tolist())) == count, f"a {count}-lane parallel loop ran on threads {ids.tolist()}"
        yield
    finally:
        numba.set_num_threads(before)
