"""Host <-> device copies of a fracture event in a few kernel launches, not one per field.

A remesh moves about 20 arrays each way (state, springs, CSRs, element data, event rows). ``field.from_numpy`` /
``to_numpy`` is one launch, a sync and a capacity-sized host array per field: about 0.3-0.4 ms each on the shared
2-core machine, most of an event's cost (BENCHMARKS.md "Fracture"). Here up to ``BATCH`` fields go in one launch:
every array travels as a 2-D float64 host array (rows, components), converted in the kernel to the field's type;
an upload writes the rows of the array and ``fill`` into every slot past them (the same field contents as
physics/model.py ``fill_rows``, float64 -> float32 rounding included), a download reads the first ``count`` rows.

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
def _put(dst: ti.template(), src: ti.template(), count, fill):
    """dst rows [0, count) from src (rows, components) float64, the rest of dst = fill."""
    ti.loop_config(serialize=ti.static(runtime.serial_ok()))  # a CPU: no thread wake-ups; a GPU: parallel rows
    for i in range(dst.shape[0]):
        j = ti.min(i, count - 1)  # a row src has (count >= 1 or src is a one-row dummy): read, then kept or not
        j = ti.max(j, 0)
        keep = i < count
        if ti.static(_kind(dst) == 1):
            for k in ti.static(range(dst.n)):
                dst[i][k] = ti.cast(ti.select(keep, src[j, k], fill), dst.dtype)
        elif ti.static(_kind(dst) == 2):
            for k in ti.static(range(dst.n)):
                for m in ti.static(range(dst.m)):
                    dst[i][k, m] = ti.cast(ti.select(keep, src[j, k * dst.m + m], fill), dst.dtype)
        else:
            dst[i] = ti.cast(ti.select(keep, src[j, 0], fill), dst.dtype)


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
def _upload(f0: ti.template(), a0: ti.types.ndarray(dtype=ti.f64, ndim=2), c0: ti.i32, v0: ti.f64,
            f1: ti.template(), a1: ti.types.ndarray(dtype=ti.f64, ndim=2), c1: ti.i32, v1: ti.f64,
            f2: ti.template(), a2: ti.types.ndarray(dtype=ti.f64, ndim=2), c2: ti.i32, v2: ti.f64,
            f3: ti.template(), a3: ti.types.ndarray(dtype=ti.f64, ndim=2), c3: ti.i32, v3: ti.f64):
    _put(f0, a0, c0, v0)
    _put(f1, a1, c1, v1)
    _put(f2, a2, c2, v2)
    _put(f3, a3, c3, v3)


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


def upload(rows: list) -> None:
    """rows: (field, array, fill): each field's first len(array) rows from ``array`` (rows, ...) (any dtype; the
    components in the field's row-major order), ``fill`` in the rest. len(array) <= the field's size."""
    items = []
    for field, array, fill in rows:
        a = np.asarray(array)
        count = len(a)
        if count > field.shape[0]:
            raise ValueError(f"upload: {count} rows into a field of {field.shape[0]}")
        a = np.ascontiguousarray(a.reshape(count, -1), dtype=np.float64) if count else np.zeros((1, _width(field)))
        items.append((field, a, count, float(fill)))
    for chunk in _chunks(items):
        _upload(*[v for item in chunk for v in item])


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
