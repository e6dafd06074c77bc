"""Variants: the resolved scene of each combination of parameters, its id, and its folder under the wedge.

A variant's id is a hash of its resolved config (the scene with every override applied), the frame count and the
export format: the same variant gets the same id whatever the order of ``--param`` or of the values, and an edit
to the scene that changes nothing (a comment) keeps the ids. ``DIR/<id>/`` appears only when the variant is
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

    def label(self) -> str:
        return ", ".join(f"{k}={tomlw.value(v)}" for k, v in self.params.items())


def _resolved_dict(cfg) -> dict:
    data = cfg.to_dict()
    mesh = Path(data["body"]["mesh"])
    if mesh.exists():  # a mesh file: absolute, so the scene reads the same from any folder
        data["body"]["mesh"] = str(mesh.resolve())
    return data


def variant_id(resolved: dict, frames: int, export_format: str | None) -> str:
    blob = json.dumps({"scene": resolved, "frames": frames, "export": export_format}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def resolve(scene: Path, base: list[str], rows: list[dict], params_text: dict, frames: int | None,
            export_format: str | None) -> tuple[list[Variant], int]:
    """Validate and resolve every row of parameters into a Variant (duplicates dropped, first kept).

    ``params_text``: key -> the ``--param`` text, for messages. Returns (variants, frames), frames defaulting to the
    scene's ``render.frames``. Raises SpecError naming the parameter or the variant (nothing is run or written)."""
    try:
        base_cfg = load_config(scene, base)
    except (ConfigError, MeshError) as exc:
        raise SpecError(str(exc)) from None
    frames = frames or base_cfg.render.frames
    if (problem := odd_size_problem("video.mp4", base_cfg.render)) is not None:
        raise SpecError(problem)
    if rows:
        for key, value in rows[0].items():  # each key alone first: a bad key names its --param
            try:
                load_config(scene, [*base, f"{key}={tomlw.value(value)}"])
            except ConfigError as exc:
                raise SpecError(f"--param {params_text[key]}: {exc}") from None
    variants, seen, meshes = [], set(), {}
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
        vid = variant_id(resolved, frames, export_format)
        if vid in seen:
            continue
        seen.add(vid)
        header = f"# wedge variant {vid} of {scene}\n" + "".join(f"# --set {o}\n" for o in overrides)
        variants.append(Variant(vid, dict(row), overrides, header + tomlw.dumps(resolved)))
    return variants, frames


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
    """Move a finished temporary folder into place: ``DIR/<id>`` when ok, else ``DIR/failed/<id>``."""
    final = out / vid if ok else out / FAILED / vid
    final.parent.mkdir(parents=True, exist_ok=True)
    if final.exists():  # --force, or an earlier failure of the same variant
        shutil.rmtree(final)
    tmp.rename(final)
    if ok and (out / FAILED / vid).exists():
        shutil.rmtree(out / FAILED / vid)
    return final
