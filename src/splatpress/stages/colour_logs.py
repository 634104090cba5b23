"""The colour fits' kept logs: one arena per process, within a byte budget, lent to one pass at a time.

The colour fit (:mod:`splatpress.stages.colour_fit`) multiplies by each view's weight matrix W several times; the
right-hand side's pass can keep the view's log (:class:`~splatpress.render.colour_pass.ColourLog`) so that the
later products replay it. The logs are large (5 bytes per blend), so they go in one pair of buffers per process
whose pages are taken as the passes write them and given back when the fit ends: the logs add to a fit's memory,
not to the peaks of the steps after it. Views past the budget keep no log and render every product, which gives
the same bytes.
"""

from __future__ import annotations

import mmap
import os
import threading

import numpy as np

from splatpress.render.colour_pass import ColourLog


def _log_budget() -> int:
    """``SPLATPRESS_LOG_BYTES`` when set (a local cluster sets it to its share for each worker), else 4 GiB, or
    a quarter of the machine's memory where that is less."""
    given = os.environ.get("SPLATPRESS_LOG_BYTES", "").strip()
    if given.isdigit():
        return int(given)
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        memory = 16 << 30
    return int(min(4 << 30, memory // 4))


#: Bytes the kept logs may take in a process: 5 per blend (its pixel in the tile and its weight) and 8 per
#: tile–splat intersection. Views past it are rendered for every product, as without logs; the arena's pages
#: are reused by every later fit in the process.
LOG_BYTES = _log_budget()


def _mapped(count: int, dtype: type) -> tuple[mmap.mmap, np.ndarray]:
    """Anonymous memory for ``count`` items, whose pages the kernel allocates as they are first written, advised
    against transparent huge pages: the log is written once and read in order, so large pages buy little, and
    where the kernel compacts memory to make them (``defrag`` set to ``madvise``), first writes to a large buffer
    slow down several times."""
    buffer = mmap.mmap(-1, max(1, count * np.dtype(dtype).itemsize), flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS)
    if hasattr(buffer, "madvise") and hasattr(mmap, "MADV_NOHUGEPAGE"):
        buffer.madvise(mmap.MADV_NOHUGEPAGE)
    return buffer, np.frombuffer(buffer, dtype=dtype, count=count)


class LogArena:
    """The blends of the current fit's kept logs, in one pair of buffers mapped once per process, lent to one
    pass at a time. A fit is named by a token; a new token starts the arena over, and :meth:`release` gives its
    pages back to the system when the fit ends, so that the logs add to a fit's memory only, not to the peaks of
    the steps after it. Thread-safe: a cluster worker may run several groups at once, and a pass that finds the
    buffers lent keeps no log."""

    def __init__(self, budget: int) -> None:
        self.budget = budget
        self.lock = threading.Lock()
        self.maps: list[mmap.mmap] = []
        self.pixels = np.empty(0, np.uint8)
        self.weights = np.empty(0, np.float32)
        self.token = ""
        self.logs: dict[int, ColourLog] = {}
        self.used_bytes = 0
        self.used_entries = 0
        self.lent = False

    def lend(self, token: str) -> tuple[np.ndarray, np.ndarray] | None:
        """Buffers for one pass's log, or None when none is left (or another pass holds them)."""
        with self.lock:
            if token != self.token:
                self.token, self.logs, self.used_bytes, self.used_entries = token, {}, 0, 0
            room = (self.budget - self.used_bytes) // 5
            if self.lent or room <= 0:
                return None
            if not self.maps:
                (pixel_map, self.pixels), (weight_map, self.weights) = (_mapped(self.budget // 5, np.uint8),
                                                                        _mapped(self.budget // 5, np.float32))
                self.maps = [pixel_map, weight_map]
            self.lent = True
            end = self.used_entries + room
            return self.pixels[self.used_entries:end], self.weights[self.used_entries:end]

    def keep(self, token: str, view: int, log: ColourLog | None) -> None:
        """Return the lent buffers, with the log the pass kept in them (None: it did not fit)."""
        with self.lock:
            self.lent = False
            if log is not None and token == self.token:
                self.logs[view] = log
                self.used_entries += log.entries
                self.used_bytes += 5 * log.entries + 8 * log.ids.shape[0]

    def log(self, token: str, view: int) -> ColourLog | None:
        with self.lock:
            return self.logs.get(view) if token == self.token else None

    def release(self, token: str) -> None:
        """Forget fit ``token``'s logs and return the pages they were written in."""
        with self.lock:
            if token != self.token:
                return
            self.token, self.logs, self.used_bytes, self.used_entries = "", {}, 0, 0
            if hasattr(mmap, "MADV_DONTNEED"):
                for buffer in self.maps:
                    buffer.madvise(mmap.MADV_DONTNEED)
