"""The shared work counter of the parallel kernels: every item is claimed once, by some thread."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba import prange

from splatpress.kernels.schedule import claim
from tests.thread_counts import numba_threads


@numba.njit(parallel=True)
def _claim_all(n_items, lanes, taken_by):
    counter = np.zeros(1, np.int64)
    claims = np.zeros(lanes, np.int64)
    for lane in prange(lanes):
        while True:
            k = claim(counter)
            if k >= n_items:
                break
            taken_by[k] += lane + 1  # a duplicate claim would add twice
            claims[lane] += 1
    return counter, claims


@pytest.mark.parametrize("threads", [1, 2])
def test_every_item_claimed_exactly_once(threads: int) -> None:
    """With 1 thread and with 2 (forced, :mod:`thread_counts`): two threads race for the counter."""
    before = numba.get_num_threads()
    with numba_threads(threads):
        lanes = numba.get_num_threads()
        assert lanes == threads
        n = 2_000_000
        taken_by = np.zeros(n, np.int64)
        final, claims = _claim_all(n, lanes, taken_by)
    assert numba.get_num_threads() == before  # restored
    assert np.all((taken_by >= 1) & (taken_by <= lanes))  # each item once, by one lane
    assert claims.sum() == n
    # each lane's last claim overshoots by one: the counter ends at n plus one per lane
    assert final[0] == n + lanes


def test_claim_rejects_other_arrays() -> None:
    @numba.njit
    def bad(a):
        return claim(a)

    with pytest.raises(numba.core.errors.TypingError):
        bad(np.zeros(1, np.int32))
