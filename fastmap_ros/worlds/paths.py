"""Shortest paths and frontiers on grids (numpy, scipy): the one path metric and frontier rule of
the simulated robots, the benchmarks and the goal pose."""
import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

SQRT2 = math.sqrt(2.0)
_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, SQRT2), (1, -1, SQRT2))  # one direction per edge


def geodesic(passable: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """Shortest 8-connected path length in cells (diagonal sqrt 2, no corner cutting) from any
    source cell over passable cells; inf where unreachable or not passable. sources: bool (H, W)."""
    H, W = passable.shape
    out = np.full((H, W), np.inf)
    start = sources & passable
    if not start.any():
        return out
    index = np.full((H, W), -1, np.int64)
    index[passable] = np.arange(int(passable.sum()))
    padded, padded_index = np.pad(passable, 1), np.pad(index, 1, constant_values=-1)

    def shifted(a, dy, dx):
        return a[1 + dy:H + 1 + dy, 1 + dx:W + 1 + dx]

    rows, cols, weights = [], [], []
    for dy, dx, w in _STEPS:
        ok = passable & shifted(padded, dy, dx)
        if dy and dx:  # a diagonal step needs both side cells free
            ok &= shifted(padded, dy, 0) & shifted(padded, 0, dx)
        rows.append(index[ok])
        cols.append(shifted(padded_index, dy, dx)[ok])
        weights.append(np.full(int(ok.sum()), w))
    n = int(passable.sum())
    graph = csr_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    dist = dijkstra(graph, directed=False, indices=index[start], min_only=True)
    out[passable] = dist
    return out


def frontier_cells(observed: np.ndarray, free: np.ndarray) -> np.ndarray:
    """Observed free cells with an unobserved 4-neighbour (cells beyond the grid do not count)."""
    unseen = ~observed
    near = np.zeros_like(observed)
    near[1:] |= unseen[:-1]
    near[:-1] |= unseen[1:]
    near[:, 1:] |= unseen[:, :-1]
    near[:, :-1] |= unseen[:, 1:]
    return observed & free & near
