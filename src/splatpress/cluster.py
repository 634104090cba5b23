"""The passes over the reference views on a Dask cluster: a map over groups of views, a reduce in a fixed order.

Culling's score passes, the scale fit's trials, the colour fit's products and the precision classes' importance are
sums over the reference views, so they split (:mod:`splatpress.stages.view_map`): each worker holds its share of the
views (groups of :data:`splatpress.stages.scores.GROUP_VIEWS` consecutive views, scattered once) and the scene of
the step at hand; each pass sends what changed — culling's two bit masks (the splats left, the splats culled), a
scale offset, the colour fit's vector — and every group's result is one partial sum. The partial sums are added on
the workers in the tree of :func:`~splatpress.stages.scores.tree_sum`, the order a single process uses too, so every
sum, and every byte of the file after them, is the same whatever the number of workers, and only the total comes
back. The compaction's observation pass and the report's evaluation renders still run in the calling process.

``--workers N`` starts a local cluster of N worker processes (one task at a time each, the cores shared among
them); ``--scheduler tcp://HOST:8786`` joins a cluster that ``dask-scheduler`` and ``dask-worker`` started, whose
workers import this same version of splatpress. Dask is an optional dependency (``pip install
'splatpress[dask]'``), imported only here and only when asked for.
"""

from __future__ import annotations

import contextlib
import dataclasses
import operator
import os
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numba
import numpy as np
from tqdm import tqdm

from splatpress.cameras import View
from splatpress.errors import SplatpressError
from splatpress.scene import GaussianScene
from splatpress.stages.colour_logs import LOG_BYTES
from splatpress.stages.cull import DISABLED_LOGIT
from splatpress.stages.scores import PartialScore, SceneScore, score_group, tree_sum, view_errors, view_groups

#: One pass at a time per worker process: numba's parallel layer may not be entered from two threads at once.
_PASS_LOCK = threading.Lock()
#: Seconds to wait for a scheduler to answer.
CONNECT_TIMEOUT_S = 15


@dataclass(frozen=True)
class PassMasks:
    """What a pass sends: ``rows`` (the splats of the run's first scene still held) and ``enabled`` (those of
    them not culled), each packed a bit per splat."""

    rows: np.ndarray
    count: int
    enabled: np.ndarray
    held: int

    @classmethod
    def pack(cls, count: int, rows: np.ndarray, enabled: np.ndarray) -> PassMasks:
        mask = np.zeros(count, bool)
        mask[rows] = True
        return cls(np.packbits(mask), count, np.packbits(enabled), int(enabled.size))

    def scene(self, start: GaussianScene) -> GaussianScene:
        """The scene the run holds: ``start`` at the rows, the culled ones at zero opacity (as the run has it)."""
        rows = np.flatnonzero(np.unpackbits(self.rows, count=self.count).astype(bool))
        work = start.subset(rows)
        work.opacity_logits[~np.unpackbits(self.enabled, count=self.held).astype(bool)] = DISABLED_LOGIT
        return work

    @property
    def nbytes(self) -> int:
        return self.rows.nbytes + self.enabled.nbytes


def score_group_task(start: GaussianScene, views: Sequence[View], first: int, masks: PassMasks, exact: bool,
                     background: np.ndarray | None) -> PartialScore:
    """A :mod:`~splatpress.stages.view_map` task: one group's share of a score pass, on the scene the masks
    rebuild from the run's first scene."""
    return score_group(masks.scene(start), views, exact, background)


def view_errors_task(start: GaussianScene, views: Sequence[View], first: int, masks: PassMasks,
                     background: np.ndarray | None) -> list[tuple[float, int]]:
    """A :mod:`~splatpress.stages.view_map` task: each view's (squared error, values) of a plain render of the
    scene the masks rebuild (culling's check of a batch on a fold of the views)."""
    return view_errors(masks.scene(start), views, background)


def _run_task(task, held, views: Sequence[View], first: int, args: tuple, threads: int | None):
    """On a worker: ``task`` on one group, one task at a time per process."""
    with _PASS_LOCK:
        if threads:
            numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        return task(held, views, first, *args)


def _nbytes(value) -> int:
    """About the bytes ``value`` takes on the wire: its arrays, and 8 per other leaf."""
    if isinstance(value, np.ndarray):
        return value.nbytes
    if isinstance(value, (list, tuple)):
        return sum(_nbytes(v) for v in value)
    if dataclasses.is_dataclass(value):
        return sum(_nbytes(getattr(value, f.name)) for f in dataclasses.fields(value))
    return 8


@dataclass
class PassTraffic:
    """Bytes one pass moves: its arguments to every worker, and the groups' results, added in a tree across the
    workers (an upper bound: a sum added on the worker that made it moves nothing), of which only the total comes
    to this process."""

    task: str
    sent: int
    results: int
    groups: int


@dataclass
class ClusterMap:
    """A :class:`~splatpress.stages.view_map.ViewMap` on a Dask ``client``'s workers, over ``views``: each group
    of views is scattered once, to one worker, and stays there for every pass of the encode."""

    client: object
    views: Sequence[View]
    threads: int | None = None  # numba threads per worker process (None: numba's default, all cores)
    traffic: list[PassTraffic] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.groups = view_groups(len(self.views))
        self._views = self.client.scatter([[self.views[i] for i in g] for g in self.groups], hash=False)

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info().get("workers", {})) or 1

    def hold(self, scene: GaussianScene):
        return self.client.scatter(scene, broadcast=True, hash=False)

    def map_reduce(self, task, held, *args, seen=None, groups=None):
        from distributed import as_completed

        chosen = list(range(len(self.groups))) if groups is None else list(groups)
        if not chosen:
            raise ValueError("no views to pass over")
        sent = self.client.scatter(args, broadcast=True, hash=False) if args else ()
        parts = [self.client.submit(_run_task, task, held, self._views[g], self.groups[g].start, sent,
                                    self.threads, pure=False) for g in chosen]
        total = tree_sum(parts, lambda a, b: self.client.submit(operator.add, a, b, pure=False))
        # each part's size is measured where it lies: only the total comes to this process
        sizes = [self.client.submit(_nbytes, part, pure=False) for part in parts]
        views = {size.key: len(self.groups[g]) for size, g in zip(sizes, chosen, strict=True)}
        results = 0
        for future in as_completed(sizes):
            results += future.result()  # a worker's error surfaces here
            if seen is not None:
                seen(views[future.key])
        value = total.result()
        self.traffic.append(PassTraffic(task.__name__, _nbytes(args) * self.workers, results, len(parts)))
        return value

    def score_passes(self, progress: bool = True) -> ClusterPasses:
        return ClusterPasses(self, progress)


@dataclass
class ClusterPasses:
    """Culling's :class:`~splatpress.stages.scores.ScorePasses` on a :class:`ClusterMap`: the run's first scene
    held once, each pass sending the two masks."""

    views_at: ClusterMap
    progress: bool = True

    def __post_init__(self) -> None:
        self._start = None
        self._count = 0
        self.exact = True
        self.background: np.ndarray | None = None

    def start(self, scene: GaussianScene, exact: bool, background: np.ndarray | None) -> None:
        self._start = self.views_at.hold(scene)
        self._count = scene.num_splats
        self.exact, self.background = exact, background

    def _masks(self, rows: np.ndarray, enabled: np.ndarray) -> PassMasks:
        if self._start is None:
            raise RuntimeError("start() must come before a pass")
        return PassMasks.pack(self._count, rows, enabled)

    def partial(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str,
                groups: Sequence[int] | None = None) -> PartialScore:
        masks = self._masks(rows, enabled)
        every = self.views_at.groups
        views = sum(len(every[g]) for g in (range(len(every)) if groups is None else groups))
        with tqdm(total=views, desc=desc, unit="view", disable=not self.progress, leave=False) as bar:
            return self.views_at.map_reduce(score_group_task, self._start, masks, self.exact, self.background,
                                            seen=bar.update, groups=groups)

    def score(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str) -> SceneScore:
        return self.partial(work, rows, enabled, desc).finish()

    def errors(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray,
               groups: Sequence[int]) -> list[tuple[float, int]]:
        return self.views_at.map_reduce(view_errors_task, self._start, self._masks(rows, enabled),
                                        self.background, groups=groups)


@contextlib.contextmanager
def cluster_map(views: Sequence[View], workers: int | None = None,
                scheduler: str | None = None) -> Iterator[ClusterMap | None]:
    """The passes over ``views`` on a local cluster of ``workers`` processes, or on the cluster at ``scheduler``;
    None when neither is asked for (the passes then run in this process)."""
    if not workers and not scheduler:
        yield None
        return
    if workers is not None and workers < 1:
        raise SplatpressError(f"--workers must be at least 1, not {workers}")
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise SplatpressError("--workers and --scheduler need Dask: pip install 'splatpress[dask]'") from None
    with contextlib.ExitStack() as stack:
        if scheduler:
            try:
                client = stack.enter_context(Client(scheduler, timeout=CONNECT_TIMEOUT_S))
            except (OSError, TimeoutError) as exc:
                raise SplatpressError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
            threads = None
        else:
            threads = max(1, (os.cpu_count() or 1) // workers)
            cluster = stack.enter_context(LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                silence_logs=40,
                env={"NUMBA_NUM_THREADS": str(threads), "SPLATPRESS_LOG_BYTES": str(LOG_BYTES // workers)}))
            client = stack.enter_context(Client(cluster))
        yield ClusterMap(client, views, threads)
