"""Taichi side of CrushFX: body fields, forces, integrators, constraints, colliders, the solver."""
