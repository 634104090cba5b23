"""The compression stages after training, each a function from a scene (and its references) to a scene.

Layer 5: above the render passes they call, below the codec and the encoder that orders them (thesis 8.4). Every
stage takes its references as :class:`~splatpress.cameras.View` lists and knows nothing of files or of the codec
(the AC precision factor that compaction targets is passed in).

- ``scores.py``: the score pass of :mod:`splatpress.render.removal` summed over the views: contributions, ΔSE and
  the per-view objective that culling and the two fits share (thesis Eq. 5.3, 6.3).
- ``cull.py``: the culling controller of thesis chapter 6 (scores from ``scores.py``).
- ``cull_path.py``: a culling run that records its order of removal, so that it can be cut anywhere and continued
  deeper (the path rate control searches).
- ``scale_fit.py``: one log-scale offset for the splats left after culling.
- ``colour_fit.py``: the least-squares base colours for the geometry left after culling.
- ``compensation.py``: the two fits in turn, as ``splatpress cull`` runs them.
- ``observations.py``: which cameras see each splat, with the row weights of SH compaction (thesis Eq. 7.12–7.13).
- ``sh_fit.py``: SH energy compaction and the SH degree change (thesis chapter 7).
- ``sh_solver.py``: its per-splat weighted ridge solver as numba kernels (thesis Eq. 7.9–7.14).
"""
