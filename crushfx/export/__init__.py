"""Mesh sequences out of a headless run, one exporter per format behind one small interface.

``open_exporter(directory, fmt, sim)`` checks the format against the scene and returns an :class:`Exporter`; the
headless loop calls ``add_frame(frame, sim)`` once per rendered frame, then ``finish()`` (also on Ctrl-C or a
blow-up: the file holds the frames so far) or ``abort()`` (an unexpected error: nothing is left behind).

- ``ply`` / ``obj`` / ``vtu``: one file per frame, ``DIR/frame_00000.ply`` ... (:mod:`crushfx.export.sequence`)
- ``usd`` / ``usda`` / ``usdc``: one time-sampled USD stage, ``DIR/<scene>.<ext>`` (:mod:`crushfx.export.usd`)
- ``pc2`` / ``mdd``: Blender / Houdini point caches, ``DIR/<scene>.<ext>`` plus the rest mesh ``DIR/<scene>.obj``
  in the same vertex order (:mod:`crushfx.export.pointcache`); scenes whose vertex count can change are refused.
"""

from pathlib import Path

from crushfx.export.base import Exporter, ExportError, scene_name

SEQUENCE_FORMATS = ("ply", "obj", "vtu")
USD_FORMATS = ("usd", "usda", "usdc")
POINT_CACHE_FORMATS = ("pc2", "mdd")
EXPORT_FORMATS = SEQUENCE_FORMATS + USD_FORMATS + POINT_CACHE_FORMATS


def open_exporter(directory, fmt: str, sim, start_frame: int = 0, name: str | None = None) -> Exporter:
    """The exporter of ``fmt`` writing under ``directory`` (created). ``name`` (default: the scene file's stem)
    names single-file exports. Raises ExportError (one line) when the format cannot hold this scene."""
    directory = Path(directory)
    name = name or scene_name(sim.cfg)
    if fmt in SEQUENCE_FORMATS:
        from crushfx.export.sequence import SequenceExporter

        exporter = SequenceExporter(directory, fmt)
    elif fmt in USD_FORMATS:
        from crushfx.export.usd import UsdExporter

        exporter = UsdExporter(directory / f"{name}.{fmt}", sim, start_frame)
    elif fmt in POINT_CACHE_FORMATS:
        from crushfx.export.pointcache import open_point_cache

        exporter = open_point_cache(directory / f"{name}.{fmt}", sim, start_frame)
    else:
        raise ExportError(f"--export-format {fmt}: unknown; use one of {', '.join(EXPORT_FORMATS)}")
    return exporter


__all__ = ["EXPORT_FORMATS", "ExportError", "Exporter", "open_exporter", "scene_name"]
