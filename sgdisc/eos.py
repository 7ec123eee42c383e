"""Equations of state: adiabatic index gamma(T) and mean molecular weight mu(T).

Two models:

- ``ideal``: fixed mu and gamma (Hall et al. 2016's independent re-implementation uses
  mu = 2.38, gamma = 5/3).
- ``h2he``: molecular hydrogen + helium (mass fractions X = 0.70, Y = 0.28; mu = 2.381) with
  the translational, rotational and vibrational degrees of freedom of H2 and a frozen 3:1
  ortho:para ratio (ortho-para conversion is slow compared with disc dynamical times;
  Boley et al. 2007, ApJ 656, L89). Per gram, with n_H2 = X/(2 m_H), n_He = Y/(4 m_H):

      c_v = k/m_H [ X/2 (3/2 + c_rot(T)/k + c_vib(T)/k) + Y/4 (3/2) ]
      gamma = 1 + (k / (mu m_H)) / c_v

  c_rot of each spin species from its rotational partition function
  z = sum_J g_J exp(-J(J+1) theta_rot/T) (para: even J, g = 2J+1; ortho: odd J, g = 3(2J+1)),
  c_rot/k = (<E^2> - <E>^2) / (k T)^2; theta_rot = 85.3 K (Herzberg 1950). Vibration as a
  harmonic oscillator, theta_vib = 5987 K (4161 cm^-1), c_vib/k = x^2 e^x / (e^x - 1)^2,
  x = theta_vib/T. gamma -> 5/3 below ~40 K, ~1.43 at 300-1000 K, ~1.42 at 1000 K.
  Dissociation (T >~ 2000 K) and ionisation are not included: above ~2000 K this EoS is
  an extrapolation. It stands in for the Stamatellos et al. (2007) table used by Forgan &
  Rice (2011), which is not available here.

``gamma`` is used both as the ratio of specific heats in the sound speed
cs^2 = gamma k T/(mu m_H) and in the thermal energy per unit mass cs^2/(gamma (gamma - 1)),
as in Hall et al. (2016).

The h2he model is tabulated once (numpy, at import) on a uniform grid in ln T and
interpolated linearly inside jit: the only cache in the solver.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from . import constants as const

__all__ = ["EquationOfState", "h2he_gamma_numpy", "THETA_ROT_H2", "THETA_VIB_H2"]

THETA_ROT_H2 = 85.3  # K, rotational temperature of H2 (B = 59.3 cm^-1)
THETA_VIB_H2 = 5987.0  # K, vibrational temperature of H2 (4161 cm^-1 x hc/k)
ORTHO_FRACTION = 0.75  # frozen 3:1 ortho:para

_LN_T_MIN = np.log(0.1)
_LN_T_MAX = np.log(1.0e7)
_N_TABLE = 4097


def _rotational_cv(t, odd: bool, n_j: int = 40):
    """c_rot/k per molecule of one spin species (numpy)."""
    j = np.arange(1 if odd else 0, 2 * n_j, 2, dtype=np.float64)
    e = j * (j + 1.0) * THETA_ROT_H2  # E_J / k [K]
    e = e - e[0]  # measure from the species' ground state (c_v is unchanged)
    g = 2.0 * j + 1.0
    x = e[None, :] / np.asarray(t, dtype=np.float64)[:, None]
    w = g[None, :] * np.exp(-x)
    z = w.sum(axis=1)
    mean = (w * x).sum(axis=1) / z
    mean2 = (w * x * x).sum(axis=1) / z
    return mean2 - mean**2


def _vibrational_cv(t):
    x = THETA_VIB_H2 / np.asarray(t, dtype=np.float64)
    with np.errstate(over="ignore"):
        ex = np.exp(-x)  # c = x^2 e^-x / (1 - e^-x)^2, stable for large x
        return np.where(x > 700.0, 0.0, x * x * ex / (1.0 - ex) ** 2)


def h2he_gamma_numpy(t, x_h: float = const.X_HYDROGEN, y_he: float = const.Y_HELIUM):
    """gamma(T) of the H2 + He mixture (numpy, for tables and tests)."""
    t = np.asarray(t, dtype=np.float64)
    flat = t.reshape(-1)
    c_rot = ORTHO_FRACTION * _rotational_cv(flat, odd=True) + (1 - ORTHO_FRACTION) * _rotational_cv(flat, odd=False)
    c_h2 = 1.5 + c_rot + _vibrational_cv(flat)
    cv = 0.5 * x_h * c_h2 + 0.25 * y_he * 1.5  # units of k/m_H per gram
    r_over_mu = 0.5 * x_h + 0.25 * y_he
    return (1.0 + r_over_mu / cv).reshape(t.shape)


_LN_T_TABLE = np.linspace(_LN_T_MIN, _LN_T_MAX, _N_TABLE)
_GAMMA_TABLE = h2he_gamma_numpy(np.exp(_LN_T_TABLE))
_MU_H2HE = 1.0 / (0.5 * const.X_HYDROGEN + 0.25 * const.Y_HELIUM)


def _interp_uniform(x, x0, dx, table):
    """Linear interpolation on a uniform grid, clamped at the ends (cheap inside jit)."""
    s = jnp.clip((x - x0) / dx, 0.0, table.shape[0] - 1.000001)
    i = jnp.floor(s).astype(jnp.int32)
    w = s - i
    return table[i] * (1.0 - w) + table[i + 1] * w


@dataclasses.dataclass(frozen=True)
class EquationOfState:
    """Static EoS choice: kind = 'ideal' (fixed gamma, mu) or 'h2he' (gamma(T), mu = 2.381)."""

    kind: str = "h2he"
    gamma: float = 5.0 / 3.0
    mu: float = const.MU_MOLECULAR

    def __post_init__(self):
        if self.kind not in ("ideal", "h2he"):
            raise ValueError(f"eos kind must be 'ideal' or 'h2he', got {self.kind!r}")
        if not (self.gamma > 1.0 and self.mu > 0.0):
            raise ValueError("eos needs gamma > 1 and mu > 0")

    @classmethod
    def ideal(cls, gamma: float = 5.0 / 3.0, mu: float = const.MU_MOLECULAR) -> "EquationOfState":
        return cls("ideal", gamma, mu)

    @classmethod
    def h2he(cls) -> "EquationOfState":
        return cls("h2he", 5.0 / 3.0, float(_MU_H2HE))

    def gamma_mu(self, ln_t):
        """(gamma, mu) at ln T [K]; jit-compatible."""
        ln_t = jnp.asarray(ln_t)
        if self.kind == "ideal":
            return jnp.full_like(ln_t, self.gamma), jnp.full_like(ln_t, self.mu)
        dx = (_LN_T_MAX - _LN_T_MIN) / (_N_TABLE - 1)
        g = _interp_uniform(ln_t, _LN_T_MIN, dx, jnp.asarray(_GAMMA_TABLE))
        return g, jnp.full_like(ln_t, self.mu)

    def sound_speed_sq(self, temperature):
        """Adiabatic sound speed squared cs^2 = gamma k T / (mu m_H) [cm^2 s^-2]."""
        g, mu = self.gamma_mu(jnp.log(temperature))
        return g * const.K_B * temperature / (mu * const.M_H)
