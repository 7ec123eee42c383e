"""Full RADMC-3D comparison and benchmark on the Pinte et al. (2009) reference disc.

    python3 experiments/rt_benchmark.py [--packets 1e4,3e4,1e5,2e5] [--lanes 2048] [--quick]

Monte Carlo: for each packet number, two seeds; reports wall time (compile apart), packets/s,
packet-steps/s, the single-run MC scatter (from the seed pair, RADMC-3D's "grid-wide single-run
scatter" = rms over cells of |T_a - T_b| / (T_a + T_b) * sqrt(2)), the median per-cell MC
error, and |dT|/T against RADMC-3D's 1e7-packet temperatures (median and 75th percentile over
well-sampled cells). Time to 1 % median MC error is extrapolated with error ~ N^-1/2 and time ~ N
and compared with RADMC-3D's measured times in the reference README (same grid and packets,
2-core machine).

Images: total flux error against RADMC-3D (1300 um no scattering, 450 um) and the time per image
as a function of sub-pixel refinement.

Writes figures/rt_benchmark_mc.png, figures/rt_image_refinement.png and
experiments/rt_benchmark_results.json; prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402

from sgdisc import constants as const  # noqa: E402
from sgdisc import radmc_io as rio  # noqa: E402
from sgdisc import rt  # noqa: E402

REF = ROOT / "tests" / "data" / "radmc3d"
# RADMC-3D 2.0 on a 2-core machine (reference README): packets -> (1 thread s, 2 threads s, scatter)
RADMC = {1e5: (1.44, 0.84, 0.039), 1e6: (13.6, 8.0, 0.011), 1e7: (137.5, 79.2, 0.0036)}
RADMC_IMG = {"with_subpixel_s": 1.16, "without_subpixel_s": 0.57, "flux_lost_without": 0.19}


def scatter_pair(a, b):
    """Per-cell single-run relative error from two seeds: |a - b| / (a + b) * sqrt(2)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where((a + b) > 0, np.abs(a - b) / (a + b) * np.sqrt(2.0), np.nan)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--packets", default="1e4,3e4,1e5,2e5")
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--quick", action="store_true", help="small run for a smoke test")
    args = ap.parse_args(argv)
    Ns = [int(float(x)) for x in args.packets.split(",")]
    if args.quick:
        Ns = [3000, 10000]

    g = rio.read_amr_grid(REF / "amr_grid.inp")
    rho = rio.read_dust_density(REF / "dust_density.inp", g)
    Ta = rio.read_dust_temperature(REF / "dust_temperature.dat", g)
    Tb = rio.read_dust_temperature(REF / "dust_temperature_seedB.dat", g)
    Tref = 0.5 * (Ta + Tb)
    radmc_noise = scatter_pair(Ta, Tb)
    opac = rio.read_dustkappa(REF / "dustkappa_silicate.inp")
    star = rt.Star(2 * const.R_SUN, 4000.0)
    cfg = rt.MCConfig(n_lanes=args.lanes)
    dev = jax.devices()[0]
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, JAX {jax.__version__} on {dev.platform}"
    print(f"# sgdisc RT benchmark\nmachine: {machine}; lanes {args.lanes}\n")

    t0 = time.perf_counter()
    rt.run_mcrt(g, rho, opac, star, 1000, seed=0, config=cfg)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    rt.run_mcrt(g, rho, opac, star, 1000, seed=99, config=cfg)
    t_compile = t_first - (time.perf_counter() - t0)
    print(f"compile time (first call minus a warm 1000-packet call): {t_compile:.1f} s\n")

    rows = []
    for N in Ns:
        res, times = [], []
        for seed in (1, 2):
            t0 = time.perf_counter()
            r = rt.run_mcrt(g, rho, opac, star, N, seed=seed, config=cfg)
            times.append(time.perf_counter() - t0)
            res.append(r)
        a, b = res[0].temperature, res[1].temperature
        sc = scatter_pair(a, b)
        sampled = np.isfinite(sc) & (a > 0) & (b > 0)
        rms_scatter = float(np.sqrt(np.nanmean(sc[sampled] ** 2)))
        med_err = float(np.median(res[0].t_error[sampled] / a[sampled]))
        good = sampled & (radmc_noise < 0.02) & (res[0].t_error / np.maximum(a, 1e-30) < 0.03)
        rel = np.abs(a - Tref)[good] / Tref[good]
        dt = float(np.mean(times))
        row = dict(packets=N, wall_s=dt, packets_per_s=N / dt, steps_per_s=res[0].n_steps / times[0],
                   steps_per_packet=res[0].n_steps / N, rms_scatter=rms_scatter, median_mc_error=med_err,
                   median_dT_vs_radmc=float(np.median(rel)), p75_dT_vs_radmc=float(np.percentile(rel, 75)),
                   frac_cells_compared=float(good.mean()), killed=res[0].n_killed,
                   energy_error=res[0].energy_error)
        rows.append(row)
        print(f"N={N:.0e}: {dt:.1f} s, {N / dt:.3g} packets/s, median dT/T vs RADMC {row['median_dT_vs_radmc']:.4f}",
              flush=True)

    print("\n| packets | wall [s] | packets/s | packet-steps/s | steps/packet | rms scatter | median MC err | "
          "median dT/T vs RADMC-3D | 75th pct | cells compared |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['packets']:.0e} | {r['wall_s']:.2f} | {r['packets_per_s']:.3g} | {r['steps_per_s']:.3g} | "
              f"{r['steps_per_packet']:.0f} | {r['rms_scatter']:.4f} | {r['median_mc_error']:.4f} | "
              f"{r['median_dT_vs_radmc']:.4f} | {r['p75_dT_vs_radmc']:.4f} | {r['frac_cells_compared']:.2f} |")

    # time to 1 % : error = A N^-1/2, time = N / rate (fit on the largest runs)
    Narr = np.array([r["packets"] for r in rows], float)
    rate = rows[-1]["packets_per_s"]
    A_med = np.exp(np.mean(np.log([r["median_mc_error"] for r in rows]) + 0.5 * np.log(Narr)))
    A_rms = np.exp(np.mean(np.log([r["rms_scatter"] for r in rows]) + 0.5 * np.log(Narr)))
    N1_med = (A_med / 0.01) ** 2
    N1_rms = (A_rms / 0.011) ** 2
    t1_med = N1_med / rate
    t1_rms = N1_rms / rate
    radmc_t1 = RADMC[1e6][1]  # 1.1 % grid-wide scatter at 1e6 packets, 2 threads
    radmc_t1_1 = RADMC[1e6][0]
    print(f"\nsgdisc packets for 1 % median per-cell MC error: {N1_med:.3g} -> {t1_med:.1f} s")
    print(f"sgdisc packets for RADMC-3D's 1.1 % grid-wide scatter: {N1_rms:.3g} -> {t1_rms:.1f} s")
    print(f"RADMC-3D for 1.1 % grid-wide scatter (1e6 packets): {radmc_t1:.1f} s (2 threads), {radmc_t1_1:.1f} s (1 thread)")
    print(f"time-to-accuracy ratio sgdisc / RADMC-3D(2 threads) = {t1_rms / radmc_t1:.2f}")

    # images vs sub-pixel refinement
    im = rio.read_image(REF / "image_1300_t1noscat.out.gz")
    f_ref = {1300.0: float(rio.image_to_jy_per_pixel(im, 140 * const.PC).sum()),
             450.0: float(rio.image_to_jy_per_pixel(rio.read_image(REF / "image_450_t1.out.gz"), 140 * const.PC).sum())}
    ref_img = rio.image_to_jy_per_pixel(im, 140 * const.PC)[0]
    pix_as = im["pixsize_x_cm"] / (140 * const.PC) / const.ARCSEC
    img_rows = []
    settings = [("none", dict(max_level=0)), ("4", dict(subpixel_fraction=4.0)), ("2", dict(subpixel_fraction=2.0)),
                ("1", dict(subpixel_fraction=1.0)), ("0.5", dict(subpixel_fraction=0.5)),
                ("0.25", dict(subpixel_fraction=0.25))]
    if args.quick:
        settings = settings[:2]
    rt.render_image(rt.make_camera(g, 8, pix_as * 32, 140.0, incl_deg=30.0), rho, Tref, opac,
                    lam_um=[1300.0, 450.0], star=star)  # compile the kernels on a small image
    for name, kw in settings:
        t0 = time.perf_counter()
        cam = rt.make_camera(g, 256, pix_as, 140.0, incl_deg=30.0, **kw)
        t_cam = time.perf_counter() - t0
        t0 = time.perf_counter()
        img = np.asarray(rt.render_image(cam, rho, Tref, opac, lam_um=[1300.0, 450.0], star=star))
        t_ren = time.perf_counter() - t0
        fl = img.sum(axis=(1, 2))
        # pixel comparison: RADMC-3D's image.out (read x fastest, as its manual states) is our
        # image transposed (its camera puts the projected minor axis along x); the near/far
        # flip is also allowed since a 1.3 mm image cannot tell them apart
        m = ref_img > 1e-3 * ref_img.max()
        e1 = np.median(np.abs(img[0].T - ref_img)[m] / ref_img[m])
        e2 = np.median(np.abs(img[0].T[:, ::-1] - ref_img)[m] / ref_img[m])
        img_rows.append(dict(refinement=name, rays=cam.n_rays, camera_s=t_cam, render_s=t_ren,
                             flux_err_1300=float(fl[0] / f_ref[1300.0] - 1), flux_err_450=float(fl[1] / f_ref[450.0] - 1),
                             pixel_median_err_1300=float(min(e1, e2))))
    print("\n| sub-pixel fraction | rays | camera [s] | render 2 freq [s] | flux err 1300 um | flux err 450 um | "
          "median pixel err vs RADMC-3D 1300 um |")
    print("|---|---|---|---|---|---|---|")
    for r in img_rows:
        print(f"| {r['refinement']} | {r['rays']} | {r['camera_s']:.2f} | {r['render_s']:.2f} | "
              f"{r['flux_err_1300']:+.4f} | {r['flux_err_450']:+.4f} | {r['pixel_median_err_1300']:.4f} |")
    print(f"RADMC-3D: {RADMC_IMG['with_subpixel_s']} s with sub-pixeling, {RADMC_IMG['without_subpixel_s']} s without "
          f"(losing {RADMC_IMG['flux_lost_without']:.0%} of the flux), one thread")

    out = dict(machine=machine, lanes=args.lanes, compile_s=t_compile, mc=rows, images=img_rows,
               time_to_1pct_median_s=t1_med, time_to_radmc_scatter_s=t1_rms, radmc_time_s_2threads=radmc_t1,
               ratio_vs_radmc_2threads=t1_rms / radmc_t1)
    if not args.quick:
        (ROOT / "experiments" / "rt_benchmark_results.json").write_text(json.dumps(out, indent=1))
    _plots(rows, img_rows, args.quick)


def _plots(rows, img_rows, quick):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suffix = "_quick" if quick else ""
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    N = np.array([r["packets"] for r in rows])
    t = np.array([r["wall_s"] for r in rows])
    ax[0].loglog(N, [r["rms_scatter"] for r in rows], "o-", label="sgdisc rms single-run scatter")
    ax[0].loglog(N, [r["median_mc_error"] for r in rows], "s-", label="sgdisc median per-cell MC error")
    ax[0].loglog(N, [r["median_dT_vs_radmc"] for r in rows], "^-", label="sgdisc median |dT|/T vs RADMC-3D")
    rN = np.array(sorted(RADMC))
    ax[0].loglog(rN, [RADMC[n][2] for n in rN], "kx--", label="RADMC-3D grid-wide scatter")
    ax[0].axhline(0.01, color="grey", lw=0.8)
    ax[0].set_xlabel("photon packets")
    ax[0].set_ylabel("relative temperature error")
    ax[0].legend(fontsize=7)
    ax[1].loglog(t, [r["rms_scatter"] for r in rows], "o-", label="sgdisc (this machine)")
    ax[1].loglog([RADMC[n][1] for n in rN], [RADMC[n][2] for n in rN], "kx--", label="RADMC-3D, 2 threads")
    ax[1].loglog([RADMC[n][0] for n in rN], [RADMC[n][2] for n in rN], "k+:", label="RADMC-3D, 1 thread")
    ax[1].axhline(0.01, color="grey", lw=0.8)
    ax[1].set_xlabel("wall time [s]")
    ax[1].set_ylabel("rms single-run scatter")
    ax[1].legend(fontsize=7)
    fig.suptitle("Monte Carlo temperature error vs packets and wall time (Pinte et al. 2009 disc, 6400 cells)")
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / f"rt_benchmark_mc{suffix}.png", dpi=120)

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    tt = [r["camera_s"] + r["render_s"] for r in img_rows]
    names = [r["refinement"] for r in img_rows]
    ax[0].semilogy(range(len(names)), [max(abs(r["flux_err_1300"]), 1e-5) for r in img_rows], "o-", label="1300 um")
    ax[0].semilogy(range(len(names)), [max(abs(r["flux_err_450"]), 1e-5) for r in img_rows], "s-", label="450 um")
    ax[0].set_xticks(range(len(names)), names)
    ax[0].set_xlabel("sub-pixel size / smallest cell outside b (none = one ray per pixel)")
    ax[0].set_ylabel("|total flux / RADMC-3D - 1|")
    ax[0].axhline(0.03, color="grey", lw=0.8)
    ax[0].legend()
    ax[1].loglog(tt, [max(abs(r["flux_err_1300"]), 1e-5) for r in img_rows], "o-", label="sgdisc 1300 um")
    ax[1].loglog([RADMC_IMG["without_subpixel_s"]], [RADMC_IMG["flux_lost_without"]], "kx", label="RADMC-3D, no sub-pixeling")
    ax[1].set_xlabel("camera + render time for 2 frequencies [s]")
    ax[1].set_ylabel("|flux error|")
    ax[1].legend(fontsize=8)
    fig.suptitle("Image flux vs sub-pixel refinement (256^2, i = 30 deg)")
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / f"rt_image_refinement{suffix}.png", dpi=120)


if __name__ == "__main__":
    main()
