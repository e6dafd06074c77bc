"""Mesh sequences out of a headless run, one exporter per format behind one small interface.

``open_exporter(directory, fmt, sim)`` checks the format against the scene and returns an :class:`Exporter`; the
headless loop calls ``add_frame(frame, sim)`` once per rendered frame, then ``finish()`` (also on Ctrl-C or a
blow-up: the file holds the frames so far) or ``abort()`` (an unexpected error: nothing is left behind).

- ``ply`` / ``obj`` / ``vtu``: one file per frame, ``DIR/frame_00000.ply`` ... (:mod:`crushfx.export.sequence`)
- ``usd`` / ``usda`` / ``usdc``: one time-sampled USD stage, ``DIR/<scene>.<ext>`` (:mod:`crushfx.export.usd`)
- ``pc2`` / ``mdd``: Blender / Houdini point caches, ``DIR/<scene>.<ext>`` plus the rest mesh ``DIR/<scene>.obj``
  in the same vertex order (:mod:`crushfx.export.pointcache`); scenes whose vertex count can change are refused.
"""

import re
from pathlib import Path

from crushfx.export.base import Exporter, ExportError, scene_name

SEQUENCE_FORMATS = ("ply", "obj", "vtu")
USD_FORMATS = ("usd", "usda", "usdc")
POINT_CACHE_FORMATS = ("pc2", "mdd")
EXPORT_FORMATS = SEQUENCE_FORMATS + USD_FORMATS + POINT_CACHE_FORMATS


def config_problem(formats, cfg) -> str | None:
    """Why one of ``formats`` cannot hold the scene of ``cfg`` (known before it is built: a point cache of a
    fracture scene), or None. The CLI and the wedge ask it up front; :func:`check_format` asks it of a built one."""
    from crushfx.export.pointcache import point_cache_problem

    for fmt in formats:
        if fmt in POINT_CACHE_FORMATS and (problem := point_cache_problem(fmt, cfg)) is not None:
            return problem
    return None


def check_format(fmt: str, sim) -> None:
    """ExportError (one line) when ``fmt`` is unknown or cannot hold this scene; nothing is created."""
    if fmt not in EXPORT_FORMATS:
        raise ExportError(f"--export-format {fmt}: unknown; use one of {', '.join(EXPORT_FORMATS)}")
    if (problem := config_problem((fmt,), sim.cfg)) is not None:
        raise ExportError(problem)


def written_by(path, directory, formats, name: str) -> str | None:
    """The format of ``formats`` that writes the file ``path`` when exporting into ``directory`` under the scene name
    ``name`` (``frame_00012.ply``, ``<name>.usda``, a point cache's ``<name>.obj`` rest mesh ...), else None."""
    path, directory = Path(path).resolve(), Path(directory).resolve()
    if path.parent != directory:
        return None
    for fmt in formats:
        if fmt in SEQUENCE_FORMATS and re.fullmatch(rf"frame_\d{{5,}}\.{fmt}", path.name):
            return fmt
        if path.name == f"{name}.{fmt}" or (fmt in POINT_CACHE_FORMATS and path.name == f"{name}.obj"):
            return fmt
    return None


def folder_in_the_way(directory, formats, name: str) -> tuple[str, str] | None:
    """(entry, format) for a folder inside ``directory`` on the path of a file the export of ``formats`` under the
    scene name ``name`` writes (found otherwise after every frame, unable to write it), else None."""
    directory = Path(directory)
    for entry in sorted(directory.iterdir()) if directory.is_dir() else ():
        if entry.is_dir() and (fmt := written_by(entry, directory, formats, name)) is not None:
            return entry.name, fmt
    return None


def open_exporter(directory, fmt: str, sim, start_frame: int = 0, name: str | None = None) -> Exporter:
    """The exporter of ``fmt`` writing under ``directory`` (created). ``name`` (default: the scene file's stem)
    names single-file exports. Raises ExportError (one line) when the format cannot hold this scene."""
    check_format(fmt, sim)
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
    return exporter


__all__ = ["EXPORT_FORMATS", "ExportError", "Exporter", "check_format", "config_problem",
           "folder_in_the_way", "open_exporter", "scene_name", "written_by"]
