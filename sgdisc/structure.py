"""3D gas and dust density of a self-gravitating disc (Hall et al. 2016 §2.2; Hall 2018 ch. 7).

From a 1D steady profile (:class:`sgdisc.disc.DiscProfile`) to densities on a
:class:`sgdisc.grid.SphericalGrid`:

- spirals: Sigma(R, phi) = Sigma(R) [1 + A(R) cos(m (theta_sp(R) - phi))] with the logarithmic
  spiral theta_sp(R) = ln(R/a)/b (a = 13.5 au, b = 0.38; Hall et al. 2016 Eq. 9). The maxima
  sit on the spiral. (The paper's Eq. 10, dSigma = -<dSigma> cos(m(theta_sp - phi)), would put
  the minima there, a phase shift of pi/m; we follow its stated intent, see docs/structure.md.)
  Amplitude A = alpha_grav^(1/2) ("alpha", default), beta^(-1/2) ("beta", Cossins et al. 2009)
  or a constant beta_fixed^(-1/2) ("fixed_beta"); A <= 1 enforced (flagged); no spiral where
  alpha_grav = 0 (except in fixed_beta mode, which imposes it everywhere).
- vertical: rho(R, phi, z) = Sigma(R, phi) / (2 H_sg) sech^2(z / H_sg), H_sg = c_s^2/(pi G Sigma(R))
  of the azimuthally averaged disc (the profile's ``h_sg``), so int rho dz = Sigma(R, phi) exactly.
- dust: ``mode="mixed"`` rho_i = eps f_i rho_g (MRN mass fractions); ``mode="trapping"``
  rho_i = s F_i(R, phi) rho_g with F_i from the midplane Stokes numbers
  (:func:`sgdisc.dust.trapping_fractions`) and s a global factor that keeps the dust mass
  on the grid exactly eps times the gas mass.

Everything between the public boundary and the arrays is pure JAX (cgs, float64) and
differentiable in the profile fields (hence in Mdot through the solver) and in a_max, q.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const
from . import dust as _dust
from .disc import DiscProfile
from .grid import SphericalGrid, choose_grid
from .units import to_value

__all__ = [
    "SpiralParams", "make_spiral_params", "spiral_phase", "spiral_pattern", "profile_at",
    "spiral_amplitude_at", "surface_density", "sech2", "gas_density", "midplane_dust",
    "density_fields", "DiscModel", "build_disc_model", "arms_from_mass",
    "surface_density_map", "sample_cartesian", "cylindrical_coordinates", "cell_height_ranges",
    "cell_gas_density", "sech2_cell_average", "analytic_gas_mass", "disc_radial_extent",
]

AMPLITUDE_MODES = ("alpha", "beta", "fixed_beta")


# ----------------------------------------------------------------------------- parameters
@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=["m", "a", "b", "beta_fixed"],
    meta_fields=["amplitude"],
)
@dataclasses.dataclass(frozen=True)
class SpiralParams:
    """Spiral parameters (cgs): m arms, theta_sp = ln(R/a)/b with a [cm], amplitude mode (static)."""

    m: float = 10.0
    a: float = 13.5 * const.AU
    b: float = 0.38
    beta_fixed: float = 6.0
    amplitude: str = "alpha"


def make_spiral_params(*, m=10, a=13.5, b: float = 0.38, amplitude: str = "alpha",
                       beta_fixed: float = 6.0) -> SpiralParams | tuple:
    """Validated spiral parameters. ``a``: Quantity or au. ``m``: an integer >= 1, or "auto"
    (m = round(1/q) >= 2 from the disc-to-star mass ratio q, Dong et al. 2015; resolved by
    :func:`build_disc_model`). Defaults: m = 10, a = 13.5 au, b = 0.38 (Hall et al. 2016;
    their code uses b = 0.3832)."""
    import astropy.units as u

    if amplitude not in AMPLITUDE_MODES:
        raise ValueError(f"amplitude must be one of {AMPLITUDE_MODES} (got {amplitude!r})")
    a_cm = float(to_value(a, u.au, "a")) * const.AU
    if not (np.isfinite(a_cm) and a_cm > 0):
        raise ValueError("a (spiral scale radius) must be positive")
    if not (np.isfinite(b) and b > 0):
        raise ValueError("b (spiral winding parameter) must be positive")
    if not (np.isfinite(beta_fixed) and beta_fixed > 0):
        raise ValueError("beta_fixed must be positive")
    if isinstance(m, str):
        if m != "auto":
            raise ValueError(f"m must be an integer >= 1 or 'auto' (got {m!r})")
        m_val = float("nan")
    else:
        if not np.isfinite(m) or m < 1 or float(m) != int(m):
            raise ValueError(f"m must be an integer >= 1 or 'auto' (got {m!r})")
        m_val = float(m)
    return SpiralParams(m=m_val, a=a_cm, b=float(b), beta_fixed=float(beta_fixed), amplitude=amplitude)


def arms_from_mass(q) -> int:
    """Number of arms m = round(1/q), at least 2, for disc-to-star mass ratio q (Dong et al. 2015)."""
    q = float(q)
    if not q > 0:
        return 2
    return int(max(2, round(1.0 / q)))


# ------------------------------------------------------------------------------ kernels
def spiral_phase(R, a, b):
    """Logarithmic spiral theta_sp(R) = ln(R/a)/b [rad] (Hall et al. 2016 Eq. 9). R/a is floored at
    1e-300: at R = 0 (a sample at the disc centre, where Sigma = 0) the phase stays finite, so
    Sigma = 0 x (1 + A cos(...)) is 0, not NaN, and no NaN reaches a gradient."""
    return jnp.log(jnp.maximum(R / a, 1e-300)) / b


def spiral_pattern(R, phi, spiral: SpiralParams):
    """cos(m (theta_sp(R) - phi)): +1 on the spiral (the arm crest), -1 midway between arms."""
    return jnp.cos(spiral.m * (spiral_phase(R, spiral.a, spiral.b) - phi))


def sech2(x):
    """sech^2 x = 4 e^(-2|x|)/(1 + e^(-2|x|))^2, written to be overflow- and gradient-safe."""
    e = jnp.exp(-2.0 * jnp.abs(x))
    return 4.0 * e / (1.0 + e) ** 2


def sech2_cell_average(z0, z1, h):
    """Mean of sech^2(z/h) over z0 < z < z1: h (tanh(z1/h) - tanh(z0/h)) / (z1 - z0), written
    as h sinh(d) sech(z0/h) sech(z1/h)/(z1 - z0), d = (z1 - z0)/h, with exponents <= 0."""
    a, c = z1 / h, z0 / h
    d = a - c
    e = jnp.exp(d - jnp.abs(a) - jnp.abs(c)) - jnp.exp(-d - jnp.abs(a) - jnp.abs(c))
    den = (1.0 + jnp.exp(-2.0 * jnp.abs(a))) * (1.0 + jnp.exp(-2.0 * jnp.abs(c)))
    return 2.0 * e / den / d


PROFILE_LOG_FIELDS = ("sigma", "cs", "h_sg", "omega")  # positive, power-law-like: log-log interpolation
PROFILE_LIN_FIELDS = ("alpha_grav", "beta", "mu")  # may be 0 (alpha_grav, beta): linear in ln R


def interp_columns(x, xp, table):
    """``jnp.interp(x, xp, table[:, j])`` for every column j of ``table`` (n, k) at once: shape
    x.shape + (k,), the same arithmetic (end values beyond xp). One index search and one row gather
    serve all columns, so reverse mode does one scatter-add of k-wide rows instead of one
    scatter per column (and per abscissa): the cost of the thin image's gradient (issue 16)."""
    n = xp.shape[0]
    i = jnp.clip(jnp.searchsorted(xp, x, side="right"), 1, n - 1)
    x0 = xp[i - 1]
    dx = xp[i] - x0
    f0 = table[i - 1]
    df = table[i] - f0
    dx0 = jnp.abs(dx) <= np.spacing(np.finfo(np.float64).eps)  # jnp.interp's guard against dx = 0
    f = jnp.where(dx0[..., None], f0, f0 + ((x - x0) / jnp.where(dx0, 1.0, dx))[..., None] * df)
    f = jnp.where((x < xp[0])[..., None], table[0], f)
    return jnp.where((x > xp[-1])[..., None], table[-1], f)


def profile_at(profile: DiscProfile, R, fields: tuple = PROFILE_LOG_FIELDS + PROFILE_LIN_FIELDS, extra=None):
    """The 1D profile interpolated at cylindrical radii R [cm] (sigma, cs, h_sg, omega: linear in
    ln-ln, exact for power laws; alpha_grav, beta, mu: linear in ln R).

    Returns a dict of the requested ``fields`` (default all seven) and ``valid``; sigma = 0 outside
    [r_0, r_-1] of the profile and wherever the profile has Sigma = 0 (truncated). ``extra``: a
    dict of other node values (n_r,) on the profile's radii, interpolated linearly in ln R in the
    same pass (returned under their names; e.g. the temperature model's columns). All columns
    share one index search (:func:`interp_columns`)."""
    unknown = set(fields) - set(PROFILE_LOG_FIELDS + PROFILE_LIN_FIELDS)
    if unknown:
        raise ValueError(f"profile_at: unknown fields {sorted(unknown)}")
    if extra and set(extra) & set(fields + ("valid",)):
        raise ValueError(f"profile_at: extra columns {sorted(set(extra) & set(fields + ('valid',)))} shadow a field")
    lnr = jnp.log(profile.r)
    lnR = jnp.log(jnp.maximum(R, 1e-300))
    inside = (R >= profile.r[0]) & (R <= profile.r[-1])
    # the disc ends at the last radius with Sigma > 0: only intervals between two healthy profile
    # points count (no linear ramp of Sigma into the truncated zone); column 0
    cols = [((profile.sigma > 0) & (profile.h_sg > 0)).astype(lnr.dtype)]
    for f in fields:
        v = getattr(profile, f)
        cols.append(jnp.log(jnp.where(v > 0, v, 1.0)) if f in PROFILE_LOG_FIELDS else v)
    extra = dict(extra or {})
    cols += [jnp.asarray(v, lnr.dtype) for v in extra.values()]
    V = interp_columns(lnR, lnr, jnp.stack(cols, axis=-1))
    ok = inside & (V[..., 0] > 1.0 - 1e-9)
    names = list(fields) + list(extra)
    out = {k: (jnp.exp(V[..., 1 + j]) if k in PROFILE_LOG_FIELDS else V[..., 1 + j]) for j, k in enumerate(names)}
    if "sigma" in out:
        out["sigma"] = jnp.where(ok, out["sigma"], 0.0)
    out["valid"] = ok
    return out


def spiral_amplitude_at(local, spiral: SpiralParams):
    """Relative amplitude A(R) and a flag where the raw A exceeded 1 (then A = 1, so Sigma >= 0).

    "alpha": A = alpha_grav^(1/2) (Hall et al. 2016 Eq. 6); "beta": A = beta^(-1/2) (Cossins et
    al. 2009); both 0 where alpha_grav = 0. "fixed_beta": A = beta_fixed^(-1/2) wherever Sigma > 0."""
    ag = local["alpha_grav"]
    sg = (ag > 0) & local["valid"]
    if spiral.amplitude == "alpha":
        raw = jnp.where(sg, jnp.sqrt(jnp.where(sg, ag, 1.0)), 0.0)
    elif spiral.amplitude == "beta":
        bt = local["beta"]
        okb = sg & (bt > 0)
        raw = jnp.where(okb, 1.0 / jnp.sqrt(jnp.where(okb, bt, 1.0)), 0.0)
    else:
        raw = jnp.where(local["valid"], 1.0 / jnp.sqrt(spiral.beta_fixed), 0.0)
    clipped = raw > 1.0
    return jnp.minimum(raw, 1.0), clipped


def surface_density(profile: DiscProfile, R, phi, spiral: SpiralParams, local=None):
    """Sigma(R, phi) = Sigma(R) [1 + A(R) cos(m (theta_sp - phi))] [g cm^-2] (Hall et al. 2016 Eq. 10,
    sign chosen so the maxima lie on theta_sp). ``local``: ``profile_at(profile, R)`` if already
    computed (it needs sigma, alpha_grav, beta)."""
    loc = profile_at(profile, R, ("sigma", "alpha_grav", "beta")) if local is None else local
    A, _ = spiral_amplitude_at(loc, spiral)
    return loc["sigma"] * (1.0 + A * spiral_pattern(R, phi, spiral))


def gas_density(profile: DiscProfile, R, z, phi, spiral: SpiralParams):
    """rho(R, phi, z) = Sigma(R, phi)/(2 H_sg) sech^2(z/H_sg) [g cm^-3]; int rho dz = Sigma(R, phi)."""
    loc = profile_at(profile, R)
    A, _ = spiral_amplitude_at(loc, spiral)
    h = jnp.where(loc["valid"], loc["h_sg"], 1.0)
    sig = loc["sigma"] * (1.0 + A * spiral_pattern(R, phi, spiral))
    return sig / (2.0 * h) * sech2(z / h)


def _midplane_state(profile, R, phi, spiral):
    loc = profile_at(profile, R)
    A, clipped = spiral_amplitude_at(loc, spiral)
    pattern = spiral_pattern(R, phi, spiral)
    h = jnp.where(loc["valid"], loc["h_sg"], 1.0)
    sig = loc["sigma"] * (1.0 + A * pattern)
    rho_mid = sig / (2.0 * h)
    return loc, A, clipped, pattern, h, sig, rho_mid


def midplane_dust(profile: DiscProfile, R, phi, spiral: SpiralParams, dust: _dust.DustParams,
                  walls=None, scale=1.0):
    """Midplane Stokes numbers and per-size dust-to-gas ratios at (R, phi) (species axis first).

    Returns dict: st (n_dust, ...) Epstein St = rho_s a Omega/(rho_g c_s) at the midplane (or
    the Stokes-regime value where a > 9 lambda/4 if dust.drag == "epstein_stokes"),
    epstein_invalid (n_dust, ...) bool, fraction F_i (n_dust, ...) with sum_i F_i = the local
    dust-to-gas ratio (times the global trapping rescaling ``scale``), ratio (...).
    """
    if walls is None:
        walls = _dust.size_bin_walls(dust.a_min, dust.a_max, dust.n_dust)
    a = _dust.bin_centres(walls)
    loc, A, _, pattern, h, sig, rho_mid = _midplane_state(profile, R, phi, spiral)
    has_gas = sig > 0
    rho_safe = jnp.where(has_gas, rho_mid, 1.0)
    ab = a.reshape((-1,) + (1,) * jnp.ndim(R))
    st = _dust.stokes_number(ab, rho_safe, loc["cs"], loc["omega"], dust.rho_s)
    mfp = _dust.mean_free_path(rho_safe, jnp.where(loc["valid"], loc["mu"], const.MU_MOLECULAR))
    invalid = ~_dust.epstein_valid(ab, mfp) & has_gas
    if dust.drag == "epstein_stokes":
        st = st * _dust.stokes_regime_factor(ab, mfp)
    st = jnp.where(has_gas, st, jnp.inf)
    if dust.mode == "mixed":
        f = _dust.mrn_mass_fractions(walls, dust.q).reshape(ab.shape)
        ratio = jnp.full(jnp.shape(sig), dust.dust_to_gas) * scale
        frac = f * ratio
    else:
        on_spiral = A > 0
        ratio = jnp.where(on_spiral, _dust.trapping_ratio(pattern, dust.trap_peak, dust.trap_trough),
                          dust.dust_to_gas) * scale
        st_w = jnp.where(has_gas, st, 1.0)
        frac = _dust.trapping_fractions(st_w, ratio)
    return {"st": st, "epstein_invalid": invalid, "fraction": frac, "ratio": ratio}


def _sech2_integral(a, b, h):
    """int_a^b sech^2(z/h) dz = h (tanh(b/h) - tanh(a/h)) for b > a, else 0 (stable, grad-safe)."""
    ok = b > a
    bb = jnp.where(ok, b, a + h)
    return jnp.where(ok, (bb - a) * sech2_cell_average(a, bb, h), 0.0)


def disc_radial_extent(profile: DiscProfile):
    """(r_lo, r_hi): the first and last profile radius with Sigma > 0 and H_sg > 0 [cm]."""
    healthy = (profile.sigma > 0) & (profile.h_sg > 0)
    r_lo = jnp.min(jnp.where(healthy, profile.r, jnp.inf))
    r_hi = jnp.max(jnp.where(healthy, profile.r, 0.0))
    return r_lo, r_hi


def cell_gas_density(profile: DiscProfile, r, R, z0, z1, phi, spiral: SpiralParams):
    """Cell-averaged gas density [g cm^-3]: Sigma(R, phi)/(2 H_sg) (1/(z1 - z0)) int sech^2(z/H_sg) dz.

    On a spherical grid z = r cos(theta) and dV = r^2 dr d(cos theta) dphi, so at the shell
    radius r the mean over z0 = r cos(theta_1) .. z1 = r cos(theta_0) is the exact cell mean in
    theta of the vertical profile. The integral runs only over the part of the cell inside the
    disc's cylindrical edges r_lo <= R <= r_hi (|z| <= sqrt(r^2 - r_lo^2), |z| >= sqrt(r^2 - r_hi^2)),
    so cells cut by the inner or outer edge get their share; Sigma, H_sg are taken at the cell-
    centre R clipped into [r_lo, r_hi]."""
    r_lo, r_hi = disc_radial_extent(profile)
    R_eval = jnp.clip(R, r_lo, r_hi)
    loc = profile_at(profile, R_eval)
    A, _ = spiral_amplitude_at(loc, spiral)
    h = jnp.where(loc["valid"], loc["h_sg"], 1.0)
    sig = loc["sigma"] * (1.0 + A * spiral_pattern(R_eval, phi, spiral))
    z_hi = jnp.sqrt(jnp.maximum(r * r - r_lo * r_lo, 0.0))
    z_lo = jnp.sqrt(jnp.maximum(r * r - r_hi * r_hi, 0.0))
    up = _sech2_integral(jnp.maximum(jnp.maximum(z0, 0.0), z_lo), jnp.minimum(jnp.maximum(z1, 0.0), z_hi), h)
    dn = _sech2_integral(jnp.maximum(jnp.maximum(-z1, 0.0), z_lo), jnp.minimum(jnp.maximum(-z0, 0.0), z_hi), h)
    return sig / (2.0 * h) * (up + dn) / (z1 - z0)


def density_fields(profile: DiscProfile, r, R, z0, z1, phi, volumes, hemisphere_factor,
                   spiral: SpiralParams, dust: _dust.DustParams):
    """Pure kernel: gas and per-species dust density [g cm^-3] on cells.

    r: cell shell radius; R, phi: cell-centre cylindrical radius and azimuth; z0 < z1 the cell's
    height range at r (see :func:`cell_gas_density`); all broadcast to the cell shape S.
    Returns rho_gas (S), rho_dust (n_dust, *S) and diagnostics (trapping scale, clipped-amplitude
    cells, Epstein-invalid dust mass fraction, masses). Differentiable in ``profile``,
    dust.a_max, dust.q.
    """
    r_lo, r_hi = disc_radial_extent(profile)
    R = jnp.clip(R, r_lo, r_hi)
    rho_g = cell_gas_density(profile, r, R, z0, z1, phi, spiral)
    md = midplane_dust(profile, R, phi, spiral, dust)
    rho_d = md["fraction"] * rho_g[None]
    m_gas = hemisphere_factor * jnp.sum(rho_g * volumes)
    m_dust_raw = hemisphere_factor * jnp.sum(rho_d * volumes[None])
    if dust.mode == "trapping":
        scale = dust.dust_to_gas * m_gas / jnp.where(m_dust_raw > 0, m_dust_raw, 1.0)
    else:
        scale = jnp.asarray(1.0)
    rho_d = rho_d * scale
    m_dust = hemisphere_factor * jnp.sum(rho_d * volumes[None])
    loc = profile_at(profile, R)
    _, clipped = spiral_amplitude_at(loc, spiral)
    inval_mass = hemisphere_factor * jnp.sum(jnp.where(md["epstein_invalid"], rho_d, 0.0) * volumes[None])
    diag = {
        "trapping_scale": scale,
        "n_clipped_cells": jnp.sum(clipped & (rho_g > 0)),
        "epstein_invalid_mass_fraction": inval_mass / jnp.where(m_dust > 0, m_dust, 1.0),
        "mass_gas": m_gas,
        "mass_dust": m_dust,
    }
    return rho_g, rho_d, diag


_density_fields_jit = jax.jit(density_fields)


def cylindrical_coordinates(grid: SphericalGrid):
    """(R, z, phi) of the cell centres, each shaped (n_r, n_theta, n_phi) [cm, cm, rad]."""
    r = grid.r_centres[:, None, None]
    th = grid.theta_centres[None, :, None]
    ph = grid.phi_centres[None, None, :]
    R = r * np.sin(th) + 0.0 * ph
    z = r * np.cos(th) + 0.0 * ph
    return R, z, np.broadcast_to(ph, R.shape)


def cell_height_ranges(grid: SphericalGrid):
    """(z0, z1) = r_c cos(theta_1), r_c cos(theta_0) per cell, shape (n_r, n_theta, 1) [cm]."""
    r = grid.r_centres[:, None, None]
    mu = np.cos(grid.theta_walls)
    return r * mu[None, 1:, None], r * mu[None, :-1, None]


# ------------------------------------------------------------------------------ the model
@dataclasses.dataclass(frozen=True, eq=False)
class DiscModel:
    """A 3D disc on a grid (cgs): grid, rho_gas (n_r, n_theta, n_phi), rho_dust (n_dust, ...),
    grain bin walls/centres [cm], the 1D profile, the resolved spiral and dust parameters,
    and diagnostics (``info``: masses, trapping scale, clipped cells, Epstein-invalid fraction,
    the analytic gas mass and the relative grid-mass error)."""

    grid: SphericalGrid
    rho_gas: np.ndarray
    rho_dust: np.ndarray
    a_walls: np.ndarray
    a_centres: np.ndarray
    profile: DiscProfile
    spiral: SpiralParams
    dust: _dust.DustParams
    info: dict

    @property
    def n_dust(self) -> int:
        return int(self.rho_dust.shape[0])

    def dust_opacities(self, table=None):
        """Per-species (kabs, ksca, g), each (n_dust, n_lam), and the table wavelengths [um]."""
        table = table if table is not None else _dust.load_opacity_table()
        kabs, ksca, g = _dust.bin_opacities(self.a_walls, self.dust.q, table, self.dust.rho_s)
        return np.asarray(kabs), np.asarray(ksca), np.asarray(g), table.lam_um


def analytic_gas_mass(profile: DiscProfile) -> float:
    """int 2 pi R Sigma(R) dR of the interpolated profile, the mass the grid should hold [g].

    Exact for the interpolant: on each interval between two healthy profile radii Sigma is the
    power law Sigma_k (R/r_k)^s, whose integral is 2 pi Sigma_k r_k^2 (e^((2+s) d) - 1)/(2+s),
    d = ln(r_k+1/r_k). The spiral term integrates to zero over phi."""
    r = np.asarray(profile.r, dtype=np.float64)
    sig = np.asarray(profile.sigma, dtype=np.float64)
    ok = (sig > 0) & (np.asarray(profile.h_sg) > 0)
    both = ok[:-1] & ok[1:]
    d = np.diff(np.log(r))
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = np.where(both, np.log(np.where(ok[1:], sig[1:], 1.0) / np.where(ok[:-1], sig[:-1], 1.0)) / d, 0.0)
    p = 2.0 + slope
    small = np.abs(p * d) < 1e-8
    fac = np.where(small, d * (1 + 0.5 * p * d), np.expm1(p * d) / np.where(small, 1.0, p))
    return float(np.sum(np.where(both, 2 * np.pi * sig[:-1] * r[:-1] ** 2 * fac, 0.0)))


def build_disc_model(profile: DiscProfile, grid: SphericalGrid | None = None, *,
                     spiral: SpiralParams | None = None, dust: _dust.DustParams | None = None,
                     **grid_kwargs) -> DiscModel:
    """The 3D disc: gas and dust densities on ``grid`` (chosen by :func:`sgdisc.grid.choose_grid`
    from the profile if None; ``grid_kwargs`` go there). ``profile`` must be one disc."""
    if not isinstance(profile, DiscProfile):
        raise ValueError("profile must be a sgdisc.disc.DiscProfile")
    if profile.batch_shape != ():
        raise ValueError(f"profile must be a single disc (batch shape (), got {profile.batch_shape}); "
                         "index it, e.g. profile[0]")
    spiral = spiral if spiral is not None else SpiralParams()
    dust = dust if dust is not None else _dust.DustParams()
    if not isinstance(spiral, SpiralParams) or not isinstance(dust, _dust.DustParams):
        raise ValueError("spiral must be SpiralParams and dust DustParams (see make_spiral_params, "
                         "sgdisc.dust.make_dust_params)")
    if dust.mode not in _dust.MODES or dust.drag not in _dust.DRAG_LAWS:
        raise ValueError(f"dust.mode must be one of {_dust.MODES} and dust.drag one of {_dust.DRAG_LAWS}")
    if spiral.amplitude not in AMPLITUDE_MODES:
        raise ValueError(f"spiral.amplitude must be one of {AMPLITUDE_MODES}")
    if not isinstance(dust.n_dust, (int, np.integer)) or dust.n_dust < 1:
        raise ValueError("n_dust must be an integer >= 1")
    if not dust.a_max > dust.a_min:
        raise ValueError("a_max must exceed a_min")
    if np.isnan(spiral.m):
        from .disc import mass_ratio

        q = float(mass_ratio(profile))
        spiral = dataclasses.replace(spiral, m=float(arms_from_mass(q)))
    if spiral.m < 1:
        raise ValueError(f"m must be >= 1 (got {spiral.m})")
    if grid is None:
        grid = choose_grid(profile, m=spiral.m, b=spiral.b, **grid_kwargs)
    n_phi = grid.shape[2]
    spiral_dropped = n_phi == 1
    if spiral_dropped:  # an axisymmetric grid holds the azimuthal mean: no spiral (A = 0)
        spiral = dataclasses.replace(spiral, amplitude="fixed_beta", beta_fixed=float("inf"))
    elif n_phi <= spiral.m:
        raise ValueError(f"the grid has n_phi = {n_phi} azimuthal cells, too few for m = {spiral.m:g} arms "
                         "(need n_phi > m, and n_phi >= 8 m to resolve them; or n_phi = 1 for an "
                         "axisymmetric model)")
    R, _, phi = cylindrical_coordinates(grid)
    z0, z1 = cell_height_ranges(grid)
    r_c = jnp.asarray(grid.r_centres[:, None, None])
    rho_g, rho_d, diag = _density_fields_jit(
        profile, r_c, jnp.asarray(R), jnp.asarray(z0), jnp.asarray(z1), jnp.asarray(phi), jnp.asarray(grid.volumes),
        grid.hemisphere_factor, spiral, dust)
    walls = np.asarray(_dust.size_bin_walls(dust.a_min, dust.a_max, dust.n_dust))
    info = {k: float(v) for k, v in diag.items()}
    info["m"] = int(spiral.m)
    info["spiral_dropped"] = int(spiral_dropped)
    m_ref = analytic_gas_mass(profile)
    info["mass_gas_analytic"] = m_ref
    info["mass_gas_rel_error"] = info["mass_gas"] / m_ref - 1.0 if m_ref > 0 else 0.0
    return DiscModel(grid=grid, rho_gas=np.asarray(rho_g), rho_dust=np.asarray(rho_d),
                     a_walls=walls, a_centres=np.sqrt(walls[1:] * walls[:-1]), profile=profile,
                     spiral=spiral, dust=dust, info=info)


# ------------------------------------------------------------------------- map sampling
def surface_density_map(profile: DiscProfile, x, y, spiral: SpiralParams | None = None):
    """Face-on Sigma(x, y) [g cm^-2] at Cartesian points x, y [cm] (analytic, not grid-sampled)."""
    spiral = spiral if spiral is not None else SpiralParams()
    x = jnp.asarray(x)
    y = jnp.asarray(y)
    R = jnp.hypot(x, y)
    phi = jnp.mod(jnp.arctan2(y, x), 2 * jnp.pi)
    return surface_density(profile, R, phi, spiral)


def sample_cartesian(grid: SphericalGrid, field, x, y, z):
    """Nearest-cell values of a grid field (..., n_r, n_theta, n_phi) at Cartesian points [cm];
    0 outside the grid. Mirrored grids are sampled at |z|."""
    field = np.asarray(field)
    x, y, z = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(z, float))
    if grid.mirror:
        z = np.abs(z)
    r = np.sqrt(x * x + y * y + z * z)
    th = np.arccos(np.clip(z / np.where(r > 0, r, 1.0), -1, 1))
    ph = np.mod(np.arctan2(y, x), 2 * np.pi)
    ir = np.searchsorted(grid.r_walls, r) - 1
    it = np.searchsorted(grid.theta_walls, th) - 1
    ip = np.clip(np.searchsorted(grid.phi_walls, ph) - 1, 0, grid.shape[2] - 1)
    inside = (ir >= 0) & (ir < grid.shape[0]) & (it >= 0) & (it < grid.shape[1])
    irc = np.clip(ir, 0, grid.shape[0] - 1)
    itc = np.clip(it, 0, grid.shape[1] - 1)
    vals = field[..., irc, itc, ip]
    return np.where(inside, vals, 0.0)
