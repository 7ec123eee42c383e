"""The quasi-steady Q = 2 self-gravitating disc (Hall et al. 2016 §2.1; Clarke 2009;
Forgan & Rice 2011), solved per radius, vectorised over radii and parameter batches.

At radius r with Omega = (G M*/r^3)^(1/2) the unknown is the midplane temperature T (equivalently
Sigma, since imposing Toomre Q fixes Sigma(T) monotonically):

    cs^2 = gamma k T / (mu m_H)                    adiabatic sound speed (EoS gives gamma, mu)
    Sigma = cs Omega / (pi G Q)                    Toomre Q imposed (Q = 2)
    h = cs/Omega,  h_sg = cs^2/(pi G Sigma) = Q h  self-gravitating (sech^2) scale height
    rho0 = Sigma / (2 h_sg)                        midplane of rho0 sech^2(z/h_sg): integrates to Sigma
    kappa = kappa_BL94(rho0, T)                    Bell & Lin (1994) Rosseland mean
    tau  = kappa Sigma / 2     ('physical': midplane to surface)
           kappa Sigma         ('hall2016')
    Lambda = 8 sigma (T^4 - T_irr^4) / (3 tau + 1/tau)   ('physical'; both faces; -> 8 sigma T^4 tau thin)
           = sigma (T^4 - T_irr^4) / (tau + 1/tau)       ('hall2016', the published code)
    t_cool = Sigma cs^2 / (gamma (gamma-1) Lambda)       ('physical': thermal energy per area / Lambda)
           = cs^2 / (gamma (gamma-1) Lambda)             ('hall2016': no Sigma, dimensionally [s cm^2 g^-1])
    beta = t_cool Omega;  alpha_grav = 4 / (9 gamma (gamma-1) beta)    (Gammie 2001)
    alpha = alpha_grav + alpha_visc   (hall2016: max(alpha_grav + alpha_visc, 0.01))
    Mdot(T) = 3 pi alpha cs^2 Sigma / Omega

The solution is the largest-Sigma (largest-T) root of ln Mdot(T) = ln Mdot_imposed: a
bracketing scan on a ln T grid (with the Bell & Lin regime boundaries added as nodes, since
rho0 = Omega^2/(2 pi G Q^2) does not depend on T at fixed r) from the top down, then
bisection. Where no root exists above T_irr the disc sits at T = T_irr, cs set by T_irr: if
alpha_visc alone carries Mdot with Q >= Q_target it is irradiation-dominated (alpha_grav = 0,
Sigma = Mdot Omega / (3 pi alpha_visc cs^2)); otherwise it is self-gravitating at T_irr (Kratter &
Murray-Clay 2011): Sigma = cs Omega/(pi G Q), alpha = Mdot Omega/(3 pi cs^2 Sigma) > alpha_visc, the
T -> T_irr+ limit of the root (status ok). Where alpha exceeds
alpha_crit the disc fragments; it is truncated at the first fragmenting radius (Sigma = 0
outside), as in Hall et al. (2016). Gradients through the root by implicit differentiation
(``jax.custom_jvp``): dT*/dtheta = -(dF/dtheta)/(dF/dT).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const
from . import units as _units
from .bell_lin_opacity import (
    LN_KAPPA0, RHO_EXP, T_EXP, crossing_temperature_list, log_opacity, log_opacity_from_bounds,
)
from .eos import EquationOfState

# --- per-radius status codes (DiscProfile.status) ---
STATUS_OK = 0  # self-gravitating, Q = Q_target, alpha <= alpha_crit (T > T_irr, or T = T_irr with alpha_grav > 0)
STATUS_FRAGMENTING = 1  # the first radius (from inside) where alpha > alpha_crit
STATUS_TRUNCATED = 2  # outside the fragmentation radius: Sigma = 0
STATUS_IRRADIATED = 3  # T would fall below T_irr and alpha_visc carries Mdot: alpha_grav = 0, T = T_irr, Q >= Q_target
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


# ---------------------------------------------------------------------------------------------
# Parameters
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DiscPhysics:
    """Static model choices (they change the compiled program). Presets: ``physical()``, ``hall2016()``.

    cooling: 'physical' (dimensionally correct t_cool, tau = kappa Sigma/2, 8 sigma/(3 tau + 1/tau))
             or 'hall2016' (the published code's beta, tau = kappa Sigma, sigma/(tau + 1/tau)).
    alpha_floor: alpha = max(alpha_grav + alpha_visc, alpha_floor).
    fragmentation_alpha: 'grav' (alpha_grav > alpha_crit) or 'total' (alpha > alpha_crit).
    opacity_smooth_width: 0 for the piecewise Bell & Lin law, > 0 for a smooth join (in ln T).
    """

    name: str = "physical"
    cooling: str = "physical"
    eos: EquationOfState = EquationOfState.h2he()
    q_toomre: float = 2.0
    alpha_crit: float = 0.1
    alpha_floor: float = 0.0
    fragmentation_alpha: str = "grav"
    opacity_smooth_width: float = 0.0

    def __post_init__(self):
        if self.cooling not in ("physical", "hall2016"):
            raise ValueError(f"cooling must be 'physical' or 'hall2016', got {self.cooling!r}")
        if self.fragmentation_alpha not in ("grav", "total"):
            raise ValueError("fragmentation_alpha must be 'grav' or 'total'")
        if not self.q_toomre > 0 or not self.alpha_crit > 0:
            raise ValueError("q_toomre and alpha_crit must be positive")

    @classmethod
    def physical(cls, **kw) -> "DiscPhysics":
        """Dimensionally correct cooling time, H2+He EoS; fragmentation where alpha_grav > 0.1."""
        return cls(**{"name": "physical", **kw})

    @classmethod
    def hall2016(cls, **kw) -> "DiscPhysics":
        """The published method (Forgan's grid code / TORUS 'cassandra' geometry used by Hall et al. 2016):
        beta without the factor Sigma, tau = kappa Sigma, Lambda = sigma dT^4/(tau + 1/tau), mu = 2.38,
        gamma = 5/3, alpha = max(alpha_grav + 0.01, 0.01), fragmentation where the total alpha > 0.1."""
        base = dict(
            name="hall2016", cooling="hall2016", eos=EquationOfState.ideal(5.0 / 3.0, 2.38),
            alpha_floor=0.01, fragmentation_alpha="total",
        )
        return cls(**{**base, **kw})

    @classmethod
    def from_name(cls, name: str) -> "DiscPhysics":
        if name == "physical":
            return cls.physical()
        if name == "hall2016":
            return cls.hall2016()
        raise ValueError(f"preset must be 'physical' or 'hall2016', got {name!r}")


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """Static root-finder settings.

    method 'regime' (default): F = ln Mdot(T) - ln Mdot_imposed is evaluated without logarithms
    (the sign of Mdot/Mdot_imposed - 1), all nodes at once, on a node set built from the opacity
    regimes: n_grid uniform ln T nodes on [t_min, t_max], 5 nodes just above the lower end (F ~
    ln(T^4 - T_irr^4) is log-singular there), the 7 regime boundaries, where present the ln T at
    which alpha_grav + alpha_visc reaches alpha_floor (a kink), and in each of the three regimes
    where F can turn over (|d ln tau/d ln T| > 4: ice evaporation, metal evaporation, H-) the
    analytic maximum of the cooling term, the analytic minimum of cooling + viscous terms and
    n_regime interior nodes. In the other five regimes F is strictly increasing, so a sign change
    between two boundaries there is the only root. Then n_bisect Illinois steps on
    G = (r - 1)/(r + 1) = tanh(F/2), r = Mdot/Mdot_imposed (same root, no logarithm).
    Defaults n_grid = 8, n_regime = 2, n_bisect = 14: 32 nodes (33 with a floor) + 14 evaluations.
    method 'grid': the previous solver (n_grid uniform nodes + 5 near the lower end + the 7
    boundaries, scanned one node at a time, then n_bisect Illinois steps on F; ``legacy()``:
    32 / 16, i.e. 44 + 17 evaluations). A smoothed opacity (opacity_smooth_width > 0) always uses it.
    """

    n_grid: int = 8
    n_bisect: int = 14
    t_min: float = 1.0
    t_max: float = 1.0e6
    method: str = "regime"
    n_regime: int = 2

    def __post_init__(self):
        if self.n_grid < 2 or self.n_bisect < 0 or not (0 < self.t_min < self.t_max):
            raise ValueError("SolverSettings needs n_grid >= 2, n_bisect >= 0, 0 < t_min < t_max")
        if self.method not in ("regime", "grid"):
            raise ValueError(f"SolverSettings method must be 'regime' or 'grid', got {self.method!r}")
        if self.n_regime < 0:
            raise ValueError("SolverSettings needs n_regime >= 0")

    @classmethod
    def legacy(cls, **kw) -> "SolverSettings":
        """The solver before the regime analysis (method 'grid', 32 nodes, 16 Illinois steps)."""
        return cls(**{"n_grid": 32, "n_bisect": 16, "method": "grid", **kw})


# ---------------------------------------------------------------------------------------------
# Local physics at one radius (all scalar kernels; vmapped by the callers)
# ---------------------------------------------------------------------------------------------


def _local_state(ln_t, ln_omega, t_irr, alpha_visc, physics: DiscPhysics):
    """Every per-radius quantity for a trial ln T (Q imposed), in cgs. Returns a dict."""
    q = physics.q_toomre
    temperature = jnp.exp(ln_t)
    gamma, mu = physics.eos.gamma_mu(ln_t)
    ln_cs2 = jnp.log(gamma * const.K_B / (mu * const.M_H)) + ln_t
    omega = jnp.exp(ln_omega)
    ln_sigma = 0.5 * ln_cs2 + ln_omega - math.log(q * math.pi * const.G)  # Sigma = cs Omega/(pi G Q)
    # rho0 = Sigma/(2 h_sg) = pi G Sigma^2/(2 cs^2) = Omega^2/(2 pi G Q^2)
    ln_rho0 = 2.0 * ln_omega - math.log(2.0 * math.pi * const.G * q * q)
    ln_kappa = log_opacity(ln_rho0, ln_t, smooth_width=physics.opacity_smooth_width)
    tau_factor = 0.5 if physics.cooling == "physical" else 1.0
    ln_tau = ln_kappa + ln_sigma + math.log(tau_factor)
    tau = jnp.exp(ln_tau)
    d_t4 = temperature**4 - t_irr**4
    if physics.cooling == "physical":
        cooling = 8.0 * const.SIGMA_SB * d_t4 / (3.0 * tau + 1.0 / tau)
        t_cool = jnp.exp(ln_sigma + ln_cs2) / (gamma * (gamma - 1.0) * cooling)
    else:
        cooling = const.SIGMA_SB * d_t4 / (tau + 1.0 / tau)
        t_cool = jnp.exp(ln_cs2) / (gamma * (gamma - 1.0) * cooling)
    beta = t_cool * omega
    alpha_grav = 4.0 / (9.0 * gamma * (gamma - 1.0) * beta)
    alpha = jnp.maximum(alpha_grav + alpha_visc, physics.alpha_floor)
    ln_mdot = math.log(3.0 * math.pi) + jnp.log(alpha) + ln_cs2 + ln_sigma - ln_omega
    return dict(
        temperature=temperature, gamma=gamma, mu=mu, cs=jnp.exp(0.5 * ln_cs2), sigma=jnp.exp(ln_sigma),
        rho0=jnp.exp(ln_rho0), kappa=jnp.exp(ln_kappa), tau=tau, cooling=cooling, t_cool=t_cool,
        beta=beta, alpha_grav=alpha_grav, alpha=alpha, ln_mdot=ln_mdot, omega=omega,
        ln_rho0=ln_rho0,
    )


def _ln_mdot_residual(ln_t, theta, physics: DiscPhysics):
    """F(ln T) = ln Mdot(T) - ln Mdot_imposed; theta = (ln_omega, ln_mdot, t_irr, alpha_visc)."""
    ln_omega, ln_mdot, t_irr, alpha_visc = theta
    return _local_state(ln_t, ln_omega, t_irr, alpha_visc, physics)["ln_mdot"] - ln_mdot


def _search_bounds(theta, settings: SolverSettings):
    ln_omega, ln_mdot, t_irr, alpha_visc = theta
    lo = jnp.log(jnp.maximum(t_irr * (1.0 + 1e-9), settings.t_min))
    hi = jnp.full_like(lo, math.log(settings.t_max))
    return lo, hi


def _residual_kernel(theta, physics: DiscPhysics):
    """F(ln T) specialised to one radius: everything that does not depend on T is computed once.

    Same mathematics as ``_ln_mdot_residual`` (tested to agree), with 4 transcendental
    functions per evaluation: ln kappa is linear in ln T within a regime and the regime
    boundaries are fixed at fixed r because rho0 = Omega^2/(2 pi G Q^2).
    For 'physical' cooling Mdot_grav = 3 pi alpha_grav cs^2 Sigma/Omega = 4 pi Lambda/(3 Omega^2).
    """
    ln_omega, ln_mdot, t_irr, alpha_visc = theta
    q = physics.q_toomre
    ln_rho0 = 2.0 * ln_omega - math.log(2.0 * math.pi * const.G * q * q)
    bounds = crossing_temperature_list(ln_rho0)  # 7 boundaries, fixed at this radius
    width = physics.opacity_smooth_width
    ln_sig0 = ln_omega - math.log(q * math.pi * const.G)  # ln Sigma = ln cs + ln_sig0
    omega = jnp.exp(ln_omega)
    t_irr4 = t_irr**4
    if physics.cooling == "physical":
        tau_fac, lam_fac, thick = 0.5, 8.0 * const.SIGMA_SB, 3.0
    else:
        tau_fac, lam_fac, thick = 1.0, const.SIGMA_SB, 1.0
    ln_tau0 = ln_sig0 + math.log(tau_fac)
    eos = physics.eos

    def ln_cs2_of(x):
        g, mu = eos.gamma_mu(x)
        if eos.kind == "ideal":
            return math.log(eos.gamma * const.K_B / (eos.mu * const.M_H)) + x
        return jnp.log(g * (const.K_B / const.M_H) / mu) + x

    def f(x):
        ln_cs2 = ln_cs2_of(x)
        ln_kappa = log_opacity_from_bounds(ln_rho0, x, bounds, smooth_width=width)
        tau = jnp.exp(ln_kappa + 0.5 * ln_cs2 + ln_tau0)
        lam = lam_fac * (jnp.exp(4.0 * x) - t_irr4) / (thick * tau + 1.0 / tau)
        cs2_sigma_over_omega = jnp.exp(1.5 * ln_cs2 + ln_sig0 - ln_omega)  # cs^2 Sigma / Omega
        if physics.cooling == "physical" and physics.alpha_floor == 0.0:
            mdot = (4.0 * math.pi / 3.0) * lam / (omega * omega) + 3.0 * math.pi * alpha_visc * cs2_sigma_over_omega
        else:
            if physics.cooling == "physical":
                alpha_g = 4.0 * lam / (9.0 * omega) / (cs2_sigma_over_omega * omega * omega)
            else:  # hall2016: alpha_grav = 4 Lambda / (9 cs^2 Omega)
                alpha_g = 4.0 * lam / (9.0 * omega) / jnp.exp(ln_cs2)
            alpha = jnp.maximum(alpha_g + alpha_visc, physics.alpha_floor)
            mdot = 3.0 * math.pi * alpha * cs2_sigma_over_omega
        return jnp.log(mdot) - ln_mdot

    return f, bounds


# Regimes (0-based) where d ln tau / d ln T = b_k + 1/2 (+ d ln gamma/2 d ln T, |.| < 0.07) exceeds 4 in
# magnitude: ice evaporation (-6.5), metal evaporation (-23.5), H- (10.5). Elsewhere |p| < 4 and F rises.
_TURNING_REGIMES = (1, 3, 5)


def _regime_kernel(theta, physics: DiscPhysics):
    """Mdot(T)/Mdot_imposed at one radius without logarithms, and the per-regime node positions.

    Within Bell & Lin regime k, tau = kappa Sigma (x tau_fac) = exp(A_k + p_k ln T) gamma^(1/2) with
    p_k = b_k + 1/2 (Sigma ~ cs ~ (gamma T)^(1/2)), so one exp gives tau; with cs^2 = gamma k T/(mu m_H):
      'physical', alpha_floor = 0:  Mdot = (4 pi/3) Lambda/Omega^2 + 3 pi alpha_visc cs^3/(pi G Q)
      otherwise:                    Mdot = 3 pi max(alpha_grav + alpha_visc, alpha_floor) cs^3/(pi G Q)
    with Lambda = lam_fac (T^4 - T_irr^4) tau/(thick tau^2 + 1) (= lam_fac dT^4/(thick tau + 1/tau)).
    F = ln(ratio) is the same function as ``_ln_mdot_residual`` (tested to 1e-13).

    Node positions per turning regime k (T_irr = 0, gamma fixed at 1.4 for h2he; they only place
    nodes): the maximum of the cooling term, 4 (+1/2) - p tanh(y) = 0 with y = ln(thick^(1/2) tau), and
    the minimum of cooling + viscous terms on the falling side (thin if p < 0, thick if p > 0), where
    the two power laws exp(c1 + s1 x) and exp(c2 + 1.5 x) satisfy s1 e^(c1 + s1 x) + 1.5 e^(c2 + 1.5 x) = 0.
    Returns (ratio, log_residual, bounds, [(k, x_max, x_min)], kink) with kink(x_lo) the ln T where
    alpha_grav + alpha_visc reaches alpha_floor (None without a floor).
    """
    ln_omega, ln_mdot, t_irr, alpha_visc = theta
    q = physics.q_toomre
    ln_rho0 = 2.0 * ln_omega - math.log(2.0 * math.pi * const.G * q * q)
    bounds = crossing_temperature_list(ln_rho0)
    eos = physics.eos
    ideal = eos.kind == "ideal"
    kc = const.K_B / (eos.mu * const.M_H)  # cs^2 = gamma kc T
    ln_sig0 = ln_omega - math.log(q * math.pi * const.G)
    omega = jnp.exp(ln_omega)
    inv_m = jnp.exp(-ln_mdot)
    t_irr4 = t_irr**4
    if physics.cooling == "physical":
        tau_fac, lam_fac, thick = 0.5, 8.0 * const.SIGMA_SB, 3.0
    else:
        tau_fac, lam_fac, thick = 1.0, const.SIGMA_SB, 1.0
    base = ln_sig0 + math.log(tau_fac) + 0.5 * math.log(kc) + (0.5 * math.log(eos.gamma) if ideal else 0.0)
    a_k = [LN_KAPPA0[i] + RHO_EXP[i] * ln_rho0 + base for i in range(8)]
    p_k = [float(T_EXP[i]) + 0.5 for i in range(8)]
    sig_c = 1.0 / (q * math.pi * const.G)  # Sigma = cs Omega sig_c
    pure = physics.cooling == "physical" and physics.alpha_floor == 0.0
    c_lam = (4.0 * math.pi / 3.0) * lam_fac / (omega * omega) * inv_m
    c_visc = 3.0 * math.pi * sig_c * inv_m  # 3 pi alpha cs^2 Sigma/Omega = 3 pi alpha cs^3 sig_c

    def terms(x):  # (T^4, tau/(thick tau^2 + 1), cs^2, cs^3)
        ak, pk = a_k[0], p_k[0]
        for b in range(7):
            m = x >= bounds[b]
            ak = jnp.where(m, a_k[b + 1], ak)
            pk = jnp.where(m, p_k[b + 1], pk)
        t = jnp.exp(x)
        t2 = t * t
        if ideal:
            g = eos.gamma
            tau = jnp.exp(ak + pk * x)
        else:
            g, _ = eos.gamma_mu(x)
            tau = jnp.exp(ak + pk * x) * jnp.sqrt(g)
        cs2 = (g * kc) * t
        return t2 * t2, tau / (thick * tau * tau + 1.0), cs2, cs2 * jnp.sqrt(cs2)

    def alpha_grav_per_dt4(cool, cs2, cs3):  # alpha_grav / (T^4 - T_irr^4)
        if physics.cooling == "physical":  # alpha_grav = 4 Lambda/(9 Sigma cs^2 Omega)
            return (4.0 * lam_fac / 9.0) * cool / (cs3 * sig_c * omega * omega)
        return (4.0 * lam_fac / 9.0) * cool / (cs2 * omega)  # hall2016: 4 Lambda/(9 cs^2 Omega)

    def ratio(x):
        t4, cool, cs2, cs3 = terms(x)
        lam = (t4 - t_irr4) * cool  # Lambda / lam_fac
        if pure:
            return c_lam * lam + (c_visc * alpha_visc) * cs3
        alpha_g = alpha_grav_per_dt4(cool, cs2, cs3) * (t4 - t_irr4)
        return c_visc * jnp.maximum(alpha_g + alpha_visc, physics.alpha_floor) * cs3

    def resid(x):
        return jnp.log(ratio(x))

    e_cs = 0.0 if physics.cooling == "physical" else 0.5  # hall2016: Mdot_grav ~ Lambda cs
    g_guess = eos.gamma if ideal else 1.4
    lng = 0.0 if ideal else 0.5 * math.log(g_guess)
    if physics.cooling == "physical":
        k0 = jnp.log(c_lam)
    else:
        k0 = jnp.log(c_visc * (4.0 * lam_fac / 9.0) / omega) + 0.5 * math.log(g_guess * kc)
    ln_visc = jnp.log(c_visc * jnp.maximum(jnp.maximum(alpha_visc, physics.alpha_floor), 1e-300)) + 1.5 * math.log(g_guess * kc)
    turning = []
    for k in _TURNING_REGIMES:
        p = p_k[k]
        x_max = (math.atanh((4.0 + e_cs) / p) - 0.5 * math.log(thick) - a_k[k] - lng) / p
        if p < 0:
            c1, s1 = k0 + a_k[k] + lng, 4.0 + e_cs + p
        else:
            c1, s1 = k0 - math.log(thick) - a_k[k] - lng, 4.0 + e_cs - p
        x_min = (math.log(1.5 / (-s1)) - (c1 - ln_visc)) / (s1 - 1.5)
        turning.append((k, x_max, x_min))
    if pure:
        kink = None
    else:
        # alpha_grav + alpha_visc = alpha_floor: a kink in F, steep above it when it lies just above
        # T_irr (F ~ ln(T^4 - T_irr^4)); made a node (alpha_grav ~ (T^4 - T_irr^4) x its value at T_irr)
        def kink(x_lo):
            _, cool, cs2, cs3 = terms(x_lo)
            gap = jnp.maximum(physics.alpha_floor - alpha_visc, 0.0) / alpha_grav_per_dt4(cool, cs2, cs3)
            return 0.25 * jnp.log(t_irr4 + gap)
    return ratio, resid, bounds, turning, kink


def _bracket_and_refine_regime(theta, physics: DiscPhysics, settings: SolverSettings):
    """Method 'regime' of ``_bracket_and_refine`` (see ``SolverSettings``)."""
    lo, hi = _search_bounds(theta, settings)
    ratio, resid, bounds, turning, kink = _regime_kernel(theta, physics)
    parts = [lo + (hi - lo) * jnp.linspace(0.0, 1.0, settings.n_grid), lo + jnp.asarray(_NEAR_LO),
             jnp.clip(jnp.stack(bounds), lo, hi)]
    if kink is not None:
        parts.append(jnp.clip(kink(lo), lo, hi)[None])
    n_in = settings.n_regime
    for k, x_max, x_min in turning:
        lk = jnp.clip(bounds[k - 1], lo, hi)
        uk = jnp.clip(bounds[k], lo, hi)
        pts = [x_max, x_min] + [lk + (uk - lk) * (j / (n_in + 1.0)) for j in range(1, n_in + 1)]
        parts.append(jnp.clip(jnp.stack([jnp.broadcast_to(v, lo.shape) for v in pts]), lk, uk))
    nodes = jnp.concatenate(parts)
    # all nodes at once (one fused pass; no sorting): the top-most sign change F(x_i) < 0 <= F(x_i+1)
    # over the sorted nodes is [a, b], a = the largest node with F < 0, b = the smallest node above a
    r = ratio(nodes)
    neg = r < 1.0
    a = jnp.max(jnp.where(neg, nodes, -jnp.inf))
    ra = jnp.max(jnp.where(neg & (nodes == a), r, 0.0))
    a, b, found, code = _top_bracket(a, nodes, lo, hi)
    rb = jnp.min(jnp.where(nodes == b, r, jnp.inf))
    # refine on G = (r - 1)/(r + 1) = tanh(F/2): same root and sign as F, ~F/2 near the root, no log
    g = lambda xx: (lambda rr: (rr - 1.0) / (rr + 1.0))(ratio(xx))  # noqa: E731
    fa = jnp.where(found, (ra - 1.0) / (ra + 1.0), -1.0)
    fb = jnp.where(found, (rb - 1.0) / (rb + 1.0), 1.0)
    a, b, fa, fb = _illinois(g, a, b, fa, fb, settings.n_bisect)
    x = jnp.where(jnp.abs(fa) < jnp.abs(fb), a, b)
    return jnp.where(found, x, lo), code


_NEAR_LO = (1e-7, 1e-5, 1e-3, 1e-2, 3e-2)  # F ~ ln(T^4 - T_irr^4) is log-singular at T -> T_irr


def _top_bracket(a, nodes, lo, hi):
    """The top-most sign change from a = the largest node with F < 0 (-inf if none): (a, b, found,
    code), b the smallest node above a; code 0 root bracketed, 1 F >= 0 everywhere, 2 F < 0 at the
    top; [lo, hi] where nothing is bracketed."""
    any_neg = a > -jnp.inf
    b = jnp.min(jnp.where(nodes > a, nodes, jnp.inf))
    found = any_neg & (b < jnp.inf)
    code = jnp.where(found, 0, jnp.where(any_neg, 2, 1))
    return jnp.where(found, a, lo), jnp.where(found, b, hi), found, code


def _illinois(f, a, b, fa, fb, n_steps):
    """n_steps of the Illinois (modified regula falsi) method on [a, b], F(a) < 0 <= F(b), as a
    fori_loop: as fast as the unrolled form here and ~1 s less compilation per solver
    (experiments/bench_disc.py; every test and CLI call compiles the solver)."""

    def body(_, st):
        a, b, fa, fb, side = st
        den = fb - fa
        m = jnp.where(den > 0, a - fa * (b - a) / jnp.where(den > 0, den, 1.0), 0.5 * (a + b))
        m = jnp.clip(m, a, b)
        fm = f(m)
        left = fm < 0.0  # root in [m, b]
        # Illinois: halve the retained end's value when the same end is kept twice
        fa_new = jnp.where(left, fm, jnp.where(side == -1, 0.5 * fa, fa))
        fb_new = jnp.where(left, jnp.where(side == 1, 0.5 * fb, fb), fm)
        return jnp.where(left, m, a), jnp.where(left, b, m), fa_new, fb_new, jnp.where(left, 1, -1)

    a, b, fa, fb, _ = jax.lax.fori_loop(0, n_steps, body, (a, b, fa, fb, 0))
    return a, b, fa, fb


def _bracket_and_refine(theta, physics: DiscPhysics, settings: SolverSettings):
    """Largest root of F on [lo, hi] at one radius. Returns (ln T*, code) with code 0 = root,
    1 = no root with F > 0 on the whole range (Mdot too small: irradiated / too cold),
    2 = F < 0 at the top of the range (Mdot too large). Method per ``SolverSettings.method``
    ('grid' also for a smoothed opacity, where the regime analysis does not hold)."""
    if settings.method == "grid":
        return _bracket_and_refine_grid(theta, physics, settings)
    if physics.opacity_smooth_width == 0.0:
        return _bracket_and_refine_regime(theta, physics, settings)
    # smoothed opacity: the grid scan with at least the legacy node and step counts
    grid = dataclasses.replace(settings, method="grid", n_grid=max(settings.n_grid, 32), n_bisect=max(settings.n_bisect, 16))
    return _bracket_and_refine_grid(theta, physics, grid)


def _bracket_and_refine_grid(theta, physics: DiscPhysics, settings: SolverSettings):
    """Largest root of F on [lo, hi] at one radius. Returns (ln T*, code) with code 0 = root,
    1 = no root with F > 0 on the whole range (Mdot too small: irradiated / too cold),
    2 = F < 0 at the top of the range (Mdot too large).

    Bracketing: F on n_grid uniform ln T nodes, 5 nodes just above lo, and the 7 regime boundaries (F is smooth between
    consecutive nodes, so the refinement never straddles a kink), top-most sign change F < 0 <= F;
    F(hi) < 0 -> code 2 even if F changes sign lower down (Mdot is beyond the search range).
    refinement: n_bisect steps of the Illinois (modified regula falsi) method, which keeps the
    bracket and converges superlinearly on smooth F.
    """
    lo, hi = _search_bounds(theta, settings)
    f, bounds = _residual_kernel(theta, physics)
    # Sample nodes need no sorting: the top-most sign change F(x_i) < 0 <= F(x_i+1) over the
    # sorted samples is [x_neg, x_next] with x_neg the largest sample where F < 0 and x_next the
    # smallest sample above it (where F >= 0 by construction).
    # + nodes geometrically close to lo: F ~ ln(T^4 - T_irr^4) is log-singular at T -> T_irr
    near_lo = lo + jnp.asarray([1e-7, 1e-5, 1e-3, 1e-2, 3e-2])
    nodes = jnp.concatenate([lo + (hi - lo) * jnp.linspace(0.0, 1.0, settings.n_grid), near_lo,
                             jnp.clip(jnp.stack(bounds), lo, hi)])

    def scan_node(j, st):  # running (largest node with F < 0, its F); one [batch] pass per node
        a, fa = st
        xj = nodes[j]
        fj = f(xj)
        better = (fj < 0.0) & (xj > a)
        return jnp.where(better, xj, a), jnp.where(better, fj, fa)

    a, fa = jax.lax.fori_loop(0, nodes.shape[0], scan_node, (jnp.asarray(-jnp.inf, lo.dtype), jnp.asarray(-1.0, lo.dtype)))
    a, b, found, code = _top_bracket(a, nodes, lo, hi)
    fa = jnp.where(found, fa, -1.0)
    fb = jnp.where(found, f(b), 1.0)

    a, b, fa, fb = _illinois(f, a, b, fa, fb, settings.n_bisect)
    x = jnp.where(jnp.abs(fa) < jnp.abs(fb), a, b)
    return jnp.where(found, x, lo), code


@functools.partial(jax.custom_jvp, nondiff_argnums=(1, 2))
def _sg_root(theta, physics, settings):
    x, code = _bracket_and_refine(theta, physics, settings)
    return x, code.astype(x.dtype)


@_sg_root.defjvp
def _sg_root_jvp(physics, settings, primals, tangents):
    (theta,), (dtheta,) = primals, tangents
    x, code = _sg_root(theta, physics, settings)
    resid = lambda xx, th: _ln_mdot_residual(xx, th, physics)  # noqa: E731
    f_x = jax.grad(resid, argnums=0)(x, theta)
    _, f_theta_dot = jax.jvp(lambda th: resid(x, th), (theta,), (dtheta,))
    ok = (code == 0) & (f_x != 0)
    dx = jnp.where(ok, -f_theta_dot / jnp.where(ok, f_x, 1.0), 0.0)
    return (x, code), (dx, jnp.zeros_like(code))


def _solve_radius(ln_r, ln_mstar, ln_mdot, t_irr, alpha_visc, physics, settings):
    """One radius: returns a dict of DiscProfile fields (before fragmentation truncation).

    The state at the root is ``_local_state`` written with the transcendentals shared: the regime
    boundaries at rho0 = Omega^2/(2 pi G Q^2) serve the root, the T_irr-floored branch and the
    regime index; cs, Sigma from sqrt (same values to rounding)."""
    ln_omega = 0.5 * (math.log(const.G) + ln_mstar - 3.0 * ln_r)
    theta = (ln_omega, ln_mdot, t_irr, alpha_visc)
    x, code = _sg_root(theta, physics, settings)
    q = physics.q_toomre
    width = physics.opacity_smooth_width
    tau_factor = 0.5 if physics.cooling == "physical" else 1.0
    omega = jnp.exp(ln_omega)
    mdot = jnp.exp(ln_mdot)
    ln_rho0 = 2.0 * ln_omega - math.log(2.0 * math.pi * const.G * q * q)
    rho0 = omega * omega / (2.0 * math.pi * const.G * q * q)
    bounds = crossing_temperature_list(ln_rho0)
    # --- the self-gravitating root (as _local_state) ---
    temperature = jnp.exp(x)
    gamma, mu = physics.eos.gamma_mu(x)
    cs2 = gamma * (const.K_B / const.M_H) / mu * temperature
    cs_r = jnp.sqrt(cs2)
    sigma_r = cs_r * omega / (q * math.pi * const.G)
    kappa_r = jnp.exp(log_opacity_from_bounds(ln_rho0, x, bounds, smooth_width=width))
    tau_r = kappa_r * sigma_r * tau_factor
    d_t4 = temperature**4 - t_irr**4
    if physics.cooling == "physical":
        cooling_r = 8.0 * const.SIGMA_SB * d_t4 / (3.0 * tau_r + 1.0 / tau_r)
        t_cool_r = sigma_r * cs2 / (gamma * (gamma - 1.0) * cooling_r)
    else:
        cooling_r = const.SIGMA_SB * d_t4 / (tau_r + 1.0 / tau_r)
        t_cool_r = cs2 / (gamma * (gamma - 1.0) * cooling_r)
    beta_r = t_cool_r * omega
    alpha_grav_r = 4.0 / (9.0 * gamma * (gamma - 1.0) * beta_r)
    alpha_r = jnp.maximum(alpha_grav_r + alpha_visc, physics.alpha_floor)
    # --- irradiation-dominated branch: alpha_grav = 0, cs from T_irr, Sigma from Mdot ---
    t_irr_safe = jnp.maximum(t_irr, settings.t_min)
    ln_t_irr = jnp.log(t_irr_safe)
    g_i, mu_i = physics.eos.gamma_mu(ln_t_irr)
    cs2_i = g_i * const.K_B * t_irr_safe / (mu_i * const.M_H)
    cs_i = jnp.sqrt(cs2_i)
    alpha_i = jnp.maximum(alpha_visc, physics.alpha_floor)
    sigma_i = mdot * omega / (3.0 * math.pi * jnp.maximum(alpha_i, 1e-300) * cs2_i)
    h_sg_i = cs2_i / (math.pi * const.G * sigma_i)
    rho0_i = sigma_i / (2.0 * h_sg_i)
    ln_rho0_i = jnp.log(rho0_i)
    bounds_i = crossing_temperature_list(ln_rho0_i)
    kappa_i = jnp.exp(log_opacity_from_bounds(ln_rho0_i, ln_t_irr, bounds_i, smooth_width=width))
    tau_i = kappa_i * sigma_i * tau_factor
    # --- T_irr-floored Q = 2 branch: T = T_irr, Sigma = Sigma_Q(T_irr), alpha from Mdot ---
    # Where alpha_i would leave Q < Q_target at T_irr (Mdot > 3 pi alpha_i cs^2 Sigma_Q/Omega) the disc
    # is unstable at T_irr and self-regulates to Q = Q_target with alpha = Mdot Omega/(3 pi cs^2 Sigma_Q)
    # (Kratter & Murray-Clay 2011; Rafikov 2009). It is the T -> T_irr+ limit of the Q = 2 root: F jumps
    # from ln(Mdot_visc/Mdot) < 0 at T_irr to > 0 within T_irr (1 + 1e-9) (Lambda ~ T^4 - T_irr^4 is
    # large against Omega^2 Mdot), below the scan's lower end. cooling, t_cool, beta are the Gammie
    # values that balance alpha_grav there: beta = 4/(9 gamma (gamma-1) alpha_grav).
    sigma_f = cs_i * omega / (math.pi * const.G * q)
    alpha_f = mdot * omega / (3.0 * math.pi * cs2_i * sigma_f)
    floored = (code == 1) & (t_irr >= settings.t_min) & (alpha_f > alpha_i)
    irradiated = (code == 1) & (t_irr >= settings.t_min) & (alpha_i > 0) & ~floored
    ag_f = jnp.where(floored, alpha_f - alpha_visc, 1.0)  # alpha_f > alpha_i >= alpha_floor: alpha = ag + av
    beta_f = 4.0 / (9.0 * g_i * (g_i - 1.0) * ag_f)
    t_cool_f = beta_f / omega
    cooling_f = (sigma_f if physics.cooling == "physical" else 1.0) * cs2_i / (g_i * (g_i - 1.0) * t_cool_f)
    kappa_f = jnp.exp(log_opacity_from_bounds(ln_rho0, ln_t_irr, bounds, smooth_width=width))
    tau_f = kappa_f * sigma_f * tau_factor
    ok = code == 0
    zero = jnp.zeros_like(x)

    def pick(sg, irr, flo):
        return jnp.where(ok, sg, jnp.where(floored, flo, jnp.where(irradiated, irr, zero)))

    cs = pick(cs_r, cs_i, cs_i)
    sigma = pick(sigma_r, sigma_i, sigma_f)
    # regime index at (rho0, T) of the branch: 1 + the number of boundaries below T
    t_reg = jnp.where(ok, x, ln_t_irr)
    use_i = ~ok & ~floored
    regime = jnp.ones_like(code, dtype=jnp.int32)
    for b, b_i in zip(bounds, bounds_i):
        regime = regime + (t_reg >= jnp.where(use_i, b_i, b)).astype(jnp.int32)
    out = dict(
        omega=omega,
        sigma=sigma,
        cs=cs,
        temperature=pick(temperature, t_irr_safe, t_irr_safe),
        gamma=pick(gamma, g_i, g_i),
        mu=pick(mu, mu_i, mu_i),
        h=cs / omega,
        h_sg=pick(cs2 / (math.pi * const.G * sigma_r), h_sg_i, q * cs_i / omega),
        rho0=pick(rho0, rho0_i, rho0),
        kappa=pick(kappa_r, kappa_i, kappa_f),
        tau=pick(tau_r, tau_i, tau_f),
        cooling=pick(cooling_r, zero, cooling_f),  # no net cooling at T = T_irr on the irradiated branch
        t_cool=pick(t_cool_r, zero, t_cool_f),
        beta=pick(beta_r, zero, beta_f),
        alpha_grav=pick(alpha_grav_r, zero, ag_f),
        alpha=pick(alpha_r, alpha_i, alpha_f),
        toomre_q=jnp.where(ok | floored, q, jnp.where(irradiated, cs * omega / (math.pi * const.G * jnp.maximum(sigma, 1e-300)), zero)),
        regime=jnp.where(ok | irradiated | floored, regime, 0),
        status=jnp.where(ok | floored, STATUS_OK, jnp.where(irradiated, STATUS_IRRADIATED, STATUS_NO_ROOT)).astype(jnp.int32),
    )
    return out


def _truncate_at_fragmentation(fields, alpha_crit_alpha):
    """Status FRAGMENTING at the first radius with alpha > alpha_crit, TRUNCATED (all zero) beyond."""
    status = fields["status"]
    frag = (alpha_crit_alpha) & ((status == STATUS_OK) | (status == STATUS_IRRADIATED))
    n_before = jnp.cumsum(frag.astype(jnp.int32), axis=-1) - frag.astype(jnp.int32)
    first = frag & (n_before == 0)
    beyond = n_before > 0
    out = {}
    for k, v in fields.items():
        if k in ("omega",):
            out[k] = v
        elif k == "status":
            out[k] = jnp.where(beyond, STATUS_TRUNCATED, jnp.where(first, STATUS_FRAGMENTING, v)).astype(jnp.int32)
        else:
            out[k] = jnp.where(beyond, jnp.zeros_like(v), v)
    return out


_CHUNK_SOLVES = 2**12


@functools.partial(jax.jit, static_argnames=("physics", "settings", "n_radii"))
def _solve_batch(mdot, mstar, t_irr, alpha_visc, r_in, r_out, *, physics, settings, n_radii):
    """Flattened batch (B,) of cgs parameters -> dict of (B, n_radii) fields."""
    s = jnp.linspace(0.0, 1.0, n_radii)
    ln_r = jnp.log(r_in)[:, None] + s[None, :] * (jnp.log(r_out) - jnp.log(r_in))[:, None]

    def one_disc(ln_r_d, mstar_d, mdot_d, t_irr_d, av_d):
        return jax.vmap(
            lambda lr: _solve_radius(lr, jnp.log(mstar_d), jnp.log(mdot_d), t_irr_d, av_d, physics, settings)
        )(ln_r_d)

    # vmap within chunks of ~2^12 radius-solves, sequential over chunks: bounded memory, and the
    # working set stays in cache (measured: 2-3x faster per solve than 2^16-solve chunks)
    chunk = max(1, _CHUNK_SOLVES // n_radii)
    if mdot.shape[0] <= chunk:
        fields = jax.vmap(one_disc)(ln_r, mstar, mdot, t_irr, alpha_visc)
    else:
        fields = jax.lax.map(lambda a: one_disc(*a), (ln_r, mstar, mdot, t_irr, alpha_visc), batch_size=chunk)
    a_frag = fields["alpha_grav"] if physics.fragmentation_alpha == "grav" else fields["alpha"]
    fields = _truncate_at_fragmentation(fields, a_frag > physics.alpha_crit)
    fields["r"] = jnp.exp(ln_r)
    return fields


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------

DEFAULT_R_IN_AU = 1.0


def _boundary_params(mdot, r_out, mstar, t_irr, r_in, alpha_visc):
    """Convert and validate public inputs (floats in Msun/yr, au, Msun, K or Quantities) -> cgs arrays."""
    import astropy.units as u

    mdot_v = _units.validate_positive(_units.to_value(mdot, u.Msun / u.yr, "mdot"), "mdot")
    r_out_v = _units.validate_positive(_units.to_value(r_out, u.au, "r_out"), "r_out")
    r_in_v = _units.validate_positive(_units.to_value(r_in, u.au, "r_in"), "r_in")
    mstar_v = _units.validate_positive(_units.to_value(mstar, u.Msun, "mstar"), "mstar")
    t_irr_v = _units.validate_nonnegative(_units.to_value(t_irr, u.K, "t_irr"), "t_irr")
    av_v = _units.validate_nonnegative(_units.to_value(alpha_visc, u.dimensionless_unscaled, "alpha_visc"), "alpha_visc")
    arrays = np.broadcast_arrays(mdot_v, r_out_v, mstar_v, t_irr_v, r_in_v, av_v)
    if np.any(arrays[1] <= arrays[4]):
        raise ValueError("r_out must be larger than r_in")
    return arrays


def solve_disc(
    mdot,
    r_out,
    *,
    mstar=1.0,
    t_irr=0.0,
    r_in=DEFAULT_R_IN_AU,
    alpha_visc=0.01,
    preset="physical",
    n_radii: int = 256,
    settings: SolverSettings | None = None,
) -> DiscProfile:
    """Solve the steady self-gravitating disc for (broadcast arrays of) parameters.

    mdot [Msun/yr], r_out, r_in [au], mstar [Msun], t_irr [K] as floats, arrays or astropy
    Quantities; ``preset`` is 'physical', 'hall2016' or a ``DiscPhysics``. Radii are log-spaced
    from r_in to r_out (n_radii points, both ends included). Returns a ``DiscProfile`` with
    leading axes = the broadcast parameter shape and the radius axis last.
    """
    physics = preset if isinstance(preset, DiscPhysics) else DiscPhysics.from_name(preset)
    settings = settings or SolverSettings()
    if int(n_radii) < 2:
        raise ValueError("n_radii must be >= 2")
    mdot_v, r_out_v, mstar_v, t_irr_v, r_in_v, av_v = _boundary_params(mdot, r_out, mstar, t_irr, r_in, alpha_visc)
    shape = mdot_v.shape
    flat = lambda a, scale=1.0: jnp.asarray(a.reshape(-1) * scale)  # noqa: E731
    fields = _solve_batch(
        flat(mdot_v, const.MSUN_PER_YR), flat(mstar_v, const.M_SUN), flat(t_irr_v), flat(av_v),
        flat(r_in_v, const.AU), flat(r_out_v, const.AU),
        physics=physics, settings=settings, n_radii=int(n_radii),
    )
    fields = {k: v.reshape(shape + (int(n_radii),)) for k, v in fields.items()}
    scalars = dict(
        mdot=jnp.asarray(mdot_v * const.MSUN_PER_YR), mstar=jnp.asarray(mstar_v * const.M_SUN),
        t_irr=jnp.asarray(t_irr_v), r_in=jnp.asarray(r_in_v * const.AU), r_out=jnp.asarray(r_out_v * const.AU),
        alpha_visc=jnp.asarray(av_v), alpha_crit=jnp.full(shape, physics.alpha_crit),
    )
    return DiscProfile(**fields, **scalars)


@dataclasses.dataclass(frozen=True)
class SolutionReport:
    """Whether ``solve_disc`` found the disc: status 'ok' (a root at every radius), 'partial' (no
    root at ``n_no_root`` of ``n_radii`` radii, in ``no_root_ranges_au``; the fields are 0 there)
    or 'none' (no root at any radius: there is no disc); ``message`` says so in one line."""

    status: str
    n_radii: int
    n_no_root: int
    no_root_ranges_au: tuple
    message: str

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def has_solution(profile: DiscProfile) -> jax.Array:
    """(batch,) True where the disc has a root at some radius (jit-safe; solution_report for one disc)."""
    return jnp.any(profile.status != STATUS_NO_ROOT, axis=-1)


def solution_report(profile: DiscProfile) -> SolutionReport:
    """Flag a single disc (radius axis only) with no solution anywhere, or only in part.

    A radius has no solution (STATUS_NO_ROOT) when no T in the solver's search range
    [max(T_irr, t_min), t_max] makes the Q = 2 disc carry the imposed Mdot: Mdot(T) = 3 pi alpha cs^2
    Sigma / Omega is too small even at the top of the range, or too large at its bottom (Mdot below
    ~1e-9 Msun/yr with T_irr = 0: the disc would have to be colder than 1 K)."""
    st = np.asarray(profile.status)
    if st.ndim != 1:
        raise ValueError(f"solution_report: one disc at a time (status shape {st.shape}); has_solution for batches")
    r_au = np.asarray(profile.r) / const.AU
    bad = st == STATUS_NO_ROOT
    n, nb = int(st.size), int(bad.sum())
    ranges = []
    k = 0
    while k < n:
        if bad[k]:
            j = k
            while j + 1 < n and bad[j + 1]:
                j += 1
            ranges.append((float(r_au[k]), float(r_au[j])))
            k = j + 1
        else:
            k += 1
    mdot = float(np.asarray(profile.mdot)) / const.MSUN_PER_YR
    mstar = float(np.asarray(profile.mstar)) / const.M_SUN
    t_irr = float(np.asarray(profile.t_irr))
    where = f"Mdot = {mdot:.3g} Msun/yr, M* = {mstar:.3g} Msun, T_irr = {t_irr:g} K"
    span = ", ".join(f"{a:.3g}-{b:.3g} au" if a != b else f"{a:.3g} au" for a, b in ranges)
    if nb == 0:
        return SolutionReport("ok", n, 0, (), f"a solution at all {n} radii")
    if nb == n:
        return SolutionReport("none", n, nb, tuple(ranges), (
            f"no solution: no Q = 2 disc carries {where} at any of the {n} radii ({span}); "
            "the imposed Mdot is outside what a self-gravitating disc can carry in the solver's temperature range"
            + (" (raise the Mdot or give T_irr > 0)" if t_irr == 0 and mdot < 1e-6 else "")))
    return SolutionReport("partial", n, nb, tuple(ranges), (
        f"partial solution: no Q = 2 disc carries {where} at {nb} of {n} radii ({span}; Sigma = 0 there)"))


def disc_mass(profile: DiscProfile) -> jax.Array:
    """Disc mass [g] = int 2 pi r Sigma dr = int 2 pi r^2 Sigma d ln r (trapezoid on the log grid)."""
    f = 2.0 * math.pi * profile.r**2 * profile.sigma
    d_ln_r = jnp.diff(jnp.log(profile.r), axis=-1)
    return jnp.sum(0.5 * (f[..., 1:] + f[..., :-1]) * d_ln_r, axis=-1)


def mass_ratio(profile: DiscProfile) -> jax.Array:
    """q = M_disc / M*."""
    return disc_mass(profile) / profile.mstar


def fragments(profile: DiscProfile) -> jax.Array:
    """True where the disc fragments somewhere inside r_out."""
    return jnp.any(profile.status == STATUS_FRAGMENTING, axis=-1)


def fragmentation_radius(profile: DiscProfile) -> jax.Array:
    """Radius [cm] of the first fragmenting radius, NaN-free: 0 where the disc does not fragment."""
    first = profile.status == STATUS_FRAGMENTING
    return jnp.sum(jnp.where(first, profile.r, 0.0), axis=-1)


@functools.partial(jax.jit, static_argnames=("physics", "settings", "n_radii", "n_iter", "variable"))
def _bisect_fragmentation(lo, hi, mdot, mstar, t_irr, alpha_visc, r_in, r_out, *, physics, settings, n_radii, n_iter, variable):
    """Bisection on the fragmentation boundary in 'ln_mdot' or 't_irr' (batch (B,)).

    Invariant: the disc at `lo` and at `hi` sits on opposite sides of the boundary
    (for ln_mdot: lo does not fragment, hi does; for t_irr: lo fragments, hi does not).
    """

    def frag_at(x):
        if variable == "ln_mdot":
            f = _solve_batch(jnp.exp(x), mstar, t_irr, alpha_visc, r_in, r_out, physics=physics, settings=settings, n_radii=n_radii)
        else:
            f = _solve_batch(mdot, mstar, x, alpha_visc, r_in, r_out, physics=physics, settings=settings, n_radii=n_radii)
        return jnp.any(f["status"] == STATUS_FRAGMENTING, axis=-1)

    frag_lo, frag_hi = frag_at(lo), frag_at(hi)

    def body(_, ab):
        a, b = ab
        m = 0.5 * (a + b)
        fm = frag_at(m)
        side_a = fm == frag_lo  # m lies on lo's side
        return jnp.where(side_a, m, a), jnp.where(side_a, b, m)

    a, b = jax.lax.fori_loop(0, n_iter, body, (lo, hi))
    return a, b, frag_lo, frag_hi


def max_mdot(r_out, *, mstar=1.0, t_irr=0.0, r_in=DEFAULT_R_IN_AU, alpha_visc=0.01, preset="physical",
             n_radii: int = 256, mdot_range=(1e-12, 1e-2), n_iter: int = 45, settings: SolverSettings | None = None):
    """Largest Mdot [Msun/yr] for which the disc out to r_out does not fragment (broadcast arrays).

    Bisection in ln Mdot on the predicate "some radius fragments", 2^-n_iter of the range in ln Mdot
    (45 iterations: 4e-13 relative). Returns (mdot_max, status): status 0 = found, 1 = fragments
    already at mdot_range[0] (mdot_max = 0), 2 = no fragmentation up to mdot_range[1] (mdot_max = inf).
    """
    physics = preset if isinstance(preset, DiscPhysics) else DiscPhysics.from_name(preset)
    settings = settings or SolverSettings()
    one = np.ones(())
    _, r_out_v, mstar_v, t_irr_v, r_in_v, av_v = _boundary_params(one, r_out, mstar, t_irr, r_in, alpha_visc)
    shape = r_out_v.shape
    f = lambda a, scale=1.0: jnp.asarray(a.reshape(-1) * scale)  # noqa: E731
    lo = jnp.full(r_out_v.size, math.log(mdot_range[0] * const.MSUN_PER_YR))
    hi = jnp.full(r_out_v.size, math.log(mdot_range[1] * const.MSUN_PER_YR))
    a, b, frag_lo, frag_hi = _bisect_fragmentation(
        lo, hi, lo, f(mstar_v, const.M_SUN), f(t_irr_v), f(av_v), f(r_in_v, const.AU), f(r_out_v, const.AU),
        physics=physics, settings=settings, n_radii=int(n_radii), n_iter=int(n_iter), variable="ln_mdot")
    value = np.exp(np.asarray(a)) / const.MSUN_PER_YR
    status = np.where(np.asarray(frag_lo), 1, np.where(~np.asarray(frag_hi), 2, 0))
    value = np.where(status == 1, 0.0, np.where(status == 2, np.inf, value))
    return value.reshape(shape), status.reshape(shape)


def min_t_irr_to_stop_fragmentation(mdot, r_out, *, mstar=1.0, r_in=DEFAULT_R_IN_AU, alpha_visc=0.01, preset="physical",
                                    n_radii: int = 256, t_max: float = 1000.0, n_iter: int = 40,
                                    settings: SolverSettings | None = None):
    """Smallest T_irr [K] at which a disc of (mdot, r_out) no longer fragments (broadcast arrays).

    Bisection in T_irr on [0, t_max]. Returns (t_irr_min, status): 0 = found, 1 = the disc does not
    fragment even without irradiation (t_irr_min = 0), 2 = still fragments at t_max (t_irr_min = inf).
    """
    physics = preset if isinstance(preset, DiscPhysics) else DiscPhysics.from_name(preset)
    settings = settings or SolverSettings()
    mdot_v, r_out_v, mstar_v, _, r_in_v, av_v = _boundary_params(mdot, r_out, mstar, 0.0, r_in, alpha_visc)
    shape = mdot_v.shape
    f = lambda a, scale=1.0: jnp.asarray(a.reshape(-1) * scale)  # noqa: E731
    lo = jnp.zeros(mdot_v.size)
    hi = jnp.full(mdot_v.size, float(t_max))
    a, b, frag_lo, frag_hi = _bisect_fragmentation(
        lo, hi, f(mdot_v, const.MSUN_PER_YR), f(mstar_v, const.M_SUN), lo, f(av_v), f(r_in_v, const.AU), f(r_out_v, const.AU),
        physics=physics, settings=settings, n_radii=int(n_radii), n_iter=int(n_iter), variable="t_irr")
    value = np.asarray(b)
    status = np.where(~np.asarray(frag_lo), 1, np.where(np.asarray(frag_hi), 2, 0))
    value = np.where(status == 1, 0.0, np.where(status == 2, np.inf, value))
    return value.reshape(shape), status.reshape(shape)


def solve_disc_cgs(mdot, mstar, t_irr, alpha_visc, r_in, r_out, *, preset="physical", n_radii: int = 256,
                   settings: SolverSettings | None = None) -> DiscProfile:
    """Traceable core of ``solve_disc`` for jit/grad/vmap: scalar (or 1D batch) cgs inputs
    (mdot [g/s], mstar [g], t_irr [K], r_in, r_out [cm]), no validation or unit conversion.
    Scalars in -> a single disc (radius axis only)."""
    physics = preset if isinstance(preset, DiscPhysics) else DiscPhysics.from_name(preset)
    settings = settings or SolverSettings()
    args = [jnp.asarray(a, dtype=jnp.float64) for a in (mdot, mstar, t_irr, alpha_visc, r_in, r_out)]
    scalar = all(a.ndim == 0 for a in args)
    args = jnp.broadcast_arrays(*[jnp.atleast_1d(a) for a in args])
    fields = _solve_batch(*args, physics=physics, settings=settings, n_radii=int(n_radii))
    mdot_, mstar_, t_irr_, av_, r_in_, r_out_ = args
    prof = DiscProfile(**fields, mdot=mdot_, mstar=mstar_, t_irr=t_irr_, r_in=r_in_, r_out=r_out_, alpha_visc=av_,
                       alpha_crit=jnp.full_like(mdot_, physics.alpha_crit))
    return prof[0] if scalar else prof
