"""Tree + buffer neighbours equal a brute-force scan ordered by (distance, insertion index)."""

import numpy as np
import pytest

from surrogate.index import NeighbourIndex


def brute(points: np.ndarray, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    out_i, out_d = [], []
    for q in queries:
        d = np.abs(points - q).sum(axis=1)
        order = sorted(range(len(points)), key=lambda i: (d[i], i))[:k]
        out_i.append(order)
        out_d.append(d[order])
    return np.array(out_i), np.array(out_d)


@pytest.mark.parametrize("grid", [False, True])
def test_equals_brute_force_after_random_inserts(grid: bool) -> None:
    rng = np.random.default_rng(1)
    index = NeighbourIndex(rebuild_every=37)
    stored = np.empty((0, 2))
    for _ in range(30):
        m = int(rng.integers(1, 60))
        if grid:  # integer lattice: many exactly equal Manhattan distances
            new = rng.integers(0, 12, size=(m, 2)).astype(float)
        else:
            new = rng.random((m, 2))
        index.add(new)
        stored = np.vstack([stored, new])
        queries = (
            rng.integers(0, 12, (9, 2)) + 0.5 * rng.integers(0, 2, (9, 2))
            if grid
            else rng.random((9, 2))
        )
        idx, dist = index.query(queries, 20)
        ref_i, ref_d = brute(stored, queries, 20)
        np.testing.assert_array_equal(idx, ref_i)
        np.testing.assert_array_equal(dist, ref_d)
    assert index.rebuilds >= 10  # the tree path was exercised, not only the buffer


def test_fewer_points_than_k_and_empty() -> None:
    index = NeighbourIndex()
    idx, dist = index.query(np.zeros((3, 2)), 5)
    assert idx.shape == (3, 0) and dist.shape == (3, 0)
    index.add(np.array([[1.0, 0.0], [0.0, 0.5]]))
    idx, dist = index.query(np.zeros((1, 2)), 5)
    np.testing.assert_array_equal(idx, [[1, 0]])
    np.testing.assert_array_equal(dist, [[0.5, 1.0]])


def test_tie_goes_to_first_inserted() -> None:
    index = NeighbourIndex(rebuild_every=1)  # everything in the tree
    pts = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [3.0, 3.0]])
    index.add(pts[::-1].copy())  # insertion order 0 = (3,3), 1 = (0,-1), ...
    idx, _ = index.query(np.zeros((1, 2)), 2)
    np.testing.assert_array_equal(idx, [[1, 2]])


def test_clustered_paths_ties_and_far_queries_equal_brute_force() -> None:
    """Points on 1D paths (as a simulation leaves them), many exact copies and equal distances,
    queries on, beside and far outside the data; k larger than a leaf and than the buffer."""
    rng = np.random.default_rng(4)
    t = rng.random(3000)
    paths = np.column_stack([t, 0.3 + 0.2 * np.sin(6 * t)])
    lattice = rng.integers(0, 64, (1500, 2)) / 64.0  # exact binary fractions: exact ties
    pts = np.vstack([paths, lattice, lattice[:300], paths[:200]])
    index = NeighbourIndex(rebuild_every=500)
    for chunk in np.array_split(pts, 7):
        index.add(chunk)
        queries = np.vstack(
            [
                paths[rng.integers(0, 3000, 5)] + rng.normal(0, 1e-3, (5, 2)),
                lattice[rng.integers(0, 1500, 5)] + 0.5 / 64.0,
                rng.uniform(-3.0, 4.0, (3, 2)),
            ]
        )
        for k in (1, 20, 70):
            idx, dist = index.query(queries, k)
            ref_i, ref_d = brute(index.points, queries, k)
            np.testing.assert_array_equal(idx, ref_i)
            np.testing.assert_array_equal(dist, ref_d)
    assert index.rebuilds >= 5


def test_only_two_dimensions() -> None:
    with pytest.raises(ValueError, match="two-dimensional"):
        NeighbourIndex(3)
