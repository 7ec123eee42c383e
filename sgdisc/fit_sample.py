"""Uncertainties for :mod:`sgdisc.fit` beyond the plain Laplace approximation (docs/fit.md,
"Uncertainties and coverage"): NUTS posterior sampling (also of many datasets
at once, one compiled program vmapped over datasets and chains: ``sample_posterior_batch``),
refits of many datasets with one compilation (coverage studies), and an opt-in
model-discrepancy term.

    from sgdisc import fit, fit_sample
    res = fit.fit(prob, m_values=(4,), key=jax.random.PRNGKey(0))
    post = fit_sample.sample_posterior(prob, 4, res.best.best.z, jax.random.PRNGKey(1),
                                       n_warmup=300, n_samples=500)
    post["interval"]["log_mdot"], post["rhat"], post["divergences"]

Posterior. The log density in the fit's unconstrained coordinates z (the ParamSpec maps) is

    ln p(z | d) = -chi^2(z)/2 + ln pi(x(z)) + sum_k ln |dx_k/dz_k| + const,

with ``prior="flat"`` pi(x) = const inside the ParamSpec bounds (flat in the *physical*
parameters: flat in log Mdot, in R_out [au], i [deg], PA [deg]; the sum of log-Jacobians is what
makes it so), or ``prior="flat-z"`` (no Jacobian: the prior the Laplace approximation implies).
NUTS (Hoffman & Gelman 2014; BlackJAX, Cabezas et al. 2024) runs on u = L^-1 (z - z_hat),
L L^T = Sigma_z the Gauss-Newton Laplace covariance at z_hat: an affine map (constant Jacobian,
the posterior is unchanged) under which the posterior is close to a unit Gaussian, so that
BlackJAX's window adaptation (step size and diagonal mass matrix) needs only a few hundred steps.

Model discrepancy (opt-in). Two rules:

- ``inflate_birge``: Sigma -> Sigma max(1, chi^2/dof) (the Birge ratio; Birge 1932). It leaves a
  good fit alone, but for N data a model error that raises chi^2/dof by 1 % is a few sigma in z
  and inflates errors only by 0.5 %: it cannot repair a bias of many sigma.
- ``fit_fractional``: a fractional systematic error per datum fitted jointly,
  Var(r_i) = sigma_i^2 + f^2 |M_i|^2 / 2 per real and imaginary part (M_i the model's Fourier mode
  or visibility; a complex error f M_i eps_i, E|eps_i|^2 = 1, as a flux-scale or temperature error
  would make), i.e. in whitened units v_i = 1 + f^2 |m_i|^2 / 2 and

      -2 ln L(z, f) = sum_i [ r_i^2 / v_i + ln v_i ] + const,

  minimised over (z, f) (BFGS from the chi^2 optimum; f in [1e-5, 3] on a log-logit map). The
  errors come from the Fisher matrix of this heteroscedastic Gaussian,
  I_ab = sum_i [ d_a m_i d_b m_i / v_i + (1/2) d_a v_i d_b v_i / v_i^2 ] (first derivatives
  only, as Gauss-Newton), over (z, z_f). When the model is right f goes to its lower bound,
  v_i -> 1 and the errors are the Laplace errors.
"""

from __future__ import annotations

import copy
import math
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import fit as _fit

__all__ = ["with_data", "make_refitter", "make_gauss_newton", "laplace_from_hessian", "log_jacobian",
           "log_posterior_fn", "sample_posterior", "make_batch_sampler", "sample_posterior_batch", "inflate_birge",
           "FRAC_SPEC", "fractional_nll_fn", "fit_fractional", "coverage_fraction"]

# the fractional systematic f of fit_fractional (dimensionless; 1e-5 is "none" at any S/N of interest)
FRAC_SPEC = _fit.ParamSpec("frac_sys", 1e-5, 3.0, "log-logit", "", "f_sys")


# -------------------------------------------------------------------- one problem, many data
def with_data(problem, data):
    """A shallow copy of ``problem`` whose loss holds other data of the same shape: the image
    [Jy/beam] (image loss) or the complex visibilities (uv loss). ``data`` may be a traced array,
    so a function of (z, data) compiles once for every dataset of a coverage study."""
    p = copy.copy(problem)
    loss = copy.copy(problem.loss)
    if problem.kind == "image":
        if tuple(np.shape(data)) != tuple(loss.data.shape):
            raise ValueError(f"data: shape {np.shape(data)} differs from the problem's image {loss.data.shape}")
        loss.data = jnp.asarray(data)
    else:
        if type(problem.loss) is not _fit.UVLoss:
            raise ValueError(f"data: {type(problem.loss).__name__} is built from the data once (e.g. the gridded "
                             "uv loss's dirty image); use the direct uv loss (FitProblem(..., uv_loss='direct'))")
        if tuple(np.shape(data)) != tuple(loss.vis.shape):
            raise ValueError(f"data: shape {np.shape(data)} differs from the problem's visibilities {loss.vis.shape}")
        loss.vis = jnp.asarray(data)
    p.loss = loss
    return p


def _problem_for(problem, data):
    return problem if data is None else with_data(problem, data)


def make_refitter(problem, m, solver: str = "lm", rtol: float = 1e-8, atol: float = 1e-8, max_steps: int = 200):
    """Jitted (z0, data) -> (z, chi2, n_steps, result): the optimiser of :func:`sgdisc.fit.fit_m`
    on other data of the problem's shape, compiled once. (Loop over datasets in Python: on the
    2-core CPU, 20 refits of a 36^2 problem took 23 s in a loop and 229 s vmapped, the vmapped
    while loops running every fit to the slowest one's step count with batched disc solves.)"""
    m = float(m)

    def run(z0, data):
        return _fit._make_solver(with_data(problem, data), solver, rtol, atol, max_steps)(z0, m)

    return jax.jit(run)


def make_gauss_newton(problem, m):
    """Jitted z -> Gauss-Newton matrix J^T J of the whitened residuals (the Jacobian does not
    depend on the data, so one compiled function serves every dataset)."""
    m = float(m)
    jac = jax.jacfwd(lambda t: problem.whitened(t, m))
    return jax.jit(lambda z: (lambda J: J.T @ J)(jac(z)))


def laplace_from_hessian(problem, z, H) -> dict:
    """The Laplace summary of :func:`sgdisc.fit.laplace` (cov_z = H^-1, Sigma_x = J cov_z J^T,
    errors, the interval [x(z - sigma_z), x(z + sigma_z)]) for a given Hessian H of chi^2/2 in z."""
    z = np.asarray(z, np.float64)
    H = 0.5 * (np.asarray(H) + np.asarray(H).T)
    evals = np.linalg.eigvalsh(H)
    cov_z = np.linalg.pinv(H) if evals.min() <= 0 else np.linalg.inv(H)
    sig_z = np.sqrt(np.clip(np.diag(cov_z), 0.0, None))
    specs = [problem.specs[n] for n in problem.free]
    jac = np.array([float(s.dx_dz(z[k])) for k, s in enumerate(specs)])
    cov_x = jac[:, None] * cov_z * jac[None, :]
    err = np.sqrt(np.clip(np.diag(cov_x), 0.0, None))
    return {"hessian_z": H, "cov_z": cov_z, "sigma_z": sig_z, "jacobian": jac, "cov": cov_x,
            "errors": dict(zip(problem.free, err.tolist())),
            "interval": {n: (float(s.to_x(z[k] - sig_z[k])), float(s.to_x(z[k] + sig_z[k])))
                         for k, (n, s) in enumerate(zip(problem.free, specs))},
            "min_eigenvalue": float(evals.min())}


# --------------------------------------------------------------------------- the posterior
def log_jacobian(spec, z):
    """ln |dx/dz| of a ParamSpec map (jnp): logit ln(hi - lo) + ln s(z) + ln s(-z); log-logit
    adds ln x + ln(ln hi - ln lo); linear ln scale."""
    if spec.transform == "linear":
        return jnp.asarray(math.log(abs(spec.scale)), jnp.float64) + 0.0 * z
    ls = jax.nn.log_sigmoid(z) + jax.nn.log_sigmoid(-z)
    if spec.transform == "logit":
        return math.log(spec.hi - spec.lo) + ls
    return jnp.log(spec.to_x(z)) + math.log(math.log(spec.hi) - math.log(spec.lo)) + ls


def log_posterior_fn(problem, m, data=None, prior: str = "flat"):
    """z -> ln p(z | d) up to a constant (module docstring): ``prior`` "flat" (flat in the physical
    parameters inside the bounds) or "flat-z" (flat in z, the Laplace approximation's)."""
    if prior not in ("flat", "flat-z"):
        raise ValueError(f"prior must be 'flat' or 'flat-z', got {prior!r}")
    p = _problem_for(problem, data)
    m = float(m)
    specs = [problem.specs[n] for n in problem.free]

    def logp(z):
        lp = -0.5 * p.chi2(z, m)
        if prior == "flat":
            lp = lp + sum(log_jacobian(s, z[k]) for k, s in enumerate(specs))
        return jnp.where(jnp.isfinite(lp), lp, -jnp.inf)

    return logp


def _nuts_chain(logp_z, z_hat, L, key, u0, n_warmup: int, n_samples: int, target_accept: float):
    """One chain in u = L^-1 (z - z_hat): window adaptation from u0, then ``n_samples`` NUTS draws.
    Returns (u samples, acceptance, divergent, n_integration_steps, ln p(z) of each sample, step
    size). Pure: z_hat, L and the data inside ``logp_z`` may be traced (the batched sampler vmaps
    over them)."""
    import blackjax

    def logp_u(u):
        return logp_z(z_hat + L @ u)

    k_warm, k_run = jax.random.split(key)
    warm = blackjax.window_adaptation(blackjax.nuts, logp_u, target_acceptance_rate=target_accept)
    (state, params), _ = warm.run(k_warm, u0, num_steps=n_warmup)
    kernel = blackjax.nuts(logp_u, **params)

    def step(st, k):
        st, info = kernel.step(k, st)
        return st, (st.position, info.acceptance_rate, info.is_divergent, info.num_integration_steps,
                    st.logdensity)

    _, out = jax.lax.scan(step, state, jax.random.split(k_run, n_samples))
    return out + (params["step_size"],)


def _nuts_chain_fn(logp_z, z_hat, L, n_warmup: int, n_samples: int, target_accept: float):
    """(key, u0) -> the outputs of :func:`_nuts_chain` for one chain."""
    z_hat = jnp.asarray(z_hat)
    L = jnp.asarray(L)
    return lambda key, u0: _nuts_chain(logp_z, z_hat, L, key, u0, n_warmup, n_samples, target_accept)


def _check_counts(n_warmup, n_samples, n_chains):
    for name, v in (("n_warmup", n_warmup), ("n_samples", n_samples), ("n_chains", n_chains)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")


def sample_posterior(problem, m, z0, key, n_warmup: int = 300, n_samples: int = 500, n_chains: int = 2,
                     prior: str = "flat", data=None, cov_z=None, target_accept: float = 0.8) -> dict:
    """NUTS samples of the posterior of the free parameters at fixed arm number ``m`` (module
    docstring), ``n_chains`` chains (vmapped) started at u ~ N(0, 1/4) about ``z0`` (the optimum,
    e.g. ``res.best.best.z``), each with ``n_warmup`` steps of window adaptation and ``n_samples``
    draws; explicit PRNG ``key``. ``cov_z``: the preconditioner (default: the Gauss-Newton Laplace
    covariance at z0). ``data``: other data of the problem's shape (default: the problem's).

    Returns ``samples`` {name: (n_chains * n_samples,) physical}, ``z`` (n_chains, n_samples,
    n_free), ``median``, ``std``, ``interval`` (the central 68.27 % interval per parameter),
    ``acceptance`` (mean), ``divergences`` (count), ``rhat`` and ``ess`` per parameter (BlackJAX
    diagnostics; rhat needs >= 2 chains), ``step_size``, ``mean_integration_steps``, ``prior``,
    ``logdensity`` (n_chains, n_samples): ln p(z | d) of each sample (for highest-density regions)."""
    try:
        import blackjax  # noqa: F401
    except ImportError as e:  # pragma: no cover
        raise ImportError("sample_posterior needs BlackJAX: pip install 'sgdisc[sample]'") from e
    from blackjax.diagnostics import effective_sample_size, potential_scale_reduction

    _check_counts(n_warmup, n_samples, n_chains)
    z0 = np.asarray(z0, np.float64)
    if z0.shape != (problem.n_free,):
        raise ValueError(f"z0: expected shape ({problem.n_free},), got {z0.shape}")
    p = _problem_for(problem, data)
    if cov_z is None:
        cov_z = laplace_from_hessian(problem, z0, make_gauss_newton(p, m)(jnp.asarray(z0)))["cov_z"]
    L = np.linalg.cholesky(0.5 * (cov_z + cov_z.T))
    chain = _nuts_chain_fn(log_posterior_fn(problem, m, data, prior), z0, L, int(n_warmup), int(n_samples),
                           target_accept)
    k_init, k_run = jax.random.split(key)
    u0 = 0.5 * jax.random.normal(k_init, (n_chains, problem.n_free))
    u, acc, div, nsteps, lp, eps = jax.jit(jax.vmap(chain))(jax.random.split(k_run, n_chains), u0)
    z = np.asarray(z0[None, None, :] + np.einsum("ij,csj->csi", L, np.asarray(u)))
    return _summarise(problem, z, np.asarray(acc), np.asarray(div), np.asarray(nsteps), np.asarray(lp),
                      np.asarray(eps), prior, potential_scale_reduction, effective_sample_size)


def make_batch_sampler(problem, m, n_warmup: int = 300, n_samples: int = 500, n_chains: int = 2,
                       prior: str = "flat", target_accept: float = 0.8):
    """Jitted (keys (B, 2), z0 (B, k), L (B, k, k), data (B, *shape)) -> (u, acceptance, divergent,
    n_integration_steps, ln p, step_size), leading axes (B, n_chains): the NUTS of
    :func:`sample_posterior` for B datasets of the problem's shape at once, one compiled program vmapped over datasets and
    chains (the data, optimum z0 and preconditioner L, L L^T = cov_z, are arguments, as in
    :func:`make_refitter`), for coverage studies. Dataset j runs exactly as ``sample_posterior``
    with ``key=keys[j]`` (same u0, same chain keys). Under vmap each NUTS step's tree building runs
    to the batch's longest trajectory: in the whitened u-space the trajectories are all short
    (3-7 leapfrog steps at S/N 70), so little is wasted."""
    try:
        import blackjax  # noqa: F401
    except ImportError as e:  # pragma: no cover
        raise ImportError("make_batch_sampler needs BlackJAX: pip install 'sgdisc[sample]'") from e
    _check_counts(n_warmup, n_samples, n_chains)
    log_posterior_fn(problem, m, prior=prior)  # validates prior
    n_warmup, n_samples, n_chains, k = int(n_warmup), int(n_samples), int(n_chains), problem.n_free

    def one(key, z_hat, L, data):
        logp = log_posterior_fn(problem, m, data, prior)
        k_init, k_run = jax.random.split(key)
        u0 = 0.5 * jax.random.normal(k_init, (n_chains, k))
        return jax.vmap(lambda kc, u: _nuts_chain(logp, z_hat, L, kc, u, n_warmup, n_samples, target_accept))(
            jax.random.split(k_run, n_chains), u0)

    return jax.jit(jax.vmap(one))


def sample_posterior_batch(problem, m, z0, keys, data, cov_z=None, n_warmup: int = 300, n_samples: int = 500,
                           n_chains: int = 2, prior: str = "flat", target_accept: float = 0.8,
                           sampler=None) -> list:
    """:func:`sample_posterior` on B datasets at once: ``z0`` (B, n_free) their optima, ``keys``
    (B, 2) one PRNG key each (e.g. ``jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(B))``),
    ``data`` (B, *shape) (images or direct-uv visibilities), ``cov_z`` (B, n_free, n_free) the
    preconditioners (default: each dataset's Gauss-Newton Laplace covariance). ``sampler``: a
    :func:`make_batch_sampler` of the same settings, to reuse its compilation between calls.
    Returns one ``sample_posterior`` dict per dataset."""
    from blackjax.diagnostics import effective_sample_size, potential_scale_reduction

    z0 = np.asarray(z0, np.float64)
    if z0.ndim != 2 or z0.shape[1] != problem.n_free:
        raise ValueError(f"z0: expected shape (B, {problem.n_free}), got {z0.shape}")
    B = z0.shape[0]
    keys = jnp.asarray(keys)
    if keys.shape[0] != B or np.shape(data)[0] != B:
        raise ValueError(f"keys, data: expected {B} of each (one per row of z0), got {keys.shape[0]} and "
                         f"{np.shape(data)[0]}")
    if cov_z is None:
        gn = make_gauss_newton(problem, m)
        cov_z = np.stack([laplace_from_hessian(problem, z, np.asarray(gn(jnp.asarray(z))))["cov_z"] for z in z0])
    cov_z = np.asarray(cov_z, np.float64)
    if cov_z.shape != (B, problem.n_free, problem.n_free):
        raise ValueError(f"cov_z: expected shape ({B}, {problem.n_free}, {problem.n_free}), got {cov_z.shape}")
    L = np.linalg.cholesky(0.5 * (cov_z + np.swapaxes(cov_z, 1, 2)))
    if sampler is None:
        sampler = make_batch_sampler(problem, m, n_warmup, n_samples, n_chains, prior, target_accept)
    u, acc, div, nsteps, lp, eps = (np.asarray(a) for a in sampler(keys, jnp.asarray(z0), jnp.asarray(L),
                                                                   jnp.asarray(data)))
    z = z0[:, None, None, :] + np.einsum("bij,bcsj->bcsi", L, u)
    return [_summarise(problem, z[j], acc[j], div[j], nsteps[j], lp[j], eps[j], prior, potential_scale_reduction,
                       effective_sample_size) for j in range(B)]


def _summarise(problem, z, acc, div, nsteps, lp, eps, prior, rhat_fn, ess_fn) -> dict:
    specs = [problem.specs[n] for n in problem.free]
    x = np.stack([np.asarray(s.to_x(jnp.asarray(z[..., k]))) for k, s in enumerate(specs)], axis=-1)
    flat = x.reshape(-1, x.shape[-1])
    lo, med, hi = np.percentile(flat, [15.865, 50.0, 84.135], axis=0)
    n_chains = z.shape[0]
    rhat = np.asarray(rhat_fn(jnp.asarray(x), chain_axis=0, sample_axis=1)) if n_chains >= 2 else np.full(x.shape[-1], np.nan)
    ess = np.asarray(ess_fn(jnp.asarray(x), chain_axis=0, sample_axis=1))
    names = problem.free
    return {"samples": {n: flat[:, k] for k, n in enumerate(names)}, "z": z,
            "median": dict(zip(names, med.tolist())), "std": dict(zip(names, flat.std(axis=0, ddof=1).tolist())),
            "interval": {n: (float(lo[k]), float(hi[k])) for k, n in enumerate(names)},
            "acceptance": float(acc.mean()), "divergences": int(div.sum()),
            "rhat": dict(zip(names, np.atleast_1d(rhat).tolist())), "ess": dict(zip(names, np.atleast_1d(ess).tolist())),
            "step_size": np.atleast_1d(eps).tolist(), "mean_integration_steps": float(nsteps.mean()), "prior": prior,
            "logdensity": lp}


# ------------------------------------------------------------------------ model discrepancy
def inflate_birge(lap: dict, gof: dict) -> dict:
    """The Laplace result with its covariance scaled by b = max(1, chi^2/dof) (errors by sqrt b),
    the Birge-ratio rule (module docstring). Returns a new dict with ``inflation`` = b."""
    b = max(1.0, float(gof["chi2_reduced"]))
    out = dict(lap)
    for k in ("cov", "cov_z"):
        if k in lap:
            out[k] = np.asarray(lap[k]) * b
    if "sigma_z" in lap:
        out["sigma_z"] = np.asarray(lap["sigma_z"]) * math.sqrt(b)
    out["errors"] = {k: v * math.sqrt(b) for k, v in lap["errors"].items()}
    out["inflation"] = b
    return out


def _whitened_model(p, z, m):
    """Whitened model vector m_i (real parts, then imaginary parts), i.e. -whitened(data = 0)."""
    zero = jnp.zeros_like(p.loss.data if p.kind == "image" else p.loss.vis)
    return -with_data(p, zero).whitened(z, m)


def _frac_parts(p, zf, m):
    """(r, v): whitened residuals and their variance factors v_i = 1 + f^2 |m_i|^2 / 2 at (z, z_f)."""
    z, t = zf[:-1], zf[-1]
    r = p.whitened(z, m)
    mw = _whitened_model(p, z, m)
    h = mw.size // 2
    a = 0.5 * (mw[:h] ** 2 + mw[h:] ** 2)
    f = FRAC_SPEC.to_x(t)
    v = 1.0 + f**2 * jnp.concatenate([a, a])
    return r, v, mw


def fractional_nll_fn(problem, m, data=None):
    """(z, z_f) -> -2 ln L of the fractional-systematic model (module docstring), up to a constant."""
    p = _problem_for(problem, data)
    m = float(m)

    def nll(zf):
        r, v, _ = _frac_parts(p, zf, m)
        return jnp.sum(r**2 / v + jnp.log(v))

    return nll


def fit_fractional(problem, m, z_hat, data=None, f0: float = 0.03, rtol: float = 1e-8, atol: float = 1e-8,
                   max_steps: int = 150, compiled: Optional[dict] = None) -> dict:
    """Fit the fractional systematic f jointly with the free parameters, from the chi^2 optimum
    ``z_hat`` (module docstring). Returns ``f``, ``z`` (free parameters), ``params``, ``errors``,
    ``cov`` (physical, marginal over f), ``interval``, ``nll``, ``n_steps``, ``converged``.
    ``compiled``: a dict reused between calls on data of one shape (holds the jitted functions)."""
    import optimistix as optx

    m = float(m)
    if compiled is None:
        compiled = {}
    if "run" not in compiled:
        def run(zf0, d):
            nll = fractional_nll_fn(problem, m, d)
            n_data = problem.n_data
            sol = optx.minimise(lambda t, _: nll(t) / n_data, optx.BFGS(rtol=rtol, atol=atol), zf0, None,
                                max_steps=max_steps, throw=False)
            return sol.value, nll(sol.value), sol.stats["num_steps"], sol.result

        def fisher(zf, d):
            p = _problem_for(problem, d)
            mean = jax.jacfwd(lambda t: _frac_parts(p, t, m)[2])(zf)
            var = jax.jacfwd(lambda t: _frac_parts(p, t, m)[1])(zf)
            v = _frac_parts(p, zf, m)[1]
            return (mean / v[:, None]).T @ mean + 0.5 * (var / v[:, None] ** 2).T @ var

        compiled["run"] = jax.jit(run)
        compiled["fisher"] = jax.jit(fisher)
    d = problem.loss.data if data is None and problem.kind == "image" else (problem.loss.vis if data is None else data)
    zf0 = jnp.concatenate([jnp.asarray(z_hat, jnp.float64), jnp.asarray([FRAC_SPEC.to_z(f0)])])
    zf, nll, ns, res = compiled["run"](zf0, jnp.asarray(d))
    zf = np.asarray(zf)
    I = np.asarray(compiled["fisher"](jnp.asarray(zf), jnp.asarray(d)))
    I = 0.5 * (I + I.T)
    cov_zf = np.linalg.pinv(I, rcond=1e-12, hermitian=True)
    k = problem.n_free
    lap = laplace_from_hessian(problem, zf[:k], np.linalg.inv(cov_zf[:k, :k]))
    name, _ = _fit._result_message(res)
    return {"f": float(FRAC_SPEC.to_x(zf[-1])), "z": zf[:k], "params": _fit._phys(problem, zf[:k]),
            "errors": lap["errors"], "cov": lap["cov"], "cov_z": lap["cov_z"], "sigma_z": lap["sigma_z"],
            "interval": lap["interval"], "nll": float(nll), "n_steps": int(ns),
            # f at its lower bound: z_f runs off towards -inf where the gradient vanishes (~f^2), and
            # BFGS may use up max_steps there; the fit of the free parameters is then the chi^2 fit
            "converged": name == "successful" or float(FRAC_SPEC.to_x(zf[-1])) < 1e-4}


# ------------------------------------------------------------------------------- coverage
def coverage_fraction(inside, level: float = 0.6827) -> tuple:
    """(fraction of True, binomial standard error sqrt(level (1 - level) / n) of that fraction
    under the nominal coverage ``level``)."""
    a = np.asarray(inside, bool)
    return float(a.mean()), math.sqrt(level * (1 - level) / a.size)
