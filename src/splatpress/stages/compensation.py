"""The compensation after culling: the scale fit, then the colour fit, on the culling's own references.

Culling leaves the splats left slightly too small and their colours fitted to neighbours that are gone; the two
fits of this package correct that in turn (:mod:`~splatpress.stages.scale_fit`, one log-scale offset;
:mod:`~splatpress.stages.colour_fit`, the least-squares base colours). ``splatpress cull`` runs them through
:func:`compensate_culled`; the encoder runs the two as separate steps of its report.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from splatpress.cameras import View
from splatpress.scene import GaussianScene
from splatpress.stages.colour_fit import ColourFit, fit_colours
from splatpress.stages.scale_fit import ScaleFit, fit_scale_offset, with_scale_offset
from splatpress.stages.view_map import ViewMap


def compensate_culled(scene: GaussianScene, views: Sequence[View], objective: str = "views",
                      progress: bool = True,
                      background: np.ndarray | None = None,
                      view_map: ViewMap | None = None, folds: int = 1) -> tuple[GaussianScene, ScaleFit, ColourFit]:
    """Both compensations after culling, on the same references: the scale offset of
    :mod:`splatpress.stages.scale_fit` (on the first of ``folds`` view folds), then the base colours of
    :mod:`splatpress.stages.colour_fit` for the grown splats, both on the references' ``background`` (None: black),
    where ``view_map`` runs the views."""
    scale = fit_scale_offset(scene, views, objective, progress=progress, background=background, view_map=view_map,
                             folds=folds)
    scene = with_scale_offset(scene, scale.offset)
    scene, colour = fit_colours(scene, views, objective, progress=progress, background=background,
                                view_map=view_map)
    return scene, scale, colour
