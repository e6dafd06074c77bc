"""One USD stage for a whole run: ``DIR/<scene>.usd`` (``.usda`` text, ``.usdc`` / ``.usd`` binary crate).

Layout (``<Scene>`` is the scene name made a valid prim name; it is the stage's default prim)::

    /<Scene>                 Xform
    /<Scene>/Body            Mesh: points, extent, primvars:displayColor and primvars:plasticStrain (springs)
                             or primvars:deviation (direct model, m), time-sampled at every rendered frame;
                             faceVertexCounts / faceVertexIndices time-sampled whenever fracture changed them
    /<Scene>/Walls/Wall0 ... Mesh per plane, press (points time-sampled: it moves) and box

Frame k is time code k; ``timeCodesPerSecond`` and ``framesPerSecond`` are both ``render.fps``; up axis Y,
1 metre per unit. The samples are held in memory and the stage is written once, under a temporary name, by
:meth:`UsdExporter.finish` (also on Ctrl-C or a blow-up, with the frames so far), then renamed into place.
"""

import os
from pathlib import Path

import numpy as np

from crushfx.config import WallType
from crushfx.export.base import Exporter, ExportError, partial_path, safe_prim_name, scene_name, vertex_damage
from crushfx.export.walls import WallMeshes


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError as exc:  # usd-core is a dependency; a broken install still gets one line
        raise ExportError(f"USD export needs the usd-core package (pip install usd-core): {exc}") from None
    return Gf, Sdf, Usd, UsdGeom, Vt


class UsdExporter(Exporter):
    def __init__(self, path: Path, sim, start_frame: int = 0):
        Gf, Sdf, Usd, UsdGeom, Vt = self._mods = _pxr()
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = partial_path(self.path)
        self.start, self.last = start_frame, None
        fps = float(sim.cfg.render.fps)
        stage = self.stage = Usd.Stage.CreateInMemory()
        stage.SetTimeCodesPerSecond(fps)  # both: players run at the wrong speed when only one is set
        stage.SetFramesPerSecond(fps)
        stage.SetStartTimeCode(start_frame)
        stage.SetEndTimeCode(start_frame)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        root = Sdf.Path("/" + safe_prim_name(scene_name(sim.cfg)))
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, root).GetPrim())
        self.body = self._mesh(root.AppendChild("Body"))
        self.changing_topology = getattr(sim.solver, "fracture", None) is not None
        self.topology = None
        name, _, _ = vertex_damage(sim, sim.positions())
        self.damage = UsdGeom.PrimvarsAPI(self.body).CreatePrimvar(
            name, Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex)
        self.color = self.body.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex)
        self.walls = WallMeshes(sim)
        self.wall_prims = []
        if self.walls.meshes:
            UsdGeom.Scope.Define(stage, root.AppendChild("Walls"))
        for wall in self.walls.meshes:
            prim = self._mesh(root.AppendChild("Walls").AppendChild(wall.name))
            prim.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(wall.quads)))
            prim.CreateFaceVertexIndicesAttr(Vt.IntArray(wall.quads.ravel().tolist()))
            prim.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*wall.color)]))
            if wall.kind is WallType.BOX:  # the body lives inside: see through it
                prim.CreateDisplayOpacityPrimvar(UsdGeom.Tokens.constant).Set(Vt.FloatArray([0.2]))
            moving = wall.kind is WallType.PRESS  # a press's points are time-sampled in add_frame
            if not moving:
                self._set_points(prim, self.walls.points(wall, sim.time), None)
            self.wall_prims.append((wall, prim, moving))

    def _mesh(self, path):
        _, _, _, UsdGeom, _ = self._mods
        mesh = UsdGeom.Mesh.Define(self.stage, path)
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # a polygon mesh, not a subdivision cage
        mesh.CreateDoubleSidedAttr(True)
        return mesh

    def _set_points(self, mesh, points: np.ndarray, time) -> None:
        """Points (V, 3) and their extent, at ``time`` (a time code) or as the default value (None)."""
        Gf, _, Usd, _, Vt = self._mods
        p = np.ascontiguousarray(points, dtype=np.float32)
        t = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
        mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(p), t)
        lo, hi = (p.min(axis=0), p.max(axis=0)) if len(p) else (np.zeros(3), np.zeros(3))
        mesh.GetExtentAttr().Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]), t)

    def add_frame(self, frame: int, sim) -> None:
        _, _, Usd, _, Vt = self._mods
        vertices, triangles = sim.mesh()
        if self.last is None and not len(triangles):
            raise ExportError(f"{self.path}: the body has no triangles to export")
        tri = np.ascontiguousarray(triangles, dtype=np.int32)
        if self.topology is None or (self.changing_topology and not np.array_equal(tri, self.topology)):
            time = Usd.TimeCode(frame) if self.changing_topology else Usd.TimeCode.Default()
            self.body.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(len(tri), 3, np.int32)), time)
            self.body.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(tri.ravel()), time)
            self.topology = tri
        self._set_points(self.body, vertices, frame)
        _, value, color = vertex_damage(sim, vertices)
        self.damage.Set(Vt.FloatArray.FromNumpy(value.astype(np.float32)), Usd.TimeCode(frame))
        self.color.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(color, np.float32)), Usd.TimeCode(frame))
        for wall, prim, moving in self.wall_prims:
            if moving:
                self._set_points(prim, self.walls.points(wall, sim.time), frame)
        self.last = frame
        self.stage.SetEndTimeCode(frame)

    def finish(self) -> list[Path]:
        """Write the stage with the frames so far under the temporary name and rename it; none: nothing."""
        if self.last is None:
            return []
        try:
            if not self.stage.GetRootLayer().Export(str(self.tmp)):
                raise ExportError(f"{self.path}: USD could not write the file")
            os.replace(self.tmp, self.path)
        finally:
            self.tmp.unlink(missing_ok=True)
        return [self.path]

    def abort(self) -> None:
        self.tmp.unlink(missing_ok=True)
