"""CPU training of 3D Gaussian Splatting scenes from posed photos (Kerbl et al. 2023), with the reference recipe
scaled to an iteration budget: :func:`train` writes an INRIA model folder."""

from splatpress.train.trainer import Schedule, TrainResult, evaluate_views, train

__all__ = ["Schedule", "TrainResult", "evaluate_views", "train"]
