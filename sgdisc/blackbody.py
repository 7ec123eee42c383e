"""The Planck function and its temperature derivative, shared by the dust and radiative-transfer
stages. Works on numpy arrays (numpy out) and on JAX arrays or inside jit (jnp out)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const

__all__ = ["planck_nu", "dplanck_dT"]


def _xp(*args):
    return jnp if any(isinstance(a, jax.Array) or isinstance(a, jax.core.Tracer) for a in args) else np


def planck_nu(nu, T):
    """B_nu(T) = (2 h nu^3 / c^2) / (exp(h nu / k T) - 1) [erg s^-1 cm^-2 Hz^-1 sr^-1]; 0 for T <= 0."""
    xp = _xp(nu, T)
    T = xp.asarray(T)
    t_safe = xp.where(T > 0, T, 1.0)
    x = xp.minimum(const.H_PLANCK * nu / (const.K_B * t_safe), 700.0)
    b = 2.0 * const.H_PLANCK * nu**3 / const.C_LIGHT**2 / xp.expm1(x)
    return xp.where(T > 0, b, 0.0)


def dplanck_dT(nu, T):
    """dB_nu/dT = B_nu x e^x / ((e^x - 1) T), x = h nu / k T [erg s^-1 cm^-2 Hz^-1 sr^-1 K^-1]."""
    xp = _xp(nu, T)
    T = xp.asarray(T)
    x = xp.minimum(const.H_PLANCK * nu / (const.K_B * T), 700.0)
    return planck_nu(nu, T) * x / T / (-xp.expm1(-x))
