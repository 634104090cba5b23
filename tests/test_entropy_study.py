"""The entropy study's arithmetic (benchmarks/entropy_study.py): code lengths against hand computation and closed
forms, and every attribute model causal: none codes i.i.d. values below their entropy."""

from __future__ import annotations

import math

import numpy as np

from benchmarks import entropy_study as es


def test_code_lengths_match_closed_forms() -> None:
    es.self_check()


def test_kt_by_hand() -> None:
    # α = ½, binary, 1 1 0 1: ½ · ¾ · (½/3) · (2.5/4) = 15/384
    assert math.isclose(es.kt_bits(np.array([1, 1, 0, 1]), None, 2), math.log2(384 / 15), rel_tol=1e-12)
    # two contexts, each seen once: 1 bit each
    assert math.isclose(es.kt_bits(np.array([0, 1]), np.array([3, 7]), 2), 2.0, rel_tol=1e-12)


def test_order0_of_known_distribution() -> None:
    x = np.array([0] * 6 + [1] * 2)  # p = ¾, ¼
    h = -(0.75 * math.log2(0.75) + 0.25 * math.log2(0.25))
    assert math.isclose(es.order0_bits(x), 8 * h, rel_tol=1e-12)
    assert math.isclose(es.order0_bits_per_component(np.stack([x, x], 1)), 16 * h, rel_tol=1e-12)


def test_attribute_models_do_not_beat_the_entropy_of_iid_values() -> None:
    """A model that peeked at the value it codes would code i.i.d. values below n·H."""
    rng = np.random.default_rng(3)
    n = 600
    positions = rng.random((n, 3))
    nbrs = es.earlier_neighbours(positions)
    p = np.array([0.5, 0.2, 0.2, 0.1])  # AC-like: 0 half the time
    x = rng.choice([0, 1, -1, 2], size=(n, 6), p=p)
    entropy = -(p * np.log2(p)).sum() * x.size
    for cls in ("ac", "scale"):
        for name, (bits, _) in es.attribute_models(x, nbrs, cls).items():
            assert bits > entropy - 20, (cls, name, bits, entropy)
