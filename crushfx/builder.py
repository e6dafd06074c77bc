"""Host-side builder: Config -> mesh (numpy) -> the arrays a body is made of.

Nothing here touches Taichi; :class:`crushfx.physics.model.Model` turns a :class:`BodyArrays` into fields.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from warnings import warn

import numpy as np

from crushfx import geometry as geo
from crushfx import memory
from crushfx.config import Config
from crushfx.errors import ConfigError, MeshError


@dataclass
class BodyArrays:
    """Everything a body needs, as numpy arrays (float64 / int64).

    positions (N, 3) m; masses (N,) kg; springs (S, 2) particle indices i < j; spring_ring (S,) the
    neighbour ring each spring came from (0 for user-given edges); rest_lengths (S,) m; stiffness (S,) N/m;
    triangles (T, 3) in particle indices; display_to_particle (V,) maps each display vertex to its particle;
    display_triangles (T, 3) in display-vertex indices; rest_display (V, 3) the display vertices at rest.
    """

    positions: np.ndarray
    masses: np.ndarray
    springs: np.ndarray
    spring_ring: np.ndarray
    rest_lengths: np.ndarray
    stiffness: np.ndarray
    triangles: np.ndarray
    display_to_particle: np.ndarray
    display_triangles: np.ndarray

    @property
    def n_particles(self) -> int:
        return len(self.positions)

    @property
    def n_springs(self) -> int:
        return len(self.springs)


def load_surface(cfg: Config) -> tuple[np.ndarray, np.ndarray]:
    """The display mesh of ``cfg.body``: (vertices (V, 3) float64, triangles (T, 3) int64), placed in the scene."""
    body = cfg.body
    if body.mesh in geo.PRIMITIVES:
        try:
            vertices, triangles = geo.make_primitive(body.mesh, body.params)
        except MeshError as exc:  # the line names the scene and the key, as a config error does
            raise MeshError(f"{cfg.source}: body.params: {exc}") from None
        vertices = geo.place(vertices, body.scale, body.position, body.rotation)
    else:
        path = Path(body.mesh)
        if not path.suffix:
            raise MeshError(
                f"{cfg.source}: body.mesh: {body.mesh!r} is neither a procedural mesh "
                f"({', '.join(sorted(geo.PRIMITIVES))}) nor a mesh file path"
            )
        if body.params:
            raise MeshError(f"{cfg.source}: body.params: only procedural meshes take parameters; body.mesh = "
                            f"{body.mesh!r} names a file (remove body.params)")
        if not path.is_file() and not path.is_absolute():
            path = _beside_the_scene(cfg, path)
        vertices, triangles = geo.load_mesh(path)
        try:
            if body.fit:
                vertices = geo.fit(vertices, body.size, body.position, body.rotation, used=_corners(triangles))
            else:
                vertices = geo.place(vertices, body.scale, body.position, body.rotation)
        except MeshError as exc:  # a mesh of one point, say: the line names the file
            raise MeshError(f"body.mesh {path}: {exc}") from None
    if body.subdivide:
        vertices, triangles = subdivide_surface(vertices, triangles, body.subdivide, f"{cfg.source}: body.subdivide")
    return vertices, triangles


def _corners(triangles: np.ndarray) -> np.ndarray:
    """The vertices of the triangles with three distinct corners: what body.fit sizes (a triangle with a repeated
    corner, which the builder drops, does not)."""
    t = np.asarray(triangles).reshape(-1, 3)
    return np.unique(t[geo.distinct_corners(t)])


def subdivide_surface(vertices: np.ndarray, triangles: np.ndarray, iterations: int,
                      key: str = "body.subdivide") -> tuple[np.ndarray, np.ndarray]:
    """``body.subdivide``: weld, drop degenerate triangles, ``iterations`` Catmull-Clark steps, split the quads.

    Returns (points (N', 3) float64, triangles (2Q, 3) int64) of a welded mesh: the result has one display
    vertex per point (duplicated seam vertices are merged before subdividing, so no seam can open). MeshError
    (naming ``key``) before anything is subdivided when the result would pass geometry.MAX_VERTICES."""
    points, to_point = geo.weld(vertices)
    tris, _ = geo.drop_degenerate(points, geo.weld_triangles(triangles, to_point))
    if len(tris) == 0:
        raise MeshError(f"{key}: the mesh has no usable triangles to subdivide")
    count = geo.catmull_clark_vertices(len(points), tris, iterations)
    if count > geo.MAX_VERTICES:
        raise MeshError(f"{key}: {iterations} subdivisions of this mesh make {count:,} vertices, more than "
                        f"MAX_VERTICES={geo.MAX_VERTICES:,}; use fewer")
    points, quads = geo.catmull_clark(points, tris, iterations)
    return points, geo.quads_to_triangles(quads)


def spring_stiffness(cfg: Config, ring: np.ndarray) -> np.ndarray:
    """Per-spring stiffness (S,) N/m: ring r gets ``stiffness * bending_scale**(r - 1)``; user edges (ring 0) get
    the edge stiffness."""
    r = np.maximum(ring.astype(np.float64), 1.0)
    return cfg.springs.stiffness * cfg.springs.bending_scale ** (r - 1.0)


def build_from_surface(
    cfg: Config, vertices: np.ndarray, triangles: np.ndarray | None, edges: np.ndarray | None = None,
    weld: bool = True, source: str = "triangles",
) -> BodyArrays:
    """Weld, clean, and make springs and masses for a surface.

    ``edges`` given: exactly those springs (ring 0), their vertex indices mapped onto the welded particles when
    ``weld``. Otherwise springs come from the n-ring rule on the (welded) triangles. Degenerate triangles are
    dropped with a warning that says how many. ``source`` names the triangles in the error when none is usable (a
    scene's "body.mesh FILE").
    """
    vertices = _as_array(vertices, np.float64, "vertices")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise MeshError(f"vertices: expected an (N, 3) array with N > 0, got shape {vertices.shape}")
    if not np.all(np.isfinite(vertices)):
        raise MeshError("vertices: contain NaN or Inf")
    tris = np.zeros((0, 3), np.int64) if triangles is None else _index_array(triangles, "triangles")
    if tris.size and (tris.ndim != 2 or tris.shape[1] != 3):
        raise MeshError(f"triangles: expected a (T, 3) integer array, got shape {tris.shape}")
    tris = tris.reshape(-1, 3)
    if tris.size and (tris.min() < 0 or tris.max() >= len(vertices)):
        raise MeshError(f"triangles: index out of range [0, {len(vertices)})")
    if edges is None:  # before welding and ring springs: a body too big for this machine fails here, up front
        memory.check_surface(len(vertices), cfg.springs.bending_rings, f"body.mesh {cfg.body.mesh}")
    if weld:
        points, display_to_particle = geo.weld(vertices)
        particle_tris = geo.weld_triangles(tris, display_to_particle)
    else:
        points, display_to_particle, particle_tris = vertices, np.arange(len(vertices), dtype=np.int64), tris
    keep_mask = geo.nondegenerate(points, particle_tris)
    n_dropped = int((~keep_mask).sum())
    if n_dropped and (keep_mask.any() or edges is not None):  # else the error below says it, in one line
        warn(f"dropped {n_dropped} degenerate triangle(s) (zero area, repeated or duplicate vertices)", stacklevel=2)
    particle_tris, tris = particle_tris[keep_mask], tris[keep_mask]
    if edges is not None:
        springs = _clean_edges(_index_array(edges, "edges"), len(vertices))
        if weld:  # the rows name vertices: checked as given, then as the particles they weld into
            springs = _welded_edges(springs, display_to_particle)
        ring = np.zeros(len(springs), np.int64)
    else:
        if len(particle_tris) == 0:
            given = f"all {len(keep_mask)} degenerate: zero area, repeated or duplicate vertices" if len(keep_mask) \
                else "none given"
            raise MeshError(f"{source}: no usable triangles ({given}), so no springs can be made")
        springs, ring = geo.ring_springs(len(points), particle_tris, cfg.springs.bending_rings)
        springs, ring = springs.astype(np.int64), ring.astype(np.int64)
    masses = _masses(cfg, points, particle_tris)
    rest = np.linalg.norm(points[springs[:, 1]] - points[springs[:, 0]], axis=1) if len(springs) else np.zeros(0)
    return BodyArrays(
        positions=points, masses=masses, springs=springs, spring_ring=ring, rest_lengths=rest,
        stiffness=spring_stiffness(cfg, ring), triangles=particle_tris.astype(np.int64),
        display_to_particle=display_to_particle.astype(np.int64), display_triangles=tris.astype(np.int64),
    )


def build_body(cfg: Config) -> BodyArrays:
    """The body of a scene: its surface from ``cfg.body`` turned into particles and springs."""
    vertices, triangles = load_surface(cfg)
    return build_from_surface(cfg, vertices, triangles, source=f"body.mesh {cfg.body.mesh}")


def _as_array(a, dtype, name: str) -> np.ndarray:
    """``np.asarray(a, dtype)``, with values that do not convert (strings, ragged lists, ints past 64 bits) as one
    MeshError naming ``name``."""
    try:
        return np.asarray(a, dtype=dtype)
    except (TypeError, ValueError, OverflowError) as exc:
        raise MeshError(f"{name}: cannot be read as an array of {np.dtype(dtype).name} ({exc})") from None


def _index_array(a, name: str) -> np.ndarray:
    """An int64 index array; float input must hold whole numbers (0.5 is refused, not truncated)."""
    raw = _as_array(a, None, name)
    if raw.size and not (np.issubdtype(raw.dtype, np.integer) or raw.dtype == object):
        as_float = _as_array(raw, np.float64, name)
        if not np.all(np.isfinite(as_float)) or np.any(as_float != np.round(as_float)):
            raise MeshError(f"{name}: indices must be whole numbers")
    out = _as_array(raw, np.int64, name)
    if raw.dtype == object and raw.size and not np.array_equal(out, _as_array(raw, np.float64, name)):
        raise MeshError(f"{name}: indices must be whole numbers")
    return out


def _beside_the_scene(cfg: Config, path: Path) -> Path:
    """A relative body.mesh not in the current folder: the one beside the scene file (config.load_config already
    prefers it for the scene's own body.mesh; a --set body.mesh=... comes here), else MeshError naming both places."""
    scene = Path(cfg.source)
    places = []
    if scene.is_file():  # cfg.source is "<dict>" for a config built in code
        if (scene.parent / path).is_file():
            return scene.parent / path
        places.append(scene.parent / path)
    places.append(Path.cwd() / path)
    raise MeshError(f"{cfg.source}: body.mesh {path}: mesh file not found (looked for "
                    f"{' and '.join(map(str, places))})")


def _welded_edges(edges: np.ndarray, display_to_particle: np.ndarray) -> np.ndarray:
    """``edges`` (S, 2) of vertices (checked by _clean_edges) as the particles they weld into, each row sorted, else
    a MeshError naming the rows: an edge whose two ends weld into one particle, or two edges that weld into one
    pair."""
    mapped = display_to_particle[edges]
    loops = np.flatnonzero(mapped[:, 0] == mapped[:, 1])
    if len(loops):
        k = int(loops[0])
        raise MeshError(f"edges: row {k} {edges[k].tolist()} joins two vertices that weld=True merges into particle "
                        f"{int(mapped[k, 0])}; leave it out, or weld=False")
    springs = np.sort(mapped, axis=1)
    pairs, inverse, counts = np.unique(springs, axis=0, return_inverse=True, return_counts=True)
    if np.any(counts > 1):
        twice = int(np.flatnonzero(counts > 1)[0])
        i, j = np.flatnonzero(inverse.ravel() == twice)[:2].tolist()
        raise MeshError(f"edges: rows {i} {edges[i].tolist()} and {j} {edges[j].tolist()} weld into one pair of "
                        f"particles {pairs[twice].tolist()}; give one of them, or weld=False")
    return springs


def _clean_edges(edges: np.ndarray, n: int) -> np.ndarray:
    """The (S, 2) int64 springs of ``edges`` over n particles (indices in range, no self-loop, each pair once),
    each row sorted, else a MeshError naming the row."""
    if edges.size == 0:
        return np.zeros((0, 2), np.int64)
    if edges.ndim != 2 or edges.shape[1] != 2 or not np.issubdtype(edges.dtype, np.integer):
        raise MeshError(f"edges: expected an (S, 2) integer array, got shape {edges.shape} of {edges.dtype}")
    if edges.min() < 0 or edges.max() >= n:
        raise MeshError(f"edges: index out of range [0, {n})")
    if np.any(edges[:, 0] == edges[:, 1]):
        row = int(np.flatnonzero(edges[:, 0] == edges[:, 1])[0])
        raise MeshError(f"edges: a spring joins a particle to itself (row {row})")
    springs = np.sort(edges.astype(np.int64), axis=1)
    pairs, counts = np.unique(springs, axis=0, return_counts=True)
    if np.any(counts > 1):  # two springs on one pair would double its stiffness unnoticed
        twice = int(np.flatnonzero(counts > 1)[0])
        rows = np.flatnonzero((springs == pairs[twice]).all(axis=1))[:2].tolist()
        raise MeshError(f"edges: the pair {pairs[twice].tolist()} is given twice (rows {rows[0]} and {rows[1]}); give "
                        "each spring once, e.g. np.unique(np.sort(edges, axis=1), axis=0)")
    return springs


def _masses(cfg: Config, points: np.ndarray, tris: np.ndarray) -> np.ndarray:
    total = cfg.body.mass
    if cfg.body.mass_distribution == "area" and len(tris):
        return geo.lumped_masses(points, tris, total, "area")
    return np.full(len(points), total / len(points))


def initial_motion(cfg: Config, arrays: BodyArrays) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scene's pins and body velocity as the state's first (pinned (N,) int, pin velocity (N, 3) m/s, velocity
    (N, 3) m/s): each ``[[pins]]`` box, in order, pins the particles inside it at its velocity (a later box wins
    where two overlap); the free particles start at ``body.velocity``, the pinned ones at their pin's velocity.
    A box that holds no particle is a ConfigError (before any field is allocated)."""
    x = arrays.positions
    pinned, pin_v = np.zeros(len(x), np.int64), np.zeros((len(x), 3))
    for pin in cfg.pins:
        inside = np.all((x >= np.asarray(pin.min)) & (x <= np.asarray(pin.max)), axis=1)
        if not inside.any():
            raise ConfigError(f"{cfg.source}: pins: the box {pin.min}..{pin.max} holds no particle")
        pinned[inside] = 1
        pin_v[inside] = np.asarray(pin.velocity, float)
    v = np.tile(np.asarray(cfg.body.velocity, float), (len(x), 1))
    v[pinned == 1] = pin_v[pinned == 1]
    return pinned, pin_v, v
