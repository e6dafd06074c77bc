"""Walls and presses as small meshes for export: the plates and boxes the renderer draws, in numpy.

A plane or press is a square plate of half size ``size`` (default 1.5x the body's extent) centred on the body's
centre projected onto the plane; a box is its six sides. Presses move: :meth:`WallMeshes.points` at time t."""

from dataclasses import dataclass

import numpy as np

from crushfx.config import WallType

WALL_COLOR = (0.36, 0.40, 0.46)  # the renderer's colours (crushfx.render.view)
PRESS_COLOR = (0.70, 0.52, 0.25)
BOX_COLOR = (0.55, 0.60, 0.68)

# A box's 8 corners (bit 0: x, bit 1: y, bit 2: z at max) and its 6 sides as quads, wound to face inward.
_CORNER_BITS = np.array([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)], bool)
_BOX_QUADS = np.array([[0, 2, 6, 4], [1, 5, 7, 3], [0, 4, 5, 1], [2, 3, 7, 6], [0, 1, 3, 2], [4, 6, 7, 5]])


@dataclass
class WallMesh:
    """One wall: name, kind, colour, quads (F, 4) int and, for planes, the half-space index and half size."""

    name: str
    kind: WallType
    color: tuple
    quads: np.ndarray
    plane: int = -1
    half: float = 0.0
    corners: np.ndarray | None = None  # box: (8, 3) m


class WallMeshes:
    """Every wall of ``sim`` (none for the direct model). ``points(wall, t)`` -> (4 or 8, 3) float64, m."""

    def __init__(self, sim):
        walls = getattr(sim.solver, "walls", None)
        x = sim.arrays.positions
        self.center = 0.5 * (x.min(axis=0) + x.max(axis=0))
        extent = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0))) or 1.0
        self.walls_set = walls
        self.meshes: list[WallMesh] = []
        if walls is None:
            return
        k = 0
        for i, collider in enumerate(walls.colliders):
            cfg = collider.cfg
            if cfg.type is WallType.BOX:
                corners = np.where(_CORNER_BITS, np.asarray(cfg.max, float), np.asarray(cfg.min, float))
                self.meshes.append(WallMesh(f"Box{i}", cfg.type, BOX_COLOR, _BOX_QUADS, corners=corners))
            else:
                color = PRESS_COLOR if cfg.type is WallType.PRESS else WALL_COLOR
                name = f"{'Press' if cfg.type is WallType.PRESS else 'Wall'}{i}"
                self.meshes.append(WallMesh(name, cfg.type, color, np.array([[0, 1, 2, 3]]), plane=k,
                                            half=cfg.size or 1.5 * extent))
            k += len(collider.half_spaces())

    def points(self, wall: WallMesh, t: float) -> np.ndarray:
        if wall.corners is not None:
            return wall.corners
        point, n = self.walls_set.plane_at(wall.plane, t)
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 0.0, 1.0])
        u /= np.linalg.norm(u)
        w = np.cross(n, u)
        c = self.center - np.dot(self.center - point, n) * n  # the body's centre projected onto the plane
        # counter-clockwise seen from the body's side (+n), so the plate faces the body
        return np.array([c + wall.half * (su * u + sw * w) for su, sw in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
