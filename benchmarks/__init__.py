"""Benchmarks: one script per question, each writing its figures under ``benchmarks/results/``.

Run them from the repository root as modules, ``python -m benchmarks.NAME`` (with the sources on the path:
``PYTHONPATH=src`` or an installed splatpress), so that a benchmark imports its siblings
(``benchmarks.make_fixtures``) and the test suite's twins (``tests.twins``) by their package names, with no
``sys.path`` edits.

- ``make_fixtures.py``: trains the fixture scenes the other scripts measure on; :func:`fixture_dir` finds them.
- ``results_io.py``: the one writer of results files (command, commit and date inside).
- ``render_speed.py``, ``score_speed.py``, ``render_culled.py``, ``train_speed.py``: speed, as ratios measured
  side by side in one process.
- ``cull_exactness.py``, ``cull_baselines.py``, ``cull_memory.py``: culling against brute force, against the
  baselines, and its memory.
- ``sh_compaction.py``: SH energy compaction and the degree change on the fixtures.
- ``codec.py``, ``fuzz_codec.py``: the codec's rate and distortion per attribute, and mutated files through the
  decoder.
- ``compare_formats.py`` with ``peers.py``: splatpress against the other compressed formats.
"""
