"""The application: what the ``splatpress`` commands do with model folders, sources and files.

Layer 8, the top of the library (only :mod:`splatpress.cli`, argparse, is above it). Here are the paths and
folders; below this package the library works on scenes, cameras and views.

- ``references.py``: the one rule for which cameras and reference images a command uses.
- ``model_ops.py``: cull, compress (the whole encoder, or the codec alone) and decompress, model to file.
- ``sh_ops.py``: SH energy compaction and the SH degree change, model to model.
- ``commands.py``: one ``cmd_NAME`` per subcommand: runs it and prints its table.
- ``example.py``: the generated example dataset and model (``splatpress example``).
"""
