"""Colour ramps a person can read: the body's own colour at zero, through amber, to red at full scale."""

import taichi as ti

AMBER = ti.Vector([0.95, 0.65, 0.15])
RED = ti.Vector([0.85, 0.12, 0.10])


@ti.func
def strain_color(base, s):
    """Colour for a normalised plastic strain s (0: ``base``, 0.5: amber, >= 1: red)."""
    t = ti.math.clamp(s, 0.0, 1.0)
    c = base
    if t < 0.5:
        c = base + (AMBER - base) * (2.0 * t)
    else:
        c = AMBER + (RED - AMBER) * (2.0 * t - 1.0)
    return c
