"""ROC curves of the blind spiral search (sgdisc.blind) for the Hall et al. (2016) Fig. 6.8 discs.

Mdot = 2.8e-7, 1e-7, 5e-8 Msun/yr (R = 100 au, m = 10, face-on, 140 pc), C40-8 1 h, 220 and 680
GHz, uv mode, as ``sgdisc run`` observes them. For each scene and band: the detection probability
p_detected(alpha) = fraction of noise realisations of the real disc whose false-alarm probability
(against the spiral-free null) is <= alpha, for alpha from 1e-4 to 1 (the ROC curve; the
operating point is alpha = 1.35e-3, 3 sigma). The oracle S/N_spiral (the true spiral as matched
filter, thermal noise; docs/detect.md section 1) is printed beside it.

    python experiments/blind_roc.py [--n-null 200] [--n-real 200]

Prints a table and writes figures/blind_roc.png.
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import numpy as np

from sgdisc import blind, detect, pipeline
from sgdisc.observe import coverage
from sgdisc.observe import uv as uvm
from sgdisc.observe.simulate import _weights, predict_rms

MDOTS = (2.8e-7, 1e-7, 5e-8)
ALPHAS = np.logspace(-4, 0, 41)
FACTORS = (2.0, 3.0, 4.0)  # the same discs at 2-4 x the noise (1/4 - 1/16 of the integration time)


def scene(mdot, n_null, n_real, seed):
    cfg = pipeline.validate_config({"disc": {"mdot_msun_yr": mdot}, "scene": {"mode": "uv"}})
    st = pipeline.run(cfg, write=False, stop_after="images", log=None)
    pix, r_out = st["pixel_arcsec"], st["r_edge_au"] / cfg["scene"]["distance_pc"]
    out = []
    for k, f in enumerate(st["freqs"]):
        sc, img = st["scenes"][f], st["images"][k]
        n = img.shape[0]
        cov = coverage(sc)
        w = np.asarray(_weights(cov, sc, 2 * n, pix))
        beam = st["beams"][f]
        fwhm = float(np.sqrt(beam.bmaj * beam.bmin))
        geom = detect.disc_geometry((n, n), pix)
        null_sky = np.asarray(detect.azimuthal_average(img, geom))
        pb = uvm.primary_beam((n, n), pix, f)
        u, v = np.ravel(cov.u), np.ravel(cov.v)
        v_null = np.asarray(uvm.visibilities_nufft(null_sky * pb, u, v, pix * blind.ARCSEC, eps=1e-6))
        v_real = np.asarray(uvm.visibilities_nufft(img * pb, u, v, pix * blind.ARCSEC, eps=1e-6))
        sig = np.ravel(cov.sigma_vis) / np.sqrt(2.0 * sc.n_channels)
        key = jax.random.PRNGKey(seed + k)
        noise = np.asarray(blind.uv_noise_drawer(sig, np.shape(cov.u))(jax.random.split(key, 1)))[0]
        off = (n - 1) / 2.0 - n // 2
        search = blind.make_uv_search(u, v, sig, w, pix, 0.0, 0.0, r_out, fwhm, vis_for_prior=v_real + noise,
                                      centre_offset_pix=(off, off))
        res, ex = blind.blind_detection(search, v_null, v_real, v_real + noise, jax.random.fold_in(key, 1),
                                        n_null=n_null, n_real=n_real)
        # the oracle: S/N_spiral of the true spiral against the thermal noise (beam-mode noise model, section 1)
        rms = predict_rms(cov, w, sc.n_channels)
        s_img = np.asarray(detect.spiral_signal(img, geom, beam, pix, pb, n_out=2 * n))
        snr = float(detect.matched_filter_snr(s_img, detect.beam_noise_power((2 * n, 2 * n), beam, pix, rms)))
        roc = np.array([np.mean(ex["fap_real"] <= a) for a in ALPHAS])
        out.append({"mdot": mdot, "freq": f, "roc": roc, "res": res, "snr_oracle": snr, "factor": 1.0})
        # the same disc at `factor` x the noise (1/factor^2 of the time, thermal-noise limited): everything is
        # linear, so z = z(signal)/factor + z(noise) with the same normalisation and the null's own noise draws
        srch = ex["search"]
        z_noise = blind._noise_z(srch, jax.random.split(jax.random.fold_in(key, 1), 3)[1], n_null, 8)
        zs_null = np.asarray(srch.project(v_null[None]))
        zs_real = np.asarray(srch.project(v_real[None]))
        for fac in FACTORS:
            S_null = srch.statistic(z_noise + zs_null / fac)[0]
            S_real = srch.statistic(z_noise[:n_real] + zs_real / fac)[0]
            fap = np.array([blind.false_alarm_probability(S_real[i], np.delete(S_null, i))[0][0]
                            for i in range(S_real.size)])
            out.append({"mdot": mdot, "freq": f, "roc": np.array([np.mean(fap <= a) for a in ALPHAS]),
                        "res": None, "snr_oracle": snr / fac, "factor": fac,
                        "p3": float(np.mean(fap <= blind.FAP_3SIGMA))})
        print(f"  Mdot {mdot:.2g}, {f:g} GHz: oracle S/N_spiral {snr:.3g}; blind statistic {res.statistic:.3g} "
              f"(null median {res.null_quantiles['0.5']:.3g}), FAP {res.false_alarm_probability:.2g}, best m "
              f"{res.best_m}, p_detected {res.p_detected:.2f} +- {res.p_detected_error:.2f}", flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-null", type=int, default=200)
    ap.add_argument("--n-real", type=int, default=200)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--out", default="figures/blind_roc.png")
    args = ap.parse_args(argv)
    rows = []
    for i, mdot in enumerate(MDOTS):
        rows += scene(mdot, args.n_null, args.n_real, args.seed + 10 * i)
    print("\n| Mdot [Msun/yr] | band | oracle S/N_spiral | blind statistic | FAP | best m | p_detected (FAP <= 1.35e-3) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        res = r["res"]
        if res is None:
            continue
        print(f"| {r['mdot']:.2g} | {r['freq']:g} GHz | {r['snr_oracle']:.3g} | {res.statistic:.3g} | "
              f"{res.false_alarm_probability:.2g} | {res.best_m} | {res.p_detected:.2f} ± {res.p_detected_error:.2f} |")
    print("\nThe same discs at more noise (time / factor^2): p_detected at FAP <= 1.35e-3")
    print("| Mdot | band | " + " | ".join(f"x{fac:g} noise (oracle S/N)" for fac in FACTORS) + " |")
    print("|---|---|" + "---|" * len(FACTORS))
    for mdot in MDOTS:
        for f in sorted({r["freq"] for r in rows}):
            cells = [f"{r['p3']:.2f} ({r['snr_oracle']:.3g})" for r in rows
                     if r["mdot"] == mdot and r["freq"] == f and r["res"] is None]
            print(f"| {mdot:.2g} | {f:g} GHz | " + " | ".join(cells) + " |")
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.6))
    axes = fig.subplots(1, 3, sharey=True)
    for ax, mdot in zip(axes, MDOTS):
        for r in rows:
            if r["mdot"] != mdot:
                continue
            ls = "-" if r["freq"] < 400 else "--"
            col = {1.0: "k", 2.0: "C0", 3.0: "C1", 4.0: "C3"}[r["factor"]]
            ax.plot(ALPHAS, r["roc"], ls, color=col,
                    label=f"{r['freq']:g} GHz, x{r['factor']:g} noise (oracle S/N {r['snr_oracle']:.3g})")
        ax.plot(ALPHAS, ALPHAS, "k:", lw=1)
        ax.axvline(blind.FAP_3SIGMA, color="0.5", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("false-alarm probability α")
        ax.set_title(f"Ṁ = {mdot:.2g} Msun/yr, 140 pc, C40-8 (1 h / noise factor²)", fontsize=9)
        ax.legend(fontsize=6)
    axes[0].set_ylabel("p(detected) at FAP ≤ α")
    fig.suptitle("Blind spiral search: ROC curves for the Hall et al. (2016) Fig. 6.8 discs", fontsize=10)
    fig.tight_layout()
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
