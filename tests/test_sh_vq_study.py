"""The VQ study's k-means: the nearest-centroid search against a brute-force scan, and the weighted Lloyd
iterations against the weighted means of well-separated clusters computed directly."""

from __future__ import annotations

import numpy as np

from benchmarks.sh_vq_study import nearest, weighted_kmeans


def test_nearest_is_the_brute_force_argmin() -> None:
    rng = np.random.default_rng(1)
    x = rng.normal(size=(5000, 45))
    c = rng.normal(size=(37, 45))
    brute = np.array([np.argmin(((c - row) ** 2).sum(axis=1)) for row in x])
    assert np.array_equal(nearest(x, c), brute)


def test_weighted_kmeans_finds_the_weighted_means_of_separate_clusters() -> None:
    rng = np.random.default_rng(2)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    label = rng.integers(0, 3, 3000)
    x = centres[label] + rng.normal(scale=0.5, size=(3000, 2))
    w = rng.uniform(0.1, 5.0, 3000)
    found, assign = weighted_kmeans(x, w, 3, iterations=20)
    for k in range(3):
        mine = label == k
        want = (x[mine] * w[mine, None]).sum(axis=0) / w[mine].sum()
        j = int(np.argmin(((found - centres[k]) ** 2).sum(axis=1)))
        np.testing.assert_allclose(found[j], want, atol=1e-9)
        assert np.all(assign[mine] == j)
