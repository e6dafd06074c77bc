"""Geometry, numpy only (no Taichi): procedural primitives, meshio I/O, welding, topology, normals, placement,
Catmull-Clark subdivision, self-intersection audit."""

from crushfx.geometry.audit import count_intersecting_pairs, intersecting_pairs, intersecting_triangles
from crushfx.geometry.meshio_io import load_mesh, save_mesh
from crushfx.geometry.normals import seamless_normals, vertex_normals
from crushfx.geometry.primitives import (
    MAX_VERTICES,
    PRIMITIVES,
    barrel,
    can,
    cube,
    icosphere,
    make_primitive,
    sheet,
    uv_sphere,
)
from crushfx.geometry.subdivide import catmull_clark, catmull_clark_vertices, quads_to_triangles
from crushfx.geometry.topology import (
    boundary_edges,
    csr_adjacency,
    distinct_corners,
    drop_degenerate,
    is_watertight,
    lumped_masses,
    nondegenerate,
    ring_springs,
    triangle_areas,
    unique_edges,
)
from crushfx.geometry.transform import fit, place, rotation_matrix
from crushfx.geometry.weld import default_tolerance, weld, weld_triangles

__all__ = [
    "MAX_VERTICES",
    "PRIMITIVES",
    "barrel",
    "boundary_edges",
    "can",
    "catmull_clark",
    "catmull_clark_vertices",
    "count_intersecting_pairs",
    "csr_adjacency",
    "cube",
    "default_tolerance",
    "distinct_corners",
    "drop_degenerate",
    "fit",
    "icosphere",
    "intersecting_pairs",
    "intersecting_triangles",
    "is_watertight",
    "load_mesh",
    "lumped_masses",
    "make_primitive",
    "nondegenerate",
    "place",
    "quads_to_triangles",
    "ring_springs",
    "rotation_matrix",
    "save_mesh",
    "seamless_normals",
    "sheet",
    "triangle_areas",
    "unique_edges",
    "uv_sphere",
    "vertex_normals",
    "weld",
    "weld_triangles",
]
