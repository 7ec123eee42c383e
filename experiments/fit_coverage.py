"""Coverage of sgdisc.fit's uncertainties on the fit's own forward model (docs/fit.md,
"Uncertainties and coverage"). Prints a table, writes figures/fit_coverage.png and
experiments/fit_coverage.json.

Truth: the thin-disc model of sgdisc.fit itself (ThinDiscModel, m = 4 fixed), imaged exactly as the
image loss models it (sky x PB convolved with the restoring beam), plus the observe stage's beam
noise (sgdisc.observe.beam.correlated_noise, white noise convolved with the beam) at a known pixel
RMS, one PRNG key per dataset (fold_in(key, i)). Free: log Mdot, R_out, i, PA. Each dataset is
refitted from the same offset start with the same compiled Levenberg-Marquardt solver
(sgdisc.fit_sample.make_refitter), and its 68.27 % intervals are checked against the truth for:
Gauss-Newton Laplace (the default of sgdisc.fit), the Laplace approximation with the exact Hessian
(central differences of the jax gradient), the Birge-ratio inflation, the jointly fitted fractional
systematic, and (on the first --n-nuts datasets) NUTS with a flat prior in the physical parameters.

    python3 experiments/fit_coverage.py [--n 60] [--n-frac 20] [--n-nuts 2] [--rms 1e-4] [--quick]

NUTS coverage over many datasets (one vmapped compiled sampler): experiments/fit_coverage_nuts.py,
which imports make_problem from here.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

from sgdisc import fit, fit_sample
from sgdisc.observe.beam import Beam, correlated_noise
from sgdisc.rt import thin

ROOT = pathlib.Path(__file__).resolve().parents[1]
TRUTH = {"log_mdot": -7.0, "r_out_au": 30.0, "incl_deg": 35.0, "pa_deg": 60.0}
START = {"log_mdot": -7.2, "r_out_au": 33.0, "incl_deg": 30.0, "pa_deg": 52.0}
M_ARMS, D_PC, FREQ = 4.0, 100.0, 345.0
P68 = stats.norm.cdf(1.0) - stats.norm.cdf(-1.0)


def make_problem(npix=64, pix=0.02, n_sub=3, n_radii=128, rms=1e-4, beam=(0.1, 0.08, 20.0), free=tuple(TRUTH)):
    """The fit problem (data: the noiseless truth image) and a function key -> one noisy dataset."""
    b = Beam(*beam)
    mdl = fit.ThinDiscModel(grid=thin.PixelGrid(npix=npix, pixel_arcsec=pix, n_sub=n_sub), freq_ghz=FREQ,
                            distance_pc=D_PC, n_radii=n_radii)
    d0 = fit.ImageData(np.zeros((npix, npix)), pix, b, rms, FREQ)
    tmp = fit.FitProblem(mdl, d0, free=free, init=TRUTH)
    clean = np.asarray(jax.jit(lambda z: tmp.loss.model_image(tmp.sky(z, M_ARMS)))(jnp.asarray(tmp.z_init)))
    data = fit.ImageData(clean, pix, b, rms, FREQ)
    prob = fit.FitProblem(mdl, data, free=free, init={**TRUTH, **{k: START[k] for k in free}})
    z_true = np.array([prob.specs[n].to_z(TRUTH[n]) for n in free])
    draw = jax.jit(lambda key: jnp.asarray(clean) + correlated_noise(key, (npix, npix), b, pix, rms))
    return prob, z_true, draw, float(clean.max())


def make_grad(prob):
    m = M_ARMS
    return jax.jit(jax.grad(lambda z, d: 0.5 * fit_sample.with_data(prob, d).chi2(z, m)))


def fd_hessian(grad, z, d, h):
    """Exact Hessian of chi^2/2 in z by central differences of the (exact) gradient, steps h_j
    (0.1 of the Gauss-Newton sigma_z: the curvature on the scale of the errors, not that of the
    model's sub-pixel features)."""
    k = z.size
    cols = []
    for j in range(k):
        e = np.zeros(k)
        e[j] = h[j]
        cols.append((np.asarray(grad(jnp.asarray(z + e), d)) - np.asarray(grad(jnp.asarray(z - e), d))) / (2 * h[j]))
    H = np.stack(cols, axis=1)
    return 0.5 * (H + H.T)


def inside(prob, z, sig_z, z_true, k=1.0):
    """Whether the truth lies in [z - k sigma_z, z + k sigma_z] (= the physical interval
    [x(z - k sigma_z), x(z + k sigma_z)]: the maps are monotone), per parameter."""
    return np.abs(z - z_true) <= k * sig_z


def run(args):
    prob, z_true, draw, peak = make_problem(npix=args.npix, n_sub=args.n_sub, n_radii=args.n_radii, rms=args.rms)
    free = prob.free
    print(f"problem: {args.npix}^2 px of 0.02\", n_sub {args.n_sub}, {args.n_radii} radii, beam 0.1x0.08\", "
          f"rms {args.rms:g} Jy/beam, peak S/N {peak / args.rms:.0f}, {prob.n_data} data (band modes), free {free}")
    key = jax.random.PRNGKey(args.seed)
    t0 = time.perf_counter()
    refit = fit_sample.make_refitter(prob, M_ARMS, rtol=1e-9, atol=1e-9, max_steps=200)
    gn = fit_sample.make_gauss_newton(prob, M_ARMS)
    grad = make_grad(prob)
    frac_cache = {}
    rows = []
    t_compile = None
    for i in range(args.n):
        d = draw(jax.random.fold_in(key, i))
        t1 = time.perf_counter()
        z, c2, ns, res = refit(jnp.asarray(prob.z_init), d)
        z = np.asarray(z)
        name, _ = fit._result_message(res)
        lap = fit_sample.laplace_from_hessian(prob, z, np.asarray(gn(jnp.asarray(z))))
        gof = fit.goodness_of_fit(float(c2), prob.n_data, prob.n_free)
        row = {"i": i, "z": z.tolist(), "x": [float(prob.specs[n].to_x(z[k])) for k, n in enumerate(free)],
               "chi2": float(c2), "n_steps": int(ns), "status": name,
               "gn": {"sigma_z": lap["sigma_z"].tolist(), "errors": lap["errors"], "cov_z": lap["cov_z"].tolist()}}
        # the true chi^2 minimum check: chi^2 at the truth must not be below the fit's
        row["chi2_truth"] = float(fit_sample.with_data(prob, d).chi2(jnp.asarray(z_true), M_ARMS))
        if not args.no_exact:
            Hx = fd_hessian(grad, z, d, 0.1 * lap["sigma_z"])
            try:
                lx = fit_sample.laplace_from_hessian(prob, z, Hx)
                row["exact"] = {"sigma_z": lx["sigma_z"].tolist(), "min_eig": lx["min_eigenvalue"]}
            except np.linalg.LinAlgError:
                row["exact"] = None
        bi = fit_sample.inflate_birge(lap, gof)
        row["birge"] = {"sigma_z": bi["sigma_z"].tolist(), "b": bi["inflation"]}
        if i < args.n_frac:
            fr = fit_sample.fit_fractional(prob, M_ARMS, z, data=d, compiled=frac_cache)
            row["frac"] = {"f": fr["f"], "z": fr["z"].tolist(), "sigma_z": fr["sigma_z"].tolist(),
                           "converged": fr["converged"], "n_steps": fr["n_steps"]}
        if i < args.n_nuts:
            post = fit_sample.sample_posterior(prob, M_ARMS, z, jax.random.fold_in(key, 10_000 + i),
                                               n_warmup=args.nuts_warmup, n_samples=args.nuts_samples,
                                               n_chains=args.nuts_chains, data=d, cov_z=lap["cov_z"])
            row["nuts"] = {k: post[k] for k in ("median", "std", "interval", "acceptance", "divergences", "rhat",
                                                "ess", "mean_integration_steps")}
        row["wall_s"] = time.perf_counter() - t1
        if t_compile is None:
            t_compile = time.perf_counter() - t0
        rows.append(row)
        pulls = (z - z_true) / lap["sigma_z"]
        print(f"  {i:3d}: chi2/dof {gof['chi2_reduced']:.3f}, steps {int(ns)} ({name}), pulls(z) "
              + " ".join(f"{p:+.2f}" for p in pulls)
              + (f", f {row['frac']['f']:.2g}" if "frac" in row else "")
              + (f", NUTS acc {row['nuts']['acceptance']:.2f} div {row['nuts']['divergences']}" if "nuts" in row else "")
              + f" ({row['wall_s']:.1f} s)", flush=True)
    return prob, z_true, rows, {"first_dataset_incl_compile_s": t_compile, "total_s": time.perf_counter() - t0,
                                "peak_snr": peak / args.rms}


def summarise(prob, z_true, rows):
    free = prob.free
    x_true = np.array([TRUTH[n] for n in free])
    Z = np.array([r["z"] for r in rows])
    X = np.array([r["x"] for r in rows])
    out = {}

    def cov_of(key, zc=None):
        sel = [r for r in rows if r.get(key)]
        if not sel:
            return None
        zz = np.array([r[key]["z"] if "z" in r[key] else r["z"] for r in sel]) if zc is None else zc
        sz = np.array([r[key]["sigma_z"] for r in sel])
        ins = np.abs(zz - z_true) <= sz
        pulls = (zz - z_true) / sz
        return {"n": len(sel), "coverage": ins.mean(axis=0).tolist(), "pull_mean": pulls.mean(axis=0).tolist(),
                "pull_std": pulls.std(axis=0, ddof=1).tolist(), "pulls": pulls.tolist()}

    out["gauss-newton"] = cov_of("gn")
    out["exact-hessian"] = cov_of("exact")
    out["birge"] = cov_of("birge")
    out["fractional"] = cov_of("frac")
    # Gaussian in x (the 'errors' of sgdisc.fit): truth within x_hat +- err
    E = np.array([[r["gn"]["errors"][n] for n in free] for r in rows])
    out["gauss-newton-x"] = {"coverage": (np.abs(X - x_true) <= E).mean(axis=0).tolist()}
    # joint: Mahalanobis distance of z_true under the Laplace covariance ~ chi^2(k)
    d2 = np.array([(Z[i] - z_true) @ np.linalg.inv(np.array(r["gn"]["cov_z"])) @ (Z[i] - z_true)
                   for i, r in enumerate(rows)])
    out["joint_d2"] = d2.tolist()
    out["joint_coverage"] = float(np.mean(d2 <= stats.chi2.ppf(P68, len(free))))
    # scatter of the estimates vs the mean Laplace sigma
    out["scatter_over_sigma"] = (Z.std(axis=0, ddof=1) / np.array([r["gn"]["sigma_z"] for r in rows]).mean(axis=0)).tolist()
    out["bias_over_sigma"] = ((Z.mean(axis=0) - z_true) / np.array([r["gn"]["sigma_z"] for r in rows]).mean(axis=0)).tolist()
    nuts = [r for r in rows if "nuts" in r]
    if nuts:
        ins = np.array([[r["nuts"]["interval"][n][0] <= TRUTH[n] <= r["nuts"]["interval"][n][1] for n in free]
                        for r in nuts])
        width_ratio = np.array([[(r["nuts"]["interval"][n][1] - r["nuts"]["interval"][n][0]) / (2 * r["gn"]["errors"][n])
                                 for n in free] for r in nuts])
        out["nuts"] = {"n": len(nuts), "coverage": ins.mean(axis=0).tolist(),
                       "width_over_laplace": width_ratio.mean(axis=0).tolist(),
                       "acceptance": float(np.mean([r["nuts"]["acceptance"] for r in nuts])),
                       "divergences": int(sum(r["nuts"]["divergences"] for r in nuts)),
                       "max_rhat": float(np.nanmax([max(r["nuts"]["rhat"].values()) for r in nuts])),
                       "min_ess": float(np.min([min(r["nuts"]["ess"].values()) for r in nuts]))}
    out["not_at_minimum"] = int(sum(r["chi2_truth"] < r["chi2"] - 1e-6 for r in rows))
    out["status"] = sorted({r["status"] for r in rows})
    return out


def table(prob, s, n):
    free = prob.free
    se = math.sqrt(P68 * (1 - P68) / n)
    print(f"\n68.27 % intervals containing the truth ({n} datasets; binomial s.e. {100 * se:.1f} %):\n")
    print("| method | " + " | ".join(free) + " | pull std (z) |")
    print("|---|" + "---|" * len(free) + "---|")
    for key, lab in (("gauss-newton", "Laplace, Gauss-Newton (default)"), ("gauss-newton-x", "Laplace, x ± err (linearised)"),
                     ("exact-hessian", "Laplace, exact Hessian"), ("birge", "Birge-inflated"),
                     ("fractional", "fractional systematic (joint)"), ("nuts", "NUTS, flat prior")):
        c = s.get(key)
        if not c:
            continue
        nn = c.get("n", n)
        ps = " / ".join(f"{v:.2f}" for v in c["pull_std"]) if "pull_std" in c else ""
        print(f"| {lab} ({nn}) | " + " | ".join(f"{100 * v:.0f} %" for v in c["coverage"]) + f" | {ps} |")
    print(f"\njoint (Mahalanobis d^2 <= chi2_{len(free)} 68.27 %): {100 * s['joint_coverage']:.0f} %; "
          f"scatter of z_hat / mean sigma_z: " + ", ".join(f"{v:.2f}" for v in s["scatter_over_sigma"])
          + "; bias / sigma_z: " + ", ".join(f"{v:+.2f}" for v in s["bias_over_sigma"]))
    if s.get("nuts"):
        nu = s["nuts"]
        print(f"NUTS: acceptance {nu['acceptance']:.2f}, divergences {nu['divergences']}, max R-hat {nu['max_rhat']:.3f}, "
              f"min ESS {nu['min_ess']:.0f}, 68 % width / Laplace 2 sigma: "
              + ", ".join(f"{v:.2f}" for v in nu["width_over_laplace"]))
    print(f"fits ending above chi^2(truth): {s['not_at_minimum']}; optimiser status: {s['status']}")


def figure(prob, s, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    free = prob.free
    k = len(free)
    fig, ax = plt.subplots(1, k + 1, figsize=(3.3 * (k + 1), 3.3))
    P = np.array(s["gauss-newton"]["pulls"])
    xs = np.linspace(-4, 4, 200)
    for j, n in enumerate(free):
        ax[j].hist(P[:, j], bins=np.linspace(-4, 4, 17), density=True, color="C0", alpha=0.6, label="GN Laplace")
        if s.get("exact-hessian"):
            ax[j].hist(np.array(s["exact-hessian"]["pulls"])[:, j], bins=np.linspace(-4, 4, 17), density=True,
                       histtype="step", color="C1", label="exact Hessian")
        ax[j].plot(xs, stats.norm.pdf(xs), "k-", lw=1, label="N(0, 1)")
        ax[j].set_xlabel(f"pull ({n}): (ẑ − z_true)/σ_z")
        ax[j].set_title(f"{n}: std {np.std(P[:, j], ddof=1):.2f}, cov. {100 * s['gauss-newton']['coverage'][j]:.0f} %",
                        fontsize=8)
    ax[0].legend(fontsize=7)
    lev = np.linspace(0.05, 0.995, 60)
    kk = stats.norm.ppf(0.5 + lev / 2)
    a = ax[k]
    for j, n in enumerate(free):
        a.plot(lev, [(np.abs(P[:, j]) <= t).mean() for t in kk], "-", label=n)
    d2 = np.array(s["joint_d2"])
    a.plot(lev, [(d2 <= stats.chi2.ppf(L, k)).mean() for L in lev], "k--", label="joint (d²)")
    n = P.shape[0]
    se = np.sqrt(lev * (1 - lev) / n)
    a.fill_between(lev, lev - 2 * se, lev + 2 * se, color="0.85", label="±2 binomial s.e.")
    a.plot([0, 1], [0, 1], "k:", lw=0.8)
    a.set_xlabel("nominal level")
    a.set_ylabel("fraction containing the truth")
    a.set_title(f"Laplace (GN) coverage, {n} datasets", fontsize=8)
    a.legend(fontsize=6)
    fig.suptitle("sgdisc.fit uncertainties on the fit's own forward model (beam-mode image, known noise)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--n-nuts", type=int, default=2)
    ap.add_argument("--nuts-warmup", type=int, default=150)
    ap.add_argument("--nuts-samples", type=int, default=250)
    ap.add_argument("--nuts-chains", type=int, default=2)
    ap.add_argument("--npix", type=int, default=64)
    ap.add_argument("--n-sub", type=int, default=2)
    ap.add_argument("--n-radii", type=int, default=128)
    ap.add_argument("--rms", type=float, default=1e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-exact", action="store_true")
    ap.add_argument("--n-frac", type=int, default=20, help="datasets with the fractional-systematic fit")
    ap.add_argument("--quick", action="store_true", help="5 datasets, 1 with NUTS, no figure")
    ap.add_argument("--out", default=str(ROOT / "figures" / "fit_coverage"))
    args = ap.parse_args()
    if args.quick:
        args.n, args.n_nuts, args.n_frac = 5, 1, 2
    prob, z_true, rows, timing = run(args)
    s = summarise(prob, z_true, rows)
    table(prob, s, len(rows))
    print(f"\ntimes: first dataset incl. compilation {timing['first_dataset_incl_compile_s']:.0f} s, total "
          f"{timing['total_s']:.0f} s (2-core CPU shared with other jobs; load {os.getloadavg()[0]:.1f})")
    if args.quick:
        return
    figure(prob, s, args.out + ".png")
    doc = {"args": vars(args), "truth": TRUTH, "start": START, "summary": {k: v for k, v in s.items()},
           "rows": rows, "timing": timing,
           "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__}}
    out_json = ROOT / "experiments" / (pathlib.Path(args.out).name + ".json")  # figures/ holds the PNGs only
    if out_json.exists():  # keep the NUTS study's key (experiments/fit_coverage_nuts.py)
        old = json.loads(out_json.read_text())
        doc.update({k: old[k] for k in ("nuts_coverage",) if k in old})
    out_json.write_text(json.dumps(doc, indent=1, default=float))
    print(f"wrote {args.out}.png, {out_json}")


if __name__ == "__main__":
    main()
