"""Parallel loops over a run-time count (live particles, cached pairs) on GPU backends: self-contact's loops and
fracture's per-substep ones (live triangles and particles).

Taichi 1.7 launches a parallel range-for whose bound is read at run time (a 0-D field's value) as a grid-stride loop
of ``GRID_STRIDE_THREADS`` threads however small the count, and one whose bound is known when the kernel compiles as
one thread per index. On lavapipe, with the 8-thread blocks that runtime.init picks there, a loop with a one-line
body over 2,000 live items of 3,000 cost 2.4 ms in the first form and 0.26 ms in the second. So the GPU forms loop
over the capacity of the fields (when it is at most GRID_STRIDE_THREADS) and skip the indices at or past the count:

    for i in range(span(self.n_live[None], n)):  # n: the fields' capacity (a Python int)
        if past(i, self.n_live[None]):
            continue

and the loops that make no atomic operation inside an inner loop take wider blocks back (``wide_block``). The
detection's grid walks and queries, whose inner loops over hash cells take slots by atomic counter, and fracture's
node loop, whose crack candidates take slots after divergent CSR loops, keep the narrow ones.
``python -m crushfx.bench backend`` (Vulkan on lavapipe, float32), against cf3d90f, two alternated runs each: the
can's step 128-142 -> 70-86 ms and its detection 230-233 -> 167-180 ms, metal_ball's step 109-111 -> 32-36 ms
(BENCHMARKS.md "Self-contact's GPU loops sized at compile time"); fracture's element, node, flow, clear, velocity
and wall loops: sheet_tear's step 11-16 -> 1.8-2.5 ms.

lavapipe runs a loop's body masked for every thread of its blocks, so a loop over the capacity pays for all of it:
the gap measurement's two pair loops (61,536 threads each on the can) with nothing to do cost 5 ms each over the
capacity, against 0.3 ms for both over their run-time count of 0; the response over the can's active pairs cost 10
ms over the capacity against 16 ms over the count. Keeping the run-time bound for the gap loops gave the same total
within the noise, so the rule is uniform.

On a CPU backend (``runtime.serial_ok()``) ``span`` is the count and ``past`` is False, both decided when the kernel
compiles: the loops are as they were, and so are their results (positions bit-identical after 12 frames of
can_crush, glass_pane, metal_ball).
"""

import taichi as ti

from crushfx import runtime

GRID_STRIDE_THREADS = 131072  # Taichi 1.7's SPIR-V launch of a range-for whose bound is read at run time


def bounded(capacity: int) -> bool:
    """Does a parallel loop over at most ``capacity`` indices launch one thread per index of the capacity? On GPU
    backends when that is no more than the grid-stride loop's threads."""
    return not runtime.serial_ok() and capacity <= GRID_STRIDE_THREADS


def wide_block() -> int | None:
    """``block_dim`` for a parallel loop that makes no atomic operation inside an inner loop of run-time trip count:
    runtime.WIDE_BLOCK where runtime.init narrowed every loop's blocks and found atomics in branches counting in
    wide ones (runtime.gpu_wide_block), else None (Taichi's default). A small kernel over 61,536 threads with a
    one-line body and nothing to do took 1.6 ms in blocks of 8 on lavapipe, 0.45 ms in blocks of 128."""
    return runtime.gpu_wide_block()


@ti.func
def span(count, capacity: ti.template()):
    """The range of a loop over ``count`` (run time) of at most ``capacity`` (a Python int) indices: the capacity,
    a constant of the kernel, where ``bounded``; else the count."""
    if ti.static(bounded(capacity)):
        return capacity
    else:
        return count


@ti.func
def past(i, count):
    """Is index i of a ``span`` loop at or past its count? False, a constant of the kernel, on a CPU backend."""
    if ti.static(not runtime.serial_ok()):
        return i >= count
    else:
        return False
