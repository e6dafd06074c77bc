"""``--param KEY=SPEC`` parsing and the expansion of parameters into variants (no Taichi, no config loading).

A SPEC is a TOML list (``[40, 80, 120]``), a linear range ``start:stop:count`` (both ends included, like
``numpy.linspace``) or a log range ``log:start:stop:count``. With ``--mode random`` a range is ``start:stop`` or
``log:start:stop`` and each sample draws uniformly (log-uniformly) from it; a list draws one of its items.
Keys whose config field is an integer get integers (ranges rounded, duplicates dropped).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tomllib
import zlib
from dataclasses import dataclass
from enum import StrEnum
from typing import get_args, get_origin, get_type_hints

import numpy as np

from crushfx.config import _KEY_ALIASES, MAX_MAGNITUDE, Config


class Mode(StrEnum):
    PRODUCT = "product"  # every combination; the first parameter varies slowest
    ZIP = "zip"  # the i-th value of every parameter together; all lists the same length
    RANDOM = "random"  # --samples N draws, each parameter from its own seeded stream


class SpecError(ValueError):
    """A ``--param`` that cannot be parsed or expanded; the message names it."""


@dataclass(frozen=True)
class Param:
    """One varied key: ``values`` (a list, or a range's points), or ``low``/``high`` for a random range."""

    key: str
    text: str  # the SPEC as given, for messages
    values: tuple = ()
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False

    @property
    def is_range(self) -> bool:
        return self.low is not None


def key_type(key: str):
    """The annotated type of a dotted config key (``walls.1.friction`` -> float), or None for an unknown key."""
    tp = Config
    for part in key.split("."):
        if dataclasses.is_dataclass(tp):
            hints = get_type_hints(tp)
            name = _KEY_ALIASES.get(part, part)
            if name not in hints or name == "source":
                return None
            tp = hints[name]
        elif get_origin(tp) is tuple and part.isdigit():
            args = get_args(tp)  # tuple[WallConfig, ...] or Vec3 = tuple[float, float, float]
            if len(args) == 2 and args[1] is Ellipsis:
                tp = args[0]
            elif int(part) < len(args):
                tp = args[int(part)]
            else:
                return None
        else:
            return None
    return tp


def _number(text: str, what: str, spec: str):
    try:
        v = tomllib.loads(f"v = {text.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        v = None
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise SpecError(f"--param {spec}: {what} must be a number, got {text!r}")
    return v


def parse_param(text: str, mode: Mode) -> Param:
    """Parse ``KEY=SPEC`` (see the module docstring). Raises SpecError naming the parameter."""
    if "=" not in text:
        raise SpecError(f"--param {text!r}: expected KEY=SPEC")
    key, spec = (s.strip() for s in text.split("=", 1))
    if not key or any(not p for p in key.split(".")):
        raise SpecError(f"--param {text!r}: empty key")
    integer = key_type(key) is int
    if spec.startswith("["):
        try:
            values = tomllib.loads(f"v = {spec}")["v"]
        except tomllib.TOMLDecodeError as exc:
            raise SpecError(f"--param {text}: not a TOML list ({exc})") from None
        if not values:
            raise SpecError(f"--param {text}: the list is empty")
        return Param(key, text, values=tuple(values), integer=integer)
    parts = spec.split(":")
    log = parts[0].strip() == "log"
    parts = parts[1:] if log else parts
    want = 2 if mode is Mode.RANDOM else 3
    form = ("log:" if log else "") + ("start:stop" if want == 2 else "start:stop:count")
    if len(parts) != want:
        raise SpecError(f"--param {text}: expected a TOML list or a range {form}"
                        + (" (with --mode random a range has no count)" if mode is Mode.RANDOM else ""))
    start, stop = _number(parts[0], "start", text), _number(parts[1], "stop", text)
    if log and (start <= 0 or stop <= 0):
        raise SpecError(f"--param {text}: a log range needs start and stop > 0")
    if integer and max(abs(start), abs(stop)) > MAX_MAGNITUDE:  # every number of a scene is within it (config)
        raise SpecError(f"--param {text}: start and stop must be within +-{MAX_MAGNITUDE:g}")
    if mode is Mode.RANDOM:
        if start >= stop:
            raise SpecError(f"--param {text}: start must be below stop")
        if integer and math.ceil(start) > math.floor(stop):
            raise SpecError(f"--param {text}: {key} takes integers, and none lies from {start} to {stop}")
        return Param(key, text, low=float(start), high=float(stop), log=log, integer=integer)
    count = _number(parts[2], "count", text)
    if not isinstance(count, int) or count < 1:
        raise SpecError(f"--param {text}: count must be an integer >= 1, got {parts[2]!r}")
    points = np.geomspace(start, stop, count) if log else np.linspace(start, stop, count)
    if integer:
        values = tuple(dict.fromkeys(int(round(v)) for v in points))
    else:  # 12 digits: linspace's and geomspace's last bits (0.020000000000000004) are not the user's
        values = tuple(float(f"{v:.12g}") for v in points)
    return Param(key, text, values=values, integer=integer)


def _draw(p: Param, samples: int, seed: int) -> list:
    """``samples`` values of one parameter from its own stream (seeded by seed and key, so order does not matter)."""
    rng = np.random.default_rng([seed, zlib.crc32(p.key.encode())])
    if not p.is_range:
        return [p.values[i] for i in rng.integers(0, len(p.values), samples)]
    if p.log:
        drawn = np.exp(rng.uniform(math.log(p.low), math.log(p.high), samples))
    elif p.integer:
        drawn = rng.integers(math.ceil(p.low), math.floor(p.high) + 1, samples)
    else:
        drawn = rng.uniform(p.low, p.high, samples)
    return [int(round(v)) for v in drawn] if p.integer else [float(v) for v in drawn]


def expand(params: list[Param], mode: Mode, samples: int | None = None, seed: int | None = None) -> list[dict]:
    """The variants as ``{key: value}`` dicts, in a stable order (random: drawn with ``seed``, default 0). Raises
    SpecError."""
    keys = [p.key for p in params]
    for k in keys:
        if keys.count(k) > 1:
            raise SpecError(f"--param {k}: given twice")
    if mode is Mode.RANDOM:
        if samples is None or samples < 1:
            raise SpecError("--samples: --mode random needs --samples N >= 1")
        if seed is not None and seed < 0:
            raise SpecError(f"--seed: must be >= 0, got {seed}")
        columns = [_draw(p, samples, 0 if seed is None else seed) for p in params]
        return [dict(zip(keys, row, strict=True)) for row in zip(*columns, strict=True)]
    for option, value in (("--samples", samples), ("--seed", seed)):  # either would be ignored: said, not dropped
        if value is not None:
            raise SpecError(f"{option}: only with --mode random (the mode is {mode.value})")
    if mode is Mode.ZIP:
        lengths = {p.key: len(p.values) for p in params}
        if len(set(lengths.values())) > 1:
            raise SpecError("--mode zip: every --param needs the same number of values, got "
                            + ", ".join(f"{k}: {n}" for k, n in lengths.items()))
        return [dict(zip(keys, row, strict=True)) for row in zip(*(p.values for p in params), strict=True)]
    return [dict(zip(keys, row, strict=True)) for row in itertools.product(*(p.values for p in params))]
