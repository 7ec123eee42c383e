"""Radiation sources for the Monte Carlo: a blackbody point star, an isotropic external field
entering through the outer boundary, and internal heating (e.g. the disc's own dissipation).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import constants as const
from .opacity import DustTables, planck_nu

__all__ = ["Star", "paper_star", "star_luminosity", "external_luminosity"]


@dataclasses.dataclass(frozen=True)
class Star:
    """Blackbody point source at the origin: radius [cm], effective temperature [K], mass [g]."""

    rstar_cm: float
    teff_k: float
    mstar_g: float = const.M_SUN

    def __post_init__(self):
        if not (np.isfinite(self.rstar_cm) and self.rstar_cm > 0):
            raise ValueError("rstar_cm must be positive")
        if not (np.isfinite(self.teff_k) and self.teff_k > 0):
            raise ValueError("teff_k must be positive")


def paper_star() -> Star:
    """Hall et al. (2016) default star: M = 1 Msun, R = 2.325 Rsun, T_eff = 4350 K."""
    return Star(2.325 * const.R_SUN, 4350.0, const.M_SUN)


def _bb_weights(tables: DustTables, T: float) -> np.ndarray:
    nu = np.asarray(tables.nu)
    return planck_nu(nu, T) * np.asarray(tables.dnu)


def star_luminosity(star: Star, tables: DustTables):
    """L = 4 pi R^2 * pi sum_f B_f(T_eff) dnu_f on the transport grid [erg/s], and the
    per-bin cumulative emission probability."""
    w = _bb_weights(tables, star.teff_k)
    L = 4 * np.pi * star.rstar_cm**2 * np.pi * w.sum()
    return L, np.cumsum(w) / w.sum()


def external_luminosity(t_ext: float, r_out: float, tables: DustTables):
    """Isotropic blackbody field at T_ext entering the sphere r_out: L = 4 pi r_out^2 pi sum B dnu."""
    w = _bb_weights(tables, t_ext)
    L = 4 * np.pi * r_out**2 * np.pi * w.sum()
    return L, np.cumsum(w) / max(w.sum(), 1e-300)
