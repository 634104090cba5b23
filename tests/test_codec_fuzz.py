"""Fuzzing the decoder (hypothesis): mutated files get only CorruptFileError with a one-line message, with memory
bounded by the real data. The time per case is no test's business (wall time on a shared machine measures the
machine): ``benchmarks/fuzz_codec.py``, the long run (≥ 100,000 cases), prints it, with the slowest case."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.twins.codec_mutations import check, mutate, seed_files

SEEDS = seed_files()
CASES = 15000


@pytest.fixture(scope="module", autouse=True)
def _warm() -> None:
    for data in SEEDS:
        assert check("seed", data).accepted  # also compiles the octree decoder once


@settings(max_examples=CASES, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, len(SEEDS) - 1), salt=st.integers(0, 2**63 - 1), memory=st.booleans())
def test_mutated_files_only_raise_our_error(seed: int, salt: int, memory: bool) -> None:
    data = SEEDS[seed]
    kind, mutated = mutate(data, np.random.default_rng(salt))
    outcome = check(kind, mutated, measure_memory=memory)
    assert outcome.failure is None, f"{kind}: {outcome.failure}"
    if memory:  # a forged count allocates nothing: peak memory follows the real (small) seed files
        assert outcome.peak_bytes < 64 * 2**20 + 200 * len(data), f"{kind}: peak {outcome.peak_bytes:,} bytes"
