"""The scene as GGUI draws it: render buffers filled from the body's fields by one kernel, plus walls.

:class:`SceneView` owns only render buffers (display positions, seamless normals, colours, indices). Its
``update`` kernel reads the solver's fields and writes nothing back (DESIGN.md style 8).
"""

import numpy as np
import taichi as ti

from crushfx.config import RenderConfig, WallType
from crushfx.physics.fields import FieldGroup, FieldWriter
from crushfx.render.colors import strain_color

WALL_COLOR = (0.36, 0.40, 0.46)
PRESS_COLOR = (0.70, 0.52, 0.25)
BOX_COLOR = (0.55, 0.60, 0.68)


@ti.data_oriented
class SceneView:
    """Render buffers for one simulation. V display vertices, T triangles, N particles."""

    def __init__(self, sim, render: RenderConfig):
        self.sim = sim
        self.render = render
        arrays = sim.arrays
        self.n_vertices = len(arrays.display_to_particle)
        self.n_triangles = len(arrays.display_triangles)
        self.n_particles = arrays.n_particles
        self.fracture = getattr(sim.solver, "fracture", None)
        if self.fracture is not None:  # headroom for new crack particles and triangles; drawn up to the live counts
            self.n_vertices += self.fracture.fc.max_new_particles  # one display vertex per new particle
            self.n_triangles, self.n_particles = self.fracture.t_cap, self.fracture.n_cap
        v, t, n = max(self.n_vertices, 1), max(self.n_triangles, 1), max(self.n_particles, 1)
        g = self.fields = FieldGroup()
        self.vertex_position = g.vector(3, ti.f32, v)
        self.vertex_normal = g.vector(3, ti.f32, v)
        self.vertex_color = g.vector(3, ti.f32, v)
        self.vertex_particle = g.scalar(ti.i32, v)
        self.indices = g.scalar(ti.i32, 3 * t)
        self.particle_normal = g.vector(3, ti.f32, n)
        self.particle_position = g.vector(3, ti.f32, n)  # drawn as points when the body has no triangles
        self.particle_damage = g.scalar(ti.f32, n)
        g.finalize()
        self._topology = FieldWriter([self.vertex_particle, self.indices])  # compiled at its first write
        self._upload_topology()
        self.walls = WallGeometry(sim, render)
        self.base_color = ti.Vector(render.color)

    def _upload_topology(self) -> None:
        """Display mesh -> vertex_particle and indices, 0 past the live counts (at start, and after a fracture
        changed the mesh): one launch."""
        arrays = self.sim.arrays
        self.live_vertices, self.live_triangles = len(arrays.display_to_particle), len(arrays.display_triangles)
        self.version = self.fracture.version if self.fracture is not None else 0
        self._topology.write([arrays.display_to_particle, arrays.display_triangles.reshape(-1)])

    def update(self) -> None:
        """Refresh every render buffer from the current state (one kernel) and the walls' geometry."""
        solver = self.sim.solver
        if self.fracture is not None and self.fracture.version != self.version:
            self._upload_topology()
        self._fill(solver.model, solver.state, self.render.plastic_color_scale)
        if self.fracture is not None:  # crack edges highlighted
            self.fracture.elements.paint(self, ti.Vector(self.fracture.fc.crack_color, ti.f32))
        self.walls.update(self.sim.time)

    @ti.kernel
    def _fill(self, model: ti.template(), state: ti.template(), color_scale: ti.f32):
        for i in range(self.n_particles):
            self.particle_normal[i] = ti.Vector.zero(ti.f32, 3)
            self.particle_position[i] = ti.cast(state.particle_x[i], ti.f32)
            damage = 0.0
            for a in range(model.adj_start[i], model.adj_start[i + 1]):
                damage = ti.max(damage, ti.cast(state.spring_plastic_strain[model.adj_spring[a]], ti.f32))
            self.particle_damage[i] = damage
        # Seamless normals (seed 000): area-weighted face normals summed on welded particles, so every display
        # vertex of a particle (a UV seam has several) gets the same normal.
        for f in range(model.n_triangles):
            tri = model.tri_indices[f]
            a = ti.cast(state.particle_x[tri[0]], ti.f32)
            b = ti.cast(state.particle_x[tri[1]], ti.f32)
            c = ti.cast(state.particle_x[tri[2]], ti.f32)
            n = (b - a).cross(c - a)
            for k in ti.static(range(3)):
                self.particle_normal[tri[k]] += n
        for vtx in range(self.n_vertices):
            p = self.vertex_particle[vtx]
            self.vertex_position[vtx] = self.particle_position[p]
            n = self.particle_normal[p]
            self.vertex_normal[vtx] = n / ti.max(n.norm(), 1e-20)
            self.vertex_color[vtx] = strain_color(self.base_color, self.particle_damage[p] / color_scale)

    def destroy(self) -> None:
        self.fields.destroy()
        self.walls.fields.destroy()

    def draw(self, scene) -> None:
        """Add the body and walls to a GGUI scene (camera and lights are the caller's)."""
        if self.n_triangles:
            scene.mesh(self.vertex_position, self.indices, normals=self.vertex_normal,
                       per_vertex_color=self.vertex_color, two_sided=True, vertex_count=self.live_vertices,
                       index_count=3 * self.live_triangles)
        else:
            scene.particles(self.particle_position, radius=self.walls.particle_radius, per_vertex_color=None,
                            color=tuple(self.render.color))
        self.walls.draw(scene)


class WallGeometry:
    """Planes and presses drawn as square plates, boxes as wireframes. A few dozen vertices, refreshed per frame
    (presses move); the solver never sees these."""

    def __init__(self, sim, render: RenderConfig):
        self.sim = sim
        walls = sim.solver.walls
        x = sim.arrays.positions
        self.center = 0.5 * (x.min(axis=0) + x.max(axis=0))
        extent = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0))) or 1.0
        self.particle_radius = 0.01 * extent
        self.plates = []  # (plane index, half size, colour)
        self.boxes = []
        if walls is not None and render.show_walls:
            k = 0
            for c in walls.colliders:
                count = len(c.half_spaces())
                if c.cfg.type is WallType.BOX:
                    self.boxes.append((np.asarray(c.cfg.min), np.asarray(c.cfg.max)))
                else:
                    half = c.cfg.size or 1.5 * extent
                    self.plates.append((k, half, PRESS_COLOR if c.cfg.type is WallType.PRESS else WALL_COLOR))
                k += count
        g = self.fields = FieldGroup()
        self.plate_fields = [(g.vector(3, ti.f32, 4), g.vector(3, ti.f32, 4), g.scalar(ti.i32, 6)) for _ in self.plates]
        self.plate_planes = [None] * len(self.plates)  # (point, normal) last written: a still plate is not re-sent
        corners = []
        for lo, hi in self.boxes:
            for a, b in _BOX_EDGES:
                corners += [np.where(_CORNERS[a], hi, lo), np.where(_CORNERS[b], hi, lo)]
        self.box_lines = g.vector(3, ti.f32, len(corners)) if corners else None
        g.finalize()
        # every plate's two triangles and the boxes' edges in one launch; each update's moved plates in another
        still = [idx for _verts, _normals, idx in self.plate_fields] + ([self.box_lines] if corners else [])
        if still:
            FieldWriter(still).write([np.array([0, 1, 2, 0, 2, 3])] * len(self.plate_fields)
                                     + ([np.asarray(corners, np.float32)] if corners else []))
        self._plates = FieldWriter([f for verts, normals, _idx in self.plate_fields for f in (verts, normals)]) \
            if self.plate_fields else None

    def update(self, t: float) -> None:
        """The plates at time t (s): re-sent, all in one launch, only when one of them moved."""
        walls = self.sim.solver.walls
        planes = [walls.plane_at(k, t) for k, _half, _color in self.plates]
        planes = [(np.array(point, float), np.array(n, float)) for point, n in planes]
        if all(last is not None and np.array_equal(last[0], p[0]) and np.array_equal(last[1], p[1])
               for last, p in zip(self.plate_planes, planes, strict=True)):
            return
        self.plate_planes = planes
        values = []
        for (_k, half, _color), (point, n) in zip(self.plates, planes, strict=True):
            u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 0.0, 1.0])
            u /= np.linalg.norm(u)
            w = np.cross(n, u)
            c = self.center - np.dot(self.center - point, n) * n  # the body's centre projected on the plane
            quad = [c + half * (su * u + sw * w) for su, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            values += [np.asarray(quad, np.float32), np.tile(n, (4, 1)).astype(np.float32)]
        self._plates.write(values)

    def draw(self, scene) -> None:
        for (_k, _half, color), (verts, normals, idx) in zip(self.plates, self.plate_fields, strict=True):
            scene.mesh(verts, idx, normals=normals, color=color, two_sided=True)
        if self.box_lines is not None:
            scene.lines(self.box_lines, width=2.0, color=BOX_COLOR)


_CORNERS = [np.array([(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1], bool) for c in range(8)]
_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
