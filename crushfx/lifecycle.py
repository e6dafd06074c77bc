"""What every simulation class shares: it owns a solver whose Taichi fields it frees on ``close()``."""


class OwnsSolver:
    """Mixin for the simulation classes: ``close()`` frees the solver's fields (also on leaving a ``with``)."""

    solver = None

    def close(self) -> None:
        """Free the Taichi fields of this simulation; it cannot be stepped afterwards."""
        if getattr(self, "solver", None) is not None:
            self.solver.destroy()
            self.solver = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    @property
    def n_particles(self) -> int:
        return self.arrays.n_particles
