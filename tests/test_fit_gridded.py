"""The gridded uv chi^2 (sgdisc.fit.GriddedUVLoss, docs/fit.md "Fits in minutes"): the same chi^2,
gradient and Gauss-Newton Hessian as the direct NUFFT sum (UVLoss) on CASA visibilities of a disc
sgdisc did not make (tests/data/othercode/case_C), its fit landing on the direct fit's optimum, the
uv_loss choice and its errors, and the image-plane memory budget (estimate and reduction, no fit)."""

import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import fit
from sgdisc.observe.beam import Beam
from sgdisc.rt import Star, thin

DATA = pathlib.Path(__file__).parent / "data" / "othercode" / "case_C"
FREE = ("log_mdot", "r_out_au", "pa_deg", "dx_arcsec", "dy_arcsec")


def _problem(uv_loss, data, truth, n_sub=2):
    st = truth["star"]
    star = Star(rstar_cm=st["radius_rsun"] * const.R_SUN, teff_k=st["teff_k"], mstar_g=st["mass_msun"] * const.M_SUN)
    r_max = 2.0 * truth["r_out_au"]
    model = fit.ThinDiscModel.for_data(data, r_out_max_au=r_max, distance_pc=truth["dpc"], mstar_msun=st["mass_msun"],
                                       preset="physical", star=star, n_sub=n_sub, n_radii=128)
    half = 0.25 * model.grid.npix * model.grid.pixel_arcsec
    specs = {"r_out_au": {"hi": r_max}, "dx_arcsec": {"lo": -half, "hi": half}, "dy_arcsec": {"lo": -half, "hi": half}}
    init = {"log_mdot": math.log10(truth["mdot_msun_yr"]) - 0.3, "r_out_au": 0.8 * truth["r_out_au"], "pa_deg": 30.0}
    return fit.FitProblem(model, data, free=FREE, init=init, specs=specs, uv_loss=uv_loss)


@pytest.fixture(scope="module")
def case_c():
    if not (DATA / "vis.uvfits").exists():
        pytest.skip("othercode case C not packed")
    jax.config.update("jax_enable_x64", True)
    data = fit.read_vis_data(DATA / "vis.uvfits")
    truth = json.loads((DATA / "truth.json").read_text())
    return data, truth, _problem("direct", data, truth), _problem("gridded", data, truth)


def _points(prob, truth):
    """Three parameter points: the start, the truth, and one off in every parameter."""
    z0 = np.asarray(prob.z_init)
    zt = np.array([prob.specs[n].to_z(v) for n, v in zip(FREE, (math.log10(truth["mdot_msun_yr"]), truth["r_out_au"],
                                                                 75.0, 0.01, -0.02))])
    return [z0, zt, 0.5 * (z0 + zt) + np.array([0.1, -0.1, 0.2, 0.3, -0.3])]


@pytest.fixture(scope="module")
def skies(case_c):
    """Model skies (Jy/pixel) at the three points (one compilation of the shared forward model: the
    losses are compared on the same images), and five columns standing for d sky / dz (the
    identities J^T G J = J_r^T J_r, J^T (G I - D) = J_r^T r hold for any J; the model's own
    Jacobian, 40 s to compile here, is exercised by the slow fit test)."""
    data, truth, d, g = case_c
    m = float(truth["m"])
    pts = _points(d, truth)
    sky = jax.jit(lambda z: d.sky(z, m))
    imgs = [sky(jnp.asarray(z)) for z in pts]
    rng = np.random.default_rng(5)
    cols = [imgs[1] - imgs[0], imgs[2] - imgs[0], jnp.roll(imgs[2], 1, axis=1) - imgs[2], imgs[2] ** 2,
            jnp.asarray(rng.standard_normal(imgs[0].shape)) * jnp.max(imgs[2])]
    return imgs, jnp.stack(cols)


def test_gridded_chi2_equals_the_direct_nufft_sum(case_c, skies):
    # c - 2<I, D> + <I, G I> is the same number as sum |V - M|^2 / sigma^2 (only the setup NUFFTs'
    # eps = 1e-13 of sum w|V|^2 and round-off differ): 1e-8 relative at three points of chi^2
    # ~1e5-1e6; the direct sum's own NUFFT eps tightened to 1e-12 for the comparison
    data, truth, d, g = case_c
    d.loss.eps = 1e-12
    assert g.loss.c0 > 10 * data.n_vis  # the cancellation is real: sum w |V|^2 well above chi^2
    cd_f, cg_f = jax.jit(d.loss.chi2), jax.jit(g.loss.chi2)
    for img in skies[0]:
        cd, cg = float(cd_f(img)), float(cg_f(img))
        assert np.isfinite(cd) and cg == pytest.approx(cd, rel=1e-8), (cd, cg)


def test_gridded_gradient_and_gauss_newton_hessian_equal_the_direct(case_c, skies):
    # d chi^2 / d sky (all n^2 pixels), and through the model's Jacobian (5 parameters) the
    # half-gradient J^T (G I - D) and J^T G J against J_r^T r and J_r^T J_r of the direct residuals
    data, truth, d, g = case_c
    d.loss.eps = 1e-12
    img, jac = skies[0][2], skies[1]
    gd = np.asarray(jax.jit(jax.grad(d.loss.chi2))(img))
    gg = np.asarray(jax.jit(jax.grad(g.loss.chi2))(img))
    np.testing.assert_allclose(gg, gd, rtol=0, atol=1e-7 * np.max(np.abs(gd)))
    c_d, h_d, H_d = (np.asarray(x) for x in jax.jit(d.loss.gauss_newton)(img, jac))
    c_g, h_g, H_g = (np.asarray(x) for x in jax.jit(g.loss.gauss_newton)(img, jac))
    assert float(c_g) == pytest.approx(float(c_d), rel=1e-8)
    np.testing.assert_allclose(h_g, h_d, rtol=0, atol=1e-7 * np.max(np.abs(h_d)))
    np.testing.assert_allclose(H_g, H_d, rtol=0, atol=1e-8 * np.max(np.abs(H_d)))
    # and the half-gradient is half the chain-rule gradient of chi^2
    np.testing.assert_allclose(h_g, 0.5 * np.einsum("kij,ij->k", np.asarray(jac), gg), rtol=1e-10,
                               atol=1e-12 * np.max(np.abs(h_g)))


def test_gridded_psf_and_dirty_image_against_a_direct_sum():
    # G I and D from their definitions (dense sums over random visibilities on a 12^2 grid)
    jax.config.update("jax_enable_x64", True)
    rng = np.random.default_rng(3)
    n, pix, nv = 12, 0.05, 200
    q = 0.33 / np.radians(pix / 3600)
    u, v = rng.uniform(-q, q, nv), rng.uniform(-q, q, nv)
    data = fit.VisData(u, v, rng.standard_normal(nv) + 1j * rng.standard_normal(nv), rng.uniform(0.5, 2, nv), 345.0)
    mdl = fit.ThinDiscModel(grid=thin.PixelGrid(npix=n, pixel_arcsec=pix, n_sub=3), freq_ghz=345.0)
    loss = fit.GriddedUVLoss(data, mdl)
    dx = np.radians(pix / 3600)
    l = -(np.arange(n) - n // 2) * dx
    mm = (np.arange(n) - n // 2) * dx
    L, M = np.meshgrid(l, mm)  # [Dec, RA]
    A = np.exp(-2j * np.pi * (u[:, None] * L.ravel()[None] + v[:, None] * M.ravel()[None]))
    T = np.asarray(loss.transfer)
    w = 1 / (data.sigma * T) ** 2
    G = np.real(A.conj().T @ (w[:, None] * A))
    D = np.real(A.conj().T @ (w * T * data.vis))
    img = rng.uniform(0, 1, (n, n))
    np.testing.assert_allclose(np.asarray(loss.apply_g(jnp.asarray(img))).ravel(), G @ img.ravel(), rtol=0,
                               atol=1e-11 * np.max(np.abs(G @ img.ravel())))
    np.testing.assert_allclose(np.asarray(loss.dirty).ravel(), D, rtol=0, atol=1e-11 * np.max(np.abs(D)))


def test_uv_loss_choice_and_its_errors(case_c):
    data, truth, d, g = case_c
    n = d.model.grid.npix
    assert isinstance(d.loss, fit.UVLoss) and not d.gridded and g.gridded
    assert fit.choose_uv_loss("auto", n * n, n) == "gridded" and fit.choose_uv_loss("auto", n * n - 1, n) == "direct"
    with pytest.raises(ValueError, match=r"^fit.uv_loss: must be 'auto', 'direct' or 'gridded', got 'fast'"):
        fit.choose_uv_loss("fast", 10, 4)
    from sgdisc.cli.fit import _fit_options

    cfg = {"spiral": {"m": 6}, "disc": {"r_out_au": 60.0}}
    assert _fit_options({}, cfg)["uv_loss"] == "auto"
    with pytest.raises(ValueError, match=r"^fit.uv_loss: must be"):
        _fit_options({"uv_loss": "nufft"}, cfg)
    with pytest.raises(ValueError, match=r"^fit.memory_budget_gb: must be a positive number"):
        _fit_options({"memory_budget_gb": -1}, cfg)


@pytest.mark.slow
def test_gridded_fit_lands_on_the_direct_optimum(case_c):
    # Levenberg-Marquardt on the normal equations (gridded) and optimistix's LM on the residuals
    # (direct), from the same start: the optima agree to 5 % of the Laplace sigma, and so do the sigmas
    data, truth, d, g = case_c
    m = int(truth["m"])
    zs = d.z_init[None]
    rd = fit.fit_m(d, m, zs)
    rg = fit.fit_m(g, m, zs)
    assert rd.best.converged and rg.best.converged
    for k in FREE:
        assert abs(rg.params[k] - rd.params[k]) < 0.05 * rd.errors[k], (k, rg.params[k], rd.params[k], rd.errors[k])
        assert rg.errors[k] == pytest.approx(rd.errors[k], rel=0.02)
    assert rg.best.chi2 == pytest.approx(rd.best.chi2, rel=1e-7)


class _CurveFit:
    """A 5-parameter nonlinear least-squares problem in _lm_normal's interface (chi2, gauss_newton,
    n_data): y = a exp(-b x) + c sin(d x + e) + noise, sigma = 0.01."""

    def __init__(self):
        x = np.linspace(0.0, 4.0, 200)
        rng = np.random.default_rng(1)
        self.x = jnp.asarray(x)
        self.y = jnp.asarray(2.0 * np.exp(-1.3 * x) + 0.5 * np.sin(2.1 * x + 0.3) + 0.01 * rng.standard_normal(x.size))
        self.n_data = x.size

    def residuals(self, z, m=0.0):
        return (z[0] * jnp.exp(-z[1] * self.x) + z[2] * jnp.sin(z[3] * self.x + z[4]) - self.y) / 0.01

    def chi2(self, z, m):
        r = self.residuals(z)
        return jnp.sum(r * r)

    def gauss_newton(self, z, m):
        r, J = self.residuals(z), jax.jacfwd(self.residuals)(z)
        return jnp.sum(r * r), J.T @ r, J.T @ J


def test_lm_normal_with_jacobian_reuse_lands_on_the_least_squares_optimum():
    # the normal-equation LM with and without Jacobian reuse (fit.LM_REUSE_RHO) against scipy's
    # trust-region least squares (a reference code) on the residuals: the optima agree to 1 % of
    # the Laplace sigma (LM's rtol = 1e-7 stops ~0.5 % short), and reuse computes fewer Jacobians than a new one at every accepted step
    from scipy.optimize import least_squares

    jax.config.update("jax_enable_x64", True)
    p = _CurveFit()
    z0 = jnp.array([1.0, 1.0, 0.3, 1.8, 0.0])
    ref = least_squares(lambda z: np.asarray(p.residuals(jnp.asarray(z))), np.asarray(z0), method="trf",
                        xtol=1e-14, ftol=1e-14, gtol=1e-14)
    _, _, H = p.gauss_newton(jnp.asarray(ref.x), 0.0)
    sigma = np.sqrt(np.diag(np.linalg.inv(np.asarray(H))))
    out = {}
    for rho in (fit.LM_REUSE_RHO, None):
        z, c2, k, status, n_jac = jax.jit(fit._lm_normal(p, 1e-7, 1e-7, 200, reuse_rho=rho, with_jacobians=True))(z0, 0.0)
        assert int(status) == 0, (rho, int(status))
        assert np.all(np.abs(np.asarray(z) - ref.x) < 0.01 * sigma), (rho, (np.asarray(z) - ref.x) / sigma)
        assert abs(float(c2) - 2 * ref.cost) < 1e-4  # chi^2 at its minimum (a 1-sigma change is 1)
        out[rho] = (int(k), int(n_jac))
    assert out[fit.LM_REUSE_RHO][1] < out[None][1], out


# ------------------------------------------------------------------- image-plane memory budget
def _image(npix, pix=0.01, bmaj=0.05):
    img = np.zeros((npix, npix))
    return fit.ImageData(image=img, pixel_arcsec=pix, beam=Beam(bmaj, 0.8 * bmaj, 20.0), rms_jy_beam=1e-5,
                         freq_ghz=220.0, mode="uv")


def test_a_1024_image_is_reduced_under_the_budget_before_any_compilation():
    # the CASA image: 1024^2 at 0.01", an 0.05" beam; the fit's estimate (plan.plan_fit's
    # bytes) is ~16 GiB. Cropped to the disc's field (2.3 r_out_max / d + 0.4") and, if needed,
    # Fourier-downsampled while the beam keeps >= 3 pixels per FWHM, it fits 4 GiB.
    data = _image(1024)
    full = fit.estimate_fit_bytes(1024, 3, 6)
    assert full > 15 * 2**30
    red, info = fit.reduce_image_to_budget(data, n_sub=3, n_free=6, budget_gb=4.0, field_arcsec=2.3 * 200 / 140 + 0.4)
    assert info["bytes"] <= 4 * 2**30 and info["bytes"] == fit.estimate_fit_bytes(red.npix, 3, 6)
    assert red.npix < 1024 and red.npix % 2 == 0 and red.pixel_arcsec == pytest.approx(0.01 * info["factor"])
    assert data.beam.bmin / red.pixel_arcsec >= 3.0
    # a field too large for the budget even at 3 pixels per beam: one line naming the key
    with pytest.raises(ValueError, match=r"^fit.memory_budget_gb: .* > the budget 0.5 GiB"):
        fit.reduce_image_to_budget(_image(1024, bmaj=0.03), n_sub=3, n_free=6, budget_gb=0.5, field_arcsec=10.0)


def test_reduction_keeps_the_phase_centre_and_a_band_limited_image():
    # a Gaussian source at the phase centre (n//2, n//2), well sampled: after crop + 2x Fourier
    # downsampling the samples are the same function at the new pixel centres (1e-6 of the peak)
    n, pix = 256, 0.01
    yy, xx = (np.mgrid[0:n, 0:n] - n // 2) * pix
    s = 0.06
    f = lambda x, y: np.exp(-0.5 * ((x - 0.05) ** 2 + (y + 0.03) ** 2) / s**2)  # noqa: E731
    data = fit.ImageData(image=f(xx, yy), pixel_arcsec=pix, beam=Beam(0.08, 0.08, 0.0), rms_jy_beam=1e-5,
                         freq_ghz=220.0)
    # budget 0.95 GiB: the crop to 120^2 needs 1.04 GiB (0.84 GiB of it the imported stack), 60^2 0.89
    red, info = fit.reduce_image_to_budget(data, n_sub=3, n_free=6, budget_gb=0.95, field_arcsec=1.2)
    assert info["factor"] >= 2 and red.npix <= 128
    m2 = red.npix
    y2, x2 = (np.mgrid[0:m2, 0:m2] - m2 // 2) * red.pixel_arcsec
    np.testing.assert_allclose(red.image, f(x2, y2), rtol=0, atol=1e-6)
    same, info0 = fit.reduce_image_to_budget(data, n_sub=3, n_free=6, budget_gb=100.0, field_arcsec=1.2)
    assert same is data and info0["factor"] == 1 and info0["npix"] == n
