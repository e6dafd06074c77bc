"""A small ASCII OFF reader (Geomview's Object File Format): the positions and faces of any OFF, in file order.

meshio 5.3's OFF reader takes triangles only: a file of quads or n-gons (what modelling tools and Princeton's shape
benchmark write) ends in its "Can only read triangular faces" and a ``sys.exit``. This reader takes faces of any
size (fan-triangulated, keeping their winding) and the variants' extra values (``COFF``'s colours, ``NOFF``'s
normals, ``STOFF``'s texture coordinates, a face's colour after its indices), which a simulation does not need.
"""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError
from crushfx.geometry.obj import fan, read_text


def _lines(text: str):
    """(line number, tokens) of the lines that hold something once '#' comments are cut."""
    for number, raw in enumerate(text.splitlines(), 1):
        tokens = raw.split("#", 1)[0].split()
        if tokens:
            yield number, tokens


def _header(path: str, lines) -> tuple[int, int]:
    """The vertex and face counts after the OFF keyword (on its line or the next)."""
    number, tokens = next(lines, (0, []))
    key = tokens[0] if tokens else ""
    if not key.endswith("OFF"):
        raise MeshError(f"{path}: not an OFF file (its first line is not OFF, COFF, NOFF, STOFF ...)")
    if "4" in key[:-3] or "n" in key[:-3] or "BINARY" in tokens[1:]:  # [ST][C][N][4][n]OFF: 4D, nD, binary
        raise MeshError(f"{path}: line {number}: {' '.join(tokens)[:40]} OFF is not read (only ASCII 3D OFF)")
    counts = tokens[1:]
    if not counts:
        number, counts = next(lines, (number, []))
    try:
        n_vertices, n_faces = int(counts[0]), int(counts[1])
    except (IndexError, ValueError):
        raise MeshError(f"{path}: line {number}: OFF needs a size line 'vertices faces edges'") from None
    if n_vertices < 0 or n_faces < 0:
        raise MeshError(f"{path}: line {number}: negative vertex or face count")
    return n_vertices, n_faces


def _vertex(path: str, number: int, tokens: list) -> list[float]:
    if len(tokens) < 3:
        raise MeshError(f"{path}: line {number}: a vertex needs x y z, got {' '.join(tokens)[:60]!r}")
    try:
        return [float(t) for t in tokens[:3]]
    except ValueError:
        raise MeshError(f"{path}: line {number}: vertex coordinates are not numbers: {' '.join(tokens)[:60]!r}") \
            from None


def _face(path: str, number: int, tokens: list) -> list[int]:
    try:
        k = int(tokens[0])
        corners = [int(t) for t in tokens[1:k + 1]]
    except ValueError:
        raise MeshError(f"{path}: line {number}: face indices are not integers: {' '.join(tokens)[:60]!r}") from None
    if k < 3 or len(corners) < k:
        raise MeshError(f"{path}: line {number}: a face needs a corner count >= 3 and that many indices, got "
                        f"{' '.join(tokens)[:60]!r}")
    return corners


def read_off(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Read ``path``: vertices (V, 3) float64 in file order and triangles (T, 3) int64 (0-based, as OFF counts).

    One vertex or face per line (as every writer puts them; the format allows records across lines). Raises
    MeshError naming the file (and the line) for a missing header or size line, a vertex or face that cannot be
    read, a face of fewer than 3 corners, or a file shorter than its counts. Out-of-range indices and non-finite
    coordinates are left to the caller's checks."""
    lines = _lines(read_text(path))
    n_vertices, n_faces = _header(path, lines)
    vertices, triangles = [], []
    for i in range(n_vertices + n_faces):
        number, tokens = next(lines, (None, None))
        if tokens is None:
            got = f"{i} vertices" if i < n_vertices else f"{i - n_vertices} faces"
            raise MeshError(f"{path}: the file ends after {got} (its size line gives {n_vertices} vertices and "
                            f"{n_faces} faces)")
        if i < n_vertices:
            vertices.append(_vertex(path, number, tokens))
        else:
            triangles.extend(fan(_face(path, number, tokens)))
    return np.asarray(vertices, dtype=np.float64).reshape(-1, 3), np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
