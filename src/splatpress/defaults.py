"""Defaults shared by the library and the command line, in a module light enough for the CLI to import."""

#: ΔMSE_MAX of culling. The thesis's 5·10⁻¹⁰ is for its pooled objective, unverified, on fully trained scenes;
#: with the per-view objective and verification it stops early on the trained fixtures. This value was chosen on
#: both fixtures with scale and colour compensation after (``benchmarks/cull_baselines.py``; docs/results.md).
DMSE_MAX = 1.2e-8

#: ΔMSE_MAX of the encoder (``splatpress compress``). Deeper than :data:`DMSE_MAX`: the encoder fits the base
#: colours once more on the scene as the decoder returns it (after the last culling iterations, the compaction and
#: the quantization), which buys back what the deeper culling costs (``benchmarks/compare_formats.py``;
#: docs/results.md).
COMPRESS_DMSE_MAX = 1.5e-8

#: The AC precision factor PF of Eq. 8.2 for the lighting coefficients' AC terms (in YCoCg): the codec quantizes
#: with it (:class:`splatpress.codec.params.CodecParams`) and SH energy compaction forces to exactly zero what
#: quantizes to zero at it (:func:`splatpress.stages.sh_fit.compact`). Defined here, below both, so the two agree
#: without the compaction stage importing the codec; its reason is in :mod:`splatpress.codec.params`.
AC_PF = 34.0

#: The AC precision factor where the encoder does not compact the lighting (``compress --no-compact``, the codec
#: alone): the coefficients are then the training's, dense and not fit to the step, so every one of them carries
#: its rounding error into the images, where compaction zeroes most exactly and refits the rest. Finer than
#: :data:`AC_PF` for that reason; measured with ``benchmarks/bit_allocation.py`` (docs/results.md).
DENSE_AC_PF = 40.0

#: Culling's view folds (:func:`splatpress.stages.cull.cull`): each pass after a run's first scores one fold of
#: the reference views in turn, the other folds' sums standing as their last pass left them. With each batch
#: checked without renders of its own (:data:`VERIFY_SHARE` 0), three folds held the encoder's removal and test
#: PSNR against two on both trained fixtures, where four folds (with rendered checks) removed more at a loss on one
#: (``benchmarks/view_folds.py``; docs/results.md). 1 scores every view at every pass, as the thesis does.
VIEW_FOLDS = 3

#: The share of the next fold's view groups that culling renders before each batch to verify it
#: (:func:`splatpress.stages.cull_folds.checked_groups`; with one fold the check is free and covers every view).
#: 0 renders none: each pass estimates a batch's cost from its fold's last pass, and renders the fold only to
#: measure a batch whose estimate fails (:func:`splatpress.stages.cull.cull`). On both trained fixtures it
#: made the same files as rendering the whole fold, in less time (``benchmarks/view_folds.py``; docs/results.md).
VERIFY_SHARE = 0.0
