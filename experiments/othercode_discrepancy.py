"""Does the full model's measured error at the truth explain the loop's bias? (issue 16; the
hall2016 preset's +0.12/+0.19 dex on cases D and F.)

For each other-code dataset (tests/data/othercode) at the truth (log Mdot, R_out; PA and the
offsets at the whole command's fit, experiments/othercode_cli.json), with the case's CASA
visibilities and the fit's problem as ``sgdisc fit`` builds it (scene of experiments/othercode_cli.py):

  refit_from_truth   the loop's correction made at the truth, D = full(truth) - thin(truth), and
                     the thin + D model refitted from the truth: where the fixed point would lie
                     if the loop had started at the truth (its offset from the truth is the bias
                     the full model's error at the truth makes)
  refit_variants     the same with D made from other images: Hyperion's own image (sky.fits
                     turned into the disc frame at the fitted PA: the refit should return the
                     truth, a check of the whole chain CASA -> uv loss -> disc-frame correction),
                     Hyperion's axisymmetric part with the full model's spiral and the converse,
                     and the full model's axisymmetric part inside R_c only (which radii matter)
  cross_patterns     every dataset j's measured axisymmetric error ratio_j(R) = axi(H_j)/axi(full_j)
                     (annulus means, R in au) applied to this case's full model, and the refit's
                     shift: j = this case closes the loop (it should give refit_from_truth); the
                     rms over the other datasets is a model-discrepancy sigma for this fit from
                     errors measured elsewhere (leave-one-out by construction)

    python3 experiments/othercode_discrepancy.py [--cases A C D E F] [--packets 100000]

Run it twice: the cross patterns use the ratio profiles of the previous run (its JSON). Writes
experiments/othercode_discrepancy.json and figures/othercode_discrepancy.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))
DATA = ROOT / "tests" / "data" / "othercode"
OUT = ROOT / "experiments" / "othercode_discrepancy.json"
FIG = ROOT / "figures" / "othercode_discrepancy.png"
CLI = ROOT / "experiments" / "othercode_cli.json"


def _annuli(shape):
    """Each pixel's radius [pixels] from the centre ((n-1)/2, (n-1)/2), the annuli one pixel wide,
    each pixel's annulus and the annuli's pixel counts and mean radii [pixels]. (The package's
    sgdisc.detect.azimuthal_average groups exactly equal radii instead; these one-pixel annuli are
    the bins the stored patterns were measured in.)"""
    n = shape[0]
    y, x = np.indices(shape)
    r = np.hypot(x - (n - 1) / 2, y - (n - 1) / 2)
    edges = np.arange(0.0, r.max() + 1.0, 1.0)
    c, _ = np.histogram(r, edges)
    rc = np.where(c > 0, np.histogram(r, edges, weights=r)[0] / np.maximum(c, 1), 0.5 * (edges[1:] + edges[:-1]))
    return r, edges, c, rc


def axisymmetric_part(img: np.ndarray) -> np.ndarray:
    """Each pixel's annulus mean (:func:`_annuli`), interpolated in R."""
    r, edges, c, rc = _annuli(img.shape)
    s, _ = np.histogram(r, edges, weights=img)
    return np.interp(r, rc, np.where(c > 0, s / np.maximum(c, 1), 0.0))


def axisymmetric_ratio(h_img, full_img, pixel_au, r_max_au):
    """(R_au, axi(H) / axi(full)) in the annuli of :func:`_annuli`, inside r_max_au (0.9 R_out: the
    edge's own error is not carried to other discs, whose edge lies elsewhere) and where the full
    model is bright."""
    r, edges, c, rc = _annuli(h_img.shape)
    sh, _ = np.histogram(r, edges, weights=h_img)
    sf, _ = np.histogram(r, edges, weights=full_img)
    rc = rc * pixel_au
    ok = (c > 0) & (sf > 1e-3 * sf.max()) & (rc <= r_max_au)
    return rc[ok], sh[ok] / sf[ok]


def run_case(case: str, packets: int, ratios: dict) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import othercode_cli as occ
    from sgdisc import fit as _fit
    from sgdisc import fit_mc
    from sgdisc.cli.fit import build_problem, load_fit_config

    truth = json.loads((DATA / f"case_{case}" / "truth.json").read_text())
    preset = truth["preset"]
    rows = [r for r in json.loads(CLI.read_text()) if r["case"] == case and r["preset"] == preset and
            r["correction"] == "image" and r.get("n_sub", 3) == 3]
    cli = rows[0]
    work = pathlib.Path(tempfile.mkdtemp(prefix=f"oc_disc_{case}_"))
    (work / "scene.toml").write_text(occ.scene_toml(truth, preset, packets, 4, 1))
    cfg, opts = load_fit_config(work / "scene.toml")
    data = _fit.read_vis_data(DATA / f"case_{case}" / "vis.uvfits")
    prob = build_problem(cfg, opts, data)
    base, m, free = prob.model, int(truth["m"]), prob.free
    lm0, r0 = math.log10(truth["mdot_msun_yr"]), float(truth["r_out_au"])
    p_truth = {**prob.init, **{n: float(cli["params"][n]) for n in free}, "log_mdot": lm0, "r_out_au": r0}
    pk = {n: jnp.asarray(v, jnp.float64) for n, v in p_truth.items()}
    t0 = time.perf_counter()
    full = fit_mc.full_model_image(base, pk, m, key=jax.random.PRNGKey(11), n_packets=int(packets),
                                   accretion_heating=truth["heating"] != "star", want_t_table=False)
    t_full = time.perf_counter() - t0
    corr = fit_mc.disc_frame_correction(base, full, pk, m)

    model_k = dataclasses.replace(base, sky_correction=corr)
    init = _fit.inside_bounds({**prob.init, **{n: p_truth[n] for n in free}}, prob.specs, free, 1e-9)
    qk = prob.with_model(model_k, init, free)
    prog = fit_mc._RefitProgram(qk, "lm", 1e-7, 1e-7, 200)
    arrs = {"D": jnp.asarray(corr.image), "fixed": jnp.asarray(corr.sky_fixed)}
    z0 = np.array([qk.specs[n].to_z(init[n]) for n in free])
    t1 = time.perf_counter()
    res, c0, dec0 = fit_mc._refit(prog, m, z0, arrs, "lm", 1e-7, 1e-7, 200)
    t_refit = time.perf_counter() - t1
    best = res.best.params
    refit = {"dlog_mdot": float(best["log_mdot"]) - lm0, "dr_out_rel": float(best["r_out_au"]) / r0 - 1.0,
             "chi2_reduced": float(res.best.gof["chi2_reduced"]), "converged": bool(res.best.best.converged),
             "sigma_log_mdot": float(res.best.errors.get("log_mdot", float("nan")))}

    # the other code's own image in the disc frame, and hybrids of it and the full model: the
    # axisymmetric part (annulus means) of one with the rest of the other
    from astropy.io import fits

    sky_h = fits.getdata(DATA / f"case_{case}" / "sky.fits")[0, 0].astype(float)
    pix_h = abs(fits.getheader(DATA / f"case_{case}" / "sky.fits")["CDELT2"]) * 3600.0
    H_ref = fit_mc.sky_image_as_full_image(sky_h, pix_h, base, pk).image
    axi = lambda img: axisymmetric_part(img)  # noqa: E731
    variants = {"hyperion": H_ref, "axi_hyperion+spiral_full": axi(H_ref) + full.image - axi(full.image),
                "axi_full+spiral_hyperion": axi(full.image) + H_ref - axi(H_ref)}
    # the full model's axisymmetric part inside R_c only (Hyperion's everything else): which radii
    n_ref = full.image.shape[0]
    yy, xx = np.indices(full.image.shape)
    r_ref_au = np.hypot(xx - (n_ref - 1) / 2, yy - (n_ref - 1) / 2) * full.pixel_arcsec * base.distance_pc
    for rc in (3.0, 6.0, 12.0, 24.0, 48.0):
        inside = r_ref_au < rc
        variants[f"axi_full_inside_{rc:g}au"] = H_ref + np.where(inside, axi(full.image) - axi(H_ref), 0.0)
    refit_variants = {}
    for name, img in variants.items():
        fv = dataclasses.replace(full, image=np.asarray(img, float))
        cv = fit_mc.disc_frame_correction(base, fv, pk, m)
        rv, _, _ = fit_mc._refit(prog, m, z0, {"D": jnp.asarray(cv.image), "fixed": jnp.asarray(cv.sky_fixed)},
                                 "lm", 1e-7, 1e-7, 200)
        refit_variants[name] = {"dlog_mdot": float(rv.best.params["log_mdot"]) - lm0,
                                "dr_out_rel": float(rv.best.params["r_out_au"]) / r0 - 1.0,
                                "chi2_reduced": float(rv.best.gof["chi2_reduced"]), "flux_jy": float(np.sum(img))}
        print(f"  refit from the truth with D from {name}: log Mdot {refit_variants[name]['dlog_mdot']:+.3f}, "
              f"R_out {100 * refit_variants[name]['dr_out_rel']:+.1f} %, chi2/dof {refit_variants[name]['chi2_reduced']:.3f}",
              flush=True)

    # each dataset's measured axisymmetric error, ratio_j(R) = axi(H_j) / axi(full_j), applied to this
    # case's full model: the refit's shift from the refit with this case's own full model (j = this
    # case: its own error; the others: a model-discrepancy sigma from the other datasets)
    ratio_own = axisymmetric_ratio(H_ref, full.image, full.pixel_arcsec * base.distance_pc, 0.9 * r0)
    ratios = {**ratios, case: ratio_own}
    shifts = fit_mc.discrepancy_shifts(prog, base, full, pk, m, res.best.best.z, arrs, res.best.params, ratios)
    # the data are (as if) full x ratio_j: the fit to them with the full model is off by minus the shift
    cross = {j: {"dlog_mdot": -v["log_mdot"], "dr_out_rel": -v["r_out_au"] / r0} for j, v in shifts.items()}
    for j, v in cross.items():
        print(f"  case {j}'s axisymmetric error applied: the full model's fit off by "
              f"{v['dlog_mdot']:+.3f} dex, R_out {100 * v['dr_out_rel']:+.1f} %", flush=True)
    others = [j for j in cross if j != case]
    sig = {"log_mdot": float(np.sqrt(np.mean([cross[j]["dlog_mdot"] ** 2 for j in others]))) if others else float("nan"),
           "r_out_rel": float(np.sqrt(np.mean([cross[j]["dr_out_rel"] ** 2 for j in others]))) if others else float("nan")}
    out = dict(case=case, preset=preset, packets=int(packets), full_s=t_full, refit_s=t_refit,
               loop_residual={"dlog_mdot": cli["dlog_mdot"], "dr_out_rel": cli["dr_out_rel"]},
               thin_residual=cli["thin"], refit_from_truth=refit, refit_variants=refit_variants,
               cross_patterns=cross, sigma_cross=sig, full_flux_jy=float(full.image.sum()),
               ratio_profile={"r_au": ratio_own[0].tolist(), "ratio": ratio_own[1].tolist()})
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=["A", "C", "D", "E", "F"])
    ap.add_argument("--packets", type=int, default=100_000)
    a = ap.parse_args(argv)
    res = json.loads(OUT.read_text()) if OUT.exists() else {}
    # the other datasets' measured ratio profiles: those on file, and each case run here for the
    # cases after it (a case run before a new one gets its pattern on the next run)
    def ratio_of(k, v):
        r, q = np.array(v["ratio_profile"]["r_au"]), np.array(v["ratio_profile"]["ratio"])
        keep = r <= 0.9 * json.loads((DATA / f"case_{k}" / "truth.json").read_text())["r_out_au"]
        return r[keep], q[keep]

    ratios = {k: ratio_of(k, v) for k, v in res.items() if "ratio_profile" in v}
    for case in a.cases:
        r = run_case(case, a.packets, ratios)
        res[case] = r
        if "ratio_profile" in r:
            ratios[case] = ratio_of(case, r)
        OUT.write_text(json.dumps(res, indent=1))
        s = r["sigma_cross"]
        print(f"case {case} ({r['preset']}): log Mdot - truth: loop {r['loop_residual']['dlog_mdot']:+.3f}, "
              f"refit from the truth {r['refit_from_truth']['dlog_mdot']:+.3f} (with Hyperion's own image "
              f"{r['refit_variants']['hyperion']['dlog_mdot']:+.3f}); sigma from the other cases' errors "
              f"{s['log_mdot']:.3f} dex (loop z {r['loop_residual']['dlog_mdot'] / s['log_mdot']:+.2f}); R_out: loop "
              f"{100 * r['loop_residual']['dr_out_rel']:+.1f} %, refit {100 * r['refit_from_truth']['dr_out_rel']:+.1f} %, "
              f"sigma {100 * s['r_out_rel']:.1f} %  ({r['full_s']:.0f} + {r['refit_s']:.0f} s)", flush=True)
    plot(res)


def plot(res):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted(res)
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    x = np.arange(len(cases))
    bars = [("loop (whole command)", lambda r: r["loop_residual"]["dlog_mdot"]),
            ("refit from the truth", lambda r: r["refit_from_truth"]["dlog_mdot"]),
            ("refit from the truth, D from Hyperion's image", lambda r: r["refit_variants"]["hyperion"]["dlog_mdot"])]
    for k, (lab, get) in enumerate(bars):
        ax[0].bar(x + (k - 1) * 0.25, [get(res[c]) for c in cases], 0.25, label=lab)
    s = [res[c]["sigma_cross"]["log_mdot"] for c in cases]
    ax[0].errorbar(x, np.zeros(len(cases)), yerr=s, fmt="none", color="k", capsize=4,
                   label="sigma from the other datasets' errors")
    ax[0].axhspan(-0.15, 0.15, color="0.9", zorder=-1)
    ax[0].set_xticks(x, [f"{c}\n{res[c]['preset']}" for c in cases])
    ax[0].set_ylabel("log Mdot - truth [dex]")
    ax[0].legend(fontsize=7)
    for c in cases:
        rp = res[c]["ratio_profile"]
        ax[1].semilogx(rp["r_au"], np.array(rp["ratio"]) - 1.0, label=f"{c} ({res[c]['preset']})")
    ax[1].axhline(0, color="k", lw=0.6)
    ax[1].set_ylim(-0.4, 0.4)
    ax[1].set_xlabel("R [au]")
    ax[1].set_ylabel("axisymmetric I_Hyperion / I_sgdisc full - 1 (truth)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(FIG, dpi=110)
    print(f"wrote {OUT} and {FIG}")


if __name__ == "__main__":
    main()
