"""Independent twins of the kernels: slow, plain implementations written apart from the code they check.

Each module's docstring names the kernels it mirrors; the tests import a kernel and its twin side by side, and
the benchmarks import them as ``tests.twins.NAME`` (run from the repository root as ``python -m benchmarks.NAME``).

- ``numpy_render.py``: float64 numpy projection, binning and compositing (``splatpress.render.project``,
  ``binning``, ``composite``), with per-pixel float32 decision bounds.
- ``torch_render.py``: a dense PyTorch renderer for autograd gradients (``splatpress.render.train_forward``,
  ``splatpress.render.backward``).
- ``removal.py``: dense per-pixel removal, ΔSE by definition (``splatpress.render.removal``).
- ``codec_mutations.py``: forged and truncated files for the decoder (``splatpress.codec``).
"""
