"""Numba building blocks with no 3DGS meaning, shared by every parallel loop of the renderer and the stages.

Layer 2, below the render passes:

- ``schedule.py``: dynamic work claiming (threads take items from a shared atomic counter), so a core shared with
  other work does not hold back the others; every parallel kernel loops over ``claimed`` / ``claimed_in`` (with
  ``block_range`` for blocks of splats) rather than writing the claim out.
- ``simd.py``: an exponential LLVM can vectorise and the bit scans of the compositing loops' masks.
"""
