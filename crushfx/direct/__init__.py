"""The direct mesh-deformation model (seed 000, Approach 2), chosen by ``model = "direct"`` in a scene."""

from crushfx.direct.simulation import DirectSimulation

__all__ = ["DirectSimulation"]
