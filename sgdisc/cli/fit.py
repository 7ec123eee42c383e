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
    temperature = "thin"        # "monte-carlo": after the thin fit, the Monte Carlo outer loop at the best m
                                # (sgdisc.fit_mc: sgdisc's 3D model with Monte Carlo temperatures as a
                                # correction, refitted until log Mdot settles)
    mc_packets = 100000         # Monte Carlo packets per outer iteration
    mc_outer = 4                # most outer iterations
    mc_correction = "image"     # "image" (D in the disc frame), "t_table", "both"
    mc_tol_log_mdot = 0.01      # stop when log Mdot moves less than this [dex] (or its 1 sigma)
    mc_accretion_heating = true # the Monte Carlo heats with the solver's dissipation too (false: the star alone)
    preset_systematic = false   # refit with the other disc preset from the best fit; quote the shift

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
            "memory_budget_gb", "temperature", "mc_packets", "mc_outer", "mc_correction", "mc_tol_log_mdot",
            "mc_accretion_heating", "preset_systematic")


# what experiments/othercode_cli.py measured on data made by other codes (docs/fit.md; session 16: the
# calibration set G, H, I, J, K, the thin fits, the loops and the preset refits)
SYSTEMATICS_NOTE = ("On data from other codes (Hyperion + CASA) the thin model alone missed log Mdot by "
                    "0.003-0.18 dex, the Monte Carlo loop by 0.02-0.09 dex (its radiative transfer against the other "
                    "code's), and the preset shifted it by 0.3-1.3 dex, while R_out stayed within 3 %: fit with [fit] "
                    "temperature = \"monte-carlo\" for an error budget that includes the first, and quote the "
                    "preset's shift (preset_systematic = true) and the loop's radiative-transfer systematic "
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
            "image_rms_jy_beam": None, "image_noise": "auto", "uv_loss": "auto", "memory_budget_gb": 4.0,
            "temperature": "thin", "mc_packets": 100_000, "mc_outer": 4, "mc_correction": "image",
            "mc_tol_log_mdot": 0.01, "mc_accretion_heating": True, "preset_systematic": False}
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
    if opts["temperature"] not in ("thin", "monte-carlo"):
        raise ValueError(f"fit.temperature: must be 'thin' or 'monte-carlo', got {opts['temperature']!r}")
    for k, lo in (("mc_packets", 1000), ("mc_outer", 1)):
        if not isinstance(opts[k], int) or isinstance(opts[k], bool) or opts[k] < lo:
            raise ValueError(f"fit.{k}: must be an integer >= {lo}, got {opts[k]!r}")
    if opts["mc_correction"] not in ("image", "t_table", "both"):
        raise ValueError(f"fit.mc_correction: must be 'image', 't_table' or 'both', got {opts['mc_correction']!r}")
    t = opts["mc_tol_log_mdot"]
    if not (isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) and t >= 0):
        raise ValueError(f"fit.mc_tol_log_mdot: must be a number >= 0 [dex], got {t!r}")
    for k in ("mc_accretion_heating", "preset_systematic"):
        if not isinstance(opts[k], bool):
            raise ValueError(f"fit.{k}: must be true or false")
    if opts["temperature"] == "monte-carlo" and "log_mdot" not in opts["free"]:
        raise ValueError("fit.temperature: the Monte Carlo loop needs log_mdot in fit.free")
    if opts["temperature"] == "monte-carlo" and not opts["star"] and not opts["mc_accretion_heating"]:
        raise ValueError("fit.mc_accretion_heating: the Monte Carlo needs a source (fit.star = true, or accretion heating)")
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
    init = fit.inside_bounds(init, full, opts["free"], 0.01)  # starting values strictly inside bounded ranges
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


def monte_carlo_loop(prob, res, opts, log):
    """The Monte Carlo outer loop (sgdisc.fit_mc) at the thin fit's best m, started from it."""
    import jax

    from .. import fit_mc

    m = int(res.best.m)
    log(f"  Monte Carlo outer loop at m = {m}: {opts['mc_correction']} correction, {opts['mc_packets']} packets, "
        f"at most {opts['mc_outer']} iterations, stop below {opts['mc_tol_log_mdot']:g} dex")
    disc = fit_mc.model_discrepancy(prob.model.preset, opts["mc_correction"])
    pats = ((disc or {}).get("brightness_errors") or {}).get("patterns") or {}
    return fit_mc.fit_with_mc_correction(
        prob, m, key=jax.random.PRNGKey(opts["seed"] + 1), n_outer=opts["mc_outer"], correction=opts["mc_correction"],
        n_packets=opts["mc_packets"], initial=_only_best(res),
        full_kwargs={"accretion_heating": opts["mc_accretion_heating"]}, tol_log_mdot=opts["mc_tol_log_mdot"],
        fit_kwargs={"solver": opts["solver"], "max_steps": opts["max_steps"]},
        discrepancy_patterns={k: (v["r_au"], v["ratio"]) for k, v in pats.items()} or None, log=log)


def _only_best(res):
    from .. import fit

    return fit.FitResult(fits=[res.best], best=res.best, free=res.free, kind=res.kind, timings=res.timings)


def preset_shift(prob, best_params: dict, m: int, opts, log) -> dict:
    """Refit with the other disc preset (thin model, one start from the best fit) and return the
    shift of every free parameter: the preset as a systematic (docs/fit.md)."""
    import dataclasses

    import jax

    from .. import fit

    other = {"physical": "hall2016", "hall2016": "physical"}[prob.model.preset]
    model = dataclasses.replace(prob.model, preset=other, sky_correction=None)
    init = fit.inside_bounds({**prob.init, **{n: float(best_params[n]) for n in prob.free}}, prob.specs, prob.free,
                             1e-6)
    q = prob.with_model(model, init)
    r = fit.fit(q, m_values=(int(m),), n_starts=1, key=jax.random.PRNGKey(opts["seed"] + 2), solver=opts["solver"],
                max_steps=opts["max_steps"])
    shift = {n: float(r.best.params[n]) - float(best_params[n]) for n in prob.free}
    log(f"  preset systematic: refit with preset {other!r}: log Mdot {r.best.params['log_mdot']:.4f} "
        f"(shift {shift.get('log_mdot', float('nan')):+.3f} dex), chi2/dof {r.best.gof['chi2_reduced']:.4g}")
    return {"other_preset": other, "params": r.best.params, "shift": shift, "chi2_reduced": r.best.gof["chi2_reduced"],
            "note": "the thin model refitted with the other preset from the best fit (one start)"}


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

    mc = {}
    if opts["temperature"] == "monte-carlo":  # the loop's full model, bounded at R_out's upper bound and the largest m
        from .. import fit_mc

        mc = dict(mc_cells=fit_mc.loop_grid_cells(prob, max(opts["m"])), mc_packets=opts["mc_packets"],
                  mc_outer=opts["mc_outer"])
    plan_fit(prob.model.grid.npix, prob.model.grid.n_sub, len(prob.free), prob.n_data,  # one line over the limit
             limits=default_limits(getattr(args, "max_memory_gb", None)), **mc)
    log(f"sgdisc fit: {prob.kind} loss{'' if prob.uv_loss is None else ' (' + prob.uv_loss + ')'}, {prob.n_data} data, free {', '.join(prob.free)}, m in {opts['m']}, "
        f"{opts['n_starts']} starts, solver {opts['solver']}; model grid {prob.model.grid.npix}^2 x "
        f"{prob.model.grid.pixel_arcsec:.4g}\"")
    res = fit.fit(prob, m_values=opts["m"], n_starts=opts["n_starts"], key=jax.random.PRNGKey(opts["seed"]),
                  solver=opts["solver"], max_steps=opts["max_steps"], hessian=opts["hessian"], log=log)
    thin_res, loop, extra = res, None, {}
    if opts["temperature"] == "monte-carlo":
        t_loop = time.perf_counter()
        loop = monte_carlo_loop(prob, res, opts, log)
        res, prob = loop.fit, loop.problem
        extra["mc_loop"] = _loop_summary(loop, opts, time.perf_counter() - t_loop)
    if opts["preset_systematic"]:
        t_p = time.perf_counter()
        extra["preset_systematic"] = preset_shift(prob, res.best.params, res.best.m, opts, log)
        extra["preset_systematic"]["wall_s"] = round(time.perf_counter() - t_p, 3)
    best = res.best
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # model and residual on the observed image's grid (Jy/beam)
    t0 = time.perf_counter()
    if img is None:
        return _finish(args, res, prob, opts, None, None, t0, t_start, log, thin_res, loop, extra)
    if prob.kind == "image":
        sky = prob.sky(jax.numpy.asarray(best.best.z), float(best.m))
        model_img = np.asarray(prob.loss.model_image(sky))
    else:
        im_opts = dict(opts, free=list(opts["free"]))
        prob_img = build_problem(cfg, im_opts, img)
        p = {k: jax.numpy.asarray(v) for k, v in best.params.items()}
        mdl = prob_img.model
        if loop is not None:  # the loop's correction on the image's grid (its disc-frame D, T table)
            import dataclasses

            from ..fit_mc import DiscFrameCorrection

            c = loop.problem.model.sky_correction
            mdl = dataclasses.replace(mdl, t_table=loop.problem.model.t_table,
                                      sky_correction=None if c is None else DiscFrameCorrection(c.image, c.pixel_arcsec))
        sky = mdl.sky(p, float(best.m))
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
    return _finish(args, res, prob, opts, img, resid, t0, t_start, log, thin_res, loop, extra)


def _check_vis_frequency(freq_ghz: float, cfg: dict) -> None:
    """The visibilities' frequency must be one of the scene's (scene.freq_ghz, 0.1 %)."""
    fs = [float(f) for f in cfg["scene"]["freq_ghz"]]
    if not any(abs(freq_ghz - f) <= 1e-3 * f for f in fs):
        raise ValueError(f"scene.freq_ghz: the visibilities are at {freq_ghz:.6g} GHz, not one of the "
                         f"config's {fs}; set scene.freq_ghz = [{freq_ghz:.6g}]")


def _loop_summary(loop, opts, wall_s: float) -> dict:
    """fit.json's record of the Monte Carlo loop: every iteration, the stop, the error budget."""
    from ..fit_mc import model_discrepancy

    disc = model_discrepancy(loop.problem.model.preset, loop.correction)
    rt = None
    if loop.discrepancy_shifts:  # the radiative-transfer systematic: quoted beside the budget, not in it
        rt = {"shifts": loop.discrepancy_shifts, "rms": loop.discrepancy_sigma(),
              "note": "the last refit redone with the full model times each measured brightness error of sgdisc "
                      "against Hyperion (tests/data/othercode; sgdisc.fit_mc.discrepancy_shifts); r_out_au's rms "
                      "as a fraction of R_out"}
    if disc:
        disc = {k: v for k, v in disc.items() if k != "brightness_errors"} | {
            "brightness_errors_leave_one_out": (disc.get("brightness_errors") or {}).get("leave_one_out")}
    return {"correction": loop.correction, "n_packets": opts["mc_packets"], "converged": loop.converged,
            "stop_reason": loop.stop_reason, "history": loop.table(), "wall_s": round(wall_s, 3),
            "mc_covariance": None if loop.mc_cov is None else loop.mc_cov.tolist(),
            "model_discrepancy": disc, "rt_systematic": rt,
            "error_budget": loop.error_budget(disc["sigma"] if disc else None)}


def _finish(args, res, prob, opts, img, resid, t0, t_start, log, thin_res=None, loop=None, extra=None) -> int:
    """corner.png and fit.json, and the summary lines (fragmentation inside R_out stated)."""
    import numpy as np

    from .. import fit

    best = res.best
    thin_res = thin_res or res
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fit.corner_plot(out / "corner.png", best, prob.free, prob.specs,
                    title=f"sgdisc fit: m = {best.m}, chi2/dof = {best.gof['chi2_reduced']:.5g} (p = {best.gof['p_value']:.3g})")
    t_out = time.perf_counter() - t0
    summ = thin_res.summary()
    if loop is not None:  # the loop's last refit is the answer; the thin fit and its m profile stay beside it
        summ["thin_best"] = summ["best"]
        summ["best"] = res.best.summary()
        summ["verdict"] = res.summary()["verdict"]
    summ.update(extra or {})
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
    eb = (extra or {}).get("mc_loop", {}).get("error_budget")
    if eb:
        lm = eb.get("log_mdot")
        log(f"Monte Carlo loop ({'converged' if loop.converged else 'NOT converged'}: {loop.stop_reason}): "
            f"log Mdot = {b['params']['log_mdot']:.4f} +- {lm['total']:.3f} dex (statistical {lm['statistical']:.2g}, "
            f"Monte Carlo {lm['monte_carlo']:.2g}, loop {lm['loop']:.2g}, model {lm['model']:.2g})"
            + (f", R_out = {b['params']['r_out_au']:.4g} +- {eb['r_out_au']['total']:.2g} au" if "r_out_au" in eb else ""))
    rt = (extra or {}).get("mc_loop", {}).get("rt_systematic")
    if rt:
        lm = [v["log_mdot"] for v in rt["shifts"].values()]
        log(f"radiative-transfer systematic: the {len(lm)} measured brightness errors against another code move log "
            f"Mdot by {min(lm):+.3f} to {max(lm):+.3f} dex (rms {rt['rms']['log_mdot']:.3f}): quote it beside the error")
    ps = (extra or {}).get("preset_systematic")
    if ps:
        log(f"preset systematic: with preset {ps['other_preset']!r}, log Mdot shifts by "
            f"{ps['shift'].get('log_mdot', float('nan')):+.3f} dex: quote it beside the error")
    if not best.gof.get("acceptable", True):
        log("note: a poor fit; the +- errors are statistical only" + (" (the Monte Carlo loop's budget above adds the rest)"
                                                                       if eb else "") + ". " + SYSTEMATICS_NOTE)
    if best.disc.get("fragments_inside_r_out"):
        log(f"warning: the best-fit disc fragments inside R_out (max alpha_grav {best.disc['max_alpha_grav']:.3g} "
            "exceeds alpha_crit): a disc of the model family would not be steady there")
    maps = "model.fits, residual.fits, " if img is not None else ""
    log(f"wrote {out}/fit.json, {maps}corner.png ({summ['timings_s']['wall']:.1f} s)")
    return 0
