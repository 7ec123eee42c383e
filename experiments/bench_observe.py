"""Speed and accuracy of sgdisc.observe: beam mode vs interferometer (uv) mode vs CASA.

    python experiments/bench_observe.py [--repeat 3] [--quick]

Model: the CASA reference disc (face-on I ~ r^-1, 1-100 au at 140 pc, 50 mJy at 220 GHz,
512^2 x 0.005"); scene: C40-8, 1 h of 10 s integrations (780 x 360 = 280 800 visibility rows),
PWV 1.262 mm, dec -24 deg, Briggs 0.5, CLEAN mask r = 0.85" (as the CASA reference run).
Times are wall-clock after compilation (``block_until_ready`` through numpy conversion), the
first call (compile + run) reported apart. CASA's 1.5-7 min per simobserve + tclean run is the
README's measurement on a 2-core machine like this one, not re-run here.

Prints tables and writes figures/observe_speed_accuracy.png and figures/observe_images.png.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import jax  # noqa: E402

import sgdisc  # noqa: E402,F401
from sgdisc.observe import Scene, models, simulate  # noqa: E402

CASA_SECONDS = (90.0, 420.0)
REF = json.load(open(os.path.join(ROOT, "tests", "data", "casa", "casa_reference.json")))


CPU_TIMES = {}


def timed(fn, repeat, name=None):
    """(result, first-call wall time, median wall time after compilation); the median process CPU
    time (all threads) goes to CPU_TIMES[name] - on a shared machine it is less load-dependent."""
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    ts, cs = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        ts.append(time.perf_counter() - t0)
        cs.append(time.process_time() - c0)
    if name:
        CPU_TIMES[name] = float(np.median(cs))
    return out, first, float(np.median(ts))


def img_error(img, ref, mask):
    """RMS of (img - ref) inside the mask over the reference's peak."""
    return float(np.sqrt(np.mean((img[mask] - ref[mask]) ** 2)) / np.max(ref))


def upsampled_mask(n_img, r_pix):
    y = np.arange(n_img)[:, None] - n_img // 2
    x = np.arange(n_img)[None, :] - n_img // 2
    return (x**2 + y**2) <= r_pix**2


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer points on the error-time chart")
    args = ap.parse_args(argv)

    print(f"machine: {platform.machine()} {platform.processor() or ''}, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f} at start, jax {jax.__version__} on {jax.devices()[0].platform}")
    key = jax.random.PRNGKey(2016)
    disc = models.powerlaw_disc()
    compact = models.gaussian_source(512, 0.005, 220.0, flux_jy=0.005, fwhm_arcsec=0.1)
    sc = Scene(array="C40-8", time_s=3600, pwv_mm=1.262, dec_deg=-24.0, weighting="briggs:0.5",
               clean_mask_arcsec=0.85)
    cov = simulate.coverage(sc)
    print(f"visibility rows: {cov.n_vis} ({cov.n_baselines} baselines x {cov.u.shape[0]} integrations)")

    # ---- speed ----------------------------------------------------------------------------
    o_uv, uv_first, uv_t = timed(lambda: simulate.observe(disc, sc, key, mode="uv"), args.repeat, "uv")
    o_nat = simulate.observe(disc, sc.replace(weighting="natural"), key, mode="uv")
    o_bm, bm_first, bm_t = timed(lambda: simulate.observe(disc, sc, key, mode="beam"), args.repeat, "beam")
    fixed = sc.replace(beam=(o_uv.beam.bmaj, o_uv.beam.bmin, o_uv.beam.bpa))
    cov_f = simulate.coverage(fixed)
    t0 = time.perf_counter()
    fn, _ = simulate.make_beam_observer(sc, disc.npix, disc.pixel_arcsec, cov)
    t_factory = time.perf_counter() - t0
    img_j = jax.numpy.asarray(disc.image)
    _, bmf_first, bmf_t = timed(lambda: fn(img_j, key)[0].block_until_ready(), max(args.repeat, 20), "beam_fn")
    print("\n| mode | first call (compile + run) [s] | after compile: wall [s] | process CPU [s] | "
          "speed-up (wall) vs CASA 90-420 s |")
    print("|---|---|---|---|---|")
    for name, key_, f, t in (("uv (NUFFT, Briggs, CLEAN)", "uv", uv_first, uv_t),
                             ("beam (beam predicted from the array)", "beam", bm_first, bm_t),
                             (f"beam, jitted fn from make_beam_observer (factory {t_factory:.2f} s once)",
                              "beam_fn", bmf_first, bmf_t)):
        print(f"| {name} | {f:.2f} | {t:.4f} | {CPU_TIMES[key_]:.4f} | "
              f"{CASA_SECONDS[0] / t:.0f}-{CASA_SECONDS[1] / t:.0f}x |")

    # ---- accuracy vs CASA -------------------------------------------------------------------
    print("\n| quantity | CASA 6.7 | sgdisc uv mode | sgdisc beam mode |")
    print("|---|---|---|---|")
    c = REF["clean_1h"]
    r = np.hypot(*np.meshgrid(np.arange(1024) - 512, np.arange(1024) - 512)) * 0.005
    off = (r > 1.2) & (r < 2.4)
    run = next(x for x in REF["runs"] if x["weighting"] == "briggs:0.5" and x["time_s"] == 3600)
    rows = [
        ("sigma_vis [mJy]", f"{run['sigma_vis_jy'] * 1e3:.3f}", f"{o_uv.sigma_vis_jy * 1e3:.3f}", f"{o_bm.sigma_vis_jy * 1e3:.3f}"),
        ("beam (Briggs 0.5) [arcsec, deg]", f"{run['bmaj']:.4f} x {run['bmin']:.4f}, {run['bpa']:.0f}",
         f"{o_uv.beam.bmaj:.4f} x {o_uv.beam.bmin:.4f}, {o_uv.beam.bpa:.0f}",
         f"{o_bm.beam.bmaj:.4f} x {o_bm.beam.bmin:.4f}, {o_bm.beam.bpa:.0f}"),
        ("thermal RMS [uJy/beam]", f"{run['rms_jy_beam'] * 1e6:.1f}",
         f"{o_uv.rms_jy_beam * 1e6:.2f} (measured {o_uv.extras['rms_measured_jy_beam'] * 1e6:.2f})",
         f"{o_bm.rms_jy_beam * 1e6:.2f} (measured {np.std(o_bm.image - o_bm.extras['noiseless']) * 1e6:.2f})"),
        ("peak [mJy/beam]", f"{c['peak_jy_beam'] * 1e3:.3f}", f"{o_uv.image.max() * 1e3:.3f}", f"{o_bm.image.max() * 1e3:.3f}"),
        ("off-source RMS [uJy/beam]", f"{c['offsource_rms_jy_beam'] * 1e6:.1f}", f"{np.std(o_uv.image[off]) * 1e6:.1f}",
         f"{np.std(o_bm.image - o_bm.extras['noiseless']) * 1e6:.1f} (noise only)"),
        ("flux recovered [mJy] of 50", f"{c['flux_recovered_jy'] * 1e3:.1f}", f"{o_uv.flux_recovered_jy * 1e3:.2f}",
         f"{o_bm.flux_recovered_jy * 1e3:.2f}"),
    ]
    nat = next(x for x in REF["runs"] if x["weighting"] == "natural" and x["time_s"] == 3600)
    rows += [
        ("beam (natural) [arcsec, deg]", f"{nat['bmaj']:.4f} x {nat['bmin']:.4f}, {nat['bpa']:.0f}",
         f"{o_nat.beam.bmaj:.4f} x {o_nat.beam.bmin:.4f}, {o_nat.beam.bpa:.0f}", "(same prediction)"),
        ("thermal RMS (natural) [uJy/beam]", f"{nat['rms_jy_beam'] * 1e6:.1f}",
         f"{o_nat.rms_jy_beam * 1e6:.2f} (measured {o_nat.extras['rms_measured_jy_beam'] * 1e6:.2f})", ""),
        ("flux / peak (natural, not in the README)", "-",
         f"{o_nat.flux_recovered_jy * 1e3:.2f} mJy / {o_nat.image.max() * 1e3:.3f} mJy/beam", ""),
    ]
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print(f"auto mode would choose: {simulate.choose_mode(disc, sc, cov)[1]}")

    # ---- image error vs time ----------------------------------------------------------------
    series = {}
    n_img = 1024
    mask = upsampled_mask(n_img, 0.85 / 0.005)
    for label, sky in (("disc", disc), ("compact 0.1\" Gaussian", compact)):
        ref = simulate.observe_uv(sky, sc, key, cov, eps=1e-12, add_noise=False).image
        ref_dirty = simulate.observe_uv(sky, sc, key, cov, eps=1e-12, clean=False, add_noise=False).image
        pts = []
        eps_list = (1e-2, 1e-4, 1e-7) if args.quick else (1e-2, 1e-3, 1e-4, 1e-6, 1e-7, 1e-9)
        for eps in eps_list:  # the NUFFT alone: dirty images against the eps = 1e-12 dirty image
            o, _, t = timed(lambda: simulate.observe_uv(sky, sc, key, cov, eps=eps, clean=False,
                                                        add_noise=False), 1)
            pts.append((t, img_error(o.image, ref_dirty, mask), f"eps {eps:g}"))
        series[f"uv mode dirty image, NUFFT eps sweep ({label})"] = pts
        pts = []
        for niter in ((0, 100, 2000) if args.quick else (0, 30, 100, 300, 2000)):
            s2 = sc.replace(clean_niter=max(niter, 1))
            o, _, t = timed(lambda: simulate.observe_uv(sky, s2, key, cov, eps=1e-7, clean=niter > 0,
                                                        add_noise=False), 1)
            pts.append((t, img_error(o.image, ref, mask), f"niter {niter}"))
        series[f"uv mode, CLEAN niter sweep ({label})"] = pts
        big = np.zeros((n_img, n_img))
        o, _, t = timed(lambda: simulate.observe_beam(sky, fixed, key, cov_f, add_noise=False), 1)
        big[256:768, 256:768] = o.image
        series[f"beam mode ({label})"] = [(t, img_error(big, ref, mask), "beam")]
    print("\n| series | point | time [s] | image error (RMS in mask / peak, vs uv eps=1e-12, noise-free) |")
    print("|---|---|---|---|")
    for name, pts in series.items():
        for t, e, lab in pts:
            print(f"| {name} | {lab} | {t:.3f} | {e:.2e} |")

    # ---- figures -----------------------------------------------------------------------------
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(os.path.join(ROOT, "figures"), exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.5, 5))
    marks = {"disc": "o", "compact": "s"}
    for name, pts in series.items():
        t = [p[0] for p in pts]
        e = [max(p[1], 1e-16) for p in pts]
        mk = marks["compact"] if "compact" in name else marks["disc"]
        line, = ax.plot(t, e, marker=mk, ls="-" if len(pts) > 1 else "none", ms=7 if len(pts) == 1 else 5,
                        label=name)
        for ti, ei, (_, _, lab) in zip(t, e, pts):
            if len(pts) > 1:
                ax.annotate(lab, (ti, ei), fontsize=5.5, color=line.get_color(), xytext=(3, 2),
                            textcoords="offset points")
    ax.axvspan(*CASA_SECONDS, color="0.85", label="CASA simobserve + tclean (README, 2 cores)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time after compilation [s] (2-core CPU)")
    ax.set_ylabel("image error: RMS(image - reference) / peak, r < 0.85\"")
    ax.text(0.02, 0.02, "reference: uv mode, NUFFT eps = 1e-12, CLEAN 2000 iterations, noise-free",
            transform=ax.transAxes, fontsize=7)
    ax.set_title("C40-8, 1 h, 220 GHz, Briggs 0.5, 512$^2$ model (280 800 visibilities)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    p1 = os.path.join(ROOT, "figures", "observe_speed_accuracy.png")
    fig.savefig(p1, dpi=120)

    fig, axs = plt.subplots(1, 4, figsize=(15, 4))
    ext = np.array([1, -1, -1, 1]) * 0.005 * 256
    panels = ((disc.image, "model [Jy/pixel]"), (o_bm.image, "beam mode [Jy/beam]"),
              (o_uv.extras["dirty"][256:768, 256:768], "uv mode dirty [Jy/beam]"),
              (o_uv.image[256:768, 256:768], "uv mode restored [Jy/beam]"))
    from matplotlib.colors import AsinhNorm

    for k, (a, (im, title)) in enumerate(zip(axs, panels)):
        lw = np.max(im) * 1e-2 if k == 0 else 3 * o_uv.rms_jy_beam  # asinh stretch: linear below lw
        h = a.imshow(im, origin="lower", extent=ext, cmap="inferno",
                     norm=AsinhNorm(linear_width=lw, vmin=min(0.0, np.min(im)), vmax=np.max(im)))
        a.set_title(title, fontsize=9)
        a.set_xlabel("RA offset [\"]")
        fig.colorbar(h, ax=a, fraction=0.046)
    axs[0].set_ylabel("Dec offset [\"]")
    fig.tight_layout()
    p2 = os.path.join(ROOT, "figures", "observe_images.png")
    fig.savefig(p2, dpi=100)
    print(f"\nwrote {os.path.relpath(p1, ROOT)} and {os.path.relpath(p2, ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
