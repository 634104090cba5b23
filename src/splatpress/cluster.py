"""Culling's score passes on a Dask cluster: a map over groups of views, then a reduce in a fixed order.

A pass is a sum over views, so it splits: each worker holds the scene a culling run starts from and
its share of the reference views, each pass sends it the two masks that say which splats are left and which are
culled (a bit per splat each), and each group of :data:`splatpress.stages.scores.GROUP_VIEWS` views comes back
as one :class:`~splatpress.stages.scores.PartialScore`. The partial sums are added on the workers in the tree of
:func:`~splatpress.stages.scores.tree_sum`, the order a single process uses too, so the scores, and every byte
of the file after them, are the same whatever the number of workers.

``--workers N`` starts a local cluster of N worker processes (one task at a time each, the cores shared among
them); ``--scheduler tcp://HOST:8786`` joins a cluster that ``dask-scheduler`` and ``dask-worker`` started, whose
workers import this same version of splatpress. Dask is an optional dependency (``pip install
'splatpress[dask]'``), imported only here and only when asked for.
"""

from __future__ import annotations

import contextlib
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
from splatpress.stages.cull import DISABLED_LOGIT
from splatpress.stages.scores import PartialScore, SceneScore, score_group, tree_sum, view_groups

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


def score_group_task(start: GaussianScene, views: Sequence[View], masks: PassMasks, exact: bool,
                     background: np.ndarray | None, threads: int | None) -> PartialScore:
    """A worker's share of a pass: the scene rebuilt from the masks, one group of views scored."""
    with _PASS_LOCK:
        if threads:
            numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
        return score_group(masks.scene(start), views, exact, background)


@dataclass
class PassTraffic:
    """Bytes one pass moves: masks to the workers, partial sums between workers and to this process (an upper
    bound: a sum added on the worker that made it moves nothing)."""

    masks: int
    partials: int
    groups: int

    @property
    def total(self) -> int:
        return self.masks + self.partials


@dataclass
class ClusterPasses:
    """:class:`~splatpress.stages.scores.ScorePasses` on a Dask ``client``'s workers, over ``views``: each
    group of views is scattered once, to one worker, and stays there for every pass of every culling run."""

    client: object
    views: Sequence[View]
    progress: bool = True
    threads: int | None = None  # numba threads per worker process (None: numba's default, all cores)
    traffic: list[PassTraffic] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.groups = view_groups(len(self.views))
        self._views = self.client.scatter([[self.views[i] for i in g] for g in self.groups])
        self._start = None
        self._count = 0
        self.exact = True
        self.background: np.ndarray | None = None

    def start(self, scene: GaussianScene, exact: bool, background: np.ndarray | None) -> None:
        self._start = self.client.scatter(scene, broadcast=True)
        self._count = scene.num_splats
        self.exact, self.background = exact, background

    def score(self, work: GaussianScene, rows: np.ndarray, enabled: np.ndarray, desc: str) -> SceneScore:
        from distributed import as_completed

        if self._start is None:
            raise RuntimeError("start() must come before score()")
        if not self.groups:
            from splatpress.stages.scores import empty_score
            return empty_score(work.num_splats)
        masks = PassMasks.pack(self._count, rows, enabled)
        workers = len(self.client.scheduler_info().get("workers", {})) or 1
        masks_future = self.client.scatter(masks, broadcast=True)
        parts = [self.client.submit(score_group_task, self._start, views, masks_future, self.exact,
                                    self.background, self.threads, pure=False)
                 for views in self._views]
        total = tree_sum(parts, lambda a, b: self.client.submit(operator.add, a, b, pure=False))
        with tqdm(total=len(self.views), desc=desc, unit="view", disable=not self.progress, leave=False) as bar:
            for future in as_completed(parts):
                future.result()  # a worker's error surfaces here
                bar.update(len(self.groups[parts.index(future)]))
        result: PartialScore = total.result()
        self.traffic.append(PassTraffic(masks.nbytes * workers, result.nbytes * len(parts), len(parts)))
        return result.finish()


@contextlib.contextmanager
def cluster_passes(views: Sequence[View], workers: int | None = None, scheduler: str | None = None,
                   progress: bool = True) -> Iterator[ClusterPasses | None]:
    """Score passes on a local cluster of ``workers`` processes, or on the cluster at ``scheduler``; None when
    neither is asked for (the passes then run in this process)."""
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
                silence_logs=40, env={"NUMBA_NUM_THREADS": str(threads)}))
            client = stack.enter_context(Client(cluster))
        yield ClusterPasses(client, views, progress, threads)
