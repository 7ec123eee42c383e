"""NUTS coverage on the fit's own forward model (docs/fit.md, "Uncertainties and coverage"): the
problem of experiments/fit_coverage.py (make_problem: thin-disc model at m = 4, beam-mode image,
known beam noise; free log Mdot, R_out, i, PA) on a smaller grid, many datasets, each refitted by
the compiled Levenberg-Marquardt solver and then sampled by NUTS (flat prior in the physical
parameters) with ONE compiled program vmapped over datasets and chains
(sgdisc.fit_sample.sample_posterior_batch; the data are an argument). Per parameter: the fraction of
datasets whose central 68.27 % posterior interval holds the truth, the same for the Gauss-Newton
Laplace interval on the same datasets, the pull std ((median - truth)/posterior std for NUTS,
(z_hat - z_true)/sigma_z for Laplace), the joint coverage (NUTS: the truth inside the 68.27 %
highest-posterior-density region, ln p(z_true) above the 31.73 % quantile of the samples' ln p;
Laplace: d^2 <= chi^2_4 68.27 % point), and the NUTS diagnostics. Prints a table, writes
figures/fit_coverage_nuts.png and the key "nuts_coverage" of experiments/fit_coverage.json.

    python3 experiments/fit_coverage_nuts.py [--n 50] [--chunk 10] [--warmup 150] [--draws 200] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from fit_coverage import M_ARMS, P68, ROOT, TRUTH, make_problem  # noqa: E402

from sgdisc import fit, fit_sample  # noqa: E402

LO, HI = 50.0 * (1 - P68), 50.0 * (1 + P68)  # percentiles of the central 68.27 % interval


def study(prob, z_true, draw, key, n, chunk=10, n_warmup=200, n_samples=300, n_chains=2, log=print):
    """Refit n datasets (draw(fold_in(key, i))), sample each posterior with NUTS in chunks of
    ``chunk`` datasets (one compilation), and return the per-dataset records and timings."""
    refit = fit_sample.make_refitter(prob, M_ARMS, rtol=1e-9, atol=1e-9, max_steps=200)
    gn = fit_sample.make_gauss_newton(prob, M_ARMS)
    logp_true = jax.jit(lambda d: fit_sample.log_posterior_fn(prob, M_ARMS, d)(jnp.asarray(z_true)))
    t0 = time.perf_counter()
    D, Z, C, rows = [], [], [], []
    for i in range(n):
        d = draw(jax.random.fold_in(key, i))
        z, c2, ns, res = refit(jnp.asarray(prob.z_init), d)
        z = np.asarray(z)
        lap = fit_sample.laplace_from_hessian(prob, z, np.asarray(gn(jnp.asarray(z))))
        D.append(np.asarray(d))
        Z.append(z)
        C.append(lap["cov_z"])
        rows.append({"i": i, "z": z.tolist(), "sigma_z": lap["sigma_z"].tolist(), "cov_z": lap["cov_z"].tolist(),
                     "chi2": float(c2), "n_steps": int(ns), "status": fit._result_message(res)[0],
                     "logp_truth": float(logp_true(d))})
    t_fit = time.perf_counter() - t0
    log(f"{n} LM refits + Gauss-Newton: {t_fit:.0f} s")
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.fold_in(key, 10_000), i))(jnp.arange(n))
    sampler = fit_sample.make_batch_sampler(prob, M_ARMS, n_warmup, n_samples, n_chains)
    chunk = min(chunk, n)
    t_chunks = []
    for a in range(0, n, chunk):
        idx = list(range(a, min(a + chunk, n)))
        pad = idx + [idx[-1]] * (chunk - len(idx))  # same shape for every chunk: one compilation
        t1 = time.perf_counter()
        posts = fit_sample.sample_posterior_batch(prob, M_ARMS, np.array([Z[j] for j in pad]), keys[np.array(pad)],
                                                  np.stack([D[j] for j in pad]), np.stack([C[j] for j in pad]),
                                                  n_warmup, n_samples, n_chains, sampler=sampler)
        t_chunks.append(time.perf_counter() - t1)
        for j, post in zip(idx, posts):
            lp = np.asarray(post["logdensity"]).ravel()
            rows[j]["nuts"] = {"median": post["median"], "std": post["std"], "interval": post["interval"],
                               "acceptance": post["acceptance"], "divergences": post["divergences"],
                               "rhat": post["rhat"], "ess": post["ess"], "step_size": post["step_size"],
                               "mean_integration_steps": post["mean_integration_steps"],
                               # truth inside the 68.27 % highest-density region of the samples (in z)
                               "hpd_inside": bool(rows[j]["logp_truth"] >= np.quantile(lp, 1 - P68))}
        log(f"  NUTS datasets {idx[0]}-{idx[-1]}: {t_chunks[-1]:.0f} s "
            f"(acc {np.mean([p['acceptance'] for p in posts]):.2f}, "
            f"{np.mean([p['mean_integration_steps'] for p in posts]):.1f} leapfrog steps/draw, "
            f"div {sum(p['divergences'] for p in posts)}, max R-hat "
            f"{max(max(p['rhat'].values()) for p in posts):.3f}, min ESS {min(min(p['ess'].values()) for p in posts):.0f})",
            flush=True)
    return rows, {"refits_s": t_fit, "nuts_chunks_s": t_chunks, "total_s": time.perf_counter() - t0}


def summarise(prob, z_true, rows):
    """Coverages, pull stds and diagnostics per parameter (NUTS and Laplace on the same datasets)."""
    free = prob.free
    x_true = np.array([TRUTH[k] for k in free])
    n = len(rows)
    Z = np.array([r["z"] for r in rows])
    S = np.array([r["sigma_z"] for r in rows])
    lo = np.array([[r["nuts"]["interval"][k][0] for k in free] for r in rows])
    hi = np.array([[r["nuts"]["interval"][k][1] for k in free] for r in rows])
    med = np.array([[r["nuts"]["median"][k] for k in free] for r in rows])
    sd = np.array([[r["nuts"]["std"][k] for k in free] for r in rows])
    ins_n = (lo <= x_true) & (x_true <= hi)
    ins_l = np.abs(Z - z_true) <= S
    pull_n = (med - x_true) / sd
    pull_l = (Z - z_true) / S
    d2 = np.array([(z - z_true) @ np.linalg.solve(np.array(r["cov_z"]), z - z_true) for z, r in zip(Z, rows)])
    jac = np.array([[float(prob.specs[k].dx_dz(z[j])) for j, k in enumerate(free)] for z in Z])
    se = math.sqrt(P68 * (1 - P68) / n)
    return {"n": n, "params": list(free), "binomial_se": se, "pull_std_se": 1 / math.sqrt(2 * (n - 1)),
            "nuts": {"coverage": ins_n.mean(0).tolist(), "pull_mean": pull_n.mean(0).tolist(),
                     "pull_std": pull_n.std(0, ddof=1).tolist(), "pulls": pull_n.tolist(),
                     "joint_coverage_hpd": float(np.mean([r["nuts"]["hpd_inside"] for r in rows])),
                     "halfwidth_over_laplace": ((hi - lo) / 2 / (S * np.abs(jac))).mean(0).tolist(),
                     "acceptance": [float(np.min([r["nuts"]["acceptance"] for r in rows])),
                                    float(np.max([r["nuts"]["acceptance"] for r in rows]))],
                     "divergences": int(sum(r["nuts"]["divergences"] for r in rows)),
                     "max_rhat": float(np.max([max(r["nuts"]["rhat"].values()) for r in rows])),
                     "min_ess": float(np.min([min(r["nuts"]["ess"].values()) for r in rows])),
                     "mean_integration_steps": float(np.mean([r["nuts"]["mean_integration_steps"] for r in rows]))},
            "laplace": {"coverage": ins_l.mean(0).tolist(), "pull_mean": pull_l.mean(0).tolist(),
                        "pull_std": pull_l.std(0, ddof=1).tolist(), "pulls": pull_l.tolist(),
                        "joint_coverage_d2": float(np.mean(d2 <= stats.chi2.ppf(P68, len(free))))},
            "status": sorted({r["status"] for r in rows})}


def table(s):
    free, n = s["params"], s["n"]
    nu, la = s["nuts"], s["laplace"]
    print(f"\n68.27 % intervals containing the truth, {n} datasets (binomial s.e. {100 * s['binomial_se']:.1f} %; "
          f"pull-std s.e. {s['pull_std_se']:.2f}):\n")
    print("| | " + " | ".join(free) + " | joint |")
    print("|---|" + "---|" * (len(free) + 1))
    print("| NUTS coverage | " + " | ".join(f"{100 * v:.0f} %" for v in nu["coverage"])
          + f" | {100 * nu['joint_coverage_hpd']:.0f} % (HPD) |")
    print("| Laplace (GN) coverage | " + " | ".join(f"{100 * v:.0f} %" for v in la["coverage"])
          + f" | {100 * la['joint_coverage_d2']:.0f} % (d²) |")
    print("| NUTS pull std | " + " | ".join(f"{v:.2f}" for v in nu["pull_std"]) + " | |")
    print("| Laplace pull std | " + " | ".join(f"{v:.2f}" for v in la["pull_std"]) + " | |")
    print("| NUTS 68 % half-width / Laplace | " + " | ".join(f"{v:.2f}" for v in nu["halfwidth_over_laplace"]) + " | |")
    print(f"\nNUTS: acceptance {nu['acceptance'][0]:.2f}-{nu['acceptance'][1]:.2f}, divergences {nu['divergences']}, "
          f"max R-hat {nu['max_rhat']:.3f}, min ESS {nu['min_ess']:.0f}, "
          f"{nu['mean_integration_steps']:.1f} leapfrog steps/draw; LM status {s['status']}")


def figure(s, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    free, n = s["params"], s["n"]
    k = len(free)
    fig, ax = plt.subplots(1, k + 1, figsize=(3.2 * (k + 1), 3.2))
    Pn, Pl = np.array(s["nuts"]["pulls"]), np.array(s["laplace"]["pulls"])
    xs = np.linspace(-4, 4, 200)
    bins = np.linspace(-4, 4, 17)
    for j, name in enumerate(free):
        ax[j].hist(Pn[:, j], bins=bins, density=True, color="C0", alpha=0.6, label="NUTS (median − truth)/std")
        ax[j].hist(Pl[:, j], bins=bins, density=True, histtype="step", color="C1", lw=1.5,
                   label="Laplace (ẑ − z_true)/σ_z")
        ax[j].plot(xs, stats.norm.pdf(xs), "k-", lw=1, label="N(0, 1)")
        ax[j].set_xlabel(f"pull ({name})")
        ax[j].set_title(f"{name}: pull std NUTS {Pn[:, j].std(ddof=1):.2f}, Laplace {Pl[:, j].std(ddof=1):.2f}",
                        fontsize=7)
    ax[0].legend(fontsize=6)
    a = ax[k]
    xb = np.arange(k + 1)
    cn = s["nuts"]["coverage"] + [s["nuts"]["joint_coverage_hpd"]]
    cl = s["laplace"]["coverage"] + [s["laplace"]["joint_coverage_d2"]]
    se = s["binomial_se"]
    a.axhspan(P68 - 2 * se, P68 + 2 * se, color="0.88", label="68.27 % ± 2 binomial s.e.")
    a.axhline(P68, color="k", lw=0.8)
    a.bar(xb - 0.18, cn, 0.36, color="C0", label="NUTS")
    a.bar(xb + 0.18, cl, 0.36, color="C1", label="Laplace (GN)")
    a.set_xticks(xb, list(free) + ["joint"], fontsize=7, rotation=20)
    a.set_ylim(0.3, 1.0)
    a.set_ylabel("fraction containing the truth")
    a.set_title(f"68.27 % coverage, {n} datasets", fontsize=8)
    a.legend(fontsize=6, loc="lower right")
    fig.suptitle("NUTS vs Laplace on the fit's own forward model (beam-mode image, known noise, m = 4)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--chunk", type=int, default=10, help="datasets per vmapped NUTS call")
    ap.add_argument("--warmup", type=int, default=150)
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--chains", type=int, default=2)
    ap.add_argument("--npix", type=int, default=32)
    ap.add_argument("--pix", type=float, default=0.028)
    ap.add_argument("--n-sub", type=int, default=2)
    ap.add_argument("--n-radii", type=int, default=32)
    ap.add_argument("--rms", type=float, default=1e-4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="2 datasets in one chunk, nothing written (a cost estimate)")
    ap.add_argument("--out", default=None, help="figure (default figures/fit_coverage_nuts.png, _seed<N> for seed N > 0)")
    ap.add_argument("--json", default=str(ROOT / "experiments" / "fit_coverage.json"))
    args = ap.parse_args()
    if args.quick:
        args.n, args.chunk = 2, 2
    if args.out is None:
        args.out = str(ROOT / "figures" / ("fit_coverage_nuts.png" if args.seed == 0 else f"fit_coverage_nuts_seed{args.seed}.png"))
    prob, z_true, draw, peak = make_problem(npix=args.npix, pix=args.pix, n_sub=args.n_sub, n_radii=args.n_radii,
                                            rms=args.rms)
    print(f"problem: {args.npix}^2 px of {args.pix}\", n_sub {args.n_sub}, {args.n_radii} radii, rms {args.rms:g} "
          f"Jy/beam, peak S/N {peak / args.rms:.0f}, {prob.n_data} data; NUTS {args.chains} chains x "
          f"({args.warmup} warmup + {args.draws} draws), chunks of {args.chunk}", flush=True)
    rows, timing = study(prob, z_true, draw, jax.random.PRNGKey(args.seed), args.n, args.chunk, args.warmup,
                         args.draws, args.chains)
    s = summarise(prob, z_true, rows)
    table(s)
    load = os.getloadavg()
    print(f"\ntimes: refits {timing['refits_s']:.0f} s, NUTS chunks " + ", ".join(f"{t:.0f}" for t in timing["nuts_chunks_s"])
          + f" s (the first includes compilation), total {timing['total_s']:.0f} s; 2-core CPU shared with other "
          f"jobs, load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}")
    if args.quick:
        return
    figure(s, args.out)
    path = pathlib.Path(args.json)
    doc = json.loads(path.read_text()) if path.exists() else {}
    key = "nuts_coverage" if args.seed == 0 else f"nuts_coverage_seed{args.seed}"  # another draw of 50 datasets
    doc[key] = {"args": vars(args), "peak_snr": peak / args.rms, "n_data": prob.n_data, "summary": s,
                            "rows": rows, "timing": timing, "load_average": load,
                            "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__}}
    path.write_text(json.dumps(doc, indent=1, default=float))
    print(f"wrote {args.out}, {path} (key {key})")


if __name__ == "__main__":
    main()
