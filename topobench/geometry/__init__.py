"""Planar geometry: SE(2) poses and Sim(2) similarity transforms (pure numpy).

Conventions (DESIGN.md §6): a pose is ``(x, y, θ)``; ``a ⊕ b = (R_a t_b + t_a, θ_a + θ_b)``; tangent
vectors are ordered ``(u_x, u_y, φ)`` and perturb on the right, ``x ⊕ exp(ξ)`` (body frame).
"""

from topobench.geometry import se2, sim2
from topobench.geometry.sim2 import DegenerateAlignment, Sim2

__all__ = ["se2", "sim2", "Sim2", "DegenerateAlignment"]
