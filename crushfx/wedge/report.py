"""A wedge's outputs at ``DIR/``: ``wedge.csv``, ``contact_sheet.png`` and ``plots/<metric>_vs_<param>.png``.

Each is written under a temporary name and renamed into place."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crushfx.export.base import into_place
from crushfx.wedge import tomlw

METRIC_COLUMNS = ("crushed_height", "springback", "initial_height", "final_height", "max_strain", "yielded_springs",
                  "fractures", "self_intersections", "finite", "steps", "frames", "wall_seconds", "exit_code",
                  "message")
PLOTTED = ("crushed_height", "springback", "max_strain", "yielded_springs", "fractures", "self_intersections",
           "wall_seconds")


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, list | dict):
        return tomlw.value(v)
    return v


def write_csv(path: Path, rows: list[dict], param_keys: list[str]) -> Path:
    """One row per variant: id, status (ok / failed / not run), the parameters, then METRIC_COLUMNS."""
    columns = ["id", "status", *param_keys, *METRIC_COLUMNS]
    with into_place(path) as tmp, open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for row in rows:
            w.writerow({k: _cell(row.get(k)) for k in columns})
    return path


@dataclass(frozen=True)
class SheetLayout:
    """The contact sheet's grid: ``cols`` x ``rows`` cells of a ``tile_w`` x ``tile_h`` thumbnail over a label band
    of ``label_h`` pixels, ``pad`` pixels apart and around. Cell i (row-major) is the i-th variant of wedge.csv."""

    n: int
    cols: int
    tile_w: int
    tile_h: int
    label_h: int
    pad: int = 6

    @property
    def rows(self) -> int:
        return math.ceil(self.n / self.cols)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the sheet in pixels."""
        return (self.pad + self.cols * (self.tile_w + self.pad),
                self.pad + self.rows * (self.tile_h + self.label_h + self.pad))

    def tile_box(self, i: int) -> tuple[int, int, int, int]:
        """(left, top, right, bottom) of the i-th thumbnail; its label band lies right below it."""
        r, c = divmod(i, self.cols)
        x = self.pad + c * (self.tile_w + self.pad)
        y = self.pad + r * (self.tile_h + self.label_h + self.pad)
        return x, y, x + self.tile_w, y + self.tile_h


LINE_H = 13  # pixels per label line (Pillow's built-in bitmap font is 11 px high)
BACKGROUND = (24, 26, 30)
FAILED_TILE = (90, 20, 20)
NOT_RUN_TILE = (70, 72, 78)  # a variant an interrupted wedge had not run: grey, no picture


def sheet_layout(n: int, label_lines: int, aspect: float, tile_w: int = 192) -> SheetLayout:
    """A near-square grid for ``n`` tiles of width ``tile_w`` and height ``tile_w / aspect``."""
    cols = max(1, math.ceil(math.sqrt(n)))
    return SheetLayout(n, cols, tile_w, max(8, round(tile_w / aspect)), LINE_H * label_lines + 4)


def contact_sheet(path: Path, tiles: list[tuple[Path | None, list[str], bool]], tile_w: int = 192) -> SheetLayout:
    """A labelled grid: ``tiles`` is [(image or None, label lines, failed)], one per variant in order. A failed
    variant's tile is tinted red (or plain red when it left no image); a tile without an image that did not fail
    (not run yet) is grey. Returns the layout."""
    from PIL import Image, ImageDraw, ImageFont

    images = [Image.open(p).convert("RGB") if p is not None and p.is_file() else None for p, _, _ in tiles]
    first = next((im for im in images if im is not None), None)
    aspect = first.width / first.height if first is not None else 16 / 9
    layout = sheet_layout(len(tiles), max(len(lines) for _, lines, _ in tiles), aspect, tile_w)
    sheet = Image.new("RGB", layout.size, BACKGROUND)
    draw = ImageDraw.Draw(sheet)
    font = ImageFont.load_default()
    for i, ((_, lines, failed), image) in enumerate(zip(tiles, images, strict=True)):
        left, top, right, bottom = layout.tile_box(i)
        if image is None:
            thumb = Image.new("RGB", (layout.tile_w, layout.tile_h), FAILED_TILE if failed else NOT_RUN_TILE)
        else:
            thumb = image.resize((layout.tile_w, layout.tile_h), Image.Resampling.LANCZOS)
            if failed:
                thumb = Image.blend(thumb, Image.new("RGB", thumb.size, FAILED_TILE), 0.5)
        sheet.paste(thumb, (left, top))
        for j, line in enumerate(lines):
            draw.text((left + 2, bottom + 2 + j * LINE_H), line, fill=(255, 120, 120) if failed else (235, 235, 235),
                      font=font)
    with into_place(path) as tmp:
        sheet.save(tmp, format="PNG")
    return layout


def _numeric(v) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int | float) and math.isfinite(v):
        return float(v)
    return None


def plots(folder: Path, rows: list[dict], param_keys: list[str]) -> list[Path]:
    """``folder/<metric>_vs_<param>.png`` for every plotted metric that has a value and every numeric parameter that
    varies; failed variants are left out, and the folder's other plots of that form removed. Returns the written
    paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r.get("status") == "ok"]
    written = []
    for key in param_keys:
        xs = [_numeric(r.get(key)) for r in ok]
        if any(x is None for x in xs) or len(set(xs)) < 2:
            continue
        others = [k for k in param_keys if k != key]
        for metric in PLOTTED:
            ys = [_numeric(r.get(metric)) for r in ok]
            if any(y is None for y in ys):
                continue
            fig, ax = plt.subplots(figsize=(5, 3.5), dpi=100)
            groups: dict[tuple, list[int]] = {}
            for i, r in enumerate(ok):  # one line per combination of the other parameters
                groups.setdefault(tuple(tomlw.value(r.get(k)) for k in others), []).append(i)
            for combo, idx in groups.items():
                idx.sort(key=lambda i: xs[i])
                label = ", ".join(f"{k}={v}" for k, v in zip(others, combo, strict=True)) or None
                ax.plot(np.array(xs)[idx], np.array(ys)[idx], "o-", ms=4, label=label)
            ax.set_xlabel(key)
            ax.set_ylabel(metric)
            if min(xs) > 0 and max(xs) / min(xs) > 50:
                ax.set_xscale("log")
            if 1 < len(groups) <= 8:
                ax.legend(fontsize=7)
            ax.grid(alpha=0.3)
            fig.tight_layout()
            path = folder / f"{metric}_vs_{key}.png"
            with into_place(path) as tmp:
                fig.savefig(tmp, format="png")
            plt.close(fig)
            written.append(path)
    for old in folder.glob("*_vs_*.png"):  # an earlier wedge's into this folder: no longer what wedge.csv holds
        if old not in written:
            old.unlink()
    return written
