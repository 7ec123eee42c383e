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


# ---------------------------------------------------------------------------------------------
# Grid choosers for discs (added by the structure stage; SphericalGrid itself is unchanged)
# ---------------------------------------------------------------------------------------------
__all__ += ["midplane_refined_psi_walls", "make_disc_grid", "choose_grid"]


def midplane_refined_psi_walls(n: int, psi_max: float, dpsi0: float) -> np.ndarray:
    """n + 1 walls in psi = pi/2 - theta from 0 to psi_max, the first cell dpsi0 wide and the
    widths growing geometrically (ratio q solved from dpsi0 (q^n - 1)/(q - 1) = psi_max);
    uniform when n dpsi0 >= psi_max."""
    if n < 1:
        raise ValueError("n_theta must be >= 1")
    if n * dpsi0 >= psi_max:
        return np.linspace(0.0, psi_max, n + 1)
    lo, hi = 1.0, 2.0
    while dpsi0 * (hi**n - 1) / (hi - 1) < psi_max:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if dpsi0 * (mid**n - 1) / (mid - 1) < psi_max:
            lo = mid
        else:
            hi = mid
    q = 0.5 * (lo + hi)
    widths = dpsi0 * q ** np.arange(n)
    walls = np.concatenate([[0.0], np.cumsum(widths)])
    return walls * (psi_max / walls[-1])


def make_disc_grid(r_in: float, r_out: float, *, n_r: int, n_theta: int, n_phi: int,
                   psi_max: float, dpsi0: float | None = None, mirror: bool = True) -> SphericalGrid:
    """A disc grid [cm]: log-spaced r walls r_in..r_out, theta walls refined towards the midplane
    (psi = pi/2 - theta from 0 to psi_max, first cell dpsi0; ``n_theta`` cells per hemisphere),
    uniform phi over 2 pi. ``mirror=True`` stores the upper hemisphere only."""
    if not (r_out > r_in > 0):
        raise ValueError("make_disc_grid: need 0 < r_in < r_out")
    if n_r < 1 or n_phi < 1:
        raise ValueError("n_r and n_phi must be >= 1")
    if not (0 < psi_max < np.pi / 2):
        raise ValueError("psi_max must lie in (0, pi/2)")
    dpsi0 = psi_max / n_theta if dpsi0 is None else dpsi0
    psi = midplane_refined_psi_walls(int(n_theta), float(psi_max), float(dpsi0))
    upper = np.pi / 2 - psi[::-1]
    theta = upper if mirror else np.concatenate([upper, np.pi / 2 + psi[1:]])
    r = np.geomspace(r_in, r_out, int(n_r) + 1)
    phi = np.linspace(0.0, 2 * np.pi, int(n_phi) + 1)
    return SphericalGrid(r, theta, phi, mirror=mirror)


def choose_grid(profile, *, m: float = 10.0, b: float = 0.38, cells_per_h: float = 4.0,
                n_h: float = 5.0, n_h_edge: float = 4.0, dlnr_max: float = 0.05, cells_per_arm_r: float = 8.0,
                cells_per_arm_phi: float = 12.0, min_phi: int = 32, growth: float = 1.15,
                beam_au: float | None = None, mirror: bool = True,
                max_cells: float = 5.0e6) -> SphericalGrid:
    """Pick a disc grid from the scene (one ``DiscProfile``, batch shape ()).

    Defaults (docs/structure.md): radii from r_in to r_edge sqrt(1 + (n_h_edge H_sg/R)^2), r_edge
    the last radius with Sigma > 0, so that the flared outer rim is inside up to 4 H_sg; vertical
    extent psi_max = n_h max(H_sg/R) (5 scale heights, capped at pi/2 - 0.05); first midplane
    cell (H_sg/R)_min / cells_per_h (4 cells per smallest scale height) growing by <= ``growth``
    per cell; Delta ln r = min(dlnr_max, 2 pi b / (m cells_per_arm_r)) (8 cells between arms
    along a radius, the arms being 2 pi b / m apart in ln r); n_phi = max(min_phi,
    cells_per_arm_phi m). With ``beam_au`` (FWHM at the source) cells at the outer edge are
    kept below beam/3 in r and phi. Raises ``ValueError`` if more than ``max_cells`` cells.
    """
    from . import constants as const

    r = np.asarray(profile.r, dtype=np.float64)
    if r.ndim != 1:
        raise ValueError("choose_grid needs a single disc (profile batch shape ())")
    sigma = np.asarray(profile.sigma, dtype=np.float64)
    hsg = np.asarray(profile.h_sg, dtype=np.float64)
    ok = (sigma > 0) & (hsg > 0)
    if not np.any(ok):
        raise ValueError("choose_grid: the profile has no radius with Sigma > 0")
    r_in = float(r[0])
    r_edge = float(r[np.nonzero(ok)[0][-1]])
    hr = hsg[ok] / r[ok]
    r_outer = r_edge * float(np.sqrt(1.0 + (n_h_edge * hr[-1]) ** 2))
    psi_max = float(min(n_h * hr.max(), np.pi / 2 - 0.05))
    dpsi0 = float(hr.min() / cells_per_h)
    if psi_max <= dpsi0:
        n_theta = 1
    else:
        n_theta = int(np.ceil(np.log1p(psi_max * (growth - 1) / dpsi0) / np.log(growth)))
    dlnr = dlnr_max
    if m and m > 0:
        dlnr = min(dlnr, 2 * np.pi * b / (m * cells_per_arm_r))
    n_phi = int(max(min_phi, np.ceil(cells_per_arm_phi * (m or 0))))
    if beam_au is not None:
        beam = float(beam_au) * const.AU
        dlnr = min(dlnr, beam / (3.0 * r_edge))
        n_phi = max(n_phi, int(np.ceil(2 * np.pi * r_edge / (beam / 3.0))))
    # r_edge (the truncation, a step in Sigma) is made a cell wall; the same spacing continues
    # out to r_outer
    n_r_disc = max(1, int(np.ceil(np.log(r_edge / r_in) / dlnr)))
    dlnr = np.log(r_edge / r_in) / n_r_disc
    n_r = n_r_disc + int(np.ceil(np.log(r_outer / r_edge) / dlnr - 1e-9))
    n_cells = n_r * n_theta * (1 if mirror else 2) * n_phi
    if n_cells > max_cells:
        raise ValueError(
            f"choose_grid: {n_r} x {n_theta} x {n_phi} = {n_cells:.3g} cells exceeds max_cells = "
            f"{max_cells:.3g}; lower cells_per_h / cells_per_arm_* or raise max_cells")
    g = make_disc_grid(r_in, r_in * np.exp(n_r * dlnr), n_r=n_r, n_theta=n_theta, n_phi=n_phi,
                       psi_max=psi_max, dpsi0=dpsi0, mirror=mirror)
    r_walls = r_in * np.exp(dlnr * np.arange(n_r + 1))
    r_walls[n_r_disc] = r_edge
    return SphericalGrid(r_walls, g.theta_walls, g.phi_walls, mirror=mirror)
