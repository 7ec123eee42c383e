"""Rosseland mean gas + dust opacity of Bell & Lin (1994, ApJ 427, 987), Table 3.

kappa_i = kappa0_i rho^a_i T^b_i [cm^2 g^-1] in eight temperature regimes, joined where
consecutive laws cross. Everything is evaluated in log space (ln kappa is linear in ln rho and
ln T), so the kernel costs no exp/pow.

Regimes (index: law)
  1 ice grains                 2e-4      T^2
  2 evaporation of ice         2e16      T^-7
  3 metal grains               0.1       T^(1/2)
  4 evaporation of metals      2e81  rho T^-24
  5 molecules                  1e-8  rho^(2/3) T^3
  6 H- scattering              1e-36 rho^(1/3) T^10
  7 bound-free / free-free     1.5e20 rho T^(-5/2)
  8 electron scattering        0.348

The crossing temperature T_ij solves kappa_i = kappa_j:
  ln T_ij = (ln kappa0_i - ln kappa0_j + (a_i - a_j) ln rho) / (b_j - b_i).
At low density T_78 falls below T_67: the rising H- law then meets electron scattering first,
regime 7 has zero width and the join is at T_68 (the crossing of laws 6 and 8). Crossing
temperatures are made non-decreasing (a regime that would have negative width is skipped), so
the opacity is a single-valued function of (rho, T) for any input.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "REGIME_NAMES",
    "crossing_temperature_list",
    "log_opacity_from_bounds",
    "log_crossing_temperatures",
    "log_opacity",
    "opacity",
    "regime_index",
]

REGIME_NAMES = (
    "ice grains",
    "evaporation of ice",
    "metal grains",
    "evaporation of metals",
    "molecules",
    "H- scattering",
    "bound-free/free-free",
    "electron scattering",
)

# Bell & Lin (1994) Table 3 coefficients.
KAPPA0 = np.array([2e-4, 2e16, 0.1, 2e81, 1e-8, 1e-36, 1.5e20, 0.348])
RHO_EXP = np.array([0.0, 0.0, 0.0, 1.0, 2.0 / 3.0, 1.0 / 3.0, 1.0, 0.0])
T_EXP = np.array([2.0, -7.0, 0.5, -24.0, 3.0, 10.0, -2.5, 0.0])
LN_KAPPA0 = np.log(KAPPA0)


def _ln_cross(i: int, j: int, ln_rho):
    """ln T where law i (0-based) equals law j."""
    return (LN_KAPPA0[i] - LN_KAPPA0[j] + (RHO_EXP[i] - RHO_EXP[j]) * ln_rho) / (T_EXP[j] - T_EXP[i])


def crossing_temperature_list(ln_rho):
    """The seven regime boundaries ln T_b (between regime b and b+1), non-decreasing, as a tuple
    of arrays shaped like ln_rho (unstacked so that XLA fuses everything elementwise)."""
    ln_rho = jnp.asarray(ln_rho)
    zero = jnp.zeros_like(ln_rho)
    t = [_ln_cross(i, i + 1, ln_rho) + zero for i in range(7)]
    t68 = _ln_cross(5, 7, ln_rho)
    # Low density (T78 < T67): law 6 joins law 8 directly at T68; regime 7 has zero width.
    low = t[6] < t[5]
    t[5] = jnp.where(low, t68, t[5])
    t[6] = jnp.where(low, t68, t[6])
    for i in range(1, 7):  # a regime of negative width is skipped
        t[i] = jnp.maximum(t[i], t[i - 1])
    return tuple(t)


def log_crossing_temperatures(ln_rho):
    """The seven regime boundaries ln T_b, shape ln_rho.shape + (7,), non-decreasing."""
    return jnp.stack(crossing_temperature_list(ln_rho), axis=-1)


def log_opacity_from_bounds(ln_rho, ln_t, bounds, *, smooth_width: float = 0.0):
    """ln kappa given precomputed boundaries (tuple from ``crossing_temperature_list``).

    ln kappa = ln kappa_1 + sum_b s_b (ln kappa_{b+1} - ln kappa_b), s_b = H(ln T - ln T_b)
    (or a logistic step of width smooth_width in ln T); exact telescoping to the active law.
    """
    ln_rho = jnp.asarray(ln_rho)
    ln_t = jnp.asarray(ln_t)
    law = [LN_KAPPA0[i] + RHO_EXP[i] * ln_rho + T_EXP[i] * ln_t for i in range(8)]
    out = law[0]
    for b in range(7):
        if smooth_width > 0.0:
            out = out + jax.nn.sigmoid((ln_t - bounds[b]) / smooth_width) * (law[b + 1] - law[b])
        else:
            out = jnp.where(ln_t >= bounds[b], law[b + 1], out)
    return out


def regime_index(ln_rho, ln_t):
    """Bell & Lin regime (1..8) at (ln rho, ln T)."""
    ln_t = jnp.asarray(ln_t)
    idx = jnp.ones(jnp.broadcast_shapes(jnp.shape(ln_rho), ln_t.shape), dtype=jnp.int32)
    for b in crossing_temperature_list(ln_rho):
        idx = idx + (ln_t >= b).astype(jnp.int32)
    return idx


def log_opacity(ln_rho, ln_t, *, smooth_width: float = 0.0):
    """ln kappa_R(rho, T) [cm^2 g^-1] from ln rho [g cm^-3] and ln T [K].

    smooth_width = 0: the piecewise law (Bell & Lin 1994), continuous, kinks at the joins.
    smooth_width > 0: each join blended with a logistic step of that width in ln T;
    infinitely differentiable, close to the piecewise law away from the joins.
    """
    return log_opacity_from_bounds(ln_rho, ln_t, crossing_temperature_list(ln_rho), smooth_width=smooth_width)


def opacity(rho, temperature, *, smooth_width: float = 0.0):
    """Rosseland mean opacity kappa_R [cm^2 g^-1] at density rho [g cm^-3], temperature T [K]."""
    return jnp.exp(log_opacity(jnp.log(rho), jnp.log(temperature), smooth_width=smooth_width))


# Reference: T_12 = 10^(20/9) K = 166.8 K and T_23 = (2e17)^(2/15) K = 202.7 K, independent of rho.
T12_K = math.exp(_ln_cross(0, 1, 0.0))
T23_K = math.exp(_ln_cross(1, 2, 0.0))
