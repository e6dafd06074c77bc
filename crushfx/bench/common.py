"""Shared helpers of the benchmarks: their argument parser, bodies from meshes, JSON/plot output under
recordings/bench/, text tables."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from crushfx.export.base import into_place

INTEGRATORS = ("symplectic_euler", "verlet", "implicit_euler", "xpbd")
OUT = Path("recordings/bench")
CONFIGS = Path(__file__).resolve().parents[2] / "configs"


def scene_files(parser, text: str, configs_only: bool = False, option: str = "--scenes",
                empty_ok: bool = False) -> list[Path]:
    """``--scenes``: a comma list, each a configs/ name (``can_crush``) or a scene file (``configs/can_crush.toml``).
    The first that is neither (or, with ``configs_only``, a file outside configs/), or an empty list unless
    ``empty_ok``, is ``parser.error`` naming ``option``: one line, exit 2."""
    paths = []
    for item in (s.strip() for s in text.split(",")):
        if not item:
            continue
        path = Path(item) if Path(item).is_file() else CONFIGS / f"{item.removesuffix('.toml')}.toml"
        if not path.is_file() or (configs_only and path.resolve().parent != CONFIGS):
            where = "a scene of configs/" if configs_only else "a configs/ name such as can_crush, or a .toml file"
            parser.error(f"{option}: no scene {item!r} ({where})")
        paths.append(path)
    if not paths and not empty_ok:
        parser.error(f"{option}: no scene given (a comma list of configs/ names or .toml files)")
    return paths


def integrators_list(text: str) -> str:
    """--integrators: a comma list of INTEGRATORS, no empty item (an argparse ``type``: checked before anything
    runs; the commands split it as it is)."""
    unknown = [name for name in text.split(",") if name not in INTEGRATORS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown integrator {unknown[0]!r} (a comma list of "
                                         f"{', '.join(INTEGRATORS)})")
    return text


def sim_from_mesh(cfg: dict, vertices, edges=None, triangles=None):
    import crushfx

    return crushfx.Simulation.from_mesh(vertices, triangles=triangles, edges=edges, config=cfg)


def save(name: str, data) -> Path:
    """recordings/bench/<name>.json, renamed into place when written."""
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    with into_place(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1))
    return path


def save_figure(fig, path: Path) -> Path:
    """A matplotlib figure as a PNG at ``path``, renamed into place when written."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with into_place(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def table(rows: list[dict], cols: list[str]) -> str:
    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    widths = [max(len(c), *(len(fmt(r.get(c, ""))) for r in rows)) for c in cols]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ["  ".join(fmt(r.get(c, "")).ljust(w) for c, w in zip(cols, widths, strict=True)) for r in rows]
    return "\n".join(lines)


# -- accuracy ---------------------------------------------------------------------------------------
