"""False-alarm rate of the blind spiral search (sgdisc.blind) on the default scene.

For each band of the default scene (Hall et al. 2016 Fig. 6.8a, C40-8, 1 h, uv mode): the blind
search is set up as ``sgdisc run`` sets it up (the frank-style fit's prior from one observation
of the disc), its null distribution is built from n_null spiral-free observations (the
azimuthally averaged sky, independent noise), and n_test further, independent spiral-free
observations are scored against it. If the false-alarm probability is calibrated, the fraction of
test observations with FAP <= alpha equals alpha within its binomial error sqrt(alpha(1-alpha)/n).
A further n_big spiral-free observations check the Gumbel tail below 1/n_null: the FAP that the
Gumbel fit to the n_null null maxima gives at the big sample's (1 - alpha) quantile, against alpha.

    python experiments/blind_false_alarm.py [--n-null 200] [--n-test 200] [--n-big 600]

Prints a table and writes figures/blind_false_alarm.png.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax
import numpy as np

from sgdisc import blind, detect, pipeline
from sgdisc.observe import coverage
from sgdisc.observe import uv as uvm
from sgdisc.observe.simulate import _weights

ALPHAS = (0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5)
TAIL_ALPHAS = (0.002, 0.005, 0.01, 0.02, 0.05)


def band(state, k, n_null, n_test, n_big, seed):
    f = state["freqs"][k]
    sc = state["scenes"][f]
    pix = state["pixel_arcsec"]
    img = state["images"][k]
    n = img.shape[0]
    cfg = state["config"]
    r_out = state["r_edge_au"] / cfg["scene"]["distance_pc"]
    cov = coverage(sc)
    w = np.asarray(_weights(cov, sc, 2 * n, pix))
    beam = state["beams"][f]
    fwhm = float(np.sqrt(beam.bmaj * beam.bmin))
    geom = detect.disc_geometry((n, n), pix, cfg["scene"]["inclination_deg"], cfg["scene"]["pa_deg"])
    null_sky = np.asarray(detect.azimuthal_average(img, geom))
    pb = uvm.primary_beam((n, n), pix, f)
    u, v = np.ravel(cov.u), np.ravel(cov.v)
    v_null = np.asarray(uvm.visibilities_nufft(null_sky * pb, u, v, pix * blind.ARCSEC, eps=1e-6))
    v_real = np.asarray(uvm.visibilities_nufft(img * pb, u, v, pix * blind.ARCSEC, eps=1e-6))
    sig = np.ravel(cov.sigma_vis) / np.sqrt(2.0 * sc.n_channels)
    key = jax.random.PRNGKey(seed)
    noise = np.asarray(blind.uv_noise_drawer(sig, np.shape(cov.u))(jax.random.split(key, 1)))[0]
    off = (n - 1) / 2.0 - n // 2
    t0 = time.perf_counter()
    search = blind.make_uv_search(u, v, sig, w, pix, cfg["scene"]["inclination_deg"], cfg["scene"]["pa_deg"], r_out,
                                  fwhm, vis_for_prior=v_real + noise, centre_offset_pix=(off, off))
    t_setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    res, ex = blind.blind_detection(search, v_null, v_null, v_null + noise, jax.random.fold_in(key, 1),
                                    n_null=n_null, n_real=n_test + n_big, share_noise=False)
    t_real = time.perf_counter() - t0
    S_null, S_rest = ex["S_null"], ex["S_real"]
    S_test, S_big = S_rest[:n_test], S_rest[n_test:]
    fap, how = blind.false_alarm_probability(S_test, S_null)
    fap_all, _ = blind.false_alarm_probability(S_rest, S_null)  # the test and the big sample together
    rows = []
    for a in ALPHAS:
        frac = float(np.mean(fap <= a))
        rows.append((a, frac, float(np.sqrt(a * (1 - a) / n_test)), float(np.mean(fap_all <= a)),
                     float(np.sqrt(a * (1 - a) / S_rest.size))))
    tail = []
    if n_big:
        big = np.concatenate([S_test, S_big])
        for a in TAIL_ALPHAS:
            s_a = float(np.quantile(big, 1 - a))
            g, _ = blind.false_alarm_probability(np.array([s_a]), S_null, n_tail=10**9)  # the Gumbel law
            tail.append((a, float(g[0]), float(np.sqrt(a * (1 - a) / big.size))))
    return {"freq": f, "rows": rows, "tail": tail, "n_templates": search.bank.n_templates, "t_setup": t_setup,
            "t_per_realisation": t_real / (n_null + n_test + n_big + 32), "n_vis": search.info["n_vis"],
            "null_median": float(np.sqrt(np.median(S_null))), "fap": fap, "S_null": S_null, "S_test": S_test,
            "S_big": S_big}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-null", type=int, default=200)
    ap.add_argument("--n-test", type=int, default=200)
    ap.add_argument("--n-big", type=int, default=600)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--out", default="figures/blind_false_alarm.png")
    ap.add_argument("--save", default=None, help="also write the null and test statistics to this .npz")
    args = ap.parse_args(argv)
    state = pipeline.run(pipeline.default_config(), write=False, stop_after="images", log=None)
    results = [band(state, k, args.n_null, args.n_test, args.n_big, args.seed + k) for k in range(len(state["freqs"]))]
    if args.save:
        np.savez(args.save, **{f"{k}_{r['freq']:g}": r[k] for r in results for k in ("S_null", "S_test", "S_big")})
    for r in results:
        print(f"\n{r['freq']:g} GHz: {r['n_vis']} visibilities, {r['n_templates']} templates, null median statistic "
              f"{r['null_median']:.3g}; setup {r['t_setup']:.1f} s, {r['t_per_realisation'] * 1e3:.0f} ms per realisation")
        n_all = args.n_test + args.n_big
        print(f"  alpha   fraction with FAP <= alpha: n = {args.n_test} (binomial 1 sigma)   n = {n_all} (1 sigma)")
        for a, frac, err, fa, ea in r["rows"]:
            print(f"  {a:5.3f}   {frac:6.3f} ({err:.3f}, {(frac - a) / err:+.1f} sigma)   "
                  f"{fa:6.4f} ({ea:.4f}, {(fa - a) / ea:+.1f} sigma)")
        if r["tail"]:
            print(f"  Gumbel tail from {args.n_null} null maxima vs the empirical tail of "
                  f"{args.n_test + args.n_big} more null observations:")
            for a, g, err in r["tail"]:
                print(f"    empirical {a:.3f}   Gumbel FAP {g:.4f}   (binomial 1 sigma {err:.4f})")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.2))
    ax = fig.subplots(1, 2)
    for r, c in zip(results, ("C0", "C3")):
        a = np.array([x[0] for x in r["rows"]])
        ax[0].errorbar(a, [x[1] for x in r["rows"]], yerr=[x[2] for x in r["rows"]], fmt="o", color=c, capsize=3,
                       label=f"{r['freq']:g} GHz, {args.n_test} observations")
        ax[0].errorbar(a * 1.06, [x[3] for x in r["rows"]], yerr=[x[4] for x in r["rows"]], fmt="^", color=c,
                       capsize=3, mfc="none", label=f"{r['freq']:g} GHz, {args.n_test + args.n_big} observations")
        if r["tail"]:
            t = np.array(r["tail"])
            ax[1].errorbar(t[:, 0], t[:, 1], xerr=t[:, 2], fmt="s", color=c, capsize=3, label=f"{r['freq']:g} GHz")
    for a_, lab in ((ax[0], "observed fraction with FAP <= alpha\n(spiral-free observations)"),
                    (ax[1], f"Gumbel FAP from {args.n_null} null maxima")):
        lim = (1e-3, 0.7)
        a_.plot(lim, lim, "k:", lw=1)
        a_.set_xscale("log")
        a_.set_yscale("log")
        a_.set_ylabel(lab)
        a_.legend(fontsize=8)
    ax[0].set_xlabel("nominal false-alarm probability alpha")
    ax[1].set_xlabel(f"empirical exceedance in {args.n_test + args.n_big} further null observations")
    fig.suptitle("Blind spiral search on the default scene: false-alarm calibration", fontsize=10)
    fig.tight_layout()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
