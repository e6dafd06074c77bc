"""Field allocation grouped by lifetime: every object's fields live in one SNode tree it can free.

Taichi's CPU backend holds at most 512 SNode trees per process; a field made with the plain ``ti.field(...,
shape)`` after a kernel ran opens a new tree that is never freed, so a process building many bodies (a test
session, a benchmark sweep, the window's reset) would run out. A :class:`FieldGroup` places its fields in one
``ti.FieldsBuilder`` tree and ``destroy()`` frees it.
"""

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type


class FieldGroup:
    """Collects fields, then ``finalize()`` allocates them together; ``destroy()`` frees them.

    Accounting (class-wide, for the soak test and ``sim.stats()``): ``FieldGroup.allocations`` counts the trees
    finalized in this process, ``FieldGroup.live_bytes`` the payload bytes of those not yet destroyed; ``nbytes``
    is this group's payload (entries x components x dtype size, Taichi's own padding not counted)."""

    allocations = 0
    live_bytes = 0

    def __init__(self):
        self._builder = None  # made at the first field: an unfinalized empty builder would block every kernel
        self._tree = None
        self.nbytes = 0

    def scalar(self, dtype, n=None):
        """A scalar field of n entries (``max(n, 1)``, never zero-size), or 0-D when n is None."""
        f = ti.field(dtype)
        self._place(f, n, dtype, 1)
        return f

    def vector(self, dim: int, dtype, n=None):
        f = ti.Vector.field(dim, dtype)
        self._place(f, n, dtype, dim)
        return f

    def matrix(self, rows: int, cols: int, dtype, n=None):
        f = ti.Matrix.field(rows, cols, dtype)
        self._place(f, n, dtype, rows * cols)
        return f

    def _place(self, f, n, dtype, components: int) -> None:
        if self._tree is not None:
            raise RuntimeError("FieldGroup: already finalized")
        if self._builder is None:
            self._builder = ti.FieldsBuilder()
        if n is None:
            self._builder.place(f)
        else:
            self._builder.dense(ti.i, max(int(n), 1)).place(f)
        self.nbytes += (1 if n is None else max(int(n), 1)) * components * np.dtype(to_numpy_type(dtype)).itemsize

    def finalize(self) -> "FieldGroup":
        """Allocate the placed fields (a group with none allocates nothing)."""
        if self._builder is not None:
            self._tree = self._builder.finalize()
            FieldGroup.allocations += 1
            FieldGroup.live_bytes += self.nbytes
        return self

    def destroy(self) -> None:
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None
            FieldGroup.live_bytes -= self.nbytes
