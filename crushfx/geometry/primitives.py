"""Procedural meshes: cube, UV sphere, icosphere, soda can, barrel and sheet.

Every primitive returns ``(vertices, triangles)``: vertices ``(V, 3) float64`` in metres, triangles
``(T, 3) int64`` indices into the vertices, wound counter-clockwise seen from outside (outward normals).
Like a game engine's display meshes, the cube, UV sphere, can and barrel carry duplicated vertices
(cube edges, UV seams, poles); ``crushfx.geometry.weld`` merges them into simulation points.
Solids of revolution have their axis along +y and are centred at the origin.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable
from numbers import Integral, Real

import numpy as np

from crushfx.config import MAX_MAGNITUDE  # every number of a scene, body.params too
from crushfx.errors import MeshError

MAX_VERTICES = 5_000_000
MAX_ICO_SUBDIVISIONS = 8

# Kind of every parameter: "count" (integer >= 2), "around" (integer >= 3), "subdivisions" (integer 0..8),
# "size" (float > 0, metres), "bulge" (float > -1, dimensionless).
_PARAM_KINDS: dict[str, dict[str, str]] = {
    "cube": {"n": "count", "size": "size"},
    "sphere": {"radius": "size", "n_lon": "around", "n_lat": "count"},
    "icosphere": {"radius": "size", "subdivisions": "subdivisions"},
    "can": {"radius": "size", "height": "size", "n_around": "around", "n_height": "count", "rim": "size"},
    "barrel": {"radius": "size", "height": "size", "bulge": "bulge", "n_around": "around", "n_height": "count"},
    "sheet": {"width": "size", "depth": "size", "nx": "count", "nz": "count"},
}


def _check_value(prim: str, key: str, kind: str, value) -> int | float:
    """Return ``value`` as int or float, or raise MeshError naming ``prim.key``."""
    name = f"primitive '{prim}': parameter '{key}'"
    if isinstance(value, bool) or not isinstance(value, Real):
        raise MeshError(f"{name} must be a number, got {value!r}")
    if abs(value) > MAX_MAGNITUDE or not math.isfinite(float(value)):  # abs first: float(10**400) overflows
        raise MeshError(f"{name} must be finite and within +-{MAX_MAGNITUDE:g}, got {value!r}")
    if kind in ("count", "around", "subdivisions"):
        if not isinstance(value, Integral) and not float(value).is_integer():
            raise MeshError(f"{name} must be an integer, got {value!r}")
        ivalue = int(value)
        lo = {"count": 2, "around": 3, "subdivisions": 0}[kind]
        if ivalue < lo:
            raise MeshError(f"{name} must be >= {lo}, got {ivalue}")
        if kind == "subdivisions" and ivalue > MAX_ICO_SUBDIVISIONS:
            raise MeshError(f"{name} must be <= {MAX_ICO_SUBDIVISIONS}, got {ivalue}")
        return ivalue
    fvalue = float(value)
    if kind == "size" and fvalue <= 0.0:
        raise MeshError(f"{name} must be > 0, got {fvalue!r}")
    if kind == "bulge" and fvalue <= -1.0:
        raise MeshError(f"{name} must be > -1, got {fvalue!r}")
    return fvalue


def _cap_rings(n_around: int) -> int:
    """Concentric rings on a disc cap so that radial spacing is close to the arc spacing at the rim."""
    return max(2, math.ceil(n_around / (2.0 * math.pi)))


def _lathe_vertex_count(n_profile: int, n_around: int) -> int:
    """Vertices of a closed lathe: two poles with one vertex per segment, inner rings with a seam duplicate."""
    return 2 * n_around + (n_profile - 2) * (n_around + 1)


def _vertex_count(prim: str, p: dict) -> int:
    """Exact vertex count of a primitive request, computed without allocating anything."""
    if prim == "cube":
        return 6 * p["n"] ** 2
    if prim == "sphere":
        return _lathe_vertex_count(p["n_lat"] + 1, p["n_lon"])
    if prim == "icosphere":
        return 10 * 4 ** p["subdivisions"] + 2
    if prim == "can":
        return _lathe_vertex_count(2 * (_cap_rings(p["n_around"]) + 3) + p["n_height"], p["n_around"])
    if prim == "barrel":
        return _lathe_vertex_count(2 * _cap_rings(p["n_around"]) + p["n_height"], p["n_around"])
    return p["nx"] * p["nz"]


def _validate(prim: str, **params) -> dict:
    """Check every parameter of ``prim`` and the vertex budget; return the cleaned parameters."""
    kinds = _PARAM_KINDS[prim]
    p = {k: _check_value(prim, k, kinds[k], v) for k, v in params.items()}
    if prim == "can":
        if p["rim"] >= 0.5 * p["radius"] or 4.0 * p["rim"] >= p["height"]:
            raise MeshError(
                f"primitive 'can': parameter 'rim' must be < radius/2 and < height/4, got rim={p['rim']!r} "
                f"(radius={p['radius']!r}, height={p['height']!r})"
            )
    count = _vertex_count(prim, p)
    if count > MAX_VERTICES:
        raise MeshError(
            f"primitive '{prim}': parameters {p} request {count:,} vertices, more than MAX_VERTICES={MAX_VERTICES:,}"
        )
    return p


def _grid_triangles(nu: int, nv: int, offset: int = 0, alternate: bool = False) -> np.ndarray:
    """Triangles of an ``nu x nv`` vertex grid indexed ``offset + i * nv + j`` (i along u, j along v).

    Winding is counter-clockwise in the (u, v) plane, so the normal is u x v. Returns (2 (nu-1)(nv-1), 3) int64.
    With ``alternate`` the quad diagonals form a checkerboard (less anisotropic springs).
    """
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (offset + i * nv + j).ravel()
    b, c, d = a + nv, a + nv + 1, a + 1
    if alternate:
        flip = ((i + j) % 2 == 1).ravel()
        t1 = np.where(flip[:, None], np.stack([a, b, d], 1), np.stack([a, b, c], 1))
        t2 = np.where(flip[:, None], np.stack([b, c, d], 1), np.stack([a, c, d], 1))
    else:
        t1, t2 = np.stack([a, b, c], 1), np.stack([a, c, d], 1)
    return np.stack([t1, t2], 1).reshape(-1, 3).astype(np.int64)


def cube(n: int = 10, size: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned cube of edge ``size`` (m) centred at the origin, each face its own ``n x n`` vertex grid.

    Edge and corner vertices are duplicated per face (``cube(2)``: 24 vertices, 12 triangles).
    Returns vertices (6 n^2, 3) float64 and triangles (12 (n-1)^2, 3) int64.
    """
    p = _validate("cube", n=n, size=size)
    n, h = p["n"], 0.5 * p["size"]
    eye = np.eye(3)
    x, y, z = eye
    # (normal, u, v) with u x v == normal, so the grid winding faces outward.
    faces = [(x, y, z), (-x, z, y), (y, z, x), (-y, x, z), (z, x, y), (-z, y, x)]
    s = np.linspace(-h, h, n)
    su, sv = np.meshgrid(s, s, indexing="ij")
    verts = [h * nrm + su.reshape(-1, 1) * u + sv.reshape(-1, 1) * v for nrm, u, v in faces]
    tris = [_grid_triangles(n, n, offset=k * n * n) for k in range(6)]
    return np.concatenate(verts).astype(np.float64), np.concatenate(tris)


def _lathe(profile_r: np.ndarray, profile_y: np.ndarray, n_around: int) -> tuple[np.ndarray, np.ndarray]:
    """Revolve a profile about +y into a closed surface.

    ``profile_r``, ``profile_y``: (P,) float64 metres, from the bottom pole (r = 0) to the top pole (r = 0).
    The surface normal is (profile tangent) x (direction of increasing angle), outward for this profile order.
    Inner rings get ``n_around + 1`` vertices (seam duplicated); each pole gets one vertex per segment so its
    triangles carry no zero-area slivers. Returns vertices (V, 3) float64 and triangles (T, 3) int64.
    """
    n_prof = len(profile_r)
    ring = n_around + 1
    phi = np.linspace(0.0, 2.0 * np.pi, ring)
    phi[-1] = 0.0  # the seam column coincides exactly with the first column, so welding is exact
    phi_pole = 2.0 * np.pi * (np.arange(n_around) + 0.5) / n_around
    inner_r, inner_y = profile_r[1:-1, None], profile_y[1:-1, None]
    inner = np.stack(
        [inner_r * np.cos(phi), np.broadcast_to(inner_y, (n_prof - 2, ring)), inner_r * np.sin(phi)], -1
    ).reshape(-1, 3)
    bottom = np.stack([0.0 * phi_pole, np.full(n_around, profile_y[0]), 0.0 * phi_pole], 1)
    top = np.stack([0.0 * phi_pole, np.full(n_around, profile_y[-1]), 0.0 * phi_pole], 1)
    verts = np.concatenate([bottom, inner, top])

    seg = np.arange(n_around)
    first = n_around  # index of the first inner ring vertex
    # Bottom pole fan: (pole_i, ring1_i, ring1_i+1).
    tb = np.stack([seg, first + seg, first + seg + 1], 1)
    # Inner bands: quad (a = ring k col i, b = ring k+1 col i, c = ring k+1 col i+1, d = ring k col i+1).
    bands = _grid_triangles(n_prof - 2, ring, offset=first)
    # Top pole fan: (ring_last_i, pole_i, ring_last_i+1).
    last = first + (n_prof - 3) * ring
    top_first = first + (n_prof - 2) * ring
    tt = np.stack([last + seg, top_first + seg, last + seg + 1], 1)
    return verts.astype(np.float64), np.concatenate([tb, bands, tt]).astype(np.int64)


def uv_sphere(radius: float = 0.5, n_lon: int = 32, n_lat: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere of ``radius`` (m): ``n_lon`` segments around +y, ``n_lat`` bands from pole to pole.

    The seam column is duplicated and each pole has one vertex per segment, as in a UV-mapped display mesh.
    Returns vertices (2 n_lon + (n_lat - 1)(n_lon + 1), 3) float64 and triangles (2 n_lon (n_lat - 1), 3) int64.
    """
    p = _validate("sphere", radius=radius, n_lon=n_lon, n_lat=n_lat)
    theta = np.linspace(0.0, np.pi, p["n_lat"] + 1)
    return _lathe(p["radius"] * np.sin(theta), -p["radius"] * np.cos(theta), p["n_lon"])


def _disc_radii(outer: float, n_rings: int) -> np.ndarray:
    """Radii (n_rings + 1,) float64 of concentric cap rings from the centre (0) to ``outer`` (m)."""
    return np.linspace(0.0, outer, n_rings + 1)


def can(
    radius: float = 0.033, height: float = 0.122, n_around: int = 32, n_height: int = 24, rim: float = 0.004
) -> tuple[np.ndarray, np.ndarray]:
    """Soda can of ``radius`` and ``height`` (m): a wall of ``n_height`` rings and recessed, rimmed lids.

    Each lid is a disc of radius ``radius - rim`` sitting ``rim`` inside the can, made of concentric rings; a
    short vertical strip steps from the lid to the can's end plane and a flat annulus of width ``rim`` joins
    it to the wall. The profile is revolved with ``n_around`` segments (seam duplicated). Watertight after
    welding. Returns vertices (V, 3) float64 and triangles (T, 3) int64.
    """
    p = _validate("can", radius=radius, height=height, n_around=n_around, n_height=n_height, rim=rim)
    r, h2, rim = p["radius"], 0.5 * p["height"], p["rim"]
    n_cap = _cap_rings(p["n_around"])
    lid_r = _disc_radii(r - rim, n_cap)
    wall_y = np.linspace(-h2, h2, p["n_height"])
    # Bottom profile: lid rings (centre -> edge) at -h2 + rim, the step strip down to (r - rim, -h2); the flat
    # annulus of width rim then ends on the wall's first ring (r, -h2). The top is the mirror image.
    bottom_r = np.concatenate([lid_r, [r - rim, r - rim]])
    bottom_y = np.concatenate([np.full(n_cap + 1, -h2 + rim), [-h2 + 0.5 * rim, -h2]])
    wall_r = np.full(p["n_height"], r)
    prof_r = np.concatenate([bottom_r, wall_r, bottom_r[::-1]])
    prof_y = np.concatenate([bottom_y, wall_y, -bottom_y[::-1]])
    return _lathe(prof_r, prof_y, p["n_around"])


def barrel(
    radius: float = 0.3, height: float = 0.9, bulge: float = 0.12, n_around: int = 32, n_height: int = 24
) -> tuple[np.ndarray, np.ndarray]:
    """Barrel: a closed cylinder of end ``radius`` and ``height`` (m) whose radius is
    ``radius * (1 + bulge * cos(pi y / height))`` (widest, by the factor ``1 + bulge``, at mid-height).

    ``n_height`` wall rings, ``n_around`` segments (seam duplicated), flat caps of concentric rings.
    Returns vertices (V, 3) float64 and triangles (T, 3) int64.
    """
    p = _validate("barrel", radius=radius, height=height, bulge=bulge, n_around=n_around, n_height=n_height)
    r, h2 = p["radius"], 0.5 * p["height"]
    n_cap = _cap_rings(p["n_around"])
    wall_y = np.linspace(-h2, h2, p["n_height"])
    wall_r = r * (1.0 + p["bulge"] * np.cos(np.pi * wall_y / p["height"]))
    cap_r = _disc_radii(r, n_cap)[:-1]  # the cap's outer ring is the wall's end ring
    prof_r = np.concatenate([cap_r, wall_r, cap_r[::-1]])
    prof_y = np.concatenate([np.full(n_cap, -h2), wall_y, np.full(n_cap, h2)])
    return _lathe(prof_r, prof_y, p["n_around"])


def sheet(width: float = 1.0, depth: float = 1.0, nx: int = 32, nz: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """Flat sheet in the x-z plane at y = 0, centred, ``nx x nz`` vertices, normals +y, checkerboard diagonals.

    ``width`` along x and ``depth`` along z in metres. Returns vertices (nx nz, 3) float64 (index
    ``k * nx + i`` for x index i, z index k) and triangles (2 (nx-1)(nz-1), 3) int64.
    """
    p = _validate("sheet", width=width, depth=depth, nx=nx, nz=nz)
    xs = np.linspace(-0.5 * p["width"], 0.5 * p["width"], p["nx"])
    zs = np.linspace(-0.5 * p["depth"], 0.5 * p["depth"], p["nz"])
    zz, xx = np.meshgrid(zs, xs, indexing="ij")
    verts = np.stack([xx.ravel(), np.zeros(xx.size), zz.ravel()], 1)
    # Grid u = z (rows), v = x (columns): u x v = z x x = +y.
    return verts.astype(np.float64), _grid_triangles(p["nz"], p["nx"], alternate=True)


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Unit icosahedron: vertices (12, 3) float64 on the unit sphere, triangles (20, 3) int64, outward."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    v = np.array(
        [[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
         [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]],
        dtype=np.float64,
    )  # fmt: skip
    f = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
         [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
         [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )  # fmt: skip
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def icosphere(radius: float = 0.5, subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Geodesic sphere of ``radius`` (m): an icosahedron split ``subdivisions`` times (each triangle into 4,
    new vertices projected onto the sphere). Welded: no duplicated vertices.

    Returns vertices (10 * 4^s + 2, 3) float64 and triangles (20 * 4^s, 3) int64.
    """
    p = _validate("icosphere", radius=radius, subdivisions=subdivisions)
    v, f = _icosahedron()
    for _ in range(p["subdivisions"]):
        n = len(v)
        e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        keys, inv = np.unique(e[:, 0] * n + e[:, 1], return_inverse=True)
        mid = v[keys // n] + v[keys % n]
        v = np.concatenate([v, mid / np.linalg.norm(mid, axis=1, keepdims=True)])
        m = (n + inv).reshape(-1, 3)  # midpoints of edges (0,1), (1,2), (2,0)
        a, b, c = f.T
        f = np.concatenate(
            [np.stack([a, m[:, 0], m[:, 2]], 1), np.stack([b, m[:, 1], m[:, 0]], 1),
             np.stack([c, m[:, 2], m[:, 1]], 1), m]
        )  # fmt: skip
    return p["radius"] * v, f.astype(np.int64)


PRIMITIVES: dict[str, Callable[..., tuple[np.ndarray, np.ndarray]]] = {
    "cube": cube,
    "sphere": uv_sphere,
    "icosphere": icosphere,
    "can": can,
    "barrel": barrel,
    "sheet": sheet,
}


def make_primitive(name: str, params: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Build the primitive ``name`` (a key of ``PRIMITIVES``) with keyword ``params``; missing keys take defaults.

    Raises MeshError naming the primitive or parameter for an unknown name or key, a non-numeric, non-finite or
    out-of-range value, or a request of more than MAX_VERTICES vertices (checked before allocating).
    Returns vertices (V, 3) float64 and triangles (T, 3) int64.
    """
    if not isinstance(name, str) or name not in PRIMITIVES:
        raise MeshError(f"unknown primitive {name!r}; valid primitives: {', '.join(PRIMITIVES)}")
    if params is not None and not isinstance(params, dict):
        raise MeshError(f"primitive {name!r}: parameters must be a table of name = value, got {params!r}")
    params = dict(params or {})
    fn = PRIMITIVES[name]
    valid = list(inspect.signature(fn).parameters)
    unknown = [k for k in params if k not in valid]
    if unknown:
        raise MeshError(f"primitive {name!r}: unknown parameter {unknown[0]!r}; valid parameters: {', '.join(valid)}")
    return fn(**params)
