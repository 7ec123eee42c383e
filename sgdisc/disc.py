"""The quasi-steady Q = 2 self-gravitating disc (Hall et al. 2016 §2.1; Clarke 2009).

(Solver under construction: this module currently defines the result type.)
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

# --- per-radius status codes (DiscProfile.status) ---
STATUS_OK = 0  # self-gravitating, Q = Q_target, alpha <= alpha_crit
STATUS_FRAGMENTING = 1  # the first radius (from inside) where alpha > alpha_crit
STATUS_TRUNCATED = 2  # outside the fragmentation radius: Sigma = 0
STATUS_IRRADIATED = 3  # T would fall below T_irr: alpha_grav = 0, alpha = alpha_visc, Q > Q_target
STATUS_NO_ROOT = 4  # no Sigma gives the imposed Mdot in the search range: all fields 0
STATUS_NAMES = {
    STATUS_OK: "ok",
    STATUS_FRAGMENTING: "fragmenting",
    STATUS_TRUNCATED: "truncated",
    STATUS_IRRADIATED: "irradiation-dominated",
    STATUS_NO_ROOT: "no-root",
}

_PROFILE_FIELDS = (
    "r", "omega", "sigma", "cs", "temperature", "gamma", "mu", "h", "h_sg", "rho0",
    "kappa", "tau", "cooling", "t_cool", "beta", "alpha_grav", "alpha", "toomre_q",
    "regime", "status",
)
_PROFILE_SCALARS = ("mdot", "mstar", "t_irr", "r_in", "r_out", "alpha_visc", "alpha_crit")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class DiscProfile:
    """The steady disc at each radius, cgs. Radial fields have shape (..., n_radii); the
    leading axes are the broadcast parameter shape. Scalars (mdot, mstar, ...) have shape (...).

    r [cm], omega [s^-1], sigma [g cm^-2], cs [cm s^-1] (adiabatic sound speed,
    cs^2 = gamma k T / (mu m_H)), temperature [K] (midplane), gamma, mu, h = cs/Omega [cm],
    h_sg = cs^2/(pi G Sigma) [cm] (self-gravitating sech^2 scale height), rho0 = Sigma/(2 h_sg)
    [g cm^-3] (midplane density of rho0 sech^2(z/h_sg), which integrates to Sigma exactly),
    kappa [cm^2 g^-1] (Bell & Lin 1994 Rosseland mean at rho0, T), tau (preset-dependent:
    kappa Sigma/2 for 'physical', kappa Sigma for 'hall2016'), cooling Lambda [erg cm^-2 s^-1]
    (both faces), t_cool [s], beta = t_cool Omega, alpha_grav, alpha (total), toomre_q,
    regime (Bell & Lin regime index 1..8), status (STATUS_* code).
    Fields are 0 where status is TRUNCATED or NO_ROOT (r, omega, status, toomre_q excepted).
    """

    r: jax.Array
    omega: jax.Array
    sigma: jax.Array
    cs: jax.Array
    temperature: jax.Array
    gamma: jax.Array
    mu: jax.Array
    h: jax.Array
    h_sg: jax.Array
    rho0: jax.Array
    kappa: jax.Array
    tau: jax.Array
    cooling: jax.Array
    t_cool: jax.Array
    beta: jax.Array
    alpha_grav: jax.Array
    alpha: jax.Array
    toomre_q: jax.Array
    regime: jax.Array
    status: jax.Array
    mdot: jax.Array
    mstar: jax.Array
    t_irr: jax.Array
    r_in: jax.Array
    r_out: jax.Array
    alpha_visc: jax.Array
    alpha_crit: jax.Array

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.r.shape[:-1])

    @property
    def n_radii(self) -> int:
        return int(self.r.shape[-1])

    def __getitem__(self, idx) -> "DiscProfile":
        """Index the batch axes: ``profile[i, j]`` is one disc."""
        if not isinstance(idx, tuple):
            idx = (idx,)
        out = {}
        for f in _PROFILE_FIELDS:
            out[f] = getattr(self, f)[idx]
        for f in _PROFILE_SCALARS:
            out[f] = getattr(self, f)[idx]
        return DiscProfile(**out)


def spiral_amplitude(profile: DiscProfile) -> jax.Array:
    """Relative spiral amplitude <dSigma>/Sigma = alpha_grav^(1/2) (Cossins et al. 2009; Hall et al. 2016 Eq. 6)."""
    return jnp.sqrt(jnp.maximum(profile.alpha_grav, 0.0))
