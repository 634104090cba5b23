"""CPU training of 3D Gaussian Splatting scenes from posed photos (Kerbl et al. 2023), with the reference recipe
scaled to an iteration budget: :func:`train` writes an INRIA model folder.

Layer 7, beside the encoder: it uses the differentiable pass of :mod:`splatpress.render.train_forward` and
:mod:`splatpress.render.backward`, the metrics of
:mod:`splatpress.evaluate` and the folder writer of :mod:`splatpress.io.model_folder`.

- ``trainer.py``: the loop, its schedule and the model folder it writes.
- ``init.py``: the initial splats (from COLMAP points, else random) and the scene extent.
- ``loss.py``: L1 + D-SSIM and its gradient (the SSIM window of :mod:`splatpress.evaluate.metrics`).
- ``densify.py``: clone, split, prune and the opacity reset.
- ``optim.py``: Adam with the row operations densification needs.
"""

from splatpress.train.trainer import Schedule, TrainResult, evaluate_views, train

__all__ = ["Schedule", "TrainResult", "evaluate_views", "train"]
