"""Spatial grids shared by the structure and radiative-transfer stages.

Conventions (see docs/conventions.md):
- spherical polar (r, theta, phi), theta measured from the +z axis (disc midplane at
  theta = pi/2), phi from +x towards +y, right-handed;
- all lengths in cm;
- cell arrays have shape (n_r, n_theta, n_phi) in C order (r slowest in memory).
  RADMC-3D files list cells with r fastest; the RADMC-3D reader/writer
  (``sgdisc.radmc_io``) does the transposition;
- ``mirror=True`` means only the upper hemisphere 0 <= theta <= pi/2 is stored and the
  lower one is its reflection (RADMC-3D's equatorial mirror symmetry); cell volumes are
  those of the stored cells only, so a mass on the grid is 2 x sum(rho V).
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["SphericalGrid"]


@dataclasses.dataclass(frozen=True, eq=False)
class SphericalGrid:
    """Cell walls of a spherical-polar grid [cm, rad] (numpy float64, static)."""

    r_walls: np.ndarray
    theta_walls: np.ndarray
    phi_walls: np.ndarray
    mirror: bool = False

    def __post_init__(self):
        for name in ("r_walls", "theta_walls", "phi_walls"):
            w = np.asarray(getattr(self, name), dtype=np.float64)
            if w.ndim != 1 or w.size < 2 or not np.all(np.diff(w) > 0):
                raise ValueError(f"{name} must be a strictly increasing 1D array of >= 2 walls")
            object.__setattr__(self, name, w)
        if self.r_walls[0] <= 0:
            raise ValueError("r_walls must be positive")
        if self.theta_walls[0] < 0 or self.theta_walls[-1] > np.pi + 1e-12:
            raise ValueError("theta_walls must lie in [0, pi]")
        if self.mirror and self.theta_walls[-1] > np.pi / 2 + 1e-12:
            raise ValueError("mirror=True needs theta_walls within [0, pi/2]")
        if self.phi_walls[0] < -1e-12 or self.phi_walls[-1] > 2 * np.pi + 1e-12:
            raise ValueError("phi_walls must lie in [0, 2 pi]")

    # --- sizes ---
    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.r_walls.size - 1, self.theta_walls.size - 1, self.phi_walls.size - 1)

    @property
    def n_cells(self) -> int:
        n_r, n_t, n_p = self.shape
        return n_r * n_t * n_p

    # --- cell centres ---
    @property
    def r_centres(self) -> np.ndarray:
        """Geometric-mean radius of each radial shell [cm] (log-spaced grids)."""
        return np.sqrt(self.r_walls[1:] * self.r_walls[:-1])

    @property
    def theta_centres(self) -> np.ndarray:
        return 0.5 * (self.theta_walls[1:] + self.theta_walls[:-1])

    @property
    def phi_centres(self) -> np.ndarray:
        return 0.5 * (self.phi_walls[1:] + self.phi_walls[:-1])

    # --- volumes ---
    @property
    def volumes(self) -> np.ndarray:
        """Exact cell volumes (1/3) d(r^3) d(-cos theta) d(phi) [cm^3], shape (n_r, n_theta, n_phi)."""
        dr3 = np.diff(self.r_walls**3) / 3.0
        dmu = -np.diff(np.cos(self.theta_walls))
        dphi = np.diff(self.phi_walls)
        return dr3[:, None, None] * dmu[None, :, None] * dphi[None, None, :]

    @property
    def hemisphere_factor(self) -> float:
        """2 for a mirrored grid (mass on grid = 2 sum(rho V)), else 1."""
        return 2.0 if self.mirror else 1.0

    def mass(self, rho: np.ndarray) -> float:
        """Total mass [g] of a density field rho [g cm^-3] of shape (..., n_r, n_theta, n_phi)."""
        return self.hemisphere_factor * np.sum(np.asarray(rho) * self.volumes, axis=(-3, -2, -1))
