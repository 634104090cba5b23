"""Image quality: the one PSNR and SSIM of the project, LPIPS, and scoring a scene on a set of views.

Layer 4, above the renderer (``views.py`` renders), below the stages, the encoder and the trainer that report
quality.

- ``metrics.py``: :func:`~splatpress.evaluate.metrics.psnr`, :func:`~splatpress.evaluate.metrics.ssim` and the
  SSIM window the training loss uses too; the LPIPS entry points.
- ``lpips_vgg.py``: the LPIPS VGG16 network in plain PyTorch (optional: needs torch and the weights on disk).
- ``views.py``: render a scene from every view and score it (``splatpress evaluate``), or write the renders.
"""
