"""Loading and saving surface meshes with meshio (OBJ and OFF with CrushFX's own readers, geometry/obj.py and
geometry/off.py); every failure becomes one MeshError line naming the file and saying why."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import warnings

import meshio
import numpy as np

from crushfx.errors import MeshError
from crushfx.geometry.obj import read_obj
from crushfx.geometry.off import read_off

# meshio cell types whose first k nodes are the corners of a k-gon (higher-order nodes follow the corners).
_CORNERS = {"triangle": 3, "triangle6": 3, "triangle7": 3, "quad": 4, "quad8": 4, "quad9": 4}

# formats read by CrushFX's own readers: meshio 5.3 refuses OBJ with UV seams and OFF with quads or n-gons
_OWN_READERS = {".obj": read_obj, ".off": read_off}
SAVE_FORMATS = {".ply": "ply", ".obj": "obj", ".vtu": "vtu", ".stl": "stl", ".off": "off"}


def _fan(polys: np.ndarray) -> np.ndarray:
    """Fan-triangulate polygons (F, k) int, k >= 3, into triangles (F (k-2), 3) int64 keeping the winding."""
    k = polys.shape[1]
    i = np.arange(1, k - 1)
    tris = np.stack([np.broadcast_to(polys[:, :1], (len(polys), k - 2)), polys[:, i], polys[:, i + 1]], -1)
    return tris.reshape(-1, 3).astype(np.int64)


def _check_ply_header(path: str) -> None:
    """Refuse PLY files whose header ends early: meshio 5's reader skips blank lines in an endless loop at end of
    file (``readline`` keeps returning ``b""``), so such a file would hang the load. PLY needs an ``end_header``
    line within the first 64 KiB. (OFF, which had the same loop, is read by geometry/off.py.)"""
    with open(path, "rb") as f:
        lines = [line.strip() for line in f.read(1 << 16).split(b"\n")]
    if lines[0] == b"ply" and b"end_header" not in lines:
        raise MeshError(f"{path}: PLY header has no end_header line")


def _one_line(exc: BaseException) -> str:
    """``Type: first line of the message``; never empty (an exception without a message says so)."""
    text = str(exc).strip().splitlines()
    detail = text[0][:200] if text else ""
    return f"{type(exc).__name__}: {detail}" if detail else f"{type(exc).__name__}, with no message"


def load_mesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a surface mesh: vertices (V, 3) float64 (2D points get z = 0) and triangles (T, 3) int64.

    OBJ and OFF files are read by :func:`crushfx.geometry.obj.read_obj` and :func:`crushfx.geometry.off.read_off`
    (meshio 5.3 refuses any OBJ with UV seams and any OFF with quads or n-gons), in file order. Every triangle,
    quad and polygon cell block (and the corner nodes of higher-order triangles/quads) is kept; quads and polygons
    are fan-triangulated; disconnected parts stay in one array. Other cells are ignored.
    Raises MeshError starting with the path for a missing or unparsable file, no triangle-like cells,
    non-finite coordinates, or out-of-range indices.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise MeshError(f"{path}: mesh file not found")
    ext = os.path.splitext(path)[1].lower()
    if ext in _OWN_READERS:
        pts, t = _OWN_READERS[ext](path)
        return _checked(path, pts, t)
    if ext == ".ply":
        _check_ply_header(path)
    chatter = io.StringIO()  # meshio prints its own error messages; keep them out of the user's terminal
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore")
            with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
                mesh = meshio.read(path)
    # meshio raises many types (ReadError, ValueError, IndexError, UnicodeError, ...) and calls sys.exit(1)
    # when no reader accepts the file.
    except (Exception, SystemExit) as exc:
        detail = _one_line(exc) if not isinstance(exc, SystemExit) else "no reader accepts its contents"
        raise MeshError(f"{path}: meshio cannot read it ({detail})") from exc
    tris = []
    for block in mesh.cells:
        data = np.asarray(block.data)
        if data.ndim != 2 or data.size == 0:
            continue
        if block.type in _CORNERS:
            k = _CORNERS[block.type]
        elif block.type == "polygon" and data.shape[1] >= 3:
            k = data.shape[1]
        else:
            continue
        if not np.issubdtype(data.dtype, np.integer):
            raise MeshError(f"{path}: {block.type} cell indices are not integers")
        tris.append(_fan(data[:, :k].astype(np.int64)))
    found = ", ".join(sorted({b.type for b in mesh.cells})) or "none"
    return _checked(path, mesh.points, np.concatenate(tris) if tris else np.zeros((0, 3), np.int64), found)


def _checked(path: str, points, t: np.ndarray, found: str = "none") -> tuple[np.ndarray, np.ndarray]:
    """Validate what a reader returned: points (V, 2 or 3) numbers, all finite; triangles (T, 3) in range.
    ``found`` names the cell types the file had, for the message when none is a triangle, quad or polygon."""
    try:
        pts = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshError(f"{path}: point coordinates are not numbers ({_one_line(exc)})") from exc
    if pts.size == 0:
        raise MeshError(f"{path}: the file has no points")
    if pts.ndim != 2 or pts.shape[1] not in (2, 3):
        raise MeshError(f"{path}: points must be 2D or 3D, got an array of shape {pts.shape}")
    if pts.shape[1] == 2:
        pts = np.concatenate([pts, np.zeros((len(pts), 1))], axis=1)
    if not np.all(np.isfinite(pts)):
        bad = int(np.count_nonzero(~np.all(np.isfinite(pts), axis=1)))
        raise MeshError(f"{path}: {bad} point(s) have non-finite (NaN or Inf) coordinates")
    if not len(t):
        raise MeshError(f"{path}: no triangle, quad or polygon cells (found: {found})")
    if t.min() < 0 or t.max() >= len(pts):
        raise MeshError(f"{path}: triangle indices must lie in [0, {len(pts)}), found {int(t.min())}..{int(t.max())}")
    return pts, t


def save_mesh(path, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """Write vertices (V, 3) float and triangles (T, 3) int to ``path``; the format follows the extension
    (.ply, .obj, .vtu, .stl, .off). Written to a temporary file in the same directory, then atomically renamed
    over ``path``, so a reader never sees a half-written file. Raises MeshError naming the path on failure.
    """
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext not in SAVE_FORMATS:
        raise MeshError(f"{path}: unsupported mesh extension {ext!r}; use one of {', '.join(SAVE_FORMATS)}")
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
        raise MeshError(f"{path}: need vertices (V, 3) and triangles (T, 3), got {v.shape} and {t.shape}")
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{path}: refusing to write non-finite vertex coordinates")
    if len(t) and (t.min() < 0 or t.max() >= len(v)):
        raise MeshError(f"{path}: triangle indices must lie in [0, {len(v)})")
    directory = os.path.dirname(os.path.abspath(path))
    kwargs = {"binary": True} if ext == ".stl" else {}
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{os.path.basename(path)}.", suffix=".tmp")
        os.close(fd)
        os.chmod(tmp, 0o644)  # mkstemp makes it private; an exported mesh is an ordinary file
        cells = t.astype(np.int32) if len(v) < 2**31 else t  # PLY has no 64-bit integers (meshio warns, then casts)
        meshio.write(tmp, meshio.Mesh(v, [("triangle", cells)]), file_format=SAVE_FORMATS[ext], **kwargs)
        os.replace(tmp, path)
        tmp = None
    except Exception as exc:
        raise MeshError(f"{path}: cannot write mesh ({_one_line(exc)})") from exc
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.remove(tmp)
