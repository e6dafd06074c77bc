"""Field allocation grouped by lifetime: every object's fields live in one SNode tree it can free.

Taichi's CPU backend holds at most 512 SNode trees per process; a field made with the plain ``ti.field(...,
shape)`` after a kernel ran opens a new tree that is never freed, so a process building many bodies (a test
session, a benchmark sweep, the window's reset) would run out. A :class:`FieldGroup` places its fields in one
``ti.FieldsBuilder`` tree and ``destroy()`` frees it.
"""

import taichi as ti


class FieldGroup:
    """Collects fields, then ``finalize()`` allocates them together; ``destroy()`` frees them."""

    def __init__(self):
        self._builder = ti.FieldsBuilder()
        self._tree = None
        self._placed = 0

    def scalar(self, dtype, n=None):
        """A scalar field of n entries (``max(n, 1)``, never zero-size), or 0-D when n is None."""
        f = ti.field(dtype)
        self._place(f, n)
        return f

    def vector(self, dim: int, dtype, n=None):
        f = ti.Vector.field(dim, dtype)
        self._place(f, n)
        return f

    def matrix(self, rows: int, cols: int, dtype, n=None):
        f = ti.Matrix.field(rows, cols, dtype)
        self._place(f, n)
        return f

    def _place(self, f, n) -> None:
        if self._tree is not None:
            raise RuntimeError("FieldGroup: already finalized")
        self._placed += 1
        if n is None:
            self._builder.place(f)
        else:
            self._builder.dense(ti.i, max(int(n), 1)).place(f)

    def finalize(self) -> "FieldGroup":
        """Allocate the placed fields (a group with none allocates nothing)."""
        if self._placed:
            self._tree = self._builder.finalize()
        return self

    def destroy(self) -> None:
        if self._tree is not None:
            self._tree.destroy()
            self._tree = None
