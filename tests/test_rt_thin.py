"""Thin-disc images (sgdisc.rt.thin) against the 3D ray tracer, analytic limits and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import sgdisc
from sgdisc import constants as const, dust as _dust, rt, structure
from sgdisc.blackbody import planck_nu
from sgdisc.rt import thin
from sgdisc.rt.temperature import semi_analytic_midplane


@pytest.fixture(scope="module")
def disc():
    prof = sgdisc.solve_disc(1e-7, 60.0)
    return prof, structure.make_spiral_params(m=4)


NO_SPIRAL = structure.make_spiral_params(amplitude="fixed_beta", beta_fixed=1e300)


@pytest.mark.extended  # issue 13 (default suite <= 6 min): the analytic limits below (optically thin flux at any
# inclination, optically thick -> Planck) stay in the default run; this cross-check builds a 3D model and ray-traces it
def test_face_on_matches_3d_ray_tracer(disc):
    # vertically isothermal T: the thin formal solution is exact face-on; what differs is the 3D
    # grid's cell averaging (48 phi cells for m = 4), so total fluxes agree to well under 1 %
    prof, spiral = disc
    model = structure.build_disc_model(prof, spiral=spiral, dust=_dust.make_dust_params(n_dust=1))
    kabs, ksca, g, lam = model.dust_opacities()
    opac = [dict(lam_um=lam, kabs=kabs[0], ksca=ksca[0], g=g[0])]
    T = rt.dust_temperature("semi-analytic", model.grid, rho=model.rho_dust, profile=prof).temperature
    npix, d = 64, 140.0
    pix = 2 * 1.2 * 60 / d / npix
    cam = rt.make_camera(model.grid, npix, pixel_arcsec=pix, distance_pc=d)
    ref = np.asarray(rt.render_image(cam, model.rho_dust, T, opac, freq_ghz=[220.0, 680.0]))
    img = np.asarray(thin.thin_disc_image(prof, model.spiral, [220.0, 680.0], thin.PixelGrid(npix, pix, 4),
                                          distance_pc=d))
    for k in range(2):
        assert img[k].sum() / ref[k].sum() == pytest.approx(1.0, abs=0.01)
        assert np.corrcoef(img[k].ravel(), ref[k].ravel())[0, 1] > 0.999


def _thin_flux_analytic(prof, nu, kappa, f_dg, d_cm):
    # F = int 2 pi R kappa f Sigma(R) B_nu(T(R)) dR / d^2 on a fine log grid (optically thin)
    R = np.geomspace(float(prof.r[0]), float(prof.r[-1]), 20001)
    sig = np.asarray(structure.surface_density(prof, jnp.asarray(R), jnp.zeros_like(R), NO_SPIRAL))
    T = np.asarray(semi_analytic_midplane(prof, jnp.asarray(R)))
    integrand = 2 * np.pi * R * kappa * f_dg * sig * np.asarray(planck_nu(nu, np.maximum(T, 1e-3)))
    return np.trapezoid(integrand, R) / d_cm**2 / const.JY


@pytest.mark.parametrize("incl", [0.0, 60.0])
def test_optically_thin_flux_is_kappa_m_B_over_d2_at_any_inclination(disc, incl):
    prof, _ = disc
    f_dg, d = 1e-9, 140.0
    kap = float(thin.dust_kappa_abs([220.0], 0.2)[0])
    pg = thin.PixelGrid(192, 2 * 1.05 * 60 / d / 192, 4)
    img = np.asarray(thin.thin_disc_image(prof, NO_SPIRAL, [220.0], pg, distance_pc=d, incl_deg=incl,
                                          pa_deg=33.0, dust_to_gas=f_dg))
    ref = _thin_flux_analytic(prof, 220e9, kap, f_dg, d * const.PC)
    # sub-pixel sampling of the sharp inner and outer edges: 0.5 % (measured 0.1-0.2 %)
    assert img.sum() / ref == pytest.approx(1.0, abs=5e-3)


def test_optically_thick_pixels_tend_to_planck(disc):
    prof, _ = disc
    d, npix = 140.0, 64
    pg = thin.PixelGrid(npix, 2 * 1.2 * 60 / d / npix, 1)
    img = np.asarray(thin.thin_disc_image(prof, NO_SPIRAL, [680.0], pg, distance_pc=d, dust_to_gas=1e6))[0]
    X, Y = pg.subsample_xy()
    R = np.hypot(X, Y) * const.ARCSEC * d * const.PC
    T = np.asarray(semi_analytic_midplane(prof, jnp.asarray(R)))
    inside = (R > 2 * float(prof.r[0])) & (R < 0.9 * float(prof.r[-1]))
    B = np.asarray(planck_nu(680e9, T)) * (pg.pixel_arcsec * const.ARCSEC) ** 2 / const.JY
    np.testing.assert_allclose(img[inside], B[inside], rtol=1e-10)


def test_position_angle_and_offset_conventions(disc):
    prof, spiral = disc
    pg = thin.PixelGrid(48, 0.02, 2)
    kw = dict(distance_pc=140.0, incl_deg=50.0)
    a = np.asarray(thin.thin_disc_image(prof, spiral, [345.0], pg, pa_deg=0.0, **kw))[0]
    b = np.asarray(thin.thin_disc_image(prof, spiral, [345.0], pg, pa_deg=90.0, **kw))[0]
    # PA 0: major axis north-south; PA 90 (east): rotated counter-clockwise on the sky. With
    # columns increasing to the west, a sky rotation by +90 deg (N -> E) is np.rot90(a, k=-1)
    np.testing.assert_allclose(b, np.rot90(a, k=-1), rtol=1e-9, atol=1e-12 * a.max())
    c = np.asarray(thin.thin_disc_image(prof, spiral, [345.0], pg, pa_deg=0.0, dx_arcsec=0.02, dy_arcsec=-0.04,
                                        **kw))[0]
    # one pixel east = one column towards lower index; two pixels south = two rows down
    np.testing.assert_allclose(c[2:-2, 2:-2], np.roll(a, (-2, -1), axis=(0, 1))[2:-2, 2:-2], rtol=1e-9,
                               atol=1e-12 * a.max())


def test_star_flux_and_bilinear_position():
    prof = sgdisc.solve_disc(1e-7, 60.0)
    star = rt.paper_star()
    pg = thin.PixelGrid(32, 0.05, 1)
    a = np.asarray(thin.thin_disc_image(prof, NO_SPIRAL, [220.0], pg, distance_pc=140.0, star=star))[0]
    b = np.asarray(thin.thin_disc_image(prof, NO_SPIRAL, [220.0], pg, distance_pc=140.0, star=star,
                                        star_in_image=False))[0]
    f_star = np.pi * (star.rstar_cm / (140 * const.PC)) ** 2 * float(planck_nu(220e9, star.teff_k)) / const.JY
    assert (a - b).sum() == pytest.approx(f_star, rel=1e-12)
    np.testing.assert_allclose((a - b)[15:17, 15:17], f_star / 4, rtol=1e-12)  # centre between 4 pixels


@pytest.mark.slow  # default suite <= 6 min (issue 13): the same chain (solver, geometry, opacity, thin image) is differentiated against central differences in tests/test_fit.py::test_loss_gradient_matches_central_differences_for_every_parameter
def test_gradients_match_finite_differences():
    # d(flux-weighted statistic)/d(theta) through the disc solver's implicit gradient, the
    # geometry and the dust opacity, against central differences (float64)
    pg = thin.PixelGrid(32, 0.03, 2)
    spiral = structure.make_spiral_params(m=3)

    def stat(theta):
        lmdot, incl, pa, amax = theta
        prof = sgdisc.disc.solve_disc_cgs(10.0**lmdot * const.M_SUN / const.YEAR, const.M_SUN, 5.0, 0.01, const.AU,
                                         50 * const.AU)
        img = thin.thin_disc_image(prof, spiral, [345.0], pg, distance_pc=140.0, incl_deg=incl, pa_deg=pa,
                                   a_max_cm=amax)[0]
        w = jnp.linspace(0.5, 1.5, img.size).reshape(img.shape)  # a fixed weighting: asymmetric in PA
        return jnp.sum(w * img)

    theta = jnp.array([-7.0, 35.0, 20.0, 0.1])
    g = np.asarray(jax.grad(stat)(theta))
    h = np.array([1e-4, 1e-3, 1e-3, 1e-5])
    for k in range(4):
        e = np.zeros(4)
        e[k] = h[k]
        fd = (float(stat(theta + e)) - float(stat(theta - e))) / (2 * h[k])
        assert g[k] == pytest.approx(fd, rel=2e-3, abs=1e-9 * abs(float(stat(theta)))), k


def test_one_pass_intensity_is_the_per_sample_definition():
    # thin_disc_intensity interpolates the density's and the temperature model's node values in one
    # pass (structure.profile_at with the temperature's columns as extra columns; issue 16: the
    # fit's reverse mode). It must stay the same model as the per-sample definitions it replaces,
    # surface_density x midplane_planck (semi_analytic_midplane with the star's grazing angle): the
    # same interpolations and arithmetic, so they agree to rounding (1e-12), values and gradients,
    # including samples inside r_in (R = 0 at a centre) and beyond the disc.
    prof = sgdisc.solve_disc(1e-7, 40.0)
    spiral = structure.make_spiral_params(m=4)
    star = rt.Star(2.325 * const.R_SUN, 4350.0, const.M_SUN)
    nu = jnp.array([220e9, 345e9])
    kappa = jnp.array([1.5, 3.0])
    x = jnp.linspace(-70.0, 70.0, 41) * const.AU
    X, Y = jnp.meshgrid(x, x)
    R, phi = jnp.hypot(X, Y), jnp.mod(jnp.arctan2(Y, X), 2 * jnp.pi)

    def per_sample(p, t_irr, cos_i):
        sig = structure.surface_density(p, R, phi, spiral)
        B = thin.midplane_planck(p, R, nu[:, None, None], t_irr=t_irr, star=star)
        return jnp.where(sig[None] > 0, thin.formal_solution(B, kappa[:, None, None] * 0.01 * sig[None] / cos_i), 0.0)

    def one_pass(p, t_irr, cos_i):
        return thin.thin_disc_intensity(p, spiral, nu, R, phi, kappa, t_irr=t_irr, star=star, cos_i=cos_i)

    per_sample_j, one_pass_j = jax.jit(per_sample), jax.jit(one_pass)  # compiled: eager op-by-op is slower here
    for t_irr in (0.0, 30.0):
        a, b = per_sample_j(prof, t_irr, 0.8), one_pass_j(prof, t_irr, 0.8)
        assert float(jnp.max(a)) > 0 and int(jnp.sum(a[0] > 0)) > 300
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-12, atol=1e-12 * float(jnp.max(a)))
    # gradients with respect to the profile (all its fields) and the viewing geometry
    ga = jax.jit(jax.grad(lambda p, c: jnp.sum(per_sample(p, 10.0, c)), argnums=(0, 1), allow_int=True))(prof, 0.8)
    gb = jax.jit(jax.grad(lambda p, c: jnp.sum(one_pass(p, 10.0, c)), argnums=(0, 1), allow_int=True))(prof, 0.8)
    for u, v in zip(jax.tree_util.tree_leaves(ga), jax.tree_util.tree_leaves(gb)):
        if u.dtype == jax.dtypes.float0:
            continue
        assert bool(jnp.all(jnp.isfinite(v)))
        np.testing.assert_allclose(np.asarray(v), np.asarray(u), rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(u)) + 1e-300))


def test_centre_quadrature_flux_is_smooth_in_the_offset_and_converged():
    """The fit model's centre (centre_quadrature): the image's flux must not depend on where the
    sub-samples fall relative to the disc centre, must equal the point samples' converged limit
    (n_sub -> large), and its derivative in the offset must agree with central differences. With
    point samples only, the flux of a coarse uv grid jumps by 3 % as the centre passes a sub-sample."""
    from sgdisc import fit

    pix, npix, d = 0.085, 24, 140.0
    coarse = thin.PixelGrid(npix, pix, 3)
    star = rt.Star(rstar_cm=2.325 * const.R_SUN, teff_k=4350.0, mstar_g=const.M_SUN)  # heats a hot inner rim
    mdl = fit.ThinDiscModel(grid=coarse, freq_ghz=345.0, distance_pc=d, star=star)
    p = {n: jnp.asarray(v, jnp.float64) for n, v in fit.DEFAULT_INIT.items()}
    p.update(log_mdot=jnp.asarray(-7.0), r_out_au=jnp.asarray(60.0))
    prof, spiral = mdl.profile(p), mdl.spiral(6)

    def flux(dx, cq=True, grid=coarse):
        return jnp.sum(thin.thin_disc_image(prof, spiral, [345.0], grid, distance_pc=d, dx_arcsec=dx, dy_arcsec=pix / 6,
                                            star=star, star_in_image=False, centre_quadrature=cq))

    # the image centre is a pixel corner (npix even), the nearest sub-samples 1/6 pixel from it in X
    # and Y: with dy = pix / 6 the disc centre passes over one at dx = pix / 6
    dxs = jnp.asarray(pix / 6 + np.linspace(-3e-3, 3e-3, 13))
    quad = np.asarray(jax.jit(jax.vmap(flux))(dxs))
    point = np.asarray(jax.jit(jax.vmap(lambda x: flux(x, False)))(dxs))
    fine = float(jax.jit(lambda x: flux(x, False, thin.PixelGrid(npix, pix, 45)))(0.0))
    # measured: 3.7e-5 and 3.1e-2 of the flux; the mean 4e-4 below n_sub = 45
    assert np.ptp(quad) < 2e-4 * fine and np.ptp(point) > 1e-2 * fine, (np.ptp(quad), np.ptp(point), fine)
    assert abs(quad.mean() / fine - 1.0) < 3e-3, (quad.mean(), fine)
    h = 1e-6
    xs = jnp.asarray([pix / 6, 0.0])  # on a sub-sample, and between
    g = np.asarray(jax.jit(jax.vmap(jax.grad(flux)))(xs))
    both = np.asarray(jax.jit(jax.vmap(flux))(jnp.concatenate([xs + h, xs - h])))
    fd = (both[:2] - both[2:]) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=0, atol=1e-4 * abs(fine) / pix)
