"""Uncertainties of sgdisc.fit (sgdisc.fit_sample; docs/fit.md, "Uncertainties and coverage"):
the coverage of the Laplace intervals on the fit's own forward model, NUTS against analytic
posteriors (the prior's Jacobian included), the model-discrepancy options."""

import math
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from sgdisc import fit, fit_sample

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))


@pytest.mark.parametrize("name", ["log_mdot", "r_out_au", "pa_deg", "a_max_mm"])
def test_log_jacobian_is_the_log_of_dx_dz(name):
    s = fit.DEFAULT_SPECS[name]
    for z in (-3.0, -0.4, 0.0, 1.7):
        assert float(fit_sample.log_jacobian(s, jnp.asarray(z))) == pytest.approx(math.log(abs(float(s.dx_dz(z)))),
                                                                                   rel=1e-10, abs=1e-12)


def test_birge_inflation_rule():
    lap = {"cov": np.eye(2), "cov_z": 2 * np.eye(2), "sigma_z": np.array([1.0, 1.0]), "errors": {"a": 1.0, "b": 2.0}}
    big = fit_sample.inflate_birge(lap, {"chi2_reduced": 4.0})
    assert big["errors"] == {"a": 2.0, "b": 4.0} and big["inflation"] == 4.0 and np.allclose(big["cov_z"], 8 * np.eye(2))
    assert fit_sample.inflate_birge(lap, {"chi2_reduced": 0.7})["errors"] == lap["errors"]  # never shrinks


class _AnalyticProblem:
    """Duck-typed FitProblem: chi^2 = sum_k ((x_k(z) - mu_k)/s_k)^2 in the *physical* parameters, so
    that with a flat physical prior the posterior of x is N(mu, s^2) (far inside the bounds)."""

    def __init__(self, mu, s, names=("r_out_au", "log_mdot")):
        self.free = tuple(names)
        self.specs = fit.DEFAULT_SPECS
        self.mu, self.s = np.asarray(mu), np.asarray(s)

    @property
    def n_free(self):
        return len(self.free)

    def chi2(self, z, m):
        x = jnp.stack([self.specs[n].to_x(z[k]) for k, n in enumerate(self.free)])
        return jnp.sum(((x - self.mu) / self.s) ** 2)


@pytest.mark.extended  # 20-70 s of CPU, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
def test_nuts_recovers_a_gaussian_posterior_in_the_physical_parameters():
    """chi^2 Gaussian in x = (R_out, log Mdot), sampled in z (log-logit and logit maps): with
    prior="flat" the samples' mean and std are mu and s within 5 Monte Carlo standard errors (from
    the ESS); with prior="flat-z" (no Jacobian) the R_out posterior is p(x) ~ N(x)/|dx/dz| ~ N(x)/x,
    whose mean is lower by about s^2/mu = 1.2 au, which the test must see. A wrong Jacobian fails."""
    pytest.importorskip("blackjax")
    mu, s = np.array([30.0, -7.0]), np.array([6.0, 0.3])
    prob = _AnalyticProblem(mu, s)
    z_hat = np.array([prob.specs[n].to_z(v) for n, v in zip(prob.free, mu)])
    jac = np.array([float(prob.specs[n].dx_dz(z_hat[k])) for k, n in enumerate(prob.free)])
    cov_z = np.diag((s / jac) ** 2) * 1.5  # an imperfect preconditioner, as a Laplace covariance would be
    post = fit_sample.sample_posterior(prob, 4, z_hat, jax.random.PRNGKey(0), n_warmup=300, n_samples=1500,
                                       n_chains=2, cov_z=cov_z)
    assert post["divergences"] == 0 and 0.6 < post["acceptance"] < 0.99
    for k, n in enumerate(prob.free):
        x = post["samples"][n]
        se = s[k] / math.sqrt(post["ess"][n])
        assert abs(x.mean() - mu[k]) < 5 * se, (n, x.mean(), se)
        assert x.std() == pytest.approx(s[k], rel=0.12), n
        assert post["rhat"][n] < 1.05
        lo, hi = post["interval"][n]
        assert lo < mu[k] < hi and (hi - lo) / 2 == pytest.approx(s[k], rel=0.15)
    flat_z = fit_sample.sample_posterior(prob, 4, z_hat, jax.random.PRNGKey(1), n_warmup=300, n_samples=1500,
                                         n_chains=2, cov_z=cov_z, prior="flat-z")
    x = flat_z["samples"]["r_out_au"]
    se = s[0] / math.sqrt(flat_z["ess"]["r_out_au"])
    assert x.mean() < mu[0] - 0.5, (x.mean(), se)  # the expected shift ~ -1.2 au, > 5 s.e.
    with pytest.raises(ValueError, match="prior"):
        fit_sample.log_posterior_fn(prob, 4, prior="jeffreys")
    with pytest.raises(ValueError, match="n_samples"):
        fit_sample.sample_posterior(prob, 4, z_hat, jax.random.PRNGKey(0), n_samples=0)


class _AnalyticData:
    """A loss whose 'data' are the posterior means mu, so that with_data gives other datasets."""

    def __init__(self, mu):
        self.data = jnp.asarray(mu)


class _AnalyticDataProblem(_AnalyticProblem):
    """_AnalyticProblem with mu held as the loss's image data (fit_sample.with_data swaps it)."""

    kind = "image"

    def __init__(self, mu, s, names=("r_out_au", "log_mdot")):
        super().__init__(mu, s, names)
        self.loss = _AnalyticData(mu)

    def chi2(self, z, m):
        x = jnp.stack([self.specs[n].to_x(z[k]) for k, n in enumerate(self.free)])
        return jnp.sum(((x - self.loss.data) / self.s) ** 2)


def _analytic_batch(mus, s):
    prob = _AnalyticDataProblem(mus[0], s)
    z0 = np.array([[prob.specs[n].to_z(v) for n, v in zip(prob.free, mu)] for mu in mus])
    jac = np.array([[float(prob.specs[n].dx_dz(z[k])) for k, n in enumerate(prob.free)] for z in z0])
    cov = np.stack([np.diag((s / j) ** 2) * 1.5 for j in jac])
    return prob, z0, cov


def test_batched_sampler_refuses_mismatched_batches():
    s = np.array([6.0, 0.3])
    prob, z0, cov = _analytic_batch(np.array([[30.0, -7.0], [40.0, -6.5]]), s)
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    with pytest.raises(ValueError, match="z0"):
        fit_sample.sample_posterior_batch(prob, 4, z0[0], keys, np.zeros((2, 2)), cov)
    with pytest.raises(ValueError, match="keys, data"):
        fit_sample.sample_posterior_batch(prob, 4, z0, keys[:1], np.zeros((2, 2)), cov)
    with pytest.raises(ValueError, match="cov_z"):
        fit_sample.sample_posterior_batch(prob, 4, z0, keys, np.zeros((2, 2)), cov[:, :1])
    with pytest.raises(ValueError, match="n_chains"):
        fit_sample.make_batch_sampler(prob, 4, n_chains=0)


@pytest.mark.extended  # ~15-40 s of CPU (NUTS compilations), run by .ci/run after the default suite
def test_batched_sampler_gives_each_dataset_its_own_posterior():
    """Three 'datasets' of the analytic problem (posterior means mu_j in the loss's data): the
    vmapped sampler's samples of dataset j have mean mu_j within 5 Monte Carlo s.e. (from the ESS)
    and std s within 15 %, so the data reach the right lanes; and dataset 1 is sample_posterior
    with the same key (same u0 and chain keys) to 1e-3 of s (vmapped floating point: measured
    2e-4 after 1000 steps)."""
    pytest.importorskip("blackjax")
    mus, s = np.array([[30.0, -7.0], [45.0, -6.6], [22.0, -7.4]]), np.array([6.0, 0.3])
    prob, z0, cov = _analytic_batch(mus, s)
    keys = jax.random.split(jax.random.PRNGKey(3), 3)
    posts = fit_sample.sample_posterior_batch(prob, 4, z0, keys, mus, cov, n_warmup=200, n_samples=800)
    for j, post in enumerate(posts):
        assert post["divergences"] == 0
        for k, n in enumerate(prob.free):
            x = post["samples"][n]
            assert abs(x.mean() - mus[j, k]) < 5 * s[k] / math.sqrt(post["ess"][n]), (j, n, x.mean())
            assert x.std() == pytest.approx(s[k], rel=0.15), (j, n)
            assert post["rhat"][n] < 1.05
    one = fit_sample.sample_posterior(prob, 4, z0[1], keys[1], n_warmup=200, n_samples=800, data=mus[1], cov_z=cov[1])
    for k, n in enumerate(prob.free):
        assert np.allclose(one["samples"][n], posts[1]["samples"][n], rtol=0, atol=1e-3 * s[k]), n


@pytest.fixture(scope="module")
def small_study():
    from fit_coverage import make_problem

    prob, z_true, draw, peak = make_problem(npix=36, pix=0.025, n_sub=2, n_radii=64, rms=1e-4)
    return prob, z_true, draw


@pytest.mark.extended  # needs the small study's problem (its compilation), as the coverage test below
def test_with_data_refuses_another_shape(small_study):
    prob, _, _ = small_study
    with pytest.raises(ValueError, match="data: shape"):
        fit_sample.with_data(prob, np.zeros((8, 8)))


@pytest.mark.extended  # 20-70 s of CPU, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
def test_laplace_intervals_cover_the_truth_on_the_fit_own_model(small_study):
    """20 beam-mode images of the fit's own forward model (36^2 px of 0.025", known beam noise, m = 4,
    free log Mdot, R_out, i, PA), each refitted by one compiled Levenberg-Marquardt solver from
    the same offset start (experiments/fit_coverage.py, small). If the Gauss-Newton covariance is right, the Mahalanobis distance
    d^2 = (z_hat - z_true)^T Sigma_z^-1 (z_hat - z_true) is chi^2(4): its mean over 20 datasets is
    4 +- 0.63 (bound: 3 s.e.), and the fraction with d^2 below chi^2_4's 68.27 % point is 0.68 +- 0.10
    (bound: 3 binomial s.e.); per parameter the 20 pulls' std is 1 within 3 s.e. (0.5). Errors 25 %
    too small (d^2 mean 7.1) fail the first bound; biases of 2.2-4.6 sigma fail all three."""
    prob, z_true, draw = small_study
    n = 20
    refit = fit_sample.make_refitter(prob, 4.0, rtol=1e-7, atol=1e-7, max_steps=200)
    gn = fit_sample.make_gauss_newton(prob, 4.0)
    d2, pulls = [], []
    for i in range(n):
        z, c2, n_steps, res = refit(jnp.asarray(prob.z_init), draw(jax.random.fold_in(jax.random.PRNGKey(2024), i)))
        z = np.asarray(z)
        assert fit._result_message(res)[0] == "successful" and np.isfinite(float(c2)), i
        lap = fit_sample.laplace_from_hessian(prob, z, np.asarray(gn(jnp.asarray(z))))
        dz = z - z_true
        d2.append(dz @ np.linalg.solve(lap["cov_z"], dz))
        pulls.append(dz / lap["sigma_z"])
    d2, pulls = np.array(d2), np.array(pulls)
    k = prob.n_free
    assert abs(d2.mean() - k) < 3 * math.sqrt(2 * k / n), d2
    frac = np.mean(d2 <= stats.chi2.ppf(0.6827, k))
    assert abs(frac - 0.6827) < 3 * math.sqrt(0.6827 * 0.3173 / n), frac
    assert np.all(np.abs(pulls.std(axis=0, ddof=1) - 1.0) < 3 / math.sqrt(2 * (n - 1))), pulls.std(axis=0)


@pytest.mark.slow
def test_fractional_systematic_is_off_when_the_model_is_right_and_on_when_it_is_not(small_study):
    """Right model: the jointly fitted f falls to <= 1e-3 and the errors equal the Laplace errors
    (to 5 %). Wrong model, of the kind the term describes (each Fourier mode of the true image
    off by a complex 10 % Gaussian error): f comes back in (0.02, 0.2) (measured 0.046: the refit
    absorbs part of the error, and the weak modes carry little information on f) and the log Mdot
    error grows by > 1.5x (measured 2.2x). (A temperature scale T x 1.15 is no test: the fit absorbs it into
    Mdot and f stays at its bound, as measured.)"""
    prob, z_true, draw = small_study
    refit = fit_sample.make_refitter(prob, 4.0)
    gn = fit_sample.make_gauss_newton(prob, 4.0)
    d = draw(jax.random.PRNGKey(5))
    z = np.asarray(refit(jnp.asarray(prob.z_init), d)[0])
    lap = fit_sample.laplace_from_hessian(prob, z, np.asarray(gn(jnp.asarray(z))))
    cache = {}
    fr = fit_sample.fit_fractional(prob, 4.0, z, data=d, compiled=cache)
    assert fr["f"] < 1e-3
    for n in prob.free:
        assert fr["errors"][n] == pytest.approx(lap["errors"][n], rel=0.05)
    # the model error the term describes: every Fourier mode of the true image off by 10 % (complex)
    g = jax.random.normal(jax.random.PRNGKey(6), (2,) + prob.loss.data.shape[:1] + (prob.loss.data.shape[1] // 2 + 1,))
    ft = jnp.fft.rfft2(prob.loss.data) * (1.0 + 0.1 * (g[0] + 1j * g[1]) / math.sqrt(2.0))
    d_hot = d - prob.loss.data + jnp.fft.irfft2(ft, s=prob.loss.data.shape)
    z2 = np.asarray(refit(jnp.asarray(prob.z_init), d_hot)[0])
    lap2 = fit_sample.laplace_from_hessian(prob, z2, np.asarray(gn(jnp.asarray(z2))))
    fr2 = fit_sample.fit_fractional(prob, 4.0, z2, data=d_hot, compiled=cache)
    ratio = fr2["errors"]["log_mdot"] / lap2["errors"]["log_mdot"]
    assert 0.02 < fr2["f"] < 0.2, fr2["f"]
    assert ratio > 1.5, ratio


@pytest.mark.slow
def test_nuts_on_the_fit_problem_agrees_with_laplace(small_study):
    """At peak S/N 70 the posterior is nearly Gaussian: NUTS's 68 % half-widths are the Laplace
    errors within 25 %, R-hat < 1.05, no divergences."""
    pytest.importorskip("blackjax")
    prob, z_true, draw = small_study
    d = draw(jax.random.PRNGKey(7))
    z = np.asarray(fit_sample.make_refitter(prob, 4.0)(jnp.asarray(prob.z_init), d)[0])
    lap = fit_sample.laplace_from_hessian(prob, z, np.asarray(fit_sample.make_gauss_newton(prob, 4.0)(jnp.asarray(z))))
    post = fit_sample.sample_posterior(prob, 4.0, z, jax.random.PRNGKey(8), n_warmup=150, n_samples=200, data=d,
                                       cov_z=lap["cov_z"])
    assert post["divergences"] == 0
    for n in prob.free:
        lo, hi = post["interval"][n]
        assert (hi - lo) / 2 == pytest.approx(lap["errors"][n], rel=0.25), n
        assert post["rhat"][n] < 1.05


@pytest.mark.extended  # ~210 CPU s (80 s of it compiling LM, Gauss-Newton and NUTS; load 4-10), run by .ci/run
def test_nuts_intervals_cover_the_truth_on_the_fit_own_model():
    """NUTS coverage, small (experiments/fit_coverage_nuts.py is the full study): 16 beam-mode images
    of the fit's own model (24^2 px of 0.035", n_sub 2, 24 radii, peak S/N 71, m = 4; free log Mdot,
    R_out, i, PA), each refitted by LM and sampled by NUTS (flat physical prior, 1 chain of 100
    warmup + 150 draws, all 16 in one vmapped call). With d_j^2 = (zbar_j - z_true)^T S_j^-1
    (zbar_j - z_true), zbar_j and S_j the posterior mean and covariance of the samples in z, right
    posteriors give d^2 ~ chi^2(4): mean 4 +- 0.71 (bound: 3 s.e.). The 64 central 68.27 %
    intervals contain the truth 68.27 +- 17.5 % of the time (3 binomial s.e., as if independent)
    and the pooled pulls (median - truth)/std have std 1 +- 0.27 (3 s.e.). Posterior widths 25 %
    too small give mean d^2 = 4/0.75^2 = 7.1 in expectation, caught with probability 0.8 by the
    d^2 bound (chi^2(64)/16/0.5625 > 6.12); on these 16 datasets the test checks that it is caught
    (the same statistics with every posterior shrunk by 0.75 must fail). Measured: mean d^2 3.55,
    coverage 66 %, pull std 0.97; shrunk by 0.75: 6.30, 47 %, 1.29 (all three bounds fail)."""
    pytest.importorskip("blackjax")
    from fit_coverage import P68, TRUTH, make_problem

    prob, z_true, draw, _ = make_problem(npix=24, pix=0.035, n_sub=2, n_radii=24, rms=1e-4)
    n, key = 16, jax.random.PRNGKey(16)
    refit = fit_sample.make_refitter(prob, 4.0, rtol=1e-8, atol=1e-8, max_steps=200)
    D = [draw(jax.random.fold_in(key, i)) for i in range(n)]
    Z = []
    for i, d in enumerate(D):
        z, c2, _, res = refit(jnp.asarray(prob.z_init), d)
        assert fit._result_message(res)[0] == "successful" and np.isfinite(float(c2)), i
        Z.append(np.asarray(z))
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, 10_000), i))(jnp.arange(n))
    posts = fit_sample.sample_posterior_batch(prob, 4.0, np.array(Z), keys, jnp.stack(D), n_warmup=100,
                                              n_samples=150, n_chains=1)
    x_true = np.array([TRUTH[k] for k in prob.free])

    def stats_of(shrink):
        d2, inside, pulls = [], [], []
        for post in posts:
            zs = post["z"].reshape(-1, prob.n_free)
            zbar = zs.mean(axis=0)
            d2.append((zbar - z_true) @ np.linalg.solve(np.cov(zs.T) * shrink**2, zbar - z_true))
            for k, name in enumerate(prob.free):
                x = post["samples"][name]
                med = np.median(x)
                lo, hi = med + shrink * (np.percentile(x, [50 * (1 - P68), 50 * (1 + P68)]) - med)
                inside.append(lo <= x_true[k] <= hi)
                pulls.append((med - x_true[k]) / (shrink * x.std(ddof=1)))
        return np.mean(d2), np.mean(inside), np.std(pulls, ddof=1)

    def passes(st):
        m, c, s = st
        return (abs(m - 4) < 3 * math.sqrt(8 / n), abs(c - P68) < 3 * math.sqrt(P68 * (1 - P68) / (4 * n)),
                abs(s - 1) < 3 / math.sqrt(2 * (4 * n - 1)))

    assert sum(p["divergences"] for p in posts) == 0
    assert min(p["acceptance"] for p in posts) > 0.6
    right = stats_of(1.0)
    assert all(passes(right)), right
    assert not all(passes(stats_of(0.75))), stats_of(0.75)  # the test can see widths 25 % too small
