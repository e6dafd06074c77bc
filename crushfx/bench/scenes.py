"""Reference bodies for the benchmarks and stability tests (numpy only): the cloth grid of Warp's cloth benchmark,
the two-particle oscillator."""

from __future__ import annotations

import numpy as np


def cloth_grid(n: int, spacing: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An n x n grid in the xz plane: (vertices (n*n, 3) m, triangles (2 (n-1)^2, 3), edges (S, 2)).

    Springs: stretch (grid neighbours), shear (both diagonals of each cell) and bend (neighbours two apart), about
    6 per vertex, as in Warp's cloth benchmark."""
    idx = np.arange(n * n).reshape(n, n)
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    vertices = np.stack([jj.ravel() * spacing, np.zeros(n * n), ii.ravel() * spacing], axis=1).astype(np.float64)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    triangles = np.concatenate([np.stack([a, c, b], 1), np.stack([b, c, d], 1)])
    pairs = [
        (idx[:, :-1], idx[:, 1:]), (idx[:-1, :], idx[1:, :]),  # stretch
        (idx[:-1, :-1], idx[1:, 1:]), (idx[:-1, 1:], idx[1:, :-1]),  # shear
        (idx[:, :-2], idx[:, 2:]), (idx[:-2, :], idx[2:, :]),  # bend
    ]
    edges = np.concatenate([np.stack([p.ravel(), q.ravel()], 1) for p, q in pairs])
    return vertices, triangles.astype(np.int64), np.sort(edges, axis=1).astype(np.int64)


def oscillator() -> tuple[np.ndarray, np.ndarray]:
    """Two particles 1 m apart on the x axis and the spring joining them: (vertices (2, 3), edges (1, 2))."""
    return np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), np.array([[0, 1]])
