"""sgdisc: a differentiable JAX pipeline for self-gravitating protostellar discs.

Stages (one module each): ``disc`` (the Q = 2 steady disc), ``structure`` (3D density,
spirals), ``dust`` (grain sizes, Stokes numbers, opacities), ``rt`` (Monte Carlo radiative
equilibrium, ray tracing), ``observe`` (ALMA beam, noise, uv sampling, imaging).
"""

import jax

# float64 is needed for the root solve and for masses (Sigma spans > 10 decades).
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"

from .disc import (  # noqa: E402
    DiscPhysics,
    DiscProfile,
    SolverSettings,
    disc_mass,
    fragmentation_radius,
    fragments,
    mass_ratio,
    max_mdot,
    min_t_irr_to_stop_fragmentation,
    solve_disc,
    solve_disc_cgs,
    spiral_amplitude,
)

__all__ = [
    "DiscPhysics", "DiscProfile", "SolverSettings", "disc_mass", "fragmentation_radius", "fragments",
    "mass_ratio", "max_mdot", "min_t_irr_to_stop_fragmentation", "solve_disc", "solve_disc_cgs",
    "spiral_amplitude",
]
