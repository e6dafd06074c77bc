"""Writing plain TOML values and whole configs back as TOML text (the standard library only reads TOML).

``dumps(cfg.to_dict())`` gives a scene file that ``load_config`` reads back to an equal Config."""

from __future__ import annotations

import json
import math


def value(v) -> str:
    """One TOML value: bool, int, float (inf and nan included), str, list, or an inline table."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        text = repr(v)
        return text if any(c in text for c in ".en") else text + ".0"
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string: JSON's escapes are a subset of TOML's
    if isinstance(v, list | tuple):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _is_table_list(v) -> bool:
    return isinstance(v, list | tuple) and len(v) > 0 and all(isinstance(x, dict) for x in v)


def dumps(data: dict) -> str:
    """A document from nested dicts: scalars and lists first, then [tables] and [[arrays of tables]]."""
    lines: list[str] = []
    _table(data, [], lines)
    return "\n".join(lines).strip() + "\n"


def _table(data: dict, path: list[str], lines: list[str]) -> None:
    nested, tables = [], []
    for k, v in data.items():
        if _is_table_list(v):
            tables.append((k, v))
        elif isinstance(v, dict):
            nested.append((k, v))
        else:
            lines.append(f"{_key(k)} = {value(v)}")
    for k, v in nested:
        lines.extend(["", f"[{'.'.join(_key(p) for p in [*path, k])}]"])
        _table(v, [*path, k], lines)
    for k, items in tables:
        for item in items:
            lines.extend(["", f"[[{'.'.join(_key(p) for p in [*path, k])}]]"])
            _table(item, [*path, k], lines)
