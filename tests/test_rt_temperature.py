"""The three temperature models behind one interface."""

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import radmc_io as rio
from sgdisc import rt
from sgdisc.disc import DiscProfile, _PROFILE_FIELDS, _PROFILE_SCALARS
from sgdisc.grid import SphericalGrid

REF = pathlib.Path(__file__).parent / "data" / "radmc3d"
# rolled crossing sub-steps: less compile time than the default config, the same computation
# (bit-identical in tests/test_rt_mcrt.py::test_unrolled_default_gives_the_same_bits; on thick discs
# equal to round-off, <= 5e-14 relative)
CFG = rt.MCConfig(n_lanes=1024, unroll_cross=False)


def _profile(T0=300.0, q=0.5, n=64):
    """A hand-built DiscProfile with T = T0 (R / au)^-q from 1 to 100 au (other fields unused)."""
    r = jnp.geomspace(1.0, 100.0, n) * const.AU
    fields = {f: jnp.zeros(n) for f in _PROFILE_FIELDS}
    fields["r"] = r
    fields["temperature"] = T0 * (r / const.AU) ** -q
    scal = {f: jnp.asarray(0.0) for f in _PROFILE_SCALARS}
    return DiscProfile(**fields, **scal)


@pytest.fixture(scope="module")
def grid():
    return SphericalGrid(np.geomspace(2 * const.AU, 80 * const.AU, 17), np.linspace(np.pi / 2 - 0.6, np.pi / 2, 7),
                         np.linspace(0, 2 * np.pi, 5), mirror=True)


def test_semi_analytic_vertically_isothermal(grid):
    prof = _profile()
    T = np.asarray(rt.dust_temperature("semi-analytic", grid, profile=prof).temperature)
    R = grid.r_centres[:, None] * np.sin(grid.theta_centres)[None, :]
    np.testing.assert_allclose(T[0, :, :, 0], 300.0 * (R / const.AU) ** -0.5, rtol=1e-10)  # exact for a power law
    assert np.all(T[..., 1:] == T[..., :1])  # axisymmetric
    Tf = np.asarray(rt.semi_analytic_temperature(grid, prof, t_irr=40.0))
    assert Tf.min() == pytest.approx(40.0) and np.all(Tf >= 40.0)
    np.testing.assert_array_equal(Tf, np.maximum(T, 40.0))


def test_semi_analytic_image_gradient(grid):
    """The image is differentiable through the semi-analytic temperature (and density)."""
    silicate = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    rho = np.full((1,) + grid.shape, 1e-19)
    cam = rt.make_camera(grid, 24, 0.08, 140.0, incl_deg=45.0)

    def flux(T0):
        prof = _profile(T0)
        T = rt.semi_analytic_temperature(grid, prof, t_irr=10.0)
        return jnp.sum(rt.render_image(cam, rho, T, silicate, freq_ghz=[345.0]))

    g = jax.grad(flux)(300.0)
    h = 1e-3
    fd = (flux(300.0 + h) - flux(300.0 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-5) and float(g) > 0


@pytest.mark.extended  # ~35 CPU s of compilation; the 3D MC's phi-averaging (test_mcrt_3d_hybrid_averages_energy_over_phi) is in the same tier
def test_mcrt_2d_equals_3d_on_axisymmetric_density(grid):
    """mcrt-2d (phi-averaged) and mcrt-3d agree within MC noise on an axisymmetric model."""
    silicate = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    star = rt.Star(2 * const.R_SUN, 4000.0)
    rho = np.full((1,) + grid.shape, 1e-21)
    cfg = CFG
    t2 = rt.dust_temperature("mcrt-2d", grid, rho=rho, opacities=silicate, star=star, n_packets=20_000, seed=1, config=cfg)
    t3 = rt.dust_temperature("mcrt-3d", grid, rho=rho, opacities=silicate, star=star, n_packets=20_000, seed=2, config=cfg)
    assert t2.temperature.shape == t3.temperature.shape == (1,) + grid.shape
    assert np.all(t2.temperature[..., 1:] == t2.temperature[..., :1])
    rel = np.abs(t2.temperature - t3.temperature) / t3.temperature
    sig = np.hypot(t3.mc.t_error, np.broadcast_to(t2.mc.t_error, t3.mc.t_error.shape)) / t3.temperature
    assert np.median(rel / sig) < 1.5 and np.median(rel) < 0.02
    with pytest.raises(ValueError, match="model"):
        rt.dust_temperature("lucy", grid)
    with pytest.raises(ValueError, match="profile"):
        rt.dust_temperature("semi-analytic", grid)


def test_emission_from_temperature_inverts_temperature_from_emission():
    """The hybrid averages energy, not T: T -> emis -> T must round-trip, in and below the table."""
    from sgdisc.rt.opacity import emission_from_temperature, make_dust_tables, temperature_from_emission

    tb = make_dust_tables(rio.read_dustkappa(REF / "dustkappa_silicate.inp"))
    T = np.array([[0.0, 0.05, 0.5, 3.0, 17.3, 250.0, 1400.0]])
    e = emission_from_temperature(tb, T)
    assert e[0, 0] == 0.0 and np.all(np.diff(e[0]) > 0)
    np.testing.assert_allclose(temperature_from_emission(tb, e), T, rtol=1e-10)


@pytest.mark.extended  # issue 13 (default suite <= 6 min): the 3D Monte Carlo is this file's costliest program;
# the default run keeps mcrt-2d (the heat source, the analytic limits); the 3D runs are in the extended tier
def test_mcrt_3d_hybrid_averages_energy_over_phi(grid):
    """mcrt-3d with diffusion (the pipeline's max): outside the filled cells each (r, theta) ring
    holds one temperature whose emission, summed over the ring's mass, equals the ring's absorbed
    energy (conservation, to round-off); ring_energy=False keeps the per-cell Monte Carlo."""
    from sgdisc.rt.opacity import emission_from_temperature, make_dust_tables

    silicate = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    star = rt.Star(2 * const.R_SUN, 4000.0)
    phi = 0.5 * (grid.phi_walls[1:] + grid.phi_walls[:-1])
    rho = np.broadcast_to(1e-21 * (1 + 0.8 * np.cos(2 * phi)), grid.shape)[None].copy()  # non-axisymmetric, thin
    cfg = CFG
    kw = dict(rho=rho, opacities=silicate, star=star, n_packets=10_000, seed=3, config=cfg, diffusion=True)
    hyb = rt.dust_temperature("mcrt-3d", grid, **kw)
    bare = rt.dust_temperature("mcrt-3d", grid, ring_energy=False, **kw)
    assert hyb.diffusion.n_filled == 0 and bare.diffusion.n_filled == 0  # optically thin: nothing to fill
    np.testing.assert_array_equal(bare.temperature, bare.mc.temperature)
    T = np.asarray(hyb.temperature)
    assert np.all(T[..., 1:] == T[..., :1])
    e_ring = (emission_from_temperature(make_dust_tables(silicate), T)
              * rho * grid.volumes * grid.hemisphere_factor).sum(-1)
    np.testing.assert_allclose(e_ring, hyb.mc.e_abs.sum(-1), rtol=1e-9)
    assert hyb.parts.shape == (4,) + T.shape and np.all(hyb.parts[..., 1:] == hyb.parts[..., :1])


def _hybrid_vs_2d_thick(grid, dust_scale, n_packets, rel_bound):
    """mcrt-2d vs the mcrt-3d hybrid on the axisymmetric Fig. 6.8a disc (dust density x dust_scale)."""
    import dataclasses

    prof = sgdisc.solve_disc(2.8e-7, 100.0, n_radii=64)
    axi = dataclasses.replace(structure.make_spiral_params(m=2), amplitude="fixed_beta", beta_fixed=float("inf"))
    m = structure.build_disc_model(prof, grid, spiral=axi, dust=_dust.make_dust_params(n_dust=1))
    rho = np.asarray(m.rho_dust) * dust_scale
    assert np.all(rho[..., 1:] == rho[..., :1])
    kw = dict(rho=rho, opacities=rio.read_dustkappa(REF / "dustkappa_silicate.inp"), star=rt.paper_star(),
              profile=prof, rho_gas=m.rho_gas, accretion_heating=True, n_packets=n_packets,
              config=CFG, diffusion=True, tau_all=3.0)
    t2 = rt.dust_temperature("mcrt-2d", grid, seed=1, **kw)
    t3 = rt.dust_temperature("mcrt-3d", grid, seed=2, **kw)
    assert t3.diffusion.n_filled > 0
    np.testing.assert_array_equal(t3.diffusion.filled, np.broadcast_to(t2.diffusion.filled, grid.shape))
    T2, T3 = t2.temperature[0, ..., 0], t3.temperature[0, ..., 0]
    err = np.hypot(t2.parts[:, 0, ..., 0].std(0, ddof=1), t3.parts[:, 0, ..., 0].std(0, ddof=1)) / 2
    assert np.median(np.abs(T3 - T2) / np.maximum(err, 1e-3)) < 1.5
    assert np.median(np.abs(T3 / T2 - 1)) < rel_bound


@pytest.mark.slow  # ~80 s of CPU (the 3D run's draining tail in the thick interior); default: the test below
def test_mcrt_3d_hybrid_equals_2d_on_an_axisymmetric_thick_disc(grid):
    """On an axisymmetric density the hybrid's ring-averaged energy is the 2D run's estimator with
    the packets binned in phi, so the two agree within MC noise, thick interior and fill-in included
    (Fig. 6.8a disc without its spiral, star + accretion heating, tau_all = 3). Noise: the part-run
    scatter (3 degrees of freedom, Student-t: median |t| = 0.77); bound 1.5, and median |dT|/T < 3 %
    (measured 0.83 and 1.3 %)."""
    _hybrid_vs_2d_thick(grid, 1.0, 20_000, 0.03)


@pytest.mark.slow  # default suite <= 6 min (issue 13): the 3D hybrid's fill-in against 2D; CI keeps test_mcrt_2d_equals_3d_on_axisymmetric_density (extended tier)
def test_mcrt_3d_hybrid_equals_2d_on_a_less_thick_disc(grid):
    """The cheaper version of the test above (~10 s of MC instead of ~80 s): the same disc with a
    tenth of the dust (tau 10x lower, still 11 filled cells per phi slice: the fill-in and its
    2D/3D mask equality are exercised) and 5000 packets. The |t| bound (1.5) is normalised by the
    part-run noise and stays; the median |dT|/T bound scales with the noise, N^-1/2: 3 % at 2e4
    packets -> 6 % at 5e3, taken as 5 % (measured: median |t| 0.60, median |dT|/T 1.6 %)."""
    _hybrid_vs_2d_thick(grid, 0.1, 5_000, 0.05)


# --------------------------------------------------------------------------------------------
# accretion heating, the stellar term of the semi-analytic model, the MC heat-source path
# --------------------------------------------------------------------------------------------
import sgdisc  # noqa: E402
from sgdisc import dust as _dust  # noqa: E402
from sgdisc import structure  # noqa: E402
from sgdisc.rt import sources  # noqa: E402
from sgdisc.rt import temperature as rtt  # noqa: E402


@pytest.fixture(scope="module")
def hall_disc():
    """The Hall et al. (2016) Fig. 6.8a disc (2.8e-7 Msun/yr, 100 au)."""
    return sgdisc.solve_disc(2.8e-7, 100.0, n_radii=128)


def _model(prof, dlnr, cells_per_h, growth, m=4):
    return structure.build_disc_model(prof, spiral=structure.make_spiral_params(m=m),
                                      dust=_dust.make_dust_params(n_dust=1), dlnr_max=dlnr, cells_per_h=cells_per_h,
                                      growth=growth, min_phi=16, cells_per_arm_r=1.0, cells_per_arm_phi=2.0)


def test_accretion_heat_source_total_and_distribution(hall_disc):
    """sum of the per-cell heating = int Q+ 2 pi R dR over the disc, converging with the grid.

    'total': Q+ = 3 Mdot Omega^2/(4 pi), whose integral from r_in to the disc edge is analytic,
    (3/2) G M* Mdot (1/r_in - 1/r_edge). 'solver': Q+ = the solver's cooling Lambda(R), integrated
    by the trapezoid rule on its 128 log radii (error ~ (d ln r)^2/12 ~ 1e-4 of the inner terms).
    The grid samples the sech^2 columns with cell-centred R: the error is second order in the cell
    size, like the grid's mass error (structure.md), 1 % on a 0.2-in-ln-r grid, 0.1-0.3 % on 0.1.
    """
    prof = hall_disc
    r = np.asarray(prof.r)
    ok = np.asarray(prof.sigma) > 0
    ana_total = 1.5 * const.G * float(prof.mstar) * float(prof.mdot) * (1.0 / r[0] - 1.0 / r[ok][-1])
    ref_solver = np.trapezoid(2 * np.pi * r * np.asarray(sources.accretion_heating_per_area(prof, "solver")), r)
    errs = {}
    for dlnr, cph, gr in ((0.2, 1.0, 1.5), (0.1, 2.0, 1.3)):
        m = _model(prof, dlnr, cph, gr)
        Lt = sources.accretion_heat_source(m.grid, prof, m.rho_gas, "total")
        Ls = sources.accretion_heat_source(m.grid, prof, m.rho_gas, "solver")
        errs[dlnr] = (abs(Lt.sum() / ana_total - 1), abs(Ls.sum() / ref_solver - 1))
        assert Lt.shape == m.grid.shape
        # zero where there is no gas, positive where there is gas (and heating)
        assert np.all(Lt[m.rho_gas == 0] == 0) and np.all(Lt[m.rho_gas > 0] > 0)
        # per unit gas mass the heating depends on R only: constant along phi (spiral follows density)
        spec = Lt / np.where(m.rho_gas > 0, m.rho_gas * m.grid.volumes, 1.0)
        has = m.rho_gas[:, :, 0] > 0
        np.testing.assert_allclose(spec[has], np.broadcast_to(spec[:, :, :1], spec.shape)[has], rtol=1e-12)
        assert np.ptp(m.rho_gas[10, -1]) > 0  # the spiral is there
    assert errs[0.2][0] < 0.02 and errs[0.2][1] < 0.02
    assert errs[0.1][0] < 0.006 and errs[0.1][1] < 0.006
    assert errs[0.1][0] < errs[0.2][0] and errs[0.1][1] < errs[0.2][1]  # converges
    # the 'solver' heating is the cooling the solver balances: none at irradiation-dominated radii
    prof_irr = sgdisc.solve_disc(5e-8, 100.0, t_irr=30.0, n_radii=64)
    q = np.asarray(sources.accretion_heating_per_area(prof_irr, "solver"))
    st = np.asarray(prof_irr.status)
    assert np.all(q[st == sgdisc.disc.STATUS_IRRADIATED] == 0)
    with pytest.raises(ValueError, match="heating"):
        sources.accretion_heating_per_area(prof, "viscous")
    with pytest.raises(ValueError, match="rho_gas"):
        sources.accretion_heat_source(m.grid, prof, m.rho_gas[..., :3])


@pytest.mark.slow  # default suite <= 6 min (issue 13): the heat-source path stays in the default run through tests/test_rt_mcrt.py::test_internal_heat_source
def test_mc_heat_only_slab_matches_grey_diffusion():
    """Heat-source-only MC of an optically thick grey slab vs the analytic (Eddington) solution.

    A thin wedge |pi/2 - theta| < 0.05, 1-4 au, rho ∝ 1/r (vertical optical depth tau_h = 10 from
    the midplane at every radius), grey kappa = 1 cm^2/g, no scattering, heating per unit mass
    uniform with Q+ = 2 sigma T_eff^4 (T_eff = 50 K per face). Energy conservation gives the flux
    F(tau') = sigma T_eff^4 (1 - tau'/tau_h) (tau' from the surface), and the Eddington
    approximation T^4 = (3/4) T_eff^4 (tau' - tau'^2/(2 tau_h) + 2/3). Tolerance 2.5 % in T:
    Eddington vs exact grey (Hopf q in [0.58, 0.71] vs 2/3: <= 1.5 % in the surface cell, < 0.3 %
    at tau' > 3), MC noise (t_error <= 0.5 %), and radial leakage at the middle radii (< 0.5 %).
    """
    AU = const.AU
    psi0, tau_h, teff, kappa = 0.05, 10.0, 50.0, 1.0
    grid = SphericalGrid(np.geomspace(1 * AU, 4 * AU, 9), np.linspace(np.pi / 2 - psi0, np.pi / 2, 9),
                         np.array([0, 2 * np.pi]), mirror=True)
    r_c = grid.r_centres
    rho = (tau_h / (kappa * r_c * psi0))[:, None, None] * np.ones(grid.shape)
    lam = np.geomspace(0.1, 1e4, 100)
    opac = dict(lam_um=lam, kabs=np.full(100, kappa), ksca=np.zeros(100), g=np.zeros(100))
    sigma_col = 2 * rho[:, 0, 0] * r_c * psi0  # column through both halves (thin wedge)
    q = 2 * const.SIGMA_SB * teff**4 / sigma_col  # erg g^-1 s^-1
    heat = q[:, None, None] * rho * grid.volumes * grid.hemisphere_factor
    res = rt.run_mcrt(grid, rho[None], opac, None, 20_000, seed=3, heat_source=heat, scattering_mode=0,
                      config=CFG)
    assert res.l_emitted == pytest.approx(heat.sum(), rel=1e-12)
    assert res.n_killed == 0 and res.energy_error < 1e-10
    psi = np.pi / 2 - grid.theta_centres
    tp = tau_h * (psi0 - psi) / psi0
    T_an = (0.75 * teff**4 * (tp - tp**2 / (2 * tau_h) + 2.0 / 3.0)) ** 0.25
    T_mc = res.temperature[0, 3:6, :, 0]
    np.testing.assert_allclose(T_mc, np.broadcast_to(T_an, T_mc.shape), rtol=0.025)
    # the midplane is hotter than T_eff by the diffusion factor ((3/4)(tau_h/2 + 2/3))^(1/4) = 1.44
    assert np.all(T_mc[:, -1] > 1.35 * teff)


def _power_law_profile(eps=0.1, sigma0=100.0, r_trunc_au=None, T0=1e-3, n=400):
    """DiscProfile with h_sg/R = eps, Sigma = sigma0 (R/au)^-1 from 1 to 300 au (0 beyond
    r_trunc_au) and a negligible accretion temperature."""
    r = jnp.geomspace(1.0, 300.0, n) * const.AU
    sig = sigma0 * (r / const.AU) ** -1
    if r_trunc_au is not None:
        sig = jnp.where(r <= r_trunc_au * const.AU, sig, 0.0)
    fields = {f: jnp.zeros(n) for f in _PROFILE_FIELDS}
    fields.update(r=r, temperature=jnp.full(n, T0), sigma=sig, h_sg=jnp.where(sig > 0, eps * r, 0.0))
    scal = {f: jnp.asarray(0.0) for f in _PROFILE_SCALARS}
    return DiscProfile(**fields, **scal)


def test_stellar_term_analytic_limits():
    """The stellar term T_*^4 = f_in phi (R*/R)^2 T_eff^4, phi = 0.4 R*/R + d psi_s/d ln R, in its
    analytic limits."""
    star = rt.Star(2.0 * const.R_SUN, 4000.0)
    eps, sigma0, kap = 0.1, 100.0, 0.5
    prof = _power_law_profile(eps, sigma0)
    # (1) the tau_* = 1 surface: with h = eps R and Sigma = sigma0 au/R the radial optical depth at
    # angle psi is tau = kap sigma0 au/(2 eps) sech^2(sin psi/eps) (1/r_in - 1/r): sin psi_s =
    # eps arcsech(sqrt(1/A)), A = kap sigma0 au (1/r_in - 1/r)/(2 eps). Tolerance: trapezoid in r
    # (400 log radii, ~1e-5) and the search in psi on 160 angles (0.4 % in psi for the log-linear one).
    r = np.asarray(prof.r)
    A = kap * sigma0 * const.AU * (1 / r[0] - 1 / r) / (2 * eps)
    sel = A > 1.5
    psi_an = np.arcsin(eps * np.arccosh(np.sqrt(A[sel])))
    psi = np.asarray(rtt.surface_angle(prof, kap))[sel]
    np.testing.assert_allclose(psi, psi_an, rtol=0.005)
    # (2) energy: the absorbed flux per face integrated over the disc is the starlight between the
    # surface angles, int phi_flare F_* 2 pi R dR = (L_*/2) (psi_s(b) - psi_s(a)) (trapezoid, 1 %)
    Rg = np.geomspace(5.0, 250.0, 2000) * const.AU
    L = 4 * np.pi * star.rstar_cm**2 * const.SIGMA_SB * star.teff_k**4
    phi_fl = np.asarray(rtt.grazing_angle(prof, Rg, star, kap)) - 0.4 * star.rstar_cm / Rg
    absorbed = np.trapezoid(phi_fl * L / (4 * np.pi * Rg**2) * 2 * np.pi * Rg, Rg)
    ps = np.interp(np.log(Rg[[0, -1]]), np.log(r), np.asarray(rtt.surface_angle(prof, kap)))
    assert absorbed == pytest.approx(0.5 * L * (ps[1] - ps[0]), rel=0.01)
    # (3) the formula itself, f_in = 1/2 (half the surface layer's re-emission goes inwards)
    R = np.geomspace(3.0, 200.0, 7) * const.AU
    T = np.asarray(rtt.semi_analytic_midplane(prof, R, 0.0, star, kappa_star=kap))
    phi = np.asarray(rtt.grazing_angle(prof, R, star, kap))
    np.testing.assert_allclose(T, (0.5 * phi * (star.rstar_cm / R) ** 2 * star.teff_k**4) ** 0.25, rtol=1e-9)
    # (4) flat-disc limit: beyond the gas (no new column, psi_s constant) only the finite-star term
    # 0.4 R*/R is left, and with f_in = 1/2 it is the exact flat reprocessing disc,
    # T^4 = (T_eff^4/pi) [arcsin x - x sqrt(1 - x^2)] -> (2/(3 pi)) x^3 T_eff^4, x = R*/R
    # (Adams & Shu 1986); CG97's 0.4 approximates 4/(3 pi) = 0.424: 6 % in T^4
    pt = _power_law_profile(eps, sigma0, r_trunc_au=2.0)
    x = star.rstar_cm / R
    t4_exact = star.teff_k**4 / np.pi * (np.arcsin(x) - x * np.sqrt(1 - x**2))
    T_flat = np.asarray(rtt.semi_analytic_midplane(pt, R, 0.0, star, kappa_star=kap))
    np.testing.assert_allclose(T_flat**4, t4_exact, rtol=0.06)
    # (5) heating rates add: T^4 = T_acc^4 + T_*^4; accretion-dominated -> T_acc
    prof2 = _profile(T0=300.0)
    T_acc = np.asarray(rtt.semi_analytic_midplane(prof2, R[:3], 0.0))
    T_both = np.asarray(rtt.semi_analytic_midplane(prof2, R[:3], 0.0, star))
    T_st = np.asarray(rtt.stellar_midplane_temperature(prof2, R[:3], star))
    np.testing.assert_allclose(T_both**4, T_acc**4 + T_st**4, rtol=1e-12)
    assert np.all(T_both >= T_acc)
    with pytest.raises(ValueError, match="star"):
        rtt.semi_analytic_midplane(prof2, R, 0.0, star="sun")


def test_semi_analytic_midplane_star_none_unchanged(hall_disc):
    """star=None reproduces the published model max(T_mid(R), T_irr) (log-log interpolation) exactly."""
    prof = sgdisc.solve_disc(2.8e-7, 100.0, t_irr=12.0, n_radii=128)
    r = np.asarray(prof.r)
    Tp = np.asarray(prof.temperature)
    R = np.geomspace(0.5, 150.0, 50) * const.AU
    logT = np.log(np.maximum(Tp, 1e-30))
    T_old = np.exp(np.interp(np.log(R), np.log(r), logT))
    T_old = np.maximum(np.where(T_old > 1e-20, T_old, 0.0), 12.0)
    np.testing.assert_allclose(np.asarray(rtt.semi_analytic_midplane(prof, R, 12.0)), T_old, rtol=1e-14)
    # and the grid model uses it, vertically isothermal
    g = SphericalGrid(np.geomspace(2 * const.AU, 80 * const.AU, 9), np.linspace(1.0, np.pi / 2, 4),
                      np.array([0.0, 2 * np.pi]), mirror=True)
    T3 = np.asarray(rt.semi_analytic_temperature(g, prof, 12.0))
    Rg = g.r_centres[:, None] * np.sin(g.theta_centres)[None, :]
    np.testing.assert_array_equal(T3[0, :, :, 0], np.asarray(rtt.semi_analytic_midplane(prof, Rg, 12.0)))
    # with the star the model is hotter everywhere and still >= T_irr
    T3s = np.asarray(rt.dust_temperature("semi-analytic", g, profile=prof, t_irr=12.0, star=rt.paper_star()).temperature)
    assert np.all(T3s > T3)


@pytest.mark.extended  # ~20 CPU s; the same temperature is differentiated in the default run through test_semi_analytic_image_gradient
def test_semi_analytic_midplane_gradient_wrt_mdot():
    """d/d ln Mdot of the star + accretion midplane T through the disc solver: finite and equal to
    a central finite difference (the root's implicit derivative, the interpolation and the
    grazing-angle gradient are all smooth at these radii). Its sign is not fixed: Mdot raises
    T_acc but also reshapes the flaring h_sg(R) that sets the stellar term."""
    star = rt.paper_star()
    R = jnp.asarray([20.0, 50.0]) * const.AU

    def f(ln_mdot):
        prof = sgdisc.disc.solve_disc_cgs(jnp.exp(ln_mdot), const.M_SUN, 5.0, 0.01, const.AU, 100 * const.AU,
                                          n_radii=64)
        return jnp.sum(jnp.log(rtt.semi_analytic_midplane(prof, R, 5.0, star)))

    x0 = jnp.log(1e-7 * const.MSUN_PER_YR)
    g = float(jax.jit(jax.grad(f))(x0))
    h = 1e-4
    fj = jax.jit(f)
    fd = float((fj(x0 + h) - fj(x0 - h)) / (2 * h))
    assert np.isfinite(g) and abs(g) > 1e-3
    assert g == pytest.approx(fd, rel=1e-3, abs=1e-6)
    # the accretion-only model: T_acc grows with Mdot (T ∝ Mdot^(2/3)-ish at fixed Q)
    g0 = float(jax.jit(jax.grad(lambda x: jnp.sum(jnp.log(rtt.semi_analytic_midplane(
        sgdisc.disc.solve_disc_cgs(jnp.exp(x), const.M_SUN, 5.0, 0.01, const.AU, 100 * const.AU, n_radii=64),
        R, 5.0)))))(x0))
    assert np.isfinite(g0) and g0 > 0


@pytest.mark.extended  # ~30 CPU s; the heat source itself stays in the default run (test_accretion_heat_source_total_and_distribution)
def test_dust_temperature_accretion_heating_path(grid):
    """dust_temperature('mcrt-2d', accretion_heating=True) builds the disc's heat source (phi-summed)
    and the MC carries it: emitted = L_star + L_heat exactly; error paths name the parameter."""
    prof = sgdisc.solve_disc(2.8e-7, 100.0, n_radii=64)
    m = structure.build_disc_model(prof, grid, spiral=structure.make_spiral_params(m=2),
                                   dust=_dust.make_dust_params(n_dust=1))
    silicate = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    star = rt.paper_star()
    q_gas = sources.accretion_heat_source(grid, prof, m.rho_gas)
    q_fallback = rtt.mc_heat_source(grid, prof, m.rho_dust)  # axisymmetric gas, shared out ∝ dust
    assert q_fallback.sum() == pytest.approx(q_gas.sum(), rel=1e-3)
    cfg = CFG
    # a tenth of the dust in the MC run: the bookkeeping checked here does not depend on the optical
    # depth, and the thick interior's draining tail cost ~15 s (the heating still follows rho_gas)
    res = rt.dust_temperature("mcrt-2d", grid, rho=0.1 * m.rho_dust, opacities=silicate, star=star, profile=prof,
                              rho_gas=m.rho_gas, accretion_heating=True, n_packets=4096, seed=1, config=cfg)
    L_star = sources.star_luminosity(star, rt.make_dust_tables(silicate))[0]
    assert res.mc.l_emitted == pytest.approx(L_star + q_gas.sum(), rel=1e-10)
    assert np.all(res.temperature[..., 1:] == res.temperature[..., :1])
    with pytest.raises(ValueError, match="profile"):
        rt.dust_temperature("mcrt-2d", grid, rho=m.rho_dust, opacities=silicate, star=star, accretion_heating=True)
    with pytest.raises(ValueError, match="accretion_heating"):
        rt.dust_temperature("mcrt-2d", grid, rho=m.rho_dust, opacities=silicate, star=star, profile=prof,
                            accretion_heating="viscous")
    with pytest.raises(ValueError, match="heat_source"):
        rt.dust_temperature("mcrt-2d", grid, rho=m.rho_dust, opacities=silicate, star=star, heat_source=q_gas[:, :2])


def test_surface_angle_is_smooth_in_the_disc():
    # issue 16: psi_s(r) must be a C^1 function of the disc, or the thin model's stellar heating has
    # kinks wherever a radius's tau_* = 1 crossing passes one of the 160 grid angles (the fit's chi^2
    # gradient by reverse mode was 3x its central difference at case C's optimum, which sat on such
    # a kink, and LM stalled there). Scale Sigma by s until radius i's crossing sits exactly on a
    # grid angle, then compare d psi_s(r_i)/ds just below and just above (s* -+ 1e-5): C^1 means
    # they differ by ~1e-5 x the second derivative; the old log-linear search jumped there by
    # ~1e-2 of the derivative (measured here: 8.0e-3 with the old search, 1.6e-5 with this one).
    import dataclasses

    prof = sgdisc.solve_disc(1e-7, 60.0)
    kap, dpsi = rtt.STAR_KAPPA, rtt.STAR_PSI_MAX / (rtt.STAR_N_PSI - 1)
    i = prof.r.shape[0] // 2

    def psi_i(s):
        return rtt.surface_angle(dataclasses.replace(prof, sigma=prof.sigma * s), kap)[i]

    target = (np.floor(float(psi_i(1.0)) / dpsi) + 1) * dpsi  # the next grid angle up
    lo, hi = 1.0, 1.0
    while float(psi_i(hi)) < target:
        hi *= 1.2
    for _ in range(60):  # bisection: psi_s grows with the column
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(psi_i(mid)) < target else (lo, mid)
    s_star = 0.5 * (lo + hi)
    d = jax.grad(psi_i)
    below, above = float(d(s_star - 1e-5)), float(d(s_star + 1e-5))
    assert abs(below) > 1e-3
    assert abs(above - below) < 1e-4 * abs(below), (below, above)
