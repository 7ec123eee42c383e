"""``sgdisc fit OBS.fits --config scene.toml [--uv VIS.npz] --out fit/`` (docs/fit.md).

The config is a ``sgdisc run`` scene (its [star], [disc], [spiral], [dust], [scene] tables give the
fixed parameters and the starting point) plus an optional ``[fit]`` table:

    [fit]
    free = ["log_mdot", "r_out_au", "incl_deg", "pa_deg", "dx_arcsec", "dy_arcsec"]
    m = [2, 4, 6, 8, 10]        # candidate arm numbers (default: spiral.m)
    n_starts = 4                # optimiser starts per m
    solver = "lm"               # lm (optimistix Levenberg-Marquardt), bfgs (optimistix), lbfgs (optax)
    max_steps = 200
    hessian = "gauss-newton"    # or "exact" (jax.hessian; slow to compile)
    seed = 0                    # PRNG key of the random starts
    band_cut = 1e-3             # image loss: measured band |B~|^2 >= band_cut
    n_sub = 3                   # sub-samples per model pixel side
    r_out_max_au = 200.0        # upper bound of R_out (default 2 x disc.r_out_au)
    star = true                 # add the star of [star] as a point source
    bounds = { incl_deg = [0.0, 60.0] }   # override the bounds of any parameter
    image_rms_jy_beam = 2.0e-5  # the image's RMS where its FITS has no NOISERMS (CASA's images)
    image_noise = "auto"        # image loss noise: "thermal" (beam-shaped, the RMS), "image" (the image's
                                # own power spectrum off the source), "auto" (image for CLEANed images)
    uv_loss = "auto"            # --uv: "direct" (NUFFT at every visibility), "gridded" (the same chi^2 in
                                # O(grid): dirty image + PSF), "auto" (gridded from 1 visibility per model pixel)
    memory_budget_gb = 4.0      # image fits: an image whose fit would exceed it is cropped to the disc's
                                # field and Fourier-downsampled (>= 3 pixels per beam), else refused

Writes fit.json (best fit, 1-sigma Laplace errors and intervals, covariance, goodness of fit,
profile over m, every start with its status), model.fits and residual.fits (Jy/beam, on the
observed image's grid) and corner.png (Laplace ellipses).
"""

from __future__ import annotations

import json
import math
import pathlib
import time

FIT_KEYS = ("free", "m", "n_starts", "solver", "max_steps", "hessian", "seed", "band_cut", "n_sub",
            "r_out_max_au", "star", "bounds", "n_radii", "image_rms_jy_beam", "image_noise", "uv_loss",
            "memory_budget_gb")


# what experiments/othercode_fit.py measured on data made by other codes (docs/fit.md)
SYSTEMATICS_NOTE = ("On data from other codes (Hyperion + CASA) the temperature model and the preset shifted log Mdot "
                    "by 0.1-1.0 dex while R_out stayed within 10 %: quote log Mdot with that systematic "
                    "(docs/fit.md, 'Data sgdisc did not make').")


def add_parser(sub) -> None:
    p = sub.add_parser("fit", help="fit the self-gravitating disc model to an observed image or visibilities")
    p.add_argument("obs", nargs="?", default=None,
                   help="observed image FITS (Jy/beam: 'sgdisc run' / 'sgdisc observe', or CASA's exportfits); "
                        "optional with --uv (then no model/residual maps are written)")
    p.add_argument("--config", required=True, help="scene TOML ('sgdisc run' tables plus an optional [fit] table)")
    p.add_argument("--uv", default=None, help="visibilities: .npz (u, v [lambda], vis, sigma, freq_ghz) or .uvfits: fit in the uv plane")
    p.add_argument("--image-rms", type=float, default=None,
                   help="the image's RMS [Jy/beam] where its FITS has no NOISERMS (CASA); overrides [fit] image_rms_jy_beam")
    p.add_argument("--out", default="fit", help="output directory (default fit/)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("--max-memory-gb", type=float, default=None,
                   help="memory limit of the fit's plan [GiB] (default: half of this machine's memory)")
    p.set_defaults(func=run_fit)


def _fit_options(doc: dict, cfg: dict) -> dict:
    from ..fit import DEFAULT_SPECS, PARAM_NAMES

    f = dict(doc)
    bad = [k for k in f if k not in FIT_KEYS]
    if bad:
        raise ValueError(f"fit.{bad[0]}: unknown key (allowed in [fit]: {', '.join(FIT_KEYS)})")
    m_cfg = cfg["spiral"]["m"]
    opts = {"free": ["log_mdot", "r_out_au", "incl_deg", "pa_deg", "dx_arcsec", "dy_arcsec"],
            "m": [int(m_cfg)] if m_cfg != "auto" else [2, 4, 6, 8, 10], "n_starts": 4, "solver": "lm",
            "max_steps": 200, "hessian": "gauss-newton", "seed": 0, "band_cut": 1e-3, "n_sub": 3,
            "r_out_max_au": 2.0 * cfg["disc"]["r_out_au"], "star": True, "bounds": {}, "n_radii": 256,
            "image_rms_jy_beam": None, "image_noise": "auto", "uv_loss": "auto", "memory_budget_gb": 4.0}
    opts.update(f)
    if not isinstance(opts["free"], list) or not all(isinstance(x, str) for x in opts["free"]):
        raise ValueError("fit.free: must be a list of parameter names")
    badp = [x for x in opts["free"] if x not in PARAM_NAMES]
    if badp:
        raise ValueError(f"fit.free: unknown parameter {badp[0]!r} (choose from {', '.join(PARAM_NAMES)})")
    m = opts["m"] if isinstance(opts["m"], list) else [opts["m"]]
    if not m or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 1 for x in m):
        raise ValueError(f"fit.m: must be an integer >= 1 or a list of them, got {opts['m']!r}")
    opts["m"] = m
    for k in ("n_starts", "max_steps", "n_sub", "n_radii"):
        if not isinstance(opts[k], int) or isinstance(opts[k], bool) or opts[k] < 1:
            raise ValueError(f"fit.{k}: must be an integer >= 1, got {opts[k]!r}")
    if opts["solver"] not in ("lm", "bfgs", "lbfgs"):
        raise ValueError(f"fit.solver: must be 'lm', 'bfgs' or 'lbfgs', got {opts['solver']!r}")
    if opts["hessian"] not in ("gauss-newton", "exact"):
        raise ValueError(f"fit.hessian: must be 'gauss-newton' or 'exact', got {opts['hessian']!r}")
    if not isinstance(opts["seed"], int) or opts["seed"] < 0:
        raise ValueError(f"fit.seed: must be an integer >= 0, got {opts['seed']!r}")
    if not (isinstance(opts["band_cut"], (int, float)) and 0 < opts["band_cut"] < 1):
        raise ValueError(f"fit.band_cut: must lie in (0, 1), got {opts['band_cut']!r}")
    if not (isinstance(opts["r_out_max_au"], (int, float)) and opts["r_out_max_au"] > cfg["disc"]["r_out_au"]):
        raise ValueError(f"fit.r_out_max_au: must exceed disc.r_out_au ({cfg['disc']['r_out_au']:g}), "
                         f"got {opts['r_out_max_au']!r}")
    if not isinstance(opts["star"], bool):
        raise ValueError("fit.star: must be true or false")
    if opts["image_noise"] not in ("auto", "thermal", "image"):
        raise ValueError(f"fit.image_noise: must be 'auto', 'thermal' or 'image', got {opts['image_noise']!r}")
    if opts["uv_loss"] not in ("auto", "direct", "gridded"):
        raise ValueError(f"fit.uv_loss: must be 'auto', 'direct' or 'gridded', got {opts['uv_loss']!r}")
    b = opts["memory_budget_gb"]
    if not (isinstance(b, (int, float)) and not isinstance(b, bool) and math.isfinite(b) and b > 0):
        raise ValueError(f"fit.memory_budget_gb: must be a positive number [GiB], got {b!r}")
    r = opts["image_rms_jy_beam"]
    if r is not None and not (isinstance(r, (int, float)) and not isinstance(r, bool) and math.isfinite(r) and r > 0):
        raise ValueError(f"fit.image_rms_jy_beam: must be a positive number [Jy/beam], got {r!r}")
    if not isinstance(opts["bounds"], dict):
        raise ValueError("fit.bounds: must be a table of [lo, hi] pairs")
    for k, v in opts["bounds"].items():
        if k not in DEFAULT_SPECS:
            raise ValueError(f"fit.bounds.{k}: unknown parameter")
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and v[1] > v[0]):
            raise ValueError(f"fit.bounds.{k}: must be [lo, hi] with hi > lo, got {v!r}")
    return opts


def load_fit_config(path) -> tuple[dict, dict]:
    """(scene config validated by ``sgdisc.pipeline``, [fit] options)."""
    from .. import pipeline

    doc = pipeline.read_toml(path)
    fdoc = doc.pop("fit", {})
    if not isinstance(fdoc, dict):
        raise ValueError("fit: must be a table [fit]")
    cfg = pipeline.validate_config(doc)
    return cfg, _fit_options(fdoc, cfg)


def build_problem(cfg: dict, opts: dict, data, image_data=None):
    """The FitProblem of a scene config + [fit] options for the data (ImageData or VisData)."""
    from .. import constants as const
    from .. import fit
    from ..rt import Star

    star = (Star(cfg["star"]["radius_rsun"] * const.R_SUN, cfg["star"]["teff_k"], cfg["star"]["mass_msun"] * const.M_SUN)
            if opts["star"] else None)
    kw = dict(distance_pc=cfg["scene"]["distance_pc"], mstar_msun=cfg["star"]["mass_msun"], r_in_au=cfg["disc"]["r_in_au"],
              alpha_visc=cfg["disc"]["alpha_visc"], preset=cfg["disc"]["preset"], spiral_a_au=cfg["spiral"]["a_au"],
              spiral_b=cfg["spiral"]["b"], amplitude=cfg["spiral"]["amplitude"], star=star, n_radii=opts["n_radii"])
    model = fit.ThinDiscModel.for_data(data, r_out_max_au=opts["r_out_max_au"], n_sub=opts["n_sub"], **kw)
    specs = {"r_out_au": {"hi": float(opts["r_out_max_au"])}}
    half = 0.25 * model.grid.npix * model.grid.pixel_arcsec
    specs["dx_arcsec"] = {"lo": -half, "hi": half}
    specs["dy_arcsec"] = {"lo": -half, "hi": half}
    for k, (lo, hi) in opts["bounds"].items():
        specs[k] = {"lo": float(lo), "hi": float(hi)}
    init = {"log_mdot": math.log10(cfg["disc"]["mdot_msun_yr"]), "r_out_au": cfg["disc"]["r_out_au"],
            "t_irr_k": cfg["disc"]["t_irr_k"], "incl_deg": cfg["scene"]["inclination_deg"],
            "pa_deg": cfg["scene"]["pa_deg"], "a_max_mm": cfg["dust"]["a_max_um"] / 1000.0, "dust_to_gas": 0.01,
            "dx_arcsec": 0.0, "dy_arcsec": 0.0, "t_scale": 1.0}
    full = {**fit.DEFAULT_SPECS}
    for k, v in specs.items():
        full[k] = full[k].replace(**v)
    for k in opts["free"]:  # starting values strictly inside bounded ranges
        s = full[k]
        if s.transform != "linear":
            eps = 0.01 * (s.hi - s.lo)
            init[k] = min(max(init[k], s.lo + eps), s.hi - eps)
    noise_power = None
    if isinstance(data, fit.ImageData):
        how = opts["image_noise"]
        if how == "auto":
            how = "image" if data.mode == "uv" else "thermal"
        opts["image_noise_used"] = how
        if how == "image":  # the CLEANed image's own noise power, off a source of 1.3 R_out
            r_src = 1.3 * cfg["disc"]["r_out_au"] / cfg["scene"]["distance_pc"]
            noise_power = fit.image_noise_power_off_source(data, r_src)
    return fit.FitProblem(model, data, free=tuple(opts["free"]), init=init, specs=specs, band_cut=opts["band_cut"],
                          noise_power=noise_power, uv_loss=opts.get("uv_loss", "auto"))


def run_fit(args) -> int:
    from .common import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import numpy as np
    from astropy.io import fits as afits

    from .. import fit

    log = (lambda *a: None) if args.quiet else print
    t_start = time.perf_counter()
    cfg, opts = load_fit_config(args.config)
    if args.obs is None and args.uv is None:
        raise ValueError("obs: give an observed image FITS, or --uv VIS for a fit to visibilities")
    rms = args.image_rms if getattr(args, "image_rms", None) is not None else opts["image_rms_jy_beam"]
    if rms is not None and not (math.isfinite(rms) and rms > 0):
        raise ValueError(f"image-rms: must be a positive number [Jy/beam], got {rms!r}")
    img = fit.read_image_data(args.obs, rms_jy_beam=rms) if args.obs is not None else None
    reduced = None
    if img is not None and args.uv is None:  # the image fit's memory, before anything is compiled
        field = 2.3 * opts["r_out_max_au"] / cfg["scene"]["distance_pc"] + 0.4
        img, reduced = fit.reduce_image_to_budget(img, opts["n_sub"], len(opts["free"]), opts["memory_budget_gb"],
                                                  field)
        opts["image_reduction"] = reduced
        if reduced["cropped"] or reduced["factor"] > 1:
            log(f"  note: the image fit would need ~{reduced['bytes_before'] / 2**30:.3g} GiB > fit.memory_budget_gb = "
                f"{opts['memory_budget_gb']:g}: fitted on {reduced['npix']}^2 pixels of {reduced['pixel_arcsec']:.4g}\" "
                f"(cropped to the disc's field, downsampled x{reduced['factor']}; ~{reduced['bytes'] / 2**30:.3g} GiB)")
    if args.uv is not None:
        data = fit.read_vis_data(args.uv)
    if args.uv is not None and img is not None:
        if abs(data.freq_ghz - img.freq_ghz) > 1e-6 * img.freq_ghz:
            raise ValueError(f"uv: visibilities at {data.freq_ghz:g} GHz but the image at {img.freq_ghz:g} GHz")
        rid_img, rid_vis = fit.file_run_id(args.obs), fit.file_run_id(args.uv)
        if rid_img is not None and rid_vis is not None and rid_img != rid_vis:
            raise ValueError(f"uv: {args.uv} is from sgdisc run {rid_vis} but {args.obs} from run {rid_img} "
                             "(a file left from another run?); give the image and visibilities of one run")
    if args.uv is not None:
        _check_vis_frequency(data.freq_ghz, cfg)
    elif args.uv is None:
        data = img
        if img.mode == "uv":
            log("  note: the image is a CLEANed interferometer image; the image loss assumes beam-correlated "
                "noise and no missing short spacings (pass --uv VIS.npz for the exact likelihood)")
    prob = build_problem(cfg, opts, data)
    from ..plan import default_limits, plan_fit

    plan_fit(prob.model.grid.npix, prob.model.grid.n_sub, len(prob.free), prob.n_data,  # one line over the limit
             limits=default_limits(getattr(args, "max_memory_gb", None)))
    log(f"sgdisc fit: {prob.kind} loss{'' if prob.uv_loss is None else ' (' + prob.uv_loss + ')'}, {prob.n_data} data, free {', '.join(prob.free)}, m in {opts['m']}, "
        f"{opts['n_starts']} starts, solver {opts['solver']}; model grid {prob.model.grid.npix}^2 x "
        f"{prob.model.grid.pixel_arcsec:.4g}\"")
    res = fit.fit(prob, m_values=opts["m"], n_starts=opts["n_starts"], key=jax.random.PRNGKey(opts["seed"]),
                  solver=opts["solver"], max_steps=opts["max_steps"], hessian=opts["hessian"], log=log)
    best = res.best
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # model and residual on the observed image's grid (Jy/beam)
    t0 = time.perf_counter()
    if img is None:
        return _finish(args, res, prob, opts, None, None, t0, t_start, log)
    if prob.kind == "image":
        sky = prob.sky(jax.numpy.asarray(best.best.z), float(best.m))
        model_img = np.asarray(prob.loss.model_image(sky))
    else:
        im_opts = dict(opts, free=list(opts["free"]))
        prob_img = build_problem(cfg, im_opts, img)
        p = {k: jax.numpy.asarray(v) for k, v in best.params.items()}
        sky = prob_img.model.sky(p, float(best.m))
        model_img = np.asarray(prob_img.loss.model_image(sky))
    resid = img.image - model_img
    with afits.open(args.obs) as hd:
        hdr = next(h for h in hd if h.data is not None).header.copy()
    shape = hdr.get("NAXIS4", None)

    def put(a):
        a = np.asarray(a)
        if hdr.get("CDELT1", -1) > 0:
            a = a[:, ::-1]
        if hdr.get("CDELT2", 1) < 0:
            a = a[::-1, :]
        return a[None, None] if shape is not None else a

    h2 = hdr.copy()
    if reduced is not None and (reduced["cropped"] or reduced["factor"] > 1):  # the reduced grid's WCS
        n1, f = img.npix, reduced["factor"]
        for ax, flipped in ((1, hdr.get("CDELT1", -1) > 0), (2, hdr.get("CDELT2", 1) < 0)):
            h2[f"CDELT{ax}"] = float(hdr[f"CDELT{ax}"]) * f
            h2[f"CRPIX{ax}"] = float(n1 - n1 // 2 if flipped else n1 // 2 + 1)  # the phase centre at n1 // 2
    h2["OBJECT"] = "sgdisc fit model"
    afits.PrimaryHDU(put(model_img), header=h2).writeto(out / "model.fits", overwrite=True)
    h2["OBJECT"] = "sgdisc fit residual (data - model)"
    afits.PrimaryHDU(put(resid), header=h2).writeto(out / "residual.fits", overwrite=True)
    return _finish(args, res, prob, opts, img, resid, t0, t_start, log)


def _check_vis_frequency(freq_ghz: float, cfg: dict) -> None:
    """The visibilities' frequency must be one of the scene's (scene.freq_ghz, 0.1 %)."""
    fs = [float(f) for f in cfg["scene"]["freq_ghz"]]
    if not any(abs(freq_ghz - f) <= 1e-3 * f for f in fs):
        raise ValueError(f"scene.freq_ghz: the visibilities are at {freq_ghz:.6g} GHz, not one of the "
                         f"config's {fs}; set scene.freq_ghz = [{freq_ghz:.6g}]")


def _finish(args, res, prob, opts, img, resid, t0, t_start, log) -> int:
    """corner.png and fit.json, and the summary lines (fragmentation inside R_out stated)."""
    import numpy as np

    from .. import fit

    best = res.best
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fit.corner_plot(out / "corner.png", best, prob.free, prob.specs,
                    title=f"sgdisc fit: m = {best.m}, chi2/dof = {best.gof['chi2_reduced']:.5g} (p = {best.gof['p_value']:.3g})")
    t_out = time.perf_counter() - t0
    summ = res.summary()
    summ["timings_s"]["outputs"] = round(t_out, 3)
    summ["timings_s"]["wall"] = round(time.perf_counter() - t_start, 3)
    summ["inputs"] = {"obs": None if args.obs is None else str(args.obs), "uv": None if args.uv is None else str(args.uv),
                      "config": str(args.config), "fit_options": opts,
                      "freq_ghz": (img.freq_ghz if img is not None else prob.data.freq_ghz), "n_data": prob.n_data,
                      "image_cleaned": None if img is None else img.mode == "uv",
                      "model_grid": {"npix": prob.model.grid.npix, "pixel_arcsec": prob.model.grid.pixel_arcsec,
                                     "n_sub": prob.model.grid.n_sub},
                      "fixed": {k: v for k, v in prob.init.items() if k not in prob.free}}
    summ["residual_rms_jy_beam"] = None if resid is None else float(np.std(resid))
    summ["image_rms_jy_beam"] = None if img is None else img.rms_jy_beam
    summ["systematics"] = SYSTEMATICS_NOTE
    from ..pipeline import _json_default

    (out / "fit.json").write_text(json.dumps(summ, indent=2, default=_json_default))
    b = summ["best"]
    log(f"best m = {best.m}: " + ", ".join(f"{k} = {b['params'][k]:.5g} +- {b['errors'][k]:.2g}" for k in prob.free))
    log(f"chi2 = {best.gof['chi2']:.6g} for {best.gof['dof']} dof (reduced {best.gof['chi2_reduced']:.5g}, "
        f"z = {best.gof['z_score']:.3g}, p = {best.gof['p_value']:.3g}): {summ['verdict']}")
    if not best.gof.get("acceptable", True):
        log("note: a poor fit; the +- errors are statistical only. " + SYSTEMATICS_NOTE)
    if best.disc.get("fragments_inside_r_out"):
        log(f"warning: the best-fit disc fragments inside R_out (max alpha_grav {best.disc['max_alpha_grav']:.3g} "
            "exceeds alpha_crit): a disc of the model family would not be steady there")
    maps = "model.fits, residual.fits, " if img is not None else ""
    log(f"wrote {out}/fit.json, {maps}corner.png ({summ['timings_s']['wall']:.1f} s)")
    return 0
