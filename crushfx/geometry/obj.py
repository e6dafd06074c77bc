"""A small, tolerant Wavefront OBJ reader: the positions (``v``) and faces (``f``) of any OBJ, in file order.

meshio 5.3's OBJ reader refuses every file whose texture-coordinate count differs from its vertex count, which is
every textured model with UV seams (a seam gives one position several ``vt``). Only positions and faces matter
to a simulation, so this reader takes ``v`` and ``f`` and skips the rest (``vt``, ``vn``, ``o``, ``g``, ``s``,
``usemtl``, ``mtllib``, ``l``, ...). It keeps the vertices in file order and merges nothing, so a point cache
written for the body lines up with the source file.
"""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError


def read_text(path: str) -> str:
    """The file as text (bytes that are not UTF-8 replaced: a stray byte in a comment is not an error)."""
    with open(path, "rb") as f:
        return f.read().decode("utf-8", errors="replace")


def fan(corners: list[int]):
    """The triangles (c0, ci, ci+1) of one polygon's corners, keeping its winding."""
    return ((corners[0], corners[j], corners[j + 1]) for j in range(1, len(corners) - 1))


def _logical_lines(text: str):
    """(line number, stripped line) pairs; a trailing backslash joins a line with the next one."""
    pending, start = "", 0
    for number, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if line.endswith("\\"):
            if not pending:
                start = number
            pending += line[:-1] + " "
            continue
        if pending:
            yield start, pending + line
            pending = ""
        else:
            yield number, line
    if pending:
        yield start, pending


def read_obj(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Read ``path``: vertices (V, 3) float64 in file order and triangles (T, 3) int64 (0-based).

    Faces take ``v``, ``v/vt``, ``v//vn`` or ``v/vt/vn`` corners; negative indices count back from the last
    vertex defined so far; quads and n-gons are fan-triangulated keeping their winding. Raises MeshError naming
    the file and the line for a vertex or face that cannot be read or names a vertex the file does not have, and
    for a file with no vertices or faces. Non-finite coordinates are left to the caller's checks."""
    text = read_text(path)
    vertices: list[tuple[float, float, float]] = []
    triangles: list[tuple[int, int, int]] = []
    highest = (0, 0)  # the largest positive face index and its line
    for number, line in _logical_lines(text):
        if not line or line[0] == "#":
            continue
        parts = line.split()
        key = parts[0]
        if key == "v":
            if len(parts) < 4:
                raise MeshError(f"{path}: line {number}: a vertex needs x y z, got {line[:60]!r}")
            try:
                vertices.append((float(parts[1]), float(parts[2]), float(parts[3])))
            except ValueError:
                raise MeshError(f"{path}: line {number}: vertex coordinates are not numbers: {line[:60]!r}") from None
        elif key == "f":
            if len(parts) < 4:
                raise MeshError(f"{path}: line {number}: a face needs at least 3 corners, got {line[:60]!r}")
            corners = []
            for token in parts[1:]:
                try:
                    i = int(token.split("/", 1)[0])
                except ValueError:
                    raise MeshError(f"{path}: line {number}: face corner {token[:30]!r} is not an index") from None
                if i == 0:
                    raise MeshError(f"{path}: line {number}: face index 0 (OBJ indices count from 1)")
                if i < 0 and len(vertices) + i < 0:
                    raise MeshError(f"{path}: line {number}: face index {i} reaches before the first vertex "
                                    f"({len(vertices)} defined so far)")
                if i > highest[0]:
                    highest = (i, number)
                corners.append(i - 1 if i > 0 else len(vertices) + i)  # negative: relative to the vertices so far
            triangles.extend(fan(corners))
    if not vertices:
        raise MeshError(f"{path}: the file has no points (no 'v' lines)")
    if not triangles:
        raise MeshError(f"{path}: no triangle, quad or polygon cells (no 'f' lines)")
    if highest[0] > len(vertices):  # a positive index may name a vertex defined further down: checked at the end
        raise MeshError(f"{path}: line {highest[1]}: face index {highest[0]} is past the file's {len(vertices)} "
                        "vertices (OBJ indices count from 1)")
    return np.asarray(vertices, dtype=np.float64), np.asarray(triangles, dtype=np.int64)
