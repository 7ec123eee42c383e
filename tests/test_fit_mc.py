"""The Monte Carlo outer loop of the fit (sgdisc.fit_mc): the disc-frame correction's sampler, the
fixed point of an exact model, the defect correction's convergence to the truth of a model the thin
fit does not contain, the stopping rule's bookkeeping, and bad input."""

from __future__ import annotations

import dataclasses
from unittest import mock

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import fit, fit_mc
from sgdisc.observe.beam import Beam
from sgdisc.rt import thin

jax.config.update("jax_enable_x64", True)

FREQ, D_PC = 345.0, 140.0
M = 3  # odd: a quarter turn changes the pattern


def _model(npix=15, pix=0.08, n_sub=1, **kw):
    # odd npix: the grid centre is the phase centre (centre_offset_arcsec = 0)
    return fit.ThinDiscModel(grid=thin.PixelGrid(npix=npix, pixel_arcsec=pix, n_sub=n_sub), freq_ghz=FREQ,
                             distance_pc=D_PC, r_in_au=2.0, n_radii=96, **kw)


def _params(**kw):
    p = {n: jnp.asarray(v, jnp.float64) for n, v in fit.DEFAULT_INIT.items()}
    p.update(log_mdot=jnp.asarray(-7.0), r_out_au=jnp.asarray(50.0))
    p.update({k: jnp.asarray(v, jnp.float64) for k, v in kw.items()})
    return p


def test_disc_frame_sampler_follows_the_sky_conventions():
    """A disc-frame feature on the disc's +x axis (the major axis) lies north of the centre at
    PA = 0 (the reference frame); at PA = 90 deg it must lie east (column index lower: columns grow
    to the west); an offset dx east / dy north moves it by whole pixels; whole-pixel moves keep the
    flux. n_sub = 1, odd npix: every sample lands on a reference pixel centre, so this is exact."""
    n, px = 15, 0.1
    grid = thin.PixelGrid(npix=n, pixel_arcsec=px, n_sub=1)
    c = n // 2
    ref = np.zeros((n, n))
    ref[c + 3, c] = 1.0  # north of the centre at PA = 0: the disc's +x axis
    ref[c, c] = 0.5
    corr = fit_mc.DiscFrameCorrection(ref, px)

    sky = jax.jit(lambda pa, dx, dy: corr.sky(grid, _params(pa_deg=pa, dx_arcsec=dx, dy_arcsec=dy), D_PC))

    def at(pa, dx=0.0, dy=0.0):
        return np.asarray(sky(pa, dx, dy))

    def where(img):
        return tuple(int(i) for i in np.unravel_index(np.argmax(img), img.shape))

    np.testing.assert_allclose(at(0.0), ref, atol=1e-12)
    assert where(at(90.0)) == (c, c - 3)  # east
    assert where(at(180.0)) == (c - 3, c)  # south
    assert where(at(0.0, dx=2 * px, dy=-px)) == (c + 3 - 1, c - 2)
    for img in (at(90.0), at(270.0, dx=px, dy=2 * px)):
        assert abs(img.sum() - 1.5) < 1e-12
    # a coarser model grid: flux per model pixel scales with the pixel area (sub-sampled mean)
    g2 = thin.PixelGrid(npix=5, pixel_arcsec=3 * px, n_sub=3)
    assert abs(float(np.sum(corr.sky(g2, _params(), D_PC))) - 1.5 * 9 / 9) < 1e-12


def test_cubic_sample_reproduces_quadratics_and_is_zero_outside():
    """Keys' cubic convolution (a = -1/2) reproduces polynomials of degree <= 2 exactly (Keys 1981)
    where all 16 taps lie inside the image, and is zero far outside it."""
    n = 12
    r, c = np.mgrid[0:n, 0:n].astype(float)
    quad = 0.3 + 0.2 * r - 0.1 * c + 0.05 * r * r - 0.02 * r * c + 0.03 * c * c
    rng = np.random.default_rng(3)
    rs, cs = rng.uniform(1.0, n - 2.0, 200), rng.uniform(1.0, n - 2.0, 200)
    got = np.asarray(fit_mc.cubic_sample(jnp.asarray(quad), jnp.asarray(rs), jnp.asarray(cs)))
    want = 0.3 + 0.2 * rs - 0.1 * cs + 0.05 * rs * rs - 0.02 * rs * cs + 0.03 * cs * cs
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    far = fit_mc.cubic_sample(jnp.asarray(quad), jnp.asarray([-3.0, n + 2.0, 5.0, -40.0]),
                              jnp.asarray([5.0, 5.0, n + 2.5, 1e6]))
    assert np.all(np.asarray(far) == 0.0)


def test_disc_frame_sampler_is_smooth_in_the_offset():
    """d chi^2 / d dx must not jump when the sub-samples cross the reference pixels' centres. With
    n_sub = oversample = 3 they all cross at once (at dx = 0 here); bilinear sampling jumped there
    (the control below), which stalled the loop's refits on case C."""
    from jax.scipy.ndimage import map_coordinates

    n, px = 45, 0.04
    yy, xx = np.mgrid[0:n, 0:n] - (n - 1) / 2
    rr = np.hypot(xx, yy) * px
    img = np.exp(-rr / 0.15) + 0.3 * np.exp(-rr / 0.6) * np.cos(3 * np.arctan2(yy, xx) + 10 * rr)
    grid = thin.PixelGrid(npix=15, pixel_arcsec=3 * px, n_sub=3)
    w = np.random.default_rng(0).normal(size=(15, 15))
    corr = fit_mc.DiscFrameCorrection(img, px)

    def dloss_at(sample, dxs):  # d/d dx of a fixed weighting of D's sky, with D sampled by `sample`
        g = jax.vmap(jax.grad(lambda dx: jnp.sum(w * corr.sky(grid, _params(dx_arcsec=dx), D_PC))))
        with mock.patch.object(fit_mc, "cubic_sample", sample):
            return np.asarray(g(jnp.asarray(dxs)))

    eps = 1e-7 * px
    for sample, smooth in ((fit_mc.cubic_sample, True),
                           (lambda im, r, c: map_coordinates(im, [r, c], order=1, mode="constant", cval=0.0), False)):
        g_m, g_p, g_lo, g_hi = dloss_at(sample, [-eps, eps, -0.5 * px, 0.5 * px])
        scale = max(abs(g_lo), abs(g_hi))
        jump = abs(g_p - g_m)
        assert (jump < 1e-4 * scale) == smooth, (smooth, jump, scale)


@pytest.mark.slow
def test_disc_frame_sampler_is_the_thin_model_itself_under_rotation_and_shift():
    """The sampled face-on PA = 0 thin image must reproduce the thin model rendered directly at
    PA = 90 / 270 deg and whole-pixel offsets (to round-off; n_sub = 1, oversample 1)."""
    mdl = _model(npix=21)
    ref = fit_mc.thin_reference_image(mdl, _params(), M, oversample=1)
    corr = fit_mc.DiscFrameCorrection(ref, mdl.grid.pixel_arcsec)
    px = mdl.grid.pixel_arcsec
    for pa, dx, dy in ((90.0, 2 * px, -px), (270.0, px, px)):
        p = _params(pa_deg=pa, dx_arcsec=dx, dy_arcsec=dy)
        got = np.asarray(corr.sky(mdl.grid, p, D_PC))
        want = fit_mc.thin_sky_no_star(mdl, p, M)
        assert np.max(np.abs(got - want)) < 1e-9 * np.max(want), (pa, dx, dy)
        assert np.max(np.abs(got - ref)) > 1e-3 * ref.max()  # a quarter turn of m = 3 arms is not the same image


def test_emission_temperature_of_an_isothermal_column_is_its_temperature():
    """B(T_em)(1 - e^-tau) = the column's formal solution: an isothermal column gives T_em = T
    whatever its optical depth (a mirrored grid's two halves included)."""
    from sgdisc.grid import SphericalGrid

    g = SphericalGrid(np.geomspace(1.0, 50.0, 9) * 1.496e13, np.linspace(1.2, np.pi / 2, 7), np.array([0, 2 * np.pi]),
                      mirror=True)
    rho = np.full((1,) + g.shape, 1e-14) * np.geomspace(1e-4, 10, 8)[None, :, None, None]
    T = np.full_like(rho, 37.0)
    r, t_em = fit_mc.emission_temperature_table(g, rho, T, kappa_abs=3.0, freq_ghz=345.0)
    assert r.size == 8
    np.testing.assert_allclose(t_em, 37.0, rtol=1e-9)


def _image_data(model, p, m, rms=1e-5):
    beam = Beam(0.25, 0.25, 0.0)
    prob0 = fit.FitProblem(model, fit.ImageData(np.zeros((model.grid.npix,) * 2), model.grid.pixel_arcsec, beam,
                                                rms, FREQ), free=("log_mdot",))
    img = np.asarray(prob0.loss.model_image(model.sky(p, m)))
    return fit.ImageData(img, model.grid.pixel_arcsec, beam, rms, FREQ)


def _stub_loop(monkeypatch, path, refit_end=None):
    """The loop with stub fits (log Mdot along ``path``; 1 sigma 0.01) and a stub full model:
    returns (starts, keys, run) where starts records (log Mdot of each fit's start, T table in
    its model), keys the Monte Carlo keys and run(**kw) runs the loop. refit_end(z0) -> (z,
    chi2, chi2 at the start, decrement at the start) sets how each refit ends (default: it
    moves and lowers chi^2)."""
    from types import SimpleNamespace

    mdl = _model(npix=15, star=None)
    data = fit.ImageData(np.zeros((15, 15)), 0.08, Beam(0.25, 0.25, 0.0), 1e-5, FREQ)
    prob = fit.FitProblem(mdl, data, free=("log_mdot", "r_out_au"), init={"log_mdot": -7.5, "r_out_au": 40.0})
    path = iter(path)
    starts, keys = [], []

    def result(problem_init, lm, sb):
        params = {**{k: float(v) for k, v in problem_init.items()}, "log_mdot": lm, "r_out_au": 50.0}
        return SimpleNamespace(best=SimpleNamespace(params=params, errors={"log_mdot": 0.01, "r_out_au": 0.1},
                                                    gof={"chi2": 300.0, "chi2_reduced": 1.5}, best=sb))

    def stub_fit(problem, m_values, n_starts, key, **kw):
        starts.append((problem.init["log_mdot"], problem.model.t_table is not None))
        return result(problem.init, next(path), None)

    def stub_refit(prog, m, z0, arrs, *a):
        starts.append((float(prog.template.specs["log_mdot"].to_x(z0[0])), "t_r" in arrs))
        z, c2, c0, dec = refit_end(z0) if refit_end else (np.asarray(z0) + 0.1, 300.0, 400.0, 100.0)
        sb = SimpleNamespace(z=z, chi2=c2, converged=True, n_steps=5, message="successful")
        return result(prog.template.init, next(path), sb), c0, dec

    def full(model, p, m, key):
        keys.append(np.asarray(jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key))
        r = np.geomspace(1.0, 100.0, 16) * 1.496e13
        return fit_mc.FullImage(np.zeros((15, 15)), 0.08, None, (r, 30.0 * (r / r[0]) ** -0.5), 1000, (1, 1, 1),
                                0.0, 0.0)

    monkeypatch.setattr(fit_mc._fit, "fit", stub_fit)
    monkeypatch.setattr(fit_mc, "_refit", stub_refit)
    run = lambda **kw: fit_mc.fit_with_mc_correction(prob, M, key=jax.random.PRNGKey(1), correction="t_table",  # noqa: E731
                                                     full_image=full, **kw)
    return starts, keys, run


def test_stopping_rule_and_bookkeeping(monkeypatch):
    """Stub fits whose log Mdot moves by 0.3, 0.05, 0.001 dex (1 sigma = 0.01): the loop must stop
    after the third correction, converged; each refit must start from the previous best fit with
    the Monte Carlo's emission temperature in its model ('t_table'), one key per iteration; with
    n_outer = 2 it must stop unconverged."""
    starts, keys, run = _stub_loop(monkeypatch, [-7.0, -7.3, -7.35, -7.351, -7.4])
    res = run(n_outer=4)
    assert res.converged and [h.k for h in res.history] == [0, 1, 2, 3]
    np.testing.assert_allclose([h.dlog_mdot for h in res.history[1:]], [-0.3, -0.05, -0.001], atol=1e-12)
    assert starts[0] == (-7.5, False)
    np.testing.assert_allclose([s[0] for s in starts[1:]], [-7.0, -7.3, -7.35], atol=1e-9)
    assert all(s[1] for s in starts[1:])
    assert len({k.tobytes() for k in keys}) == 3  # a fresh Monte Carlo key per iteration
    assert res.params["log_mdot"] == -7.351 and res.correction == "t_table" and "moved" in res.stop_reason
    # the error budget: the last step (0.001 dex) and the Laplace sigma, in quadrature
    b = res.error_budget({"log_mdot": 0.1})["log_mdot"]
    assert b["loop"] == pytest.approx(0.001) and b["statistical"] == 0.01 and b["monte_carlo"] == 0.0
    assert b["total"] == pytest.approx(np.sqrt(0.001**2 + 0.01**2 + 0.1**2))
    _, _, run2 = _stub_loop(monkeypatch, [-7.0, -7.3, -7.35])
    res2 = run2(n_outer=2)
    assert not res2.converged and len(res2.history) == 3


def test_a_refit_that_goes_uphill_or_stalls_is_not_a_fixed_point(monkeypatch):
    """A refit whose optimiser says 'successful' is accepted only if it ends at or below its
    start's chi^2, and, where it did not move, no Gauss-Newton step would have lowered chi^2 by
    more than 1. (Session 9's case-D refit 'converged' without moving while chi^2 rose.)"""
    _, _, run = _stub_loop(monkeypatch, [-7.0, -7.3, -7.3], lambda z0: (np.asarray(z0) + 0.1, 500.0, 400.0, 50.0))
    res = run(n_outer=3)
    assert not res.converged and len(res.history) == 2 and "above its start" in res.stop_reason
    assert res.history[1].info["refit_converged"] is False
    _, _, run = _stub_loop(monkeypatch, [-7.0, -7.0, -7.0], lambda z0: (np.asarray(z0), 400.0, 400.0, 50.0))
    res = run(n_outer=3)
    assert not res.converged and "did not move" in res.stop_reason
    # not moving where no step helps is a fixed point: the stopping rule ends the loop, converged
    _, _, run = _stub_loop(monkeypatch, [-7.0, -7.0, -7.0], lambda z0: (np.asarray(z0), 400.0, 400.0, 1e-3))
    res = run(n_outer=3)
    assert res.converged and len(res.history) == 2


@pytest.mark.slow
def test_loop_is_a_fixed_point_of_an_exact_model_and_stops():
    """full == thin: the correction D is zero (to round-off), the refit is the plain fit, and the
    stopping rule (|Delta log Mdot| < its 1 sigma) ends the loop after one correction, converged."""
    mdl = _model(npix=15, star=None)
    truth = _params()
    data = _image_data(mdl, truth, M)
    prob = fit.FitProblem(mdl, data, free=("log_mdot", "r_out_au"), init={"log_mdot": -7.05, "r_out_au": 47.0})
    seen = []

    def full_is_thin(model, p, m, key):
        seen.append(key)
        img = fit_mc.thin_reference_image(model, p, m, oversample=1)
        return fit_mc.FullImage(img, model.grid.pixel_arcsec, None, None, 0, (1, 1, 1), 0.0, 0.0)

    res = fit_mc.fit_with_mc_correction(prob, M, key=jax.random.PRNGKey(3), n_outer=3, full_image=full_is_thin,
                                        oversample=1, n_starts=1)
    assert res.converged and len(res.history) == 2 and len(seen) == 1
    h0, h1 = res.history
    assert h0.k == 0 and h1.k == 1 and np.isnan(h0.dlog_mdot)
    assert abs(h1.dlog_mdot) < 1e-6 and abs(h1.correction_flux_jy) < 1e-12
    assert abs(h1.params["log_mdot"] - (-7.0)) < 1e-5 and abs(h1.params["r_out_au"] - 50.0) < 1e-3
    assert res.problem.model.sky_correction is not None


@pytest.mark.slow
def test_defect_correction_converges_to_the_truth_of_a_model_the_thin_fit_lacks():
    """Noise-free data from a 'full' model the thin fit does not contain (the thin disc 20 % hotter):
    the plain thin fit is biased in log Mdot; the loop with that model as ``full`` must converge to
    the true parameters, its fixed point (n_sub = 1, oversample 1, odd npix, PA fixed: the sampler
    is the identity, so the fixed point is exact)."""
    mdl = _model(npix=15, star=None)
    truth = _params()
    hot = {**truth, "t_scale": jnp.asarray(1.2)}
    data = _image_data(mdl, hot, M)
    prob = fit.FitProblem(mdl, data, free=("log_mdot", "r_out_au"), init={"log_mdot": -7.2, "r_out_au": 45.0})

    def full(model, p, m, key):
        img = fit_mc.thin_reference_image(model, {**p, "t_scale": jnp.asarray(1.2)}, m, oversample=1)
        return fit_mc.FullImage(img, model.grid.pixel_arcsec, None, None, 0, (1, 1, 1), 0.0, 0.0)

    res = fit_mc.fit_with_mc_correction(prob, M, key=jax.random.PRNGKey(0), n_outer=5, full_image=full, oversample=1,
                                        n_starts=1, tol_log_mdot=1e-3)
    assert abs(res.history[0].params["log_mdot"] + 7.0) > 0.02  # the thin fit alone is biased
    assert res.converged
    # measured: 1.5e-4 dex and -0.3 % (the stopping rule watches log Mdot alone, to 1e-3 dex)
    assert abs(res.params["log_mdot"] + 7.0) < 0.003 and abs(res.params["r_out_au"] / 50.0 - 1) < 0.01


@pytest.mark.extended  # compiles the loop's shared refit program (~20 s); CI runs it after the default tier
def test_shared_refit_program_and_the_monte_carlo_error_propagation():
    """The refits' one compiled program (_RefitProgram, D and the resampling term as arguments):
    (1) two different corrections through the same program give the optimum a separately built
    problem with that correction as constants gives; (2) the first-order shift of the optimum by
    an extra sky term (the Monte Carlo noise propagation behind ``MCLoopResult.mc_cov``) equals
    the shift of an actual refit with that term added, to 3 % (a small perturbation, 0.3 % of the
    correction's peak: the second-order remainder grows with it, 6 % at 1 % of the peak since the
    centre quadrature changed this coarse n_sub = 1 model)."""
    mdl = _model(npix=15, star=None)
    truth = _params()
    data = _image_data(mdl, {**truth, "t_scale": jnp.asarray(1.2)}, M)
    hot = np.asarray(fit_mc.thin_reference_image(mdl, {**truth, "t_scale": jnp.asarray(1.2)}, M, oversample=1))
    cold = np.asarray(fit_mc.thin_reference_image(mdl, truth, M, oversample=1))
    zero = np.zeros((15, 15))
    init = {"log_mdot": -7.1, "r_out_au": 48.0}
    model0 = dataclasses.replace(mdl, sky_correction=fit_mc.DiscFrameCorrection(hot - cold, 0.08, zero))
    prob = fit.FitProblem(model0, data, free=("log_mdot", "r_out_au"), init=init)
    prog = fit_mc._RefitProgram(prob, "lm", 1e-10, 1e-10, 200)
    z0 = np.asarray(prob.z_init)
    opt = {}
    for name, D in (("hot", hot - cold), ("half", 0.5 * (hot - cold))):
        arrs = {"D": jnp.asarray(D), "fixed": jnp.asarray(zero)}
        res, c0, dec = fit_mc._refit(prog, M, z0, arrs, "lm", 1e-10, 1e-10, 200)
        own = fit.FitProblem(dataclasses.replace(mdl, sky_correction=fit_mc.DiscFrameCorrection(D, 0.08, zero)), data,
                             free=("log_mdot", "r_out_au"), init=init)
        ref = fit.fit(own, m_values=(M,), n_starts=1, rtol=1e-10, atol=1e-10)
        for n in ("log_mdot", "r_out_au"):
            assert res.best.params[n] == pytest.approx(ref.best.params[n], rel=1e-6, abs=1e-8), (name, n)
        assert c0 >= res.best.gof["chi2"] and dec > 0
        opt[name] = (res, arrs)
    res, arrs = opt["hot"]
    assert abs(res.best.params["log_mdot"] + 7.0) < 1e-4  # the hot correction recovers the truth
    z = np.asarray(res.best.best.z)
    rng = np.random.default_rng(5)
    extra = 0.003 * np.abs(hot - cold).max() * rng.standard_normal((15, 15))
    pred = fit_mc._linear_shifts(prog, arrs, z, M, [extra])[0]
    moved, _, _ = fit_mc._refit(prog, M, z, {**arrs, "fixed": arrs["fixed"] + jnp.asarray(extra)}, "lm", 1e-12,
                                1e-12, 200)
    actual = np.array([moved.best.params[n] - res.best.params[n] for n in ("log_mdot", "r_out_au")])
    assert np.all(np.abs(actual) > 0)
    np.testing.assert_allclose(pred, actual, rtol=0.03)


@pytest.mark.extended  # compiles the shared refit program (~20 s); CI runs it after the default tier
def test_a_measured_brightness_error_moves_the_fit_back_to_the_truth():
    """sgdisc.fit_mc.discrepancy_shifts closes on a known error: the data are the disc as another
    code would render it, H = full x q(R) (q a smooth ratio in the disc-plane radius [au], 20 %
    at the centre), and the fit uses the full model's correction, so it misses the truth; the
    shift that pattern q makes, added to that fit, must give the truth (the refit with D from
    full x q fits H exactly), and the ratio 1 must not move it. Then MCLoopResult.discrepancy_sigma
    is the rms over the patterns."""
    mdl = _model(npix=15, star=None)
    truth = _params()
    hot = np.asarray(fit_mc.thin_reference_image(mdl, {**truth, "t_scale": jnp.asarray(1.2)}, M, oversample=1))
    n, pix = 15, 0.08
    yy, xx = np.indices((n, n))
    r_au = np.hypot(xx - (n - 1) / 2, yy - (n - 1) / 2) * pix * D_PC
    r_tab = np.linspace(0.0, 80.0, 81)
    q_tab = 1.0 - 0.2 * np.exp(-((r_tab / 25.0) ** 2))
    H = hot * np.interp(r_au, r_tab, q_tab)
    full = fit_mc.FullImage(hot, pix, None, None, 0, (), 0.0, 0.0)
    model_h = dataclasses.replace(mdl, sky_correction=fit_mc.disc_frame_correction(
        mdl, dataclasses.replace(full, image=H), truth, M, oversample=1))
    data = _image_data(model_h, truth, M)
    corr = fit_mc.disc_frame_correction(mdl, full, truth, M, oversample=1)
    prob = fit.FitProblem(dataclasses.replace(mdl, sky_correction=corr), data, free=("log_mdot", "r_out_au"),
                          init={"log_mdot": -7.0, "r_out_au": 50.0})
    prog = fit_mc._RefitProgram(prob, "lm", 1e-10, 1e-10, 200)
    arrs = {"D": jnp.asarray(corr.image), "fixed": jnp.asarray(corr.sky_fixed)}
    res, _, _ = fit_mc._refit(prog, M, np.asarray(prob.z_init), arrs, "lm", 1e-10, 1e-10, 200)
    assert abs(float(res.best.params["log_mdot"]) + 7.0) > 0.01  # the full model's error biases the fit
    shifts = fit_mc.discrepancy_shifts(prog, mdl, full, truth, M, res.best.best.z, arrs, res.best.params,
                                       {"q": (r_tab, q_tab), "one": (r_tab, np.ones_like(r_tab))},
                                       rtol=1e-10, atol=1e-10, oversample=1)
    assert float(res.best.params["log_mdot"]) + shifts["q"]["log_mdot"] == pytest.approx(-7.0, abs=1e-4)
    assert float(res.best.params["r_out_au"]) + shifts["q"]["r_out_au"] == pytest.approx(50.0, rel=1e-4)
    assert all(abs(v) < 1e-8 for v in shifts["one"].values())
    loop = fit_mc.MCLoopResult((), res, prob, True, "image", None, "", shifts)
    hist = fit_mc.OuterIteration(1, dict(res.best.params), dict(res.best.errors), 0.0, 1.0, 0.0, 0, 0.0, 0.0, 0.0,
                                 0.0, 0.0)
    loop = dataclasses.replace(loop, history=(hist,))
    sig = loop.discrepancy_sigma()
    assert sig["log_mdot"] == pytest.approx(abs(shifts["q"]["log_mdot"]) / np.sqrt(2), rel=1e-9)
    assert sig["r_out_au"] == pytest.approx(abs(shifts["q"]["r_out_au"]) / np.sqrt(2) /
                                            float(res.best.params["r_out_au"]), rel=1e-9)
    assert loop.error_budget(sig)["log_mdot"]["model"] == pytest.approx(sig["log_mdot"])


def test_bad_inputs_name_the_parameter():
    mdl = _model(star=None)
    data = fit.ImageData(np.zeros((15, 15)), 0.08, Beam(0.25, 0.25, 0.0), 1e-5, FREQ)
    prob = fit.FitProblem(mdl, data, free=("log_mdot",))
    with pytest.raises(ValueError, match="correction"):
        fit_mc.fit_with_mc_correction(prob, M, key=jax.random.PRNGKey(0), correction="nope")
    with pytest.raises(ValueError, match="n_outer"):
        fit_mc.fit_with_mc_correction(prob, M, key=jax.random.PRNGKey(0), n_outer=0)
    with pytest.raises(ValueError, match="log_mdot"):
        fit_mc.fit_with_mc_correction(fit.FitProblem(mdl, data, free=("r_out_au",)), M, key=jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="source"):
        fit_mc.full_model_image(mdl, _params(), M, key=jax.random.PRNGKey(0), accretion_heating=False)
    with pytest.raises(ValueError, match="temperature"):
        fit_mc.full_model_image(mdl, _params(), M, key=jax.random.PRNGKey(0), temperature="semi-analytic")


def _calibrate_module():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "othercode_calibrate.py"
    spec = importlib.util.spec_from_file_location("othercode_calibrate", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_model_discrepancy_estimator_recovers_a_known_sigma():
    """sigma_model from mean r^2 / (s^2 + sigma^2) = 1: residuals drawn with a model error of 0.1
    and per-fit errors s_i in [0.01, 0.05] give 0.1 to within 4 % over 4000 draws (the estimator's
    relative s.e. is ~1.5 % here); residuals that the s_i explain give 0 (the floor); and with very
    unequal s_i (one fit's s far above its residual) the others still set it: for residuals
    (0.01, 0.01) with s (0.001, 0.001) and (0.03, 0.09) it is the value that makes the normalised
    residuals' mean square 1 (the method of moments gave 0 there)."""
    cal = _calibrate_module()
    rng = np.random.default_rng(0)
    s = rng.uniform(0.01, 0.05, 4000)
    r = rng.normal(0.0, np.sqrt(0.1**2 + s**2))
    assert cal.sigma_model(zip(r, s)) == pytest.approx(0.1, rel=0.04)
    assert cal.sigma_model(zip(0.5 * s, s)) == 0.0
    r3, s3 = np.array([0.01, 0.01, 0.03]), np.array([0.001, 0.001, 0.09])
    sig = cal.sigma_model(zip(r3, s3))
    assert sig > 0 and np.mean(r3**2 / (s3**2 + sig**2)) == pytest.approx(1.0, abs=1e-9)
    assert np.mean(r3**2 - s3**2) < 0  # the method of moments' 0


def test_model_discrepancy_file_is_the_calibration_of_the_committed_fits():
    """sgdisc/data/fit/model_discrepancy.json, which `sgdisc fit` adds to the Monte Carlo loop's
    error budget, is what experiments/othercode_calibrate.py computes from the committed
    `sgdisc fit` runs on the other codes' data (experiments/othercode_cli.json): not typed in."""
    cal = _calibrate_module()
    rec = fit_mc.model_discrepancy("physical", "image")
    assert rec is not None
    fresh = cal.build()["corrections"]["image"]
    assert rec["n"] == fresh["n"] >= 3
    for k in ("log_mdot", "r_out_au"):
        assert rec["sigma"][k] == pytest.approx(fresh["sigma"][k], rel=1e-12)
    assert fit_mc.model_discrepancy("physical", "both") is None  # not calibrated: no number invented


def test_cli_monte_carlo_options_name_their_key():
    """`[fit] temperature = "monte-carlo"` and its mc_* keys: defaults, and one-line errors naming
    the key before anything is computed."""
    from sgdisc.cli.fit import _fit_options

    cfg = {"spiral": {"m": 6}, "disc": {"r_out_au": 60.0}}
    o = _fit_options({}, cfg)
    assert (o["temperature"], o["mc_packets"], o["mc_outer"], o["mc_correction"], o["mc_tol_log_mdot"],
            o["mc_accretion_heating"], o["preset_systematic"]) == ("thin", 100_000, 4, "image", 0.01, True, False)
    for bad, key in (({"temperature": "mc"}, "fit.temperature"), ({"mc_packets": 10}, "fit.mc_packets"),
                     ({"mc_outer": 0}, "fit.mc_outer"), ({"mc_correction": "sky"}, "fit.mc_correction"),
                     ({"mc_tol_log_mdot": -1}, "fit.mc_tol_log_mdot"), ({"preset_systematic": 1}, "fit.preset_systematic"),
                     ({"temperature": "monte-carlo", "free": ["r_out_au"]}, "fit.temperature"),
                     ({"temperature": "monte-carlo", "star": False, "mc_accretion_heating": False},
                      "fit.mc_accretion_heating")):
        with pytest.raises(ValueError, match=rf"^{key}:"):
            _fit_options(bad, cfg)


@pytest.mark.extended  # the whole command with the loop (~2 min of compilation); CI runs it after the default tier
def test_cli_runs_the_loop_and_reports_its_budget(tmp_path, monkeypatch, capsys):
    """`sgdisc fit` with `[fit] temperature = "monte-carlo"` and `preset_systematic = true` on a
    beam-mode image of the thin model, the full model replaced by the thin model itself plus a
    fixed Monte Carlo-like noise (4 part deviations): D is zero, so the loop must stop converged
    after one iteration within 1 sigma of the thin fit; fit.json must hold the loop's history,
    a Monte Carlo term > 0 from the part deviations, the calibrated model term, the shifts under the
    measured brightness errors (sgdisc.fit_mc.discrepancy_shifts: the radiative-transfer systematic), the thin fit
    beside the loop's and the other preset's shift; the summary line must give the budget."""
    import json

    from sgdisc import cli
    from sgdisc.observe import Scene, SkyModel, observe, write_observation

    truth = {"log_mdot": -7.0, "r_out_au": 30.0, "incl_deg": 35.0, "pa_deg": 60.0}
    n, pix = 40, 0.025
    mdl = fit.ThinDiscModel(grid=thin.PixelGrid(npix=n, pixel_arcsec=pix), freq_ghz=FREQ, distance_pc=100.0,
                            n_radii=96)
    p = {k: jnp.asarray(v) for k, v in {**fit.DEFAULT_INIT, **truth}.items()}
    sky = np.asarray(jax.jit(lambda q: mdl.sky(q, 4.0))(p))
    scene = Scene(freq_ghz=FREQ, array="C40-5", time_s=300.0, pwv_mm=1.262, beam=(0.1, 0.08, 20.0))
    write_observation(tmp_path / "obs.fits", observe(SkyModel(sky, pix, FREQ), scene, jax.random.PRNGKey(3),
                                                     mode="beam"))
    rng = np.random.default_rng(2)
    calls = []

    def full_is_thin(model, q, m, *, key, n_packets, oversample, want_t_table, **kw):
        calls.append(n_packets)
        img = fit_mc.thin_reference_image(model, q, m, oversample)
        noise = 1e-3 * img.max() * rng.standard_normal((4,) + img.shape)
        return fit_mc.FullImage(img, model.grid.pixel_arcsec / oversample, noise - noise.mean(0), None, n_packets,
                                (1, 1, 1), 0.0, 0.0, {"flux_jy": float(img.sum())})

    monkeypatch.setattr(fit_mc, "full_model_image", full_is_thin)
    from test_fit import CLI_TOML  # the beam-mode CLI scene of tests/test_fit.py, with the loop on

    (tmp_path / "scene.toml").write_text(CLI_TOML.replace("n_radii = 128", "n_radii = 96") + """temperature = "monte-carlo"
mc_packets = 5000
mc_outer = 3
preset_systematic = true
""")
    argv = ["fit", str(tmp_path / "obs.fits"), "--config", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "f")]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    s = json.loads((tmp_path / "f" / "fit.json").read_text())
    loop = s["mc_loop"]
    assert calls == [5000] and loop["converged"] and len(loop["history"]) == 2
    # D = 0; only the fixed resampling term (the fine reference sampled on the model's sub-samples)
    # moves the refit, by less than its 1 sigma (measured 0.0016 dex)
    assert abs(s["best"]["params"]["log_mdot"] - s["thin_best"]["params"]["log_mdot"]) < s["best"]["errors"]["log_mdot"]
    b = loop["error_budget"]["log_mdot"]
    # the model term is the pooled calibration; the radiative-transfer systematic (the loop's last refit
    # under each measured brightness error) is quoted beside it
    assert b["monte_carlo"] > 0 and b["model"] == pytest.approx(fit_mc.model_discrepancy("physical")["sigma"]["log_mdot"])
    rt = loop["rt_systematic"]
    pats = fit_mc.model_discrepancy("physical")["brightness_errors"]["patterns"]
    assert sorted(rt["shifts"]) == sorted(pats)
    rms = float(np.sqrt(np.mean([v["log_mdot"] ** 2 for v in rt["shifts"].values()])))
    assert rt["rms"]["log_mdot"] == pytest.approx(rms) and rms > 0
    assert "radiative-transfer systematic" in out
    assert b["total"] >= max(b["statistical"], b["monte_carlo"], b["model"])
    assert s["preset_systematic"]["other_preset"] == "hall2016" and "log_mdot" in s["preset_systematic"]["shift"]
    assert "Monte Carlo loop (converged" in out and "preset systematic" in out
    for f in ("model.fits", "residual.fits", "corner.png"):
        assert (tmp_path / "f" / f).is_file()
