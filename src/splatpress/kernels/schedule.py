"""Dynamic scheduling for the parallel kernels: threads claim work items from a shared counter.

``prange`` splits its range into one fixed block per thread. When one core runs slower for a while (another
tenant on the host, a frequency change), its block finishes late and the other thread waits at the end of the
loop, so on a shared machine a fixed split scales erratically from 1 to 2 threads. With a shared counter,
each thread takes the next item when it is done with the last, so the threads finish within one item of each
other whatever their speeds (``benchmarks/render_speed.py`` measures the speedup beside this machine's ceiling).

The results do not depend on which thread takes an item as long as each item writes only its own outputs (a tile's
pixels, a chunk's counts, a block of splats), which every caller here keeps to.

Numba offers no atomic operations on the CPU, so :func:`claim` (and :func:`claim_span`, which claims several
slots at once) is LLVM's ``atomicrmw add`` on an int64 array element (monotonic ordering suffices: the counter
orders nothing but itself, and what the claimed slots hold is read after the parallel loop has joined).

Numba does not see the counter change (the intrinsic is opaque to its analyses), so a kernel uses a fresh
counter per loop and never reads it back.

The generators :func:`claimed` and :func:`claimed_in` are compiled in every process, never cached: numba
registers a generator's implementation only when it compiles it, so a kernel compiled in a process that loaded
the generator from the cache would fail (``KeyError`` in ``get_generator_impl``). The kernels that use them are
cached as usual.

Use (:func:`claimed` yields the items one lane takes; :func:`block_range` the splats of a block)::

    counter = np.zeros(1, np.int64)
    for _lane in prange(lanes):         # one lane per thread
        for item in claimed(counter, n_items):
            ...
"""

from __future__ import annotations

import numba
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def claim(typingctx, counter):
    """Atomically increment ``counter[0]`` (a 1-D int64 array) and return its previous value."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1):
        return None
    sig = types.int64(counter)

    def codegen(context, builder, signature, args):
        array_type = signature.args[0]
        array = context.make_array(array_type)(context, builder, args[0])
        pointer = cgutils.get_item_pointer(context, builder, array_type, array, [context.get_constant(types.intp, 0)])
        return builder.atomic_rmw("add", pointer, context.get_constant(types.int64, 1), "monotonic")

    return sig, codegen


@intrinsic
def claim_span(typingctx, counter, count):
    """Atomically add ``count`` (int64) to ``counter[0]`` and return its previous value: a thread's claim of
    ``count`` consecutive slots of a shared buffer."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64 and counter.ndim == 1
            and isinstance(count, types.Integer)):
        return None
    sig = types.int64(counter, types.int64)

    def codegen(context, builder, signature, args):
        array_type = signature.args[0]
        array = context.make_array(array_type)(context, builder, args[0])
        pointer = cgutils.get_item_pointer(context, builder, array_type, array, [context.get_constant(types.intp, 0)])
        return builder.atomic_rmw("add", pointer, args[1], "monotonic")

    return sig, codegen


@numba.njit  # not cached: see the module docstring
def claimed(counter, n_items):
    """The items ``0 .. n_items − 1`` this lane claims from ``counter``, one :func:`claim` each, until none is left.
    A generator, so every kernel's loop over its work is one ``for`` line and the claiming rule stays here."""
    while True:
        item = claim(counter)
        if item >= n_items:
            return
        yield item


@numba.njit  # not cached: see the module docstring
def claimed_in(counter, order):
    """The entries of ``order`` (1-D) this lane claims from ``counter``, one position per :func:`claim`: the
    tiles of a heaviest-first tile order, say."""
    while True:
        k = claim(counter)
        if k >= order.shape[0]:
            return
        yield order[k]


@numba.njit(cache=True, inline="always")
def block_range(block, size, n):
    """The indices of block ``block`` of ``size`` items each, out of ``n``: what one claim covers when the items
    are too small to claim one at a time (splats)."""
    return range(block * size, min(n, (block + 1) * size))


@numba.njit(cache=True, inline="always")
def block_count(n, size):
    """How many blocks of ``size`` cover ``n`` items."""
    return (n + size - 1) // size
