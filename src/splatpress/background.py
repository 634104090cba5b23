"""The background a scene is composited on: black, or white as 3DGS's ``--white_background`` (``-w``) trains it.

A 3DGS scene is only right on the background it was trained against: the training images were composited on it
(RGBA photos and masked photos over it, colour × α + background × (1 − α)), and every pixel the splats leave
uncovered shows it, C = Σ_k T_k α_k c_k + T_N·bg (thesis Eq. 3.4–3.6). Scoring a white-trained scene against
black references would make every silhouette splat look wrong, so every command renders, scores and fits on the
one background chosen here. INRIA model folders record it in ``cfg_args`` (``white_background=True``) and
``.splatpress`` files in a header flag; black or white are the two a viewer can be told.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

BLACK = (0.0, 0.0, 0.0)
WHITE = (1.0, 1.0, 1.0)


def background_rgb(white: bool) -> np.ndarray:
    """The background colour as the renderer takes it: float32 (3,), white or black."""
    return np.array(WHITE if white else BLACK, np.float32)


def is_white(background: np.ndarray | Sequence[float] | None) -> bool:
    """Whether ``background`` (None: black) is white; any colour but black or white is a ``ValueError``, since
    neither a ``cfg_args`` nor a ``.splatpress`` header can record it."""
    if background is None:
        return False
    rgb = tuple(float(v) for v in np.asarray(background, np.float64).reshape(3))
    if rgb not in (BLACK, WHITE):
        raise ValueError(f"background {rgb} is neither black nor white")
    return rgb == WHITE


def background_name(background: np.ndarray | Sequence[float] | None) -> str:
    """``"white"`` or ``"black"``."""
    return "white" if is_white(background) else "black"
