"""Dust temperature models behind one interface: ``semi-analytic``, ``mcrt-2d``, ``mcrt-3d``.

All three return a temperature array (n_species, n_r, n_theta, n_phi) [K] for the ray tracer,
which never knows which model produced it.

- ``semi-analytic``: T(cell) = max(T_mid(R_cyl), T_irr), the disc solver's midplane temperature at
  the cell's cylindrical radius R = r sin(theta) (log-log interpolation in R; the end values
  beyond the profile's range), vertically isothermal, the same for every species. Pure jnp:
  differentiable with respect to the profile (``jax.grad`` through ``profile.temperature``).
- ``mcrt-2d``: Monte Carlo radiative equilibrium on the azimuthally averaged (mass-conserving)
  density, the result broadcast over phi (axisymmetric heating, Hall et al. 2016 style).
- ``mcrt-3d``: Monte Carlo on the full 3D density.
MC temperatures are numpy arrays with no derivative: an image built on them is differentiable
with respect to density only (temperature held fixed, i.e. a stop-gradient).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..disc import DiscProfile
from ..grid import SphericalGrid
from .mcrt import MCConfig, MCResult, run_mcrt
from .sources import Star

__all__ = ["TEMPERATURE_MODELS", "TemperatureResult", "dust_temperature", "semi_analytic_temperature"]

TEMPERATURE_MODELS = ("semi-analytic", "mcrt-2d", "mcrt-3d")


@dataclasses.dataclass(frozen=True)
class TemperatureResult:
    """temperature (n_species, n_r, n_theta, n_phi) [K]; ``mc`` holds the Monte Carlo diagnostics."""

    temperature: object
    model: str
    mc: MCResult | None = None


def semi_analytic_temperature(grid: SphericalGrid, profile: DiscProfile, t_irr=0.0, n_species: int = 1):
    """T = max(T_mid(r sin theta), T_irr), vertically isothermal (jnp, differentiable)."""
    r_p = jnp.asarray(profile.r)
    T_p = jnp.asarray(profile.temperature)
    if r_p.ndim != 1:
        raise ValueError("profile: pass a single disc (index a batched DiscProfile first)")
    R = (grid.r_centres[:, None, None] * np.sin(grid.theta_centres)[None, :, None]
         * np.ones(grid.shape))
    # truncated radii have T = 0: the floor T_irr then applies there
    logT = jnp.log(jnp.maximum(T_p, 1e-30))
    T = jnp.exp(jnp.interp(jnp.log(jnp.asarray(R)), jnp.log(r_p), logT))
    T = jnp.where(T > 1e-20, T, 0.0)
    T = jnp.maximum(T, t_irr)
    return jnp.broadcast_to(T[None], (n_species,) + grid.shape)


def dust_temperature(model: str, grid: SphericalGrid, *, rho=None, opacities=None, star: Star | None = None,
                     profile: DiscProfile | None = None, t_irr: float = 0.0, n_packets: int = 1_000_000,
                     seed: int = 0, key=None, config: MCConfig = MCConfig(), **mc_kwargs) -> TemperatureResult:
    """Dust temperature for the ray tracer with one of ``TEMPERATURE_MODELS``.

    semi-analytic needs ``profile`` (and rho only for the number of species); the MC models need
    rho (n_species, n_r, n_theta, n_phi) [g cm^-3], opacities and a star; ``t_irr`` is then an
    isotropic external field entering through the outer boundary (and the floor of the
    semi-analytic model). Extra keyword arguments go to ``run_mcrt``.
    """
    if model not in TEMPERATURE_MODELS:
        raise ValueError(f"model must be one of {TEMPERATURE_MODELS}, got {model!r}")
    if model == "semi-analytic":
        if profile is None:
            raise ValueError("profile: the semi-analytic model needs the disc solver's DiscProfile")
        ns = 1 if rho is None else int(np.shape(rho)[0]) if np.ndim(rho) == 4 else 1
        return TemperatureResult(semi_analytic_temperature(grid, profile, t_irr, ns), model)
    if rho is None or opacities is None:
        raise ValueError("rho and opacities are needed for the Monte Carlo models")
    rho = np.asarray(rho, dtype=np.float64)
    if rho.ndim == 3:
        rho = rho[None]
    kw = dict(seed=seed, key=key, t_ext=float(t_irr), config=config, **mc_kwargs)
    if model == "mcrt-3d" or grid.shape[2] == 1:
        res = run_mcrt(grid, rho, opacities, star, n_packets, **kw)
        return TemperatureResult(res.temperature, model, res)
    # mcrt-2d: azimuthal mass-weighted average (volumes share the phi factor dphi)
    dphi = np.diff(grid.phi_walls)
    rho2 = np.sum(rho * dphi[None, None, None, :], axis=-1, keepdims=True) / dphi.sum()
    g2 = SphericalGrid(grid.r_walls, grid.theta_walls, np.array([grid.phi_walls[0], grid.phi_walls[-1]]), grid.mirror)
    res = run_mcrt(g2, rho2, opacities, star, n_packets, **kw)
    T = np.broadcast_to(res.temperature, rho.shape).copy()
    return TemperatureResult(T, model, res)
