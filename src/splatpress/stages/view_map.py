"""Passes over the reference views, run where the views are: in this process, or on a cluster's workers.

Every pass of culling, of the scale fit and of the colour fit, and the precision classes' importance, is a sum over
the reference views. A :class:`ViewMap` holds the views in groups of :data:`~splatpress.stages.scores.GROUP_VIEWS`
consecutive views, runs a task on each group against a scene it holds, and adds the groups' results in the fixed
tree of :func:`~splatpress.stages.scores.tree_sum`. Float addition does not associate; this one order is the same
wherever the groups run, so the sums are the same bytes in one process (:class:`LocalMap`) and on any number of
workers (:class:`splatpress.cluster.ClusterMap`).

A task is a module-level function ``task(scene, views, first, *args)`` returning a value with ``+`` (arrays,
lists, :class:`~splatpress.stages.scores.PartialScore`): ``views`` the group's (camera, image) pairs and ``first``
the index of its first view among all of them.
"""

from __future__ import annotations

import operator
from collections.abc import Callable, Sequence
from typing import Any, Protocol

from splatpress.cameras import View
from splatpress.scene import GaussianScene
from splatpress.stages.scores import LocalPasses, ScorePasses, TreeSum, view_groups

Task = Callable[..., Any]


class ViewMap(Protocol):
    """Where the passes over ``views`` run."""

    views: Sequence[View]

    def hold(self, scene: GaussianScene) -> Any:
        """Put ``scene`` where the tasks run; the handle :meth:`map_reduce` takes."""

    def map_reduce(self, task: Task, held: Any, *args: Any, seen: Callable[[int], None] | None = None,
                   groups: Sequence[int] | None = None) -> Any:
        """``task`` on every group (or on the ``groups`` given, by index, in that order) against the held scene,
        the results added in the fixed tree; ``seen(n)`` is told each group's view count as it finishes (for a
        progress bar)."""

    def score_passes(self, progress: bool = True) -> ScorePasses:
        """Culling's score passes over the same views (:class:`~splatpress.stages.scores.ScorePasses`)."""


class LocalMap:
    """Every group in this process, one after the other."""

    def __init__(self, views: Sequence[View]) -> None:
        self.views = views
        self.groups = view_groups(len(views))

    def hold(self, scene: GaussianScene) -> GaussianScene:
        return scene

    def map_reduce(self, task: Task, held: GaussianScene, *args: Any,
                   seen: Callable[[int], None] | None = None, groups: Sequence[int] | None = None) -> Any:
        total: TreeSum[Any] = TreeSum(operator.add)
        for group in self.groups if groups is None else [self.groups[g] for g in groups]:
            total.push(task(held, [self.views[i] for i in group], group.start, *args))
            if seen is not None:
                seen(len(group))
        return total.total()

    def score_passes(self, progress: bool = True) -> ScorePasses:
        return LocalPasses(self.views, progress)


def view_map_for(views: Sequence[View], view_map: ViewMap | None) -> ViewMap:
    """``view_map`` (which must hold ``views``), else the views in this process."""
    if view_map is None:
        return LocalMap(views)
    if len(view_map.views) != len(views):
        raise ValueError(f"the view map holds {len(view_map.views)} views, the pass was given {len(views)}")
    return view_map
