"""physics/loops.py: a GPU form's loop over a run-time count visits exactly the indices below the count, whether it
runs over the fields' capacity (bounded) or over the count; on a CPU it is the plain loop over the count."""

import numpy as np
import pytest
import taichi as ti

from crushfx import runtime
from crushfx.physics import loops
from crushfx.physics.fields import FieldGroup


def _visits(capacity: int, counts) -> list[np.ndarray]:
    """For each count, how many times a span/past loop over a field of ``capacity`` entries visited each entry."""
    g = FieldGroup()
    hits, count = g.scalar(ti.i32, capacity), g.scalar(ti.i32)
    g.finalize()

    @ti.kernel
    def visit():
        for i in range(loops.span(count[None], capacity)):
            if loops.past(i, count[None]):
                continue
            hits[i] += 1

    out = []
    for n in counts:
        hits.fill(0)
        count[None] = n
        visit()
        out.append(hits.to_numpy())
    g.destroy()
    return out


@pytest.mark.parametrize("gpu_forms", [False, True])
@pytest.mark.parametrize("capacity", [1000, loops.GRID_STRIDE_THREADS + 8])
def test_span_loops_visit_each_index_below_the_count_once(monkeypatch, gpu_forms, capacity):
    if gpu_forms:  # the GPU forms, run on the CPU (as tests/test_backends.py does)
        monkeypatch.setattr(runtime, "serial_ok", lambda: False)
    assert loops.bounded(capacity) == (gpu_forms and capacity <= loops.GRID_STRIDE_THREADS)
    counts = (0, 1, capacity // 3, capacity - 1, capacity)
    for n, hits in zip(counts, _visits(capacity, counts), strict=True):
        assert np.all(hits[:n] == 1) and np.all(hits[n:] == 0), n


def test_wide_blocks_only_where_the_blocks_were_narrowed():
    """On the CPU nothing was narrowed: every loop keeps Taichi's default (block_dim None)."""
    assert runtime.gpu_block_dim() is None and loops.wide_block() is None


def test_the_branch_atomics_check_passes_where_atomics_count():
    """runtime's check for atomics in branches (integer and float adds, float minima) against numpy's sums and minima,
    on the CPU, where every atomic counts."""
    assert runtime._atomics_in_branches_ok(runtime.WIDE_BLOCK)
