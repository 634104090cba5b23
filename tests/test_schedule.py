"""The shared work counter of the parallel kernels: every item is claimed once, by some thread."""

from __future__ import annotations

import os
import subprocess
import sys

import numba
import numpy as np
import pytest
from numba import prange

from splatpress.kernels.schedule import block_count, block_range, claim, claim_span, claimed, claimed_in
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


@numba.njit(parallel=True)
def _spans_claimed(sizes, lanes, slots):
    counter = np.zeros(1, np.int64)
    item = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        while True:
            k = claim(item)
            if k >= sizes.shape[0]:
                break
            at = claim_span(counter, sizes[k])
            for s in range(at, at + sizes[k]):
                slots[s] += k + 1  # a slot claimed twice would add twice
    return counter


@pytest.mark.parametrize("threads", [1, 2])
def test_spans_claimed_are_disjoint_and_cover_the_buffer(threads: int) -> None:
    """Two threads claiming spans of varying size (some empty) from one counter: every slot of the buffer is
    claimed by exactly one span, of the right size, and the counter ends at the sizes' sum."""
    sizes = np.random.default_rng(8).integers(0, 40, size=200_000).astype(np.int64)
    slots = np.zeros(int(sizes.sum()), np.int64)
    with numba_threads(threads):
        final = _spans_claimed(sizes, numba.get_num_threads(), slots)
    assert final[0] == sizes.sum()
    owners, lengths = np.unique(slots, return_counts=True)
    assert owners.min() >= 1
    np.testing.assert_array_equal(lengths, sizes[owners - 1])


def test_claim_rejects_other_arrays() -> None:
    @numba.njit
    def bad(a):
        return claim(a)

    with pytest.raises(numba.core.errors.TypingError):
        bad(np.zeros(1, np.int32))


@numba.njit(parallel=True)
def _blocks_claimed(n, size, lanes, taken_by):
    counter = np.zeros(1, np.int64)
    for lane in prange(lanes):
        for b in claimed(counter, block_count(n, size)):
            for i in block_range(b, size, n):
                taken_by[i] += lane + 1


@numba.njit(parallel=True)
def _order_claimed(order, lanes, taken_by):
    counter = np.zeros(1, np.int64)
    for lane in prange(lanes):
        for item in claimed_in(counter, order):
            taken_by[item] += lane + 1


@pytest.mark.parametrize("threads", [1, 2])
def test_claimed_generators_cover_every_item_once(threads: int) -> None:
    """``claimed`` over blocks (the last one short) and ``claimed_in`` over a permutation: each index once."""
    with numba_threads(threads):
        for n, size in ((1000, 64), (64, 64), (1, 7), (0, 8)):
            taken = np.zeros(n, np.int64)
            _blocks_claimed(n, size, threads, taken)
            assert np.all((taken >= 1) & (taken <= threads)), (n, size)
        order = np.random.default_rng(0).permutation(777)
        taken = np.zeros(777, np.int64)
        _order_claimed(order, threads, taken)
        assert np.all((taken >= 1) & (taken <= threads))


_KERNEL = '''
import numba, numpy as np
from numba import prange
from splatpress.kernels.schedule import claimed

@numba.njit(parallel=True, cache=True)
def run(out, lanes):
    counter = np.zeros(1, np.int64)
    for _lane in prange(lanes):
        for i in claimed(counter, out.shape[0]):
            out[i] = FACTOR * i
'''


def test_kernel_compiled_beside_cached_one(tmp_path) -> None:
    """A process that loads one kernel from numba's cache and compiles another using the same generator works:
    the generators are never cached (a cached generator is not registered, and the second compile would fail)."""
    for name, factor in (("first", 1), ("second", 2)):
        (tmp_path / f"{name}.py").write_text(_KERNEL.replace("FACTOR", str(factor)))
    script = ("import sys, numpy as np\nout = np.zeros(50)\nfor name in sys.argv[1:]:\n"
              "    __import__(name).run(out, 2)\nprint(int(out.sum()))\n")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    first = subprocess.run([sys.executable, "-c", script, "first"], env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr[-2000:]
    both = subprocess.run([sys.executable, "-c", script, "first", "second"], env=env, capture_output=True, text=True)
    assert both.returncode == 0, both.stderr[-2000:]
    assert both.stdout.split() == [str(2 * sum(range(50)))]
