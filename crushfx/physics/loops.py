"""Parallel loops over a run-time count (live particles, cached pairs) on GPU backends: self-contact's loops.

Taichi 1.7 launches a parallel range-for whose bound is read at run time (a 0-D field's value) as a grid-stride loop
of ``GRID_STRIDE_THREADS`` threads however small the count, and one whose bound is known when the kernel compiles as
one thread per index. On lavapipe, with the 8-thread blocks that runtime.init picks there, the first form cost 2.4
ms for 2,000 live indices of 3,000 and the second 0.26 ms (a one-line body). So the GPU forms loop over the
capacity of the fields (when it is at most GRID_STRIDE_THREADS) and skip the indices at or past the count:

    for i in range(span(self.n_live[None], n)):  # n: the fields' capacity (a Python int)
        if past(i, self.n_live[None]):
            continue

and the loops that make no atomic operation inside an inner loop take wider blocks back (``wide_block``). The
detection's grid walks and queries, whose inner loops over hash cells take slots by atomic counter, keep the
narrow ones. Measured on the can (float32, lavapipe, two alternated runs each): a step 154-178 -> 86-110 ms, a
detection 195-209 -> 121-153 ms; tests/_backend_probe.py (the Vulkan half of tests/test_backends.py) with empty
Taichi and Mesa caches 270 -> 224 s wall, 328 -> 252 s of CPU. (lavapipe runs a loop's body for every thread of its
blocks, masked, so a bounded loop pays for its whole capacity: a pair loop with nothing to do, 61,536 threads,
cost 5 ms against 0.3 ms over its count of 0; over the can's active pairs it cost 10 against 16 ms.)

On a CPU backend (``runtime.serial_ok()``) ``span`` is the count and ``past`` is False, compiled away: the loops
are as they were, and so are their results (positions bit-identical after 12 frames of can_crush, glass_pane,
metal_ball).
"""

import taichi as ti

from crushfx import runtime

GRID_STRIDE_THREADS = 65536  # Taichi 1.7's SPIR-V launch of a range-for whose bound is read at run time


def bounded(capacity: int) -> bool:
    """Does a parallel loop over at most ``capacity`` indices launch one thread per index of the capacity? On GPU
    backends when that is no more than the grid-stride loop's threads."""
    return not runtime.serial_ok() and capacity <= GRID_STRIDE_THREADS


def wide_block() -> int | None:
    """``block_dim`` for a parallel loop that makes no atomic operation inside an inner loop of run-time trip count:
    128 where runtime.init narrowed every loop's blocks and found atomics in branches counting in wide ones
    (runtime.gpu_wide_block), else None (the default). A loop's cost on lavapipe goes with its blocks: 61,536
    threads (a pair loop of the can) with nothing to do took 1.6 ms in blocks of 8, 0.45 ms in blocks of 128."""
    return runtime.gpu_wide_block()


@ti.func
def span(count, capacity: ti.template()):
    """The range of a loop over ``count`` (run time) of at most ``capacity`` (a Python int) indices."""
    out = count
    if ti.static(bounded(capacity)):
        out = capacity
    return out


@ti.func
def past(i, count):
    """Is index i of a ``span`` loop at or past its count (always False where the loop runs over the count)?"""
    out = False
    if ti.static(not runtime.serial_ok()):
        out = i >= count
    return out
