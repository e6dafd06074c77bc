"""Variants: the resolved scene of each combination of parameters, its id, and its folder under the wedge.

A variant's id is a hash of its resolved config (the scene with every override applied), the frame count, the
export format and, other than the CPU, the backend (``--arch gpu`` computes other bits: not the CPU's results): the
same variant gets the same id whatever the order of ``--param`` or of the values, and an edit to the scene that
changes nothing (a comment) keeps the ids. ``DIR/<id>/`` appears only when the variant is
complete (written as ``DIR/.tmp-<id>`` and renamed); a failed one is kept in ``DIR/failed/<id>/`` for inspection
and is run again by the next wedge.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from crushfx.config import load_config, odd_size_problem
from crushfx.errors import ConfigError, MeshError
from crushfx.export import config_problem
from crushfx.wedge import tomlw
from crushfx.wedge.spec import SpecError

METRICS = "metrics.json"
SCENE = "scene.toml"
VIDEO = "video.mp4"
FAILED = "failed"


@dataclass(frozen=True)
class Variant:
    id: str  # 12 hex digits
    params: dict  # varied key -> value
    overrides: tuple[str, ...]  # every KEY=VALUE applied to the scene (--set first, then the params)
    scene_toml: str  # the resolved scene, a complete TOML document
    frames: int = 0  # frames it runs: --frames, else its own render.frames (a varied one too)

    def label(self) -> str:
        return ", ".join(f"{k}={tomlw.value(v)}" for k, v in self.params.items())


def _resolved_dict(cfg) -> dict:
    data = cfg.to_dict()
    mesh = Path(data["body"]["mesh"])
    if mesh.exists():  # a mesh file: absolute, so the scene reads the same from any folder
        data["body"]["mesh"] = str(mesh.resolve())
    return data


def variant_id(resolved: dict, frames: int, export_format: str | None, arch: str = "cpu") -> str:
    ran = {"scene": resolved, "frames": frames, "export": export_format}
    if arch != "cpu":  # the CPU's ids as before the backend counted
        ran["arch"] = arch
    return hashlib.sha256(json.dumps(ran, sort_keys=True).encode()).hexdigest()[:12]


def resolve(scene: Path, base: list[str], rows: list[dict], params_text: dict, frames: int | None,
            export_format: str | None, arch: str = "cpu") -> tuple[list[Variant], int]:
    """Validate and resolve every row of parameters into a Variant (duplicates dropped, first kept).

    ``params_text``: key -> the ``--param`` text, for messages. Returns (variants, frames), frames (``--frames``)
    defaulting to the scene's ``render.frames`` (a variant of a varied render.frames runs its own). Raises
    SpecError naming the parameter or the variant (nothing is run or written)."""
    try:
        base_cfg = load_config(scene, base)
    except (ConfigError, MeshError) as exc:
        raise SpecError(str(exc)) from None
    if frames and "render.frames" in params_text:
        raise SpecError(f"--param {params_text['render.frames']}: --frames {frames} sets every variant's frame "
                        "count; leave one of them out")
    if (problem := odd_size_problem("video.mp4", base_cfg.render)) is not None:
        raise SpecError(problem)
    meshes = {}
    if not any(key.startswith("body.") for key in params_text) and (
            problem := _body_problem(base_cfg, meshes)) is not None:  # the scene's own body: no parameter's fault
        raise SpecError(problem)
    if rows:
        for key, value in rows[0].items():  # each key alone first: a bad key names its --param
            try:
                load_config(scene, [*base, f"{key}={tomlw.value(value)}"])
            except ConfigError as exc:
                text = str(exc).removeprefix(f"--set {key}: ")  # an item the scene lacks, as --set words it
                raise SpecError(f"--param {params_text[key]}: {text}") from None
    variants, seen = [], set()
    for row in rows:
        overrides = (*base, *(f"{k}={tomlw.value(v)}" for k, v in row.items()))
        try:
            cfg = load_config(scene, list(overrides))
        except ConfigError as exc:
            label = ", ".join(f"{k}={tomlw.value(v)}" for k, v in row.items())
            raise SpecError(f"--param: the variant {label}: {exc}") from None
        if (problem := odd_size_problem("video.mp4", cfg.render) or _body_problem(cfg, meshes)
                or config_problem((export_format,) if export_format else (), cfg)) is not None:  # as main.py
            label = ", ".join(f"{k}={tomlw.value(v)}" for k, v in row.items())
            raise SpecError(f"--param: the variant {label}: {problem}" if row else problem)
        resolved = _resolved_dict(cfg)
        runs = frames or cfg.render.frames
        vid = variant_id(resolved, runs, export_format, arch)
        if vid in seen:
            continue
        seen.add(vid)
        header = f"# wedge variant {vid} of {scene}\n" + "".join(f"# --set {o}\n" for o in overrides)
        variants.append(Variant(vid, dict(row), overrides, header + tomlw.dumps(resolved), runs))
    return variants, frames or base_cfg.render.frames


def _body_problem(cfg, checked: dict) -> str | None:
    """Why the body of ``cfg`` cannot be built (a mesh file missing, unreadable or not a mesh, bad procedural
    params), or None; each distinct body section is read once (``checked`` remembers the answers)."""
    key = repr(cfg.body)
    if key not in checked:
        from crushfx.builder import load_surface

        try:
            load_surface(cfg)
            checked[key] = None
        except MeshError as exc:
            checked[key] = str(exc)
    return checked[key]


def is_complete(out: Path, vid: str) -> bool:
    return (out / vid / METRICS).is_file()


def read_metrics(folder: Path) -> dict:
    try:
        return json.loads((folder / METRICS).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def place(tmp: Path, out: Path, vid: str, ok: bool) -> Path:
    """Move a finished temporary folder into place: ``DIR/<id>`` when ok, else ``DIR/failed/<id>``; the other of the
    two goes (a failed ``--force`` rerun of a complete variant leaves it failed, not complete with the old
    results beside the failure)."""
    final, other = (out / vid, out / FAILED / vid) if ok else (out / FAILED / vid, out / vid)
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.exists():  # --force, or an earlier failure of the same variant
        shutil.rmtree(final)
    tmp.rename(final)
    if other.exists():
        shutil.rmtree(other)
    return final
