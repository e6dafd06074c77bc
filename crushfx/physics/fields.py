"""Field allocation grouped by lifetime: every object's fields live in one SNode tree it can free.

Taichi's CPU backend holds at most 512 SNode trees per process; a field made with the plain ``ti.field(...,
shape)`` after a kernel ran opens a new tree that is never freed, so a process building many bodies (a test
session, a benchmark sweep, the window's reset) would run out. A :class:`FieldGroup` places its fields in one
``ti.FieldsBuilder`` tree and ``destroy()`` frees it.
"""

import weakref

import numpy as np
import taichi as ti
from taichi.lang.util import to_numpy_type

UNROLL = 32  # Taichi's default unrolling limit: compile-time loops longer than this warn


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


@ti.data_oriented
class _Layout:
    """A fixed list of 1-D or 0-D fields laid out in two host buffers, float64 for the real fields and int32 for the
    integer ones, with each field's slice of them as a (rows, components...) view (one row for a 0-D field), and the
    one kernel that copies between them: buffers -> fields (FieldWriter) or fields -> buffers (FieldReader)."""

    READS = False  # the copy's direction (a compile-time switch)

    def __init__(self, fields):
        self.fields = tuple(fields)
        layout, reals, ints = [], 0, 0
        for f in self.fields:
            shape = (f.n,) if isinstance(f, ti.MatrixField) and f.m == 1 else \
                (f.n, f.m) if isinstance(f, ti.MatrixField) else ()
            rows = f.shape[0] if f.shape else 0  # 0: a 0-D field
            size = max(rows, 1) * int(np.prod(shape, dtype=np.int64))
            is_real = f.dtype in (ti.f32, ti.f64)
            layout.append((reals if is_real else ints, rows, shape, is_real))
            reals, ints = (reals + size, ints) if is_real else (reals, ints + size)
        self.layout, self.n_reals, self.n_ints = tuple(layout), reals, ints
        self.rows = max([1] + [rows for _, rows, _, _ in layout])
        # the host buffers, reused by every write (the launch has read them when it returns), and each field's
        # slice of them as (rows, ...) views; taken once here: a field's shape or dtype is a query into Taichi
        self._reals = np.zeros(max(self.n_reals, 1), np.float64)
        self._ints = np.zeros(max(self.n_ints, 1), np.int32)
        self._views = [(self._reals if is_real else self._ints)[offset:offset + max(rows, 1) * int(np.prod(
            shape, dtype=np.int64))].reshape((max(rows, 1),) + shape) for offset, rows, shape, is_real in layout]

    @ti.kernel
    def _copy(self, reals: ti.types.ndarray(dtype=ti.f64, ndim=1), ints: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for i in range(self.rows):  # one loop: a task per field would cost a compile each
            # the fields in groups of UNROLL: Taichi warns of a compile-time loop longer than its unrolling limit
            for c in ti.static(range(0, len(self.fields), UNROLL)):
                for j in ti.static(range(c, min(c + UNROLL, len(self.fields)))):
                    self._row(j, i, reals, ints)

    @ti.func
    def _row(self, j: ti.template(), i, reals: ti.template(), ints: ti.template()):
        """Row i of field j to or from its slice of the buffers (a 0-D field's one value at i = 0)."""
        f = ti.static(self.fields[j])
        offset, rows, shape, is_real = ti.static(self.layout[j])
        width = ti.static(int(np.prod(shape, dtype=np.int64)))
        buf = ti.static(reals if is_real else ints)
        if ti.static(rows == 0):
            if i == 0:
                _move(f, None, buf, offset, shape, is_real, self.READS)
        elif i < rows:
            _move(f, i, buf, offset + i * width, shape, is_real, self.READS)


@ti.func
def _move(f: ti.template(), i: ti.template(), buf: ti.template(), at, shape: ti.template(), is_real: ti.template(),
          reads: ti.template()):
    """Every component of f's row i and buf from index ``at``: buf -> f cast to the field's type, or (``reads``)
    f -> buf cast to float64 or int32."""
    if ti.static(len(shape) == 0):
        if ti.static(reads):
            _store(buf, at, f[i], is_real)
        else:
            f[i] = ti.cast(buf[at], f.dtype)
    elif ti.static(len(shape) == 1):
        for a in ti.static(range(shape[0])):
            if ti.static(reads):
                _store(buf, at + a, f[i][a], is_real)
            else:
                f[i][a] = ti.cast(buf[at + a], f.dtype)
    else:
        for a, b in ti.static(ti.ndrange(shape[0], shape[1])):
            if ti.static(reads):
                _store(buf, at + a * shape[1] + b, f[i][a, b], is_real)
            else:
                f[i][a, b] = ti.cast(buf[at + a * shape[1] + b], f.dtype)


@ti.func
def _store(buf: ti.template(), at, value, is_real: ti.template()):
    if ti.static(is_real):
        buf[at] = ti.cast(value, ti.f64)
    else:
        buf[at] = ti.cast(value, ti.i32)


@ti.data_oriented
class FieldWriter(_Layout):
    """Writes a fixed list of 1-D (or 0-D) fields from numpy arrays in one kernel launch.

    Taichi compiles its ``from_numpy`` and ``fill`` kernels anew for every field (the field is a template
    argument), about 20 ms each, so a body's 30-60 uploads used to cost a second per build. A writer compiles
    one kernel for its whole list, on its first ``write``; later writes (a remesh, a live parameter change) reuse
    it. Build- and event-time only: never per step."""

    def write(self, values) -> None:
        """``values``: one entry per field, in order: an array of its first rows (the rest get 0), a pair
        (array, fill) for another fill value, or a number for the whole field. Values are rounded to a field's
        type in the kernel (float64 -> float32 as numpy's astype: to nearest)."""
        for view, value, (_, rows, _, _) in zip(self._views, values, self.layout, strict=True):
            array, fill = value if isinstance(value, tuple) else (value, 0)
            if rows == 0:  # a 0-D field: its one value (a vector's components, or a number for all of them)
                array = np.asarray(array)
                view[...] = array.reshape(view.shape) if array.size == view.size else array
            elif np.ndim(array):
                array = np.asarray(array)
                n = len(array)
                view[:n] = array.reshape((n,) + view.shape[1:])
                view[n:] = fill
            else:
                view[...] = array
        self._copy(self._reals, self._ints)


class Uploads:
    """A body's build-time writes, from every object that owns fields, sent as one :class:`FieldWriter` launch.

    Each writer compiles a kernel (about 0.1 s of CPU, most of it a fixed cost per kernel), and a body used to build
    one per object (model, state, walls, self-contact, hinges, xpbd's colouring): collecting their first writes
    here compiles one. ``add`` takes what ``FieldWriter.write`` takes; ``send`` writes everything added so far,
    in order, and must run before any kernel reads those fields (the solver sends at the end of its build, and
    before a phase that reads the body while it is built)."""

    _queued = weakref.WeakSet()  # the instances holding queued writes (a failed build's go with it)

    def __init__(self):
        self.fields, self.values = [], []

    @classmethod
    def pending(cls) -> int:
        """How many Uploads in this process hold writes not yet sent (tests: no kernel may run while one does)."""
        return len(cls._queued)

    def add(self, fields, values) -> None:
        fields, values = list(fields), list(values)
        if len(fields) != len(values):
            raise ValueError(f"Uploads.add: {len(fields)} fields, {len(values)} values")
        self.fields += fields
        self.values += values
        if self.fields:
            Uploads._queued.add(self)

    def send(self) -> None:
        fields, values = self.fields, self.values
        self.fields, self.values = [], []
        Uploads._queued.discard(self)
        if fields:
            FieldWriter(fields).write(values)


def write_fields(fields, values, uploads: Uploads | None, writer: FieldWriter | None = None) -> FieldWriter | None:
    """Write ``values`` into ``fields``: queued on ``uploads`` when given (a build), else at once through ``writer``
    (made when None). Returns the writer used, so its owner can keep it for later writes (None when queued)."""
    if uploads is not None:
        uploads.add(fields, values)
        return writer
    writer = writer if writer is not None else FieldWriter(fields)
    writer.write(values)
    return writer


@ti.data_oriented
class FieldReader(_Layout):
    """Reads a fixed list of 1-D (or 0-D) fields into numpy arrays in one kernel launch: what ``to_numpy`` does with
    a kernel compiled per field (about 50 ms of CPU each; a checkpoint of the can's state and self-contact is 61
    fields). The values come back exactly, in each field's numpy dtype (reals through float64, integers of at
    most 32 bits through int32). Save-time only: never per step."""

    READS = True

    def __init__(self, fields):
        super().__init__(fields)
        for f in self.fields:
            if f.dtype not in (ti.f32, ti.f64, ti.i32, ti.i16, ti.i8, ti.u16, ti.u8):
                raise TypeError(f"FieldReader: {f.dtype} fields are not read exactly through int32 or float64")
        self.dtypes = [np.dtype(to_numpy_type(f.dtype)) for f in self.fields]

    def read(self) -> list[np.ndarray]:
        """Each field's whole contents, shaped as its ``to_numpy()`` (new arrays)."""
        self._copy(self._reals, self._ints)
        return [view.reshape(f.shape + view.shape[1:]).astype(dtype) for f, view, dtype in
                zip(self.fields, self._views, self.dtypes, strict=True)]
