"""Dust temperature models behind one interface: ``semi-analytic``, ``mcrt-2d``, ``mcrt-3d``.

All three return a temperature array (n_species, n_r, n_theta, n_phi) [K] for the ray tracer,
which never knows which model produced it.

- ``semi-analytic``: T(cell) = ``semi_analytic_midplane(R_cyl)`` at the cell's cylindrical radius
  R = r sin(theta), vertically isothermal, the same for every species: without a star
  max(T_mid(R), T_irr), the disc solver's midplane temperature (log-log interpolation in R; the
  end values beyond the profile's range); with a star T^4 = max(T_mid, T_irr)^4 + T_*^4, the
  passive irradiated-disc interior temperature of Chiang & Goldreich (1997) with the grazing
  angle from the disc's own tau_* = 1 surface (docs/rt.md "Temperature models compared"). Pure
  jnp: differentiable with respect to the profile.
- ``mcrt-2d``: Monte Carlo radiative equilibrium on the azimuthally averaged (mass-conserving)
  density, the result broadcast over phi (axisymmetric heating, Hall et al. 2016 style).
  Sources: the star, T_irr (isotropic field at the outer boundary) and, optionally, the disc's
  accretion heating (``accretion_heating=True``: ``sources.accretion_heat_source``).
- ``mcrt-3d``: Monte Carlo on the full 3D density. With ``diffusion=True`` (the pipeline's
  choice) by default the hybrid of docs/rt.md "A 3D hybrid": the absorbed energy per gram is
  averaged over phi in every (r, theta) ring (energy is linear in the packets, so the average is
  unbiased where a 3D cell's T(E) is biased low by starvation), and the optically thick interior
  (Rosseland tau > 3 from the pole and the inner edge, or a poorly sampled ring) is re-solved by
  3D diffusion with the 3D, arm-following accretion heating (``ring_energy=False``: the bare
  per-cell temperatures, filled only where poorly sampled).
MC temperatures are numpy arrays with no derivative: an image built on them is differentiable
with respect to density only (temperature held fixed, i.e. a stop-gradient).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..disc import DiscProfile
from ..grid import SphericalGrid
from .diffusion import DiffusionInfo, diffusion_fill
from .mcrt import MCConfig, MCResult, run_mcrt
from .opacity import emission_from_temperature, make_dust_tables, temperature_from_emission
from ..structure import interp_columns
from .sources import HEATING_MODES, Star, accretion_heat_source

__all__ = ["TEMPERATURE_MODELS", "TemperatureResult", "dust_temperature", "semi_analytic_midplane",
           "semi_analytic_temperature", "stellar_midplane_temperature", "grazing_angle", "surface_angle",
           "mc_heat_source"]

TEMPERATURE_MODELS = ("semi-analytic", "mcrt-2d", "mcrt-3d")


@dataclasses.dataclass(frozen=True)
class TemperatureResult:
    """temperature (n_species, n_r, n_theta, n_phi) [K]; ``mc`` holds the Monte Carlo diagnostics."""

    temperature: object
    model: str
    mc: MCResult | None = None
    diffusion: DiffusionInfo | None = None  # what the diffusion fill-in did (``dust_temperature(diffusion=True)``)
    parts: object = None  # (P,) + temperature.shape: independent part-run temperatures (MC only; P = 4)


# Passive irradiated-disc constants (Chiang & Goldreich 1997; Kenyon & Hartmann 1987), measured
# against the Monte Carlo in docs/rt.md "Temperature models compared".
STAR_KAPPA = 0.77  # cm^2 per g of GAS: Planck-mean absorption at T_eff = 4350 K of the default dust
#                    (a = 0.1 um - 2 mm, q = 3.5, silicate, 77 cm^2/g of dust) x dust-to-gas 0.01
STAR_F_IN = 0.5  # fraction of the intercepted stellar flux phi F_* the interior receives (half of
#                  the surface layer's re-emission goes inwards)
STAR_N_PSI = 160  # angles of the surface search, 0 .. STAR_PSI_MAX above the midplane
STAR_PSI_MAX = 1.4  # rad (sin psi = 0.985)


def surface_angle(profile: DiscProfile, kappa_star: float = STAR_KAPPA, n_psi: int = STAR_N_PSI):
    """psi_s(r) [rad] of the starlight's tau_* = 1 surface on the profile's radii (see
    ``_surface_angle``; jitted, differentiable)."""
    return _surface_angle_jit(profile, jnp.asarray(kappa_star, dtype=jnp.float64), n_psi=int(n_psi))


def _surface_angle(profile: DiscProfile, kappa_star, n_psi: int):
    """Angle psi_s(r) [rad] above the midplane, seen from the star, of the surface where the
    starlight's radial optical depth reaches 1, on the profile's radii (jnp, differentiable):

        tau_*(r, psi) = int_{r_in}^{r} kappa_* rho(r', z = r' sin psi) dr',
        rho = Sigma/(2 h_sg) sech^2(z/h_sg)      (the structure stage's vertical profile)

    psi_s is non-decreasing in r (the column along a ray only grows), so the disc never shadows
    itself in this picture. Radii without gas hold the last psi_s.

    The crossing tau_* = 1 is found on a C^1 representation of L(psi) = ln tau_*(r, psi): on the
    n_psi grid angles, the cubic Hermite interpolant of L with its exact slope
    L' = (d tau_*/d psi)/tau_* (d/dpsi sech^2 u = -2 sech^2 u tanh u du/dpsi, integrated like
    tau_*), solved by safeguarded Newton from the secant root in the bracketing interval. So psi_s
    and its derivatives are continuous when a radius's crossing passes a grid angle. With the
    secant (log-linear) interpolant alone, d psi_s / d theta jumped there, and at 256 radii such
    kinks lay everywhere in parameter space (issue 16: the fit's reverse-mode gradient of chi^2
    was 3x its central difference at case C's optimum, and LM stalled on the kinks)."""
    r = jnp.asarray(profile.r)
    sig = jnp.asarray(profile.sigma)
    h = jnp.asarray(profile.h_sg)
    ok = (sig > 0) & (h > 0)
    hs = jnp.where(ok, h, r)
    psi = jnp.linspace(0.0, STAR_PSI_MAX, n_psi)
    u = r[:, None] * jnp.sin(psi)[None, :] / hs[:, None]  # >= 0
    e = jnp.exp(-2.0 * u)  # one exponential for both: sech^2 u = 4e/(1+e)^2, tanh u = (1-e)/(1+e)
    s2 = 4.0 * e / (1.0 + e) ** 2
    pre = jnp.where(ok[:, None], kappa_star * sig[:, None] / (2.0 * hs[:, None]), 0.0)
    a = pre * s2
    # d/dpsi of the integrand: -2 sech^2 u tanh u (r cos psi / h)
    da = pre * (-2.0 * s2 * (1.0 - e) / (1.0 + e)) * (r[:, None] * jnp.cos(psi)[None, :] / hs[:, None])
    dr = jnp.diff(r)[:, None]

    def cumulative(f):
        return jnp.concatenate([jnp.zeros((1, n_psi)), jnp.cumsum(0.5 * (f[1:] + f[:-1]) * dr, axis=0)], axis=0)

    tau, dtau = cumulative(a), cumulative(da)
    # tau falls with psi at fixed r: the bracket [psi_j, psi_j+1] holds tau = 1
    n_above = jnp.sum(tau >= 1.0, axis=1)
    j = jnp.clip(n_above - 1, 0, n_psi - 2)
    idx = jnp.stack([j, j + 1], axis=1)
    pair, dpair = jnp.take_along_axis(tau, idx, axis=1), jnp.take_along_axis(dtau, idx, axis=1)
    tiny = 1e-300
    lt = jnp.log(jnp.maximum(pair, tiny))
    y0, y1 = lt[:, 0], lt[:, 1]
    dpsi = psi[1] - psi[0]
    secant = y1 - y0
    # slopes per unit t (t = (psi - psi_j) / dpsi); where tau underflows, the secant slope
    m = jnp.where(pair > 1e-200, dpair / jnp.maximum(pair, tiny) * dpsi, secant[:, None])
    m0, m1 = m[:, 0], m[:, 1]
    t = jnp.clip(y0 / jnp.where(secant != 0, -secant, 1.0), 0.0, 1.0)  # the secant root: the start

    def hermite(t):
        t2, t3 = t * t, t * t * t
        p = (2 * t3 - 3 * t2 + 1) * y0 + (t3 - 2 * t2 + t) * m0 + (-2 * t3 + 3 * t2) * y1 + (t3 - t2) * m1
        dp = (6 * t2 - 6 * t) * y0 + (3 * t2 - 4 * t + 1) * m0 + (-6 * t2 + 6 * t) * y1 + (3 * t2 - 2 * t) * m1
        return p, dp

    def newton(t):  # one step on the cubic, kept in the bracket (p(0) = y0 >= 0 > y1 = p(1))
        p, dp = hermite(t)
        return jnp.clip(t - p / jnp.where(dp < 0, dp, -1.0), 0.0, 1.0)

    t0 = jax.lax.stop_gradient(t)
    for _ in range(5):  # converge without derivatives ...
        t0 = jax.lax.stop_gradient(newton(t0))
    t = newton(t0)  # ... and differentiate one step at the root: the implicit derivative -dp/(dp/dt)
    ps = jnp.where(n_above == 0, 0.0, jnp.where(n_above == n_psi, psi[-1], psi[j] + t * dpsi))
    return jnp.maximum(jax.lax.cummax(ps), 0.0)


_surface_angle_jit = jax.jit(_surface_angle, static_argnames=("n_psi",))


def grazing_angle(profile: DiscProfile, R_cm, star: Star, kappa_star: float = STAR_KAPPA):
    """Grazing angle of starlight on the disc [rad] (jnp, differentiable):

        phi(R) = 0.4 R*/R + d psi_s / d ln R

    The starlight between the angles psi_s(R) and psi_s(R + dR) above the midplane, L_* d psi_s / 2
    per face, is absorbed on the area 2 pi R dR: the flux per unit area is phi F_* with
    F_* = sigma T_eff^4 (R*/R)^2, so this phi conserves the stellar energy exactly for the surface
    ``surface_angle`` (the flaring term R d(H_s/R)/dR of Chiang & Goldreich 1997 Eq. 5 with the
    surface found from the disc's own density); 0.4 R*/R is the finite star (CG97)."""
    r = jnp.asarray(profile.r)
    ps = surface_angle(profile, kappa_star)
    lnr = jnp.log(r)
    dps = jnp.gradient(ps, lnr)
    R = jnp.asarray(R_cm)
    return _grazing_from_slope(R, jnp.interp(jnp.log(R), lnr, dps), star)


def _grazing_from_slope(R, dpsi_dlnr, star: Star):
    """phi = 0.4 R*/R + max(d psi_s / d ln R, 0) (``grazing_angle``), the slope given at R."""
    return 0.4 * star.rstar_cm / R + jnp.maximum(dpsi_dlnr, 0.0)


def _stellar_t4(R, phi, star: Star, f_in: float):
    """T_*^4 = f_in phi (R*/R)^2 T_eff^4 (``stellar_midplane_temperature``)."""
    return f_in * phi * (star.rstar_cm / R) ** 2 * star.teff_k**4


def stellar_midplane_temperature(profile: DiscProfile, R_cm, star: Star, kappa_star: float = STAR_KAPPA,
                                 f_in: float = STAR_F_IN):
    """Midplane temperature of the passive, optically thick disc interior heated by the star [K]:

        T_*^4 = f_in phi(R) (R*/R)^2 T_eff^4

    the face absorbs phi F_* (``grazing_angle``) in its surface layer, which re-emits half of it
    inwards (f_in = 1/2); the interior re-radiates that from the face (Chiang & Goldreich 1997
    Eq. 12a, who write the absorbed flux as (alpha/2) F_*, hence their alpha/4; Kenyon & Hartmann
    1987; Dullemond et al. 2001). With f_in = 1/2 the finite-star term alone is the exact flat
    blackbody disc, T^4 -> (2/(3 pi)) (R*/R)^3 T_eff^4; f_in = 1/2 also matches the Monte Carlo
    (docs/rt.md "Temperature models compared")."""
    R = jnp.asarray(R_cm)
    return _stellar_t4(R, grazing_angle(profile, R, star, kappa_star), star, f_in) ** 0.25


def semi_analytic_midplane(profile: DiscProfile, R_cm, t_irr=0.0, star: Star | None = None, *,
                           kappa_star: float = STAR_KAPPA, f_in: float = STAR_F_IN):
    """Midplane T(R) [K] at cylindrical radii ``R_cm`` (jnp, differentiable in the profile).

    T_acc = max(T_mid(R), T_irr): the disc solver's midplane temperature (its own dissipation
    balanced by cooling against the T_irr bath), log-log interpolated in R (end values beyond the
    profile's range; truncated radii -> T_irr).
    star=None: T = T_acc (the published Hall et al. 2016 model).
    star given: T^4 = T_acc^4 + T_*^4 with T_* the passive irradiated-disc interior temperature
    (``stellar_midplane_temperature``): heating rates add (each source's contribution to the
    midplane T^4 of an optically thick disc is linear in its flux; Nakamoto & Nakagawa 1994).
    """
    r_p = jnp.asarray(profile.r)
    if r_p.ndim != 1:
        raise ValueError("profile: pass a single disc (index a batched DiscProfile first)")
    cols = midplane_columns(profile, star, kappa_star)
    R = jnp.asarray(R_cm)
    lnR = jnp.log(jnp.maximum(R, 1e-300))
    V = interp_columns(lnR, jnp.log(r_p), jnp.stack(list(cols.values()), axis=-1))
    at_R = {k: V[..., j] for j, k in enumerate(cols)}
    return midplane_from_columns(at_R, R, r_p[0], t_irr, star, f_in)


def midplane_columns(profile: DiscProfile, star: Star | None = None, kappa_star: float = STAR_KAPPA) -> dict:
    """The node values (on the profile's radii) that :func:`semi_analytic_midplane` interpolates
    linearly in ln R: ``ln_t_acc`` = ln T_mid (truncated radii: ln 1e-30) and, with a star,
    ``dpsi_dlnr`` = d psi_s / d ln R of the starlight's surface (``grazing_angle``). Interpolate
    them at the sample radii (e.g. in one pass with the density: ``structure.profile_at``'s extra
    columns) and combine with :func:`midplane_from_columns`."""
    cols = {"ln_t_acc": jnp.log(jnp.maximum(jnp.asarray(profile.temperature), 1e-30))}
    if star is not None:
        if not isinstance(star, Star):
            raise ValueError("star must be a sgdisc.rt.Star (or None)")
        cols["dpsi_dlnr"] = jnp.gradient(surface_angle(profile, kappa_star), jnp.log(jnp.asarray(profile.r)))
    return cols


def midplane_from_columns(at_R: dict, R_cm, r_in_cm, t_irr=0.0, star: Star | None = None, f_in: float = STAR_F_IN):
    """Midplane T [K] at radii R from :func:`midplane_columns` interpolated there (``at_R``); the
    profile's first radius r_in holds the stellar term inside it (no disc there, e.g. an image's
    central pixel). Eq. of :func:`semi_analytic_midplane`."""
    T = jnp.exp(at_R["ln_t_acc"])
    # truncated radii have T = 0: the floor T_irr then applies there
    T = jnp.where(T > 1e-20, T, 0.0)
    T = jnp.maximum(T, t_irr)
    if star is None:
        return T
    Rs = jnp.maximum(jnp.asarray(R_cm), r_in_cm)
    return (T**4 + _stellar_t4(Rs, _grazing_from_slope(Rs, at_R["dpsi_dlnr"], star), star, f_in)) ** 0.25


def semi_analytic_temperature(grid: SphericalGrid, profile: DiscProfile, t_irr=0.0, n_species: int = 1,
                              star: Star | None = None, **kw):
    """T = semi_analytic_midplane(r sin theta, t_irr, star), vertically isothermal, the same for
    every species (jnp, differentiable); star=None is the accretion-only model."""
    R = (grid.r_centres[:, None, None] * np.sin(grid.theta_centres)[None, :, None]
         * np.ones(grid.shape))
    T = semi_analytic_midplane(profile, R, t_irr, star, **kw)
    return jnp.broadcast_to(T[None], (n_species,) + grid.shape)


def mc_heat_source(grid: SphericalGrid, profile: DiscProfile, rho_dust, rho_gas=None,
                   heating: str = "solver") -> np.ndarray:
    """The disc's accretion heating per cell [erg/s] for ``run_mcrt(heat_source=...)`` on ``grid``.

    rho_gas given: ``sources.accretion_heat_source(grid, profile, rho_gas, heating)``. rho_gas None:
    the axisymmetric gas of the profile (``structure.build_disc_model`` on the grid's r/theta walls,
    one phi cell) gives each (r, theta) ring's heating, shared out over phi in proportion to the
    total dust density (= the gas for well-mixed dust). Heating in dust-free cells is dropped
    (the Monte Carlo needs dust to hold it; with gas-following dust there is none there).
    """
    rho_dust = np.asarray(rho_dust, dtype=np.float64)
    if rho_dust.ndim == 3:
        rho_dust = rho_dust[None]
    if rho_gas is not None:
        q = accretion_heat_source(grid, profile, rho_gas, heating)
    else:
        from ..dust import make_dust_params
        from ..structure import build_disc_model

        g1 = SphericalGrid(grid.r_walls, grid.theta_walls, np.array([grid.phi_walls[0], grid.phi_walls[-1]]),
                           grid.mirror)
        m1 = build_disc_model(profile, g1, dust=make_dust_params(n_dust=1))
        ring = accretion_heat_source(g1, profile, m1.rho_gas, heating)  # (n_r, n_theta, 1)
        w = rho_dust.sum(0) * grid.volumes
        wsum = w.sum(-1, keepdims=True)
        q = ring * np.where(wsum > 0, w / np.where(wsum > 0, wsum, 1.0), 0.0)
    return np.where(rho_dust.sum(0) > 0, q, 0.0)


def dust_temperature(model: str, grid: SphericalGrid, *, rho=None, opacities=None, star: Star | None = None,
                     profile: DiscProfile | None = None, t_irr: float = 0.0, n_packets: int = 1_000_000,
                     seed: int = 0, key=None, config: MCConfig = MCConfig(), accretion_heating=False,
                     rho_gas=None, heat_source=None, diffusion: bool = False, tau_all: float | None = None,
                     ring_energy: bool | None = None, **mc_kwargs) -> TemperatureResult:
    """Dust temperature for the ray tracer with one of ``TEMPERATURE_MODELS``.

    semi-analytic needs ``profile`` (and rho only for the number of species); with ``star`` it adds
    the stellar heating (``semi_analytic_midplane``; star=None: the accretion-only model). The MC
    models need rho (n_species, n_r, n_theta, n_phi) [g cm^-3], opacities and a star (or another
    source); ``t_irr`` is then an isotropic external field entering through the outer boundary
    (and the floor of the semi-analytic model). Internal heating for the MC: ``heat_source``
    (erg/s per cell of ``grid``, both hemispheres) or ``accretion_heating=True`` / "solver" /
    "total" (built from ``profile`` by ``mc_heat_source``, with ``rho_gas`` if given; True means
    "solver", the dissipation the disc solver balances). mcrt-2d sums the heating over phi.
    ``diffusion=True``: optically thick cells the Monte Carlo samples poorly are replaced by the
    radiative-diffusion solution (``sgdisc.rt.diffusion``; Min et al. 2009); off by default so that
    the bare Monte Carlo can be compared with RADMC-3D, on in ``sgdisc.pipeline``. tau_all: with
    diffusion, also fill every cell deeper than this Rosseland optical depth (from the pole and the
    inner edge) whatever its statistics (None: ``diffusion.TAU_ALL``; the pipeline uses 3).
    ring_energy (mcrt-3d with diffusion; None means True): the phi-averaged-energy hybrid above,
    with the ring statistics (summed visits, mass-weighted error) choosing the poorly sampled cells.
    Extra keyword arguments go to ``run_mcrt``.
    """
    if model not in TEMPERATURE_MODELS:
        raise ValueError(f"model must be one of {TEMPERATURE_MODELS}, got {model!r}")
    if model == "semi-analytic":
        if profile is None:
            raise ValueError("profile: the semi-analytic model needs the disc solver's DiscProfile")
        ns = 1 if rho is None else int(np.shape(rho)[0]) if np.ndim(rho) == 4 else 1
        return TemperatureResult(semi_analytic_temperature(grid, profile, t_irr, ns, star=star), model)
    if rho is None or opacities is None:
        raise ValueError("rho and opacities are needed for the Monte Carlo models")
    rho = np.asarray(rho, dtype=np.float64)
    if rho.ndim == 3:
        rho = rho[None]
    if accretion_heating is not False and accretion_heating is not None:
        if heat_source is not None:
            raise ValueError("accretion_heating: give either accretion_heating or heat_source, not both")
        if profile is None:
            raise ValueError("profile: accretion_heating needs the disc solver's DiscProfile")
        mode = "solver" if accretion_heating is True else accretion_heating
        if mode not in HEATING_MODES:
            raise ValueError(f"accretion_heating must be True, False or one of {HEATING_MODES}, got {mode!r}")
        heat_source = mc_heat_source(grid, profile, rho, rho_gas, mode)
    if heat_source is not None:
        heat_source = np.asarray(heat_source, dtype=np.float64)
        if heat_source.shape != tuple(grid.shape):
            raise ValueError(f"heat_source: shape {heat_source.shape} does not match grid {grid.shape}")
    tables = mc_kwargs.pop("tables", None)
    if tables is None:
        tables = make_dust_tables(opacities, mc_kwargs.get("lam_um"), mc_kwargs.get("scattering_mode", 1))
    kw = dict(seed=seed, key=key, t_ext=float(t_irr), config=config, tables=tables, **mc_kwargs)
    fill_kw = {} if tau_all is None else {"tau_all": float(tau_all)}
    if model == "mcrt-3d" or grid.shape[2] == 1:
        res = run_mcrt(grid, rho, opacities, star, n_packets, heat_source=heat_source, **kw)
        if not diffusion:
            return TemperatureResult(res.temperature, model, res, None, res.temperature_parts)
        if model == "mcrt-3d" and grid.shape[2] > 1 and ring_energy is not False:
            T0, terr, visits, parts0 = _ring_average(grid, rho, tables, res)
        else:
            T0, terr, visits, parts0 = res.temperature, res.t_error, res.visits, res.temperature_parts
        T, info = diffusion_fill(grid, rho, tables, T0, terr, heat_source, visits=visits, **fill_kw)
        return TemperatureResult(T, model, res, info, _fill_parts(grid, rho, tables, parts0, terr, heat_source,
                                                                  info, T))
    # mcrt-2d: azimuthal mass-weighted average (volumes share the phi factor dphi)
    dphi = np.diff(grid.phi_walls)
    rho2 = np.sum(rho * dphi[None, None, None, :], axis=-1, keepdims=True) / dphi.sum()
    g2 = SphericalGrid(grid.r_walls, grid.theta_walls, np.array([grid.phi_walls[0], grid.phi_walls[-1]]), grid.mirror)
    hs2 = None if heat_source is None else heat_source.sum(-1, keepdims=True)
    if hs2 is not None:
        hs2 = np.where(rho2.sum(0) > 0, hs2, 0.0)
    res = run_mcrt(g2, rho2, opacities, star, n_packets, heat_source=hs2, **kw)
    T2, info, parts = res.temperature, None, res.temperature_parts
    if diffusion:
        T2, info = diffusion_fill(g2, rho2, tables, res.temperature, res.t_error, hs2, visits=res.visits, **fill_kw)
        parts = _fill_parts(g2, rho2, tables, res.temperature_parts, res.t_error, hs2, info, T2)
    T = np.broadcast_to(T2, rho.shape).copy()
    if parts is not None:
        parts = np.broadcast_to(parts, (parts.shape[0],) + rho.shape).copy()
    return TemperatureResult(T, model, res, info, parts)


def _fill_parts(grid, rho, tables, parts, t_error, heat_source, info, t_full):
    """The part-run temperatures, each filled in on the full run's cells (so that their scatter
    measures the noise of the full run as filled; Picard started from the full run's answer), or None."""
    if parts is None:
        return None
    return np.stack([diffusion_fill(grid, rho, tables, tp, t_error, heat_source, fill_mask=info.filled,
                                    t_init=t_full)[0] for tp in parts])


def _ring_mean_emission(tables, T, mass):
    """T of the mass-weighted phi-mean of the emission per gram in each (r, theta) ring, broadcast
    over phi: e_ring = sum_phi m e(T) / sum_phi m (energy, not T, is averaged: it is linear in the packets)."""
    e = emission_from_temperature(tables, T) * mass
    msum = mass.sum(-1, keepdims=True)
    e_ring = np.where(msum > 0, e.sum(-1, keepdims=True) / np.where(msum > 0, msum, 1.0), 0.0)
    return np.broadcast_to(temperature_from_emission(tables, e_ring), T.shape).copy()


def _ring_average(grid, rho, tables, res):
    """The hybrid's starting point: ring-averaged T of the run and of its parts, the ring's error
    (mass-weighted cell errors added in quadrature: sqrt(sum m^2 dT^2) / sum m; a cell without
    events counts with dT = T) and summed visits."""
    mass = rho * grid.volumes[None]
    T = _ring_mean_emission(tables, res.temperature, mass)
    parts = None if res.temperature_parts is None else np.stack(
        [_ring_mean_emission(tables, tp, mass) for tp in res.temperature_parts])
    msum = mass.sum(-1, keepdims=True)
    # a cell without packet events has no error estimate: count it as 100 % of its ring's T
    dT = np.where(np.isfinite(res.t_error), res.t_error, T)
    terr = np.sqrt(np.sum((mass * dT) ** 2, -1, keepdims=True))
    terr = np.where(msum > 0, terr / np.where(msum > 0, msum, 1.0), np.inf)
    terr = np.broadcast_to(terr, T.shape).copy()
    visits = np.broadcast_to(np.asarray(res.visits).sum(-1, keepdims=True), grid.shape).copy()
    return T, terr, visits, parts
