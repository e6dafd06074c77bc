"""Memory accounting: bytes of the fields a body allocated (per particle, per spring), and an up-front estimate
that refuses a body too big for this machine before anything large is allocated.

Field bytes come from the fields themselves (entries x components x dtype size). The up-front estimate uses
figures measured on a 10^6-triangle sphere (BENCHMARKS.md "Big meshes"): building the springs and fields of
499k particles and 5.48M springs peaked at about 1.1 GB above the interpreter, about 200 bytes per spring
(host numpy arrays of the ring-spring construction, the CSR adjacency and the fields together), so a request
is refused when ``HOST_BYTES_PER_SPRING * springs + HOST_BYTES_PER_PARTICLE * particles`` exceeds the physical
memory (``os.sysconf``).
"""

import os

import numpy as np

from crushfx.errors import ConfigError, MeshError

HOST_BYTES_PER_SPRING = 200  # measured peak while building (see the module docstring)
HOST_BYTES_PER_PARTICLE = 400
SPRINGS_PER_VERTEX_SLACK = 1.3  # ring-r springs per vertex of a regular triangle mesh is 3 r (r + 1) / 2; poles,
# seams and irregular meshes add up to about 25 % (the uv sphere has 11 per vertex at r = 2 against 9)


def physical_memory() -> int:
    """Bytes of physical memory on this machine (0 when the OS does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        return 0


def springs_per_vertex(rings: int) -> float:
    """Estimated springs per vertex of a triangle mesh with springs to the 1st..rings-th neighbour ring."""
    return SPRINGS_PER_VERTEX_SLACK * 3.0 * rings * (rings + 1) / 2.0


def _gb(n: float) -> str:
    return f"{n / 1e9:.1f} GB"


def check_surface(n_vertices: int, rings: int, what: str) -> None:
    """Raise MeshError when a surface of ``n_vertices`` with n-ring springs would not fit in physical memory."""
    springs = n_vertices * springs_per_vertex(rings)
    need = HOST_BYTES_PER_SPRING * springs + HOST_BYTES_PER_PARTICLE * n_vertices
    have = physical_memory()
    if have and need > have:
        raise MeshError(f"{what}: {n_vertices:,} vertices with springs.bending_rings = {rings} need about "
                        f"{_gb(need)} (~{springs:,.0f} springs), more than this machine's memory ({_gb(have)}); "
                        "use a coarser mesh or fewer rings")


def field_bytes(particles: int, springs: int, triangles: int, real_bytes: int) -> int:
    """Bytes of the spring model's Model + State fields for these capacities (physics/model.py)."""
    per_particle = 17 * real_bytes + 8  # mass, inv mass, x, x_prev, v, v_next, pin v; pinned, adj_start
    per_spring = 4 * real_bytes + 24  # rest0, stiffness, rest, plastic; ends, 2 x (adj_spring, adj_other)
    return per_particle * particles + per_spring * springs + 12 * triangles


def check_capacity(capacity: tuple[int, int, int], real_bytes: int, key: str) -> None:
    """Raise ConfigError when fields of ``capacity`` (particles, springs, triangles) would not fit in memory."""
    need = 2 * field_bytes(*capacity, real_bytes)  # the element forces of fracture are about as big again
    have = physical_memory()
    if have and need > have:
        raise ConfigError(f"{key}: the preallocated capacity ({capacity[0]:,} particles, {capacity[1]:,} springs, "
                          f"{capacity[2]:,} triangles) needs about {_gb(need)}, more than this machine's memory "
                          f"({_gb(have)}); lower it")


def _bytes(f) -> int:
    import taichi as ti
    from taichi.lang.util import to_numpy_type

    comps = f.n * f.m if isinstance(f, ti.MatrixField) else 1
    return int(np.prod(f.shape)) * comps * np.dtype(to_numpy_type(f.dtype)).itemsize


def body_field_bytes(*owners) -> dict:
    """{"particle": bytes, "spring": bytes, "triangle": bytes, "other": bytes} of the fields of ``owners`` (Model,
    State, ...), classified by the entity prefix of their names (DESIGN.md style rule 4)."""
    from taichi.lang.field import Field  # here, not at import: the builder imports this module and no Taichi

    out = {"particle": 0, "spring": 0, "triangle": 0, "other": 0}
    seen = set()
    for owner in owners:
        for name, f in vars(owner).items():
            if not isinstance(f, Field) or id(f) in seen:
                continue
            seen.add(id(f))
            if name.startswith("particle_") or name == "adj_start":
                kind = "particle"
            elif name.startswith("spring_") or name in ("adj_spring", "adj_other", "adj_rest", "adj_stiffness"):
                kind = "spring"
            elif name.startswith("tri_"):
                kind = "triangle"
            else:
                kind = "other"
            out[kind] += _bytes(f)
    return out


def simulation_memory(solver) -> dict:
    """``sim.stats()`` keys: field_bytes (every field group of the solver), bytes_per_particle and bytes_per_spring
    (the body's Model + State fields over their capacities)."""
    groups = [getattr(o, "fields", None) for o in (solver.model, solver.state, getattr(solver, "external", None),
                                                   getattr(solver, "walls", None), getattr(solver, "integrator", None),
                                                   getattr(solver, "fracture", None))]
    total = sum(g.nbytes for g in groups if g is not None and hasattr(g, "nbytes"))
    by = body_field_bytes(solver.model, solver.state)
    n, s = solver.model.n_particles, getattr(solver.model, "n_springs", 0)
    return {"field_bytes": int(total), "bytes_per_particle": by["particle"] / max(n, 1),
            "bytes_per_spring": by["spring"] / s if s else 0.0}
