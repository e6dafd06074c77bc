"""O'Brien-Hodgins fracture (seed 001): triangle element stress (fem), crack detection and remeshing."""

from crushfx.physics.fracture.phase import Fracture, capacity, element_stability

__all__ = ["Fracture", "capacity", "element_stability"]
