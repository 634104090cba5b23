"""Files in and out: every format splatpress reads or writes, and nothing that renders.

Layer 1, above the data types (``scene``, ``cameras``, ``sh``) and below everything that computes. Which file
serves which use:

- ``ply.py``: the INRIA ``point_cloud.ply`` of a scene, read and written.
- ``model_folder.py``: an INRIA model folder (``point_cloud/iteration_N/point_cloud.ply``, ``cameras.json``,
  ``cfg_args``) or a bare ``.ply``: :func:`~splatpress.io.model_folder.load_model` and the one
  :func:`~splatpress.io.model_folder.write_model`.
- ``cameras_json.py``, ``colmap.py``, ``transforms_json.py``: one module per camera format; ``camera_parsing.py``
  holds what they share (the one-line error, checked numbers, matrices and rotations).
- ``dataset.py``: a source folder's posed photos, the train/test split and the ``-r`` resolution rule.
- ``images.py``: rendered views written as PNG.
- ``atomic.py``: write to a temporary file and rename, so no command leaves a partial output.
"""
