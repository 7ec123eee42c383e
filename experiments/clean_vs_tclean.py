"""Converged CLEAN on the default scene: Hogbom against multiscale, and the Briggs weight-density check.

    sgdisc run --out RUN                      # or: python -c "from sgdisc import pipeline; pipeline.run(out_dir='RUN')"
    python experiments/clean_vs_tclean.py RUN [--seed 1]
    python experiments/clean_vs_tclean.py RUN --export DIR     # then experiments/tclean_same_vis.py (CASA)
    python experiments/clean_vs_tclean.py RUN --compare DIR    # the ratios sgdisc / tclean

Reads the sky models RUN/sky_<f>GHz.fits of a `sgdisc run` (default: the Hall et al. 2016 Fig. 6.8a
disc, C40-8, 1 h, Briggs 0.5, 220 and 680 GHz), observes them in uv mode with the run's scene,
and prints for each band and deconvolver: CLEAN components, major cycles, stop reason, model flux
against the sky's (x primary beam), residual RMS in / outside the mask and sigma_image (all in
units of sigma_thermal), and the wall time of the CLEAN call after compilation (second call).
Then the noise-free dirty image's RMS outside the clean mask with CASA's cell assignment
(floor, sgdisc.observe.uv._cell_density) and with rounding, beside tclean's numbers on the same
skies (411 / 296 uJy/beam at 220 / 680 GHz, measured with casatools 6.7 in an earlier session).
Saves figures/clean_default_scene.png (restored images and residuals, Hogbom and multiscale, 220 GHz).

The times depend on the machine's load (2 cores shared with other jobs): quote them with it.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TCLEAN_DIRTY_OFF_UJY = {220.0: 411.0, 680.0: 296.0}


def _briggs_rounded(cov, scene, npix, dx):
    """Briggs weights with the former cell assignment round(u/du) + N/2 (for the comparison only)."""
    _, robust = __import__("sgdisc.observe.uv", fromlist=["parse_weighting"]).parse_weighting(scene.weighting)
    u, v = np.ravel(cov.u), np.ravel(cov.v)
    w = np.ravel(np.broadcast_to(1.0 / cov.sigma_vis**2, cov.u.shape))
    du = 1.0 / (npix * dx)
    uu, vv, ww = np.concatenate([u, -u]), np.concatenate([v, -v]), np.concatenate([w, w])
    flat = (np.clip(np.round(vv / du).astype(int) + npix // 2, 0, npix - 1) * npix
            + np.clip(np.round(uu / du).astype(int) + npix // 2, 0, npix - 1))
    grid = np.bincount(flat, weights=ww, minlength=npix * npix)
    f2 = (5.0 * 10.0 ** (-robust)) ** 2 / (np.sum(grid**2) / np.sum(ww))
    return (w / (1.0 + grid[flat[: u.size]] * f2)).reshape(cov.u.shape)


def main(run_dir, seed=1):
    import jax
    import jax.numpy as jnp

    import sgdisc  # noqa: F401
    from sgdisc import pipeline
    from sgdisc.observe import read_sky_model, simulate
    from sgdisc.observe import uv as uvm

    cfg = pipeline.load_config(None)
    rows, imgs = [], {}
    for f in cfg["scene"]["freq_ghz"]:
        sky = read_sky_model(os.path.join(run_dir, f"sky_{f:g}GHz.fits"))
        base = pipeline._scene(cfg, f, mode="uv")
        cov = simulate.coverage(base)
        r_mask = simulate.clean_mask_radius_arcsec(sky, base, cov)
        pb = uvm.primary_beam((sky.npix, sky.npix), sky.pixel_arcsec, f)
        f_sky = float(np.sum(sky.image * pb))
        for dec in ("hogbom", "multiscale"):
            sc = base.replace(deconvolver=dec)
            fn, info = simulate.make_uv_observer(sc, sky.npix, sky.pixel_arcsec, r_mask, cov)
            key = jax.random.PRNGKey(seed)
            fn(sky.image, key)  # compile
            t0 = time.perf_counter()
            out = fn(sky.image, key)
            dt = time.perf_counter() - t0
            c, s = out["clean"], info["rms_jy_beam"]
            rows.append((f, dec, c["iterations"], c["n_major_cycles"], c["stop_reason"], c["clean_flux_jy"], f_sky,
                         out["flux_recovered_jy"], c["residual_rms_in_mask_jy_beam"] / s,
                         c["residual_rms_outside_mask_jy_beam"] / s, out["sigma_image_jy_beam"] / s, dt))
            if f == 220.0:
                imgs[dec] = (out["image"], out["residual"], s)
        # noise-free dirty image outside the mask: CASA's cell assignment against rounding
        N, dx = 2 * sky.npix, np.radians(sky.pixel_arcsec / 3600.0)
        u, v = jnp.asarray(cov.u), jnp.asarray(cov.v)
        vis = uvm.visibilities_nufft(jnp.asarray(sky.image * pb), u, v, dx, eps=1e-7)
        mask = simulate.circular_mask((N, N), r_mask / sky.pixel_arcsec)
        w = simulate._weights(cov, base, N, sky.pixel_arcsec)
        d = np.asarray(uvm.dirty_image(vis, w, u, v, N, dx, eps=1e-7))
        off_floor = float(np.std(d[~mask])) * 1e6
        w_r = _briggs_rounded(cov, base, N, dx)
        d_r = np.asarray(uvm.dirty_image(vis, w_r, u, v, N, dx, eps=1e-7))
        print(f"{f:g} GHz noise-free dirty RMS off the mask: floor (CASA's) {off_floor:.1f}, round "
              f"{float(np.std(d_r[~mask])) * 1e6:.1f}, tclean {TCLEAN_DIRTY_OFF_UJY.get(f, float('nan')):.0f} uJy/beam")
    print("\n| GHz | deconvolver | components | major | stop | model flux / sky x PB [mJy] | restored flux in mask "
          "[mJy] | residual RMS in / out of mask [sigma_th] | sigma_image [sigma_th] | CLEAN+imaging wall [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]:g} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {r[5] * 1e3:.1f} / {r[6] * 1e3:.1f} | {r[7] * 1e3:.1f} | "
              f"{r[8]:.2f} / {r[9]:.2f} | {r[10]:.2f} | {r[11]:.1f} |")
    if imgs:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(2, 2, figsize=(9, 8.5))
        for k, (dec, (img, res, s)) in enumerate(imgs.items()):
            n = img.shape[0]
            c = slice(n // 4, 3 * n // 4)
            im = ax[0, k].imshow(img[c, c] / s, origin="lower", cmap="inferno", vmin=-5, vmax=100)
            ax[0, k].set_title(f"220 GHz restored, {dec} [sigma_th]")
            fig.colorbar(im, ax=ax[0, k], shrink=0.8)
            im = ax[1, k].imshow(res[c, c] / s, origin="lower", cmap="RdBu_r", vmin=-5, vmax=5)
            ax[1, k].set_title(f"residual, {dec} [sigma_th]")
            fig.colorbar(im, ax=ax[1, k], shrink=0.8)
        for a in ax.ravel():
            a.set_xticks([])
            a.set_yticks([])
        fig.tight_layout()
        path = os.path.join(ROOT, "figures", "clean_default_scene.png")
        fig.savefig(path, dpi=110)
        print(f"-> {path}")
    return 0


def export(run_dir, d):
    """Noise-free uv observations of the run's skies -> DIR/vis<f>.uvfits (for tclean) and DIR/sg<f>.npz."""
    import jax

    import sgdisc  # noqa: F401
    from sgdisc import pipeline
    from sgdisc.observe import observe, read_sky_model
    from sgdisc.observe.uvfits import from_observation, write_uvfits

    os.makedirs(d, exist_ok=True)
    cfg = pipeline.load_config(None)
    for f in cfg["scene"]["freq_ghz"]:
        sky = read_sky_model(os.path.join(run_dir, f"sky_{f:g}GHz.fits"))
        t0 = time.perf_counter()
        o = observe(sky, pipeline._scene(cfg, f, mode="uv"), jax.random.PRNGKey(1), add_noise=False)
        dt = time.perf_counter() - t0
        write_uvfits(os.path.join(d, f"vis{f:g}.uvfits"), from_observation(o))
        c = o.extras["clean"]
        np.savez(os.path.join(d, f"sg{f:g}.npz"), image=o.image, residual=o.extras["residual"],
                 model=o.extras["model"], mask=o.extras["mask"], region=o.extras["off_source_region"],
                 rms=o.rms_jy_beam, t=dt, mask_r=o.extras["mask_radius_arcsec"], pix=o.pixel_arcsec,
                 n=o.image.shape[0], bmaj=o.beam.bmaj, bmin=o.beam.bmin, bpa=o.beam.bpa, iterations=c["iterations"])
        print(f"{f:g} GHz: {c['iterations']} components, {c['stop_reason']}, observe {dt:.1f} s")
    return 0


def compare(d, dec="hogbom"):
    """Ratios sgdisc / tclean of flux, residual and off-source RMS on the same visibilities."""
    from sgdisc.observe.noise_image import robust_rms

    for f in (220, 680):
        p_tc = os.path.join(d, f"tc{f}_{dec}.npz")
        if not os.path.exists(p_tc):
            continue
        sg, tc = np.load(os.path.join(d, f"sg{f}.npz")), np.load(p_tc)
        rms, m, reg = float(sg["rms"]), sg["mask"], sg["region"]
        area = np.pi * float(sg["bmaj"]) * float(sg["bmin"]) / (4 * np.log(2)) / float(sg["pix"]) ** 2

        def stats(x):
            return {"model flux": x["model"].sum(), "restored flux in mask": x["image"][m].sum() / area,
                    "peak |residual| in mask / sigma": np.abs(x["residual"][m]).max() / rms,
                    "residual RMS in mask / sigma": np.sqrt(np.mean(x["residual"][m] ** 2)) / rms,
                    "off-source RMS / sigma": np.std(x["image"][reg]) / rms,
                    "sigma_image / sigma": robust_rms(x["image"][reg]) / rms}

        a, b = stats(sg), stats(tc)
        print(f"{f} GHz {dec}: beam sgdisc {float(sg['bmaj']):.5f} x {float(sg['bmin']):.5f} {float(sg['bpa']):.1f}, "
              f"tclean {float(tc['bmaj']):.5f} x {float(tc['bmin']):.5f} {float(tc['bpa']):.1f}")
        for k in a:
            print(f"  {k:34s} sgdisc {a[k]:.5g}  tclean {b[k]:.5g}  ratio {a[k] / b[k]:.3f}")
        print(f"  pixel correlation in mask {np.corrcoef(sg['image'][m], tc['image'][m])[0, 1]:.6f}; "
              f"time: sgdisc observe {float(sg['t']):.1f} s, tclean {float(tc['t']):.1f} s")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--export", metavar="DIR", help="write UVFITS + npz for experiments/tclean_same_vis.py")
    p.add_argument("--compare", metavar="DIR", help="compare with the tclean results in DIR")
    a = p.parse_args()
    if a.export:
        raise SystemExit(export(a.run_dir, a.export))
    if a.compare:
        raise SystemExit(compare(a.compare))
    raise SystemExit(main(a.run_dir, a.seed))
