"""What every simulation class shares: it owns a solver whose Taichi fields it frees on ``close()``, and the checks
of the arguments its public methods take (bad input is one clear error naming the argument, never a silent
coercion or a traceback from deep inside numpy or Taichi)."""

import numbers

import numpy as np


class OwnsSolver:
    """Mixin for the simulation classes: ``close()`` frees the solver's fields (also on leaving a ``with``); using
    the simulation afterwards raises RuntimeError saying so."""

    _solver = None
    _closed = False

    def check_open(self) -> None:
        """RuntimeError once closed (the methods that read only host arrays call it: they would still answer)."""
        if self._closed:
            raise RuntimeError(f"this {type(self).__name__} is closed: close() (or the end of its with block) "
                               "freed its fields; build a new one")

    @property
    def solver(self):
        self.check_open()
        return self._solver

    @solver.setter
    def solver(self, solver) -> None:
        self._solver = solver

    def close(self) -> None:
        """Free the Taichi fields of this simulation; it cannot be stepped afterwards."""
        if self._solver is not None:
            self._solver.destroy()
            self._solver = None
        self._closed = True

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def n_particles(self) -> int:
        return self.arrays.n_particles


def describe(value) -> str:
    """A short, one-line account of ``value`` for an error message (an array by its type, dtype and shape)."""
    if isinstance(value, np.ndarray):
        if value.size > 4:
            return f"ndarray of shape {value.shape}, {value.dtype}"
    elif isinstance(value, list | tuple) and len(value) > 4:
        return f"{type(value).__name__} of {len(value)} items"
    return " ".join(repr(value).split())


def count(n, what: str) -> int:
    """``n`` as a count (an integer >= 0; bools and floats are refused rather than truncated), else ValueError."""
    if isinstance(n, bool | np.bool_) or not isinstance(n, numbers.Integral) or n < 0:
        raise ValueError(f"{what}: expected an integer >= 0, got {describe(n)}")
    return int(n)


def vector3(a, what: str) -> np.ndarray:
    """``a`` as a finite (3,) float64 vector of numbers (not strings or bools), else ValueError naming ``what``."""
    try:
        raw = np.asarray(a)
        v = raw.astype(np.float64) if raw.dtype.kind in "iuf" else None
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,):
        raise ValueError(f"{what}: expected 3 numbers, got {describe(a)}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what}: contains NaN or Inf: {v.tolist()}")
    return v


def particle_indices(idx, n: int) -> np.ndarray:
    """``idx`` (an index, a sequence or array of them, or np.nonzero's 1-tuple) as int64 particle indices in [0, n),
    flattened, else IndexError/ValueError."""
    if isinstance(idx, tuple) and len(idx) == 1 and isinstance(idx[0], np.ndarray):
        idx = idx[0]  # np.nonzero(mask) / np.where(mask) of a 1-d mask
    a = np.asarray(idx).reshape(-1)
    if a.size == 0:
        return a.astype(np.int64)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"indices: expected integer particle indices (np.nonzero(mask)[0] for a mask), got "
                         f"{a.dtype}")
    if a.min() < 0 or a.max() >= n:
        bad = int(a[(a < 0) | (a >= n)][0])
        raise IndexError(f"indices: particle index {bad} out of range [0, {n})")
    return a.astype(np.int64)
