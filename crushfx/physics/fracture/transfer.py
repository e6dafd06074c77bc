"""Device -> host copies of a fracture event in a few kernel launches, not one per field.

A remesh reads the live state, the springs' rest lengths and plastic strains, and the event rows.
``field.to_numpy`` is one launch, a sync and a capacity-sized host array per field: about 0.3-0.4 ms each on the
shared 2-core machine (BENCHMARKS.md "Fracture"). Here up to ``BATCH`` fields go in one launch, each into a 2-D
float64 host array (rows, components) of the first ``count`` rows. (The way back, host -> device, is one
physics/fields.py FieldWriter launch per list of fields: phase.py ``_write``.)

Each distinct set of fields compiles its own kernel the first time it is used (they are template arguments), so
the fracture phase makes every call once when it is built (phase.py), not in the first cracking step.
"""

import numpy as np
import taichi as ti

from crushfx import runtime

BATCH = 4  # fields per launch


def _width(field) -> int:
    return field.n * field.m if isinstance(field, ti.MatrixField) else 1


def _kind(field) -> int:
    """0 scalar, 1 vector, 2 matrix field (for ti.static inside the kernels)."""
    return 0 if not isinstance(field, ti.MatrixField) else (1 if field.m == 1 else 2)


@ti.func
def _get(src: ti.template(), dst: ti.template(), count):
    """dst (rows, components) float64 rows [0, count) from src's first rows."""
    ti.loop_config(serialize=ti.static(runtime.serial_ok()))  # a CPU: no thread wake-ups; a GPU: parallel rows
    for i in range(count):
        if ti.static(_kind(src) == 1):
            for k in ti.static(range(src.n)):
                dst[i, k] = ti.cast(src[i][k], ti.f64)
        elif ti.static(_kind(src) == 2):
            for k in ti.static(range(src.n)):
                for m in ti.static(range(src.m)):
                    dst[i, k * src.m + m] = ti.cast(src[i][k, m], ti.f64)
        else:
            dst[i, 0] = ti.cast(src[i], ti.f64)


@ti.kernel
def _download(f0: ti.template(), a0: ti.types.ndarray(dtype=ti.f64, ndim=2), c0: ti.i32,
              f1: ti.template(), a1: ti.types.ndarray(dtype=ti.f64, ndim=2), c1: ti.i32,
              f2: ti.template(), a2: ti.types.ndarray(dtype=ti.f64, ndim=2), c2: ti.i32,
              f3: ti.template(), a3: ti.types.ndarray(dtype=ti.f64, ndim=2), c3: ti.i32):
    _get(f0, a0, c0)
    _get(f1, a1, c1)
    _get(f2, a2, c2)
    _get(f3, a3, c3)


def _chunks(items: list) -> list:
    """Groups of BATCH, the last padded by repeating its last item (an upload or download done twice is the same)."""
    out = [items[i:i + BATCH] for i in range(0, len(items), BATCH)]
    if out:
        out[-1] = out[-1] + [out[-1][-1]] * (BATCH - len(out[-1]))
    return out


def download(rows: list) -> list:
    """rows: (field, count): float64 host copies of each field's first ``count`` rows, shaped (count,) for a scalar
    field, (count, n) for a vector and (count, n, m) for a matrix field."""
    items, out = [], []
    for field, count in rows:
        a = np.zeros((max(count, 1), _width(field)))
        items.append((field, a, count))
        shape = (field.n,) if isinstance(field, ti.MatrixField) and field.m == 1 else (
            (field.n, field.m) if isinstance(field, ti.MatrixField) else ())
        out.append((a, count, shape))
    for chunk in _chunks(items):
        _download(*[v for item in chunk for v in item])
    return [a[:count].reshape((count,) + shape) for a, count, shape in out]
