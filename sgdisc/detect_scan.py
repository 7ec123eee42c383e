"""The ``detect`` quantity set of ``sgdisc scan``: detectability per point of a parameter grid
(docs/detect.md, "In a scan: the detect quantity set"; "Detectability maps").

Under fidelity 'auto' the points whose scene allows it (``_detect_batched_ok``: semi-analytic
temperatures, well-mixed dust, beam mode, i <= fidelity.THIN_MAX_INCL_DEG) go through
``sgdisc.detect_map`` in batches; the others, and every point under 'run' / 'max', through
``sgdisc.pipeline.run`` one at a time. This module sits above both (it imports them; neither
imports it) and registers the set with ``sgdisc.scan`` on import (``plugins = ["sgdisc.detect_scan"]``;
``sgdisc.scan`` finds it by name as well).
"""

from __future__ import annotations

import numpy as np

from . import detect_map, pipeline
from . import scan as _scan
from .config import DEFAULT_CONFIG, validate_config
from .fidelity import SEMI_ANALYTIC_SNR_REL_ERROR, THIN_MAX_INCL_DEG

__all__ = ["DETECT_SET", "DETECT_QUANTITIES", "DETECT_OPTIONS", "DETECT_STATUS", "DETECT_PATHS", "DETECT_FIDELITIES"]

DETECT_STATUS = {0: "ok", 1: "no-disc", 2: "stage-error", 3: "not-resolved", 4: "no-solution"}
DETECT_NOT_RESOLVED = 3  # the disc has no arm/interarm contrast ring at this beam: values kept, arm check False
DETECT_NO_SOLUTION = 4  # the Q = 2 solver has no root at any radius (sgdisc.disc.solution_report)
DETECT_FIDELITIES = ("auto", "run", "max")
DETECT_PATHS = {0: "thin-batched (sgdisc.detect_map)", 1: "pipeline.run (fidelity auto)",
                2: "pipeline.run (fidelity max)"}
DETECT_OPTIONS = {"array": "C40-8", "time_s": 3600.0, "weighting": "briggs:0.5", "mode": "beam",
                  "inclination_deg": 0.0, "pa_deg": 0.0, "preset": "physical", "temperature": "semi-analytic",
                  "seed": 0, "dec_deg": -24.0, "fidelity": "auto", "pixels_per_bmin": 4.0, "n_sub": 2,
                  "arm_check": True, "batch": 1}


def _detect_check_options(opts: dict) -> dict:
    doc = {"scene": {k: opts[k] for k in ("array", "time_s", "weighting", "mode", "inclination_deg", "pa_deg",
                                          "dec_deg")},
           "disc": {"preset": opts["preset"]}, "rt": {"temperature": opts["temperature"]}, "seed": opts["seed"]}
    try:
        validate_config(doc)
    except ValueError as exc:
        sec_key, _, msg = str(exc).partition(":")
        raise ValueError(f"detect.{sec_key.split('.')[-1]}:{msg}") from None
    if opts["fidelity"] not in DETECT_FIDELITIES:
        raise ValueError(f"detect.fidelity: must be one of {list(DETECT_FIDELITIES)}, got {opts['fidelity']!r}")
    if not 1.0 <= opts["pixels_per_bmin"] <= 20.0:
        raise ValueError(f"detect.pixels_per_bmin: must lie in [1, 20], got {opts['pixels_per_bmin']!r}")
    for k, hi in (("n_sub", 8), ("batch", 4096)):
        if not 1 <= opts[k] <= hi:
            raise ValueError(f"detect.{k}: must be an integer in [1, {hi}], got {opts[k]!r}")
    return opts


def _detect_batched_ok(points, options) -> np.ndarray:
    """Points the batched thin-disc path may take: fidelity 'auto' with semi-analytic temperatures,
    well-mixed dust, beam mode and i <= THIN_MAX_INCL_DEG (the scene pipeline.run images with
    sgdisc.rt.thin as well); everything else goes through pipeline.run point by point."""
    n = len(points["mdot_msun_yr"])
    if not (options["fidelity"] == "auto" and options["temperature"] == "semi-analytic"
            and options["mode"] == "beam" and float(options["inclination_deg"]) <= THIN_MAX_INCL_DEG):
        return np.zeros(n, bool)
    return ~np.asarray(points["trapping"], bool)


def _detect_run_point(points, options, i):
    """One point through pipeline.run (fidelity 'auto' or 'max'); its observation dict and summary."""
    doc = {
        "fidelity": "max" if options["fidelity"] == "max" else "auto",
        "seed": int(options["seed"]) + int(points["index"][i]),
        "star": {"mass_msun": float(points["mstar_msun"][i])},
        "disc": {"mdot_msun_yr": float(points["mdot_msun_yr"][i]), "r_out_au": float(points["r_out_au"][i]),
                 "r_in_au": float(points["r_in_au"][i]), "t_irr_k": float(points["t_irr_k"][i]),
                 "alpha_visc": float(points["alpha_visc"][i]), "preset": options["preset"]},
        "spiral": {"m": int(points["m"][i])},
        "dust": {"a_max_um": float(points["a_max_um"][i]), "trapping": bool(points["trapping"][i])},
        "rt": {"temperature": options["temperature"]},
        "scene": {"freq_ghz": [float(points["freq_ghz"][i])], "distance_pc": float(points["distance_pc"][i]),
                  **{k: options[k] for k in ("array", "time_s", "weighting", "mode", "inclination_deg",
                                             "pa_deg", "dec_deg")}},
        "detect": {"blind": False},  # per-point blind searches are too slow for maps (a surrogate: issue 17)
    }
    s = pipeline.run(validate_config(doc), write=False, previews=False, log=None)
    return next(iter(s["observations"].values())), s


def _detect_compute(points, options):
    """The 'detect' quantity set for a chunk of points.

    fidelity 'auto': the points whose scene allows it (_detect_batched_ok) go through
    sgdisc.detect_map in batches (one solve_disc_cgs call for the chunk, then one compiled
    image + detection program per (frequency, distance, M*, image size), mapped over the discs);
    the others, and every point under 'run' / 'max', through pipeline.run one at a time.
    ``fidelity_path`` records which (DETECT_PATHS)."""
    from . import constants as const
    from .disc import solve_disc_cgs

    n = len(points["mdot_msun_yr"])
    vals = {q.name: np.full(n, q.fill_value, dtype=q.dtype) for q in DETECT_QUANTITIES}
    status = np.zeros(n, np.int32)
    model_err = np.zeros(n)  # relative model error of S/N_spiral per point (SEMI_ANALYTIC_SNR_REL_ERROR)
    f64 = lambda k: np.asarray(points[k], np.float64)  # noqa: E731
    r_in, r_out = f64("r_in_au"), f64("r_out_au")
    invalid = ~(r_out > r_in)
    prof = solve_disc_cgs(f64("mdot_msun_yr") * const.MSUN_PER_YR, f64("mstar_msun") * const.M_SUN, f64("t_irr_k"),
                          f64("alpha_visc"), r_in * const.AU, np.where(invalid, 2.0 * r_in, r_out) * const.AU,
                          preset=options["preset"])
    flags = detect_map._disc_flags(prof)
    for k in ("disc_mass_msun", "fragments", "alpha_grav_max", "irradiated_mass_fraction", "spiral_erased"):
        vals[k][:] = flags[k]
    batched = _detect_batched_ok(points, options) & ~invalid
    _batched_points(points, options, np.nonzero(batched)[0], prof, flags, vals, status, model_err)
    uv_point = _run_points(points, options, np.nonzero(~batched & ~invalid)[0], vals, status, model_err)
    _model_range(vals, model_err, uv_point, f64("freq_ghz"))
    status[invalid] = -3  # sgdisc.scan.STATUS_INVALID_INPUT: r_out <= r_in
    for q in DETECT_QUANTITIES:  # no values where the point failed (an unresolved disc is an answer: kept)
        if q.name != "fidelity_path":
            vals[q.name] = np.where((status == 0) | (status == DETECT_NOT_RESOLVED), vals[q.name], q.fill_value)
    return vals, status


def _batched_points(points, options, todo, prof, flags, vals, status, model_err) -> None:
    """The points ``todo`` through sgdisc.detect_map.detect_batch, grouped by (frequency, distance,
    M*, image grid), ``options["batch"]`` discs per call (padded: one compiled size); fills vals,
    status and model_err in place."""
    import jax

    from . import constants as const
    from .rt import Star

    f64 = lambda k: np.asarray(points[k], np.float64)  # noqa: E731
    st = DEFAULT_CONFIG["star"]
    sp = DEFAULT_CONFIG["spiral"]
    groups = {}
    for i in todo:
        if not flags["has_disc"][i]:
            status[i] = 1
            continue
        f, dpc = float(points["freq_ghz"][i]), float(points["distance_pc"][i])
        pix, npix = _detect_map_grid(f, dpc, flags["r_edge_au"][i], options)
        groups.setdefault((f, dpc, float(points["mstar_msun"][i]), pix, npix), []).append(i)
    for (f, dpc, mstar, pix, npix), idx in groups.items():
        scene = _detect_map_scene(f, dpc, pix, npix, options)
        star = Star(st["radius_rsun"] * const.R_SUN, st["teff_k"], mstar * const.M_SUN)
        G = int(options["batch"])
        for a in range(0, len(idx), G):
            part = idx[a:a + G]
            sel = np.array(part + [part[-1]] * (G - len(part)))  # padded to G: one compiled size
            sub = jax.tree_util.tree_map(lambda x: x[sel], prof)
            r = detect_map.detect_batch(
                scene, None, None, profile=sub, m=np.asarray(points["m"])[sel].astype(np.float64),
                a_au=sp["a_au"], b=sp["b"], t_irr_k=f64("t_irr_k")[sel], a_max_um=f64("a_max_um")[sel],
                star=star, amplitude=sp["amplitude"], seeds=int(options["seed"]) + np.asarray(points["index"])[sel],
                arm_check=bool(options["arm_check"]), batch_size=G if G > 1 else None)
            k = len(part)
            for q in ("snr_spiral", "p_detect_spiral", "p_detect_blind", "peak_snr", "rms_jy_beam", "flux_model_jy",
                      "flux_recovered_jy", "arm_detected", "arm_fraction"):
                vals[q][part] = r[q][:k]
            status[part] = np.where((r["status"][:k] == 0) & ~r["resolved"][:k], DETECT_NOT_RESOLVED, r["status"][:k])
            vals["fidelity_path"][part] = 0
            model_err[part] = SEMI_ANALYTIC_SNR_REL_ERROR


def _run_points(points, options, todo, vals, status, model_err) -> np.ndarray:
    """The points ``todo`` through pipeline.run one at a time (_detect_run_point); fills vals,
    status and model_err in place and returns which points were observed in uv mode."""
    from . import detect as _det

    uv_point = np.zeros(len(points["mdot_msun_yr"]), bool)  # observed in uv mode: the uv calibration
    cal_b = _det.load_calibration(mode="blind")  # read once for every point
    for i in todo:
        try:
            o, s = _detect_run_point(points, options, i)
        except ValueError as exc:
            status[i] = 1 if "no disc" in str(exc) else DETECT_NO_SOLUTION if "no solution" in str(exc) else 2
            continue
        if not o.get("resolved", True):
            status[i] = DETECT_NOT_RESOLVED
        uv_point[i] = o["mode"] == "uv"
        vals["snr_spiral"][i] = o["snr_spiral"]
        vals["p_detect_spiral"][i] = np.nan if o["p_detect_spiral"] is None else o["p_detect_spiral"]
        vals["p_detect_blind"][i] = _blind_surrogate(o, s, points, i, cal_b)
        for q in ("peak_snr", "rms_jy_beam", "flux_model_jy", "flux_recovered_jy"):
            vals[q][i] = o[q]
        vals["arm_detected"][i] = o["spiral_check_noisy"]["detected"]
        vals["arm_fraction"][i] = o["spiral_check_noisy"]["fraction"]
        vals["disc_mass_msun"][i] = s["disc"]["mass_msun"]
        vals["fragments"][i] = s["disc"]["fragments"]
        vals["fidelity_path"][i] = 2 if options["fidelity"] == "max" else 1
        rng = o.get("snr_spiral_model_range")
        model_err[i] = (rng[1] / o["snr_spiral"] - 1.0) if (rng and o["snr_spiral"] > 0) else 0.0
    return uv_point


def _blind_surrogate(o, s, points, i, cal_b) -> float:
    """p_detect_blind of a pipeline.run point: detect.blind_probability with the observation's own
    beam, distance and r_edge (beam mode only: the surrogate was calibrated there; NaN in uv mode
    or without a blind table ``cal_b``)."""
    from . import detect as _det

    if cal_b is None or o["mode"] != "beam" or not np.isfinite(o["snr_spiral"]):
        return np.nan
    bmaj, bmin = o["beam_arcsec"]
    return float(_det.blind_probability(o["snr_spiral"], float(points["freq_ghz"][i]), s["disc"]["r_edge_au"],
                                        float(points["distance_pc"][i]), float(np.sqrt(bmaj * bmin)),
                                        m=float(points["m"][i]), calibration=cal_b))


def _model_range(vals, model_err, uv_point, freq_ghz) -> None:
    """p(detected) at the ends of the S/N model range and whether the verdict survives it (in place)."""
    from . import detect as _det

    cal, cal_uv = _det.load_calibration(mode="beam"), _det.load_calibration(mode="uv")
    if cal is not None and cal_uv is not None:
        snr = vals["snr_spiral"]
        prob = lambda x: np.where(uv_point, cal_uv.probability(x, freq_ghz), cal.probability(x, freq_ghz))  # noqa: E731
        lo, hi = prob(snr * (1 - model_err)), prob(snr * (1 + model_err))
        vals["p_detect_model_lo"], vals["p_detect_model_hi"] = lo, hi
        vals["verdict_robust"] = (lo >= 0.5) == (hi >= 0.5)


_MAP_SCENES: dict = {}


def _detect_scene_kw(options):
    return dict(array=options["array"], time_s=float(options["time_s"]), pwv_mm="paper",
                dec_deg=float(options["dec_deg"]), weighting=options["weighting"],
                incl_deg=float(options["inclination_deg"]), pa_deg=float(options["pa_deg"]),
                pixels_per_bmin=float(options["pixels_per_bmin"]), n_sub=int(options["n_sub"]))


def _detect_map_grid(freq, dpc, r_edge_au, options):
    """(pixel [arcsec], npix) of the detect_map scene for a disc of edge radius r_edge."""
    kw = _detect_scene_kw(options)
    return detect_map.map_grid(freq, dpc, r_edge_au, **{k: kw[k] for k in ("array", "time_s", "pwv_mm", "dec_deg",
                                                                           "weighting", "pixels_per_bmin", "n_sub")})


def _detect_map_scene(freq, dpc, pix, npix, options):
    """Scene constants, kept per process (a few at a time: the largest hold ~100 MB)."""
    key = (freq, dpc, pix, npix, tuple(sorted(_detect_scene_kw(options).items())))
    if key not in _MAP_SCENES:
        while len(_MAP_SCENES) >= 12:
            _MAP_SCENES.pop(next(iter(_MAP_SCENES)))
        kw = {k: v for k, v in _detect_scene_kw(options).items() if k != "pixels_per_bmin"}
        _MAP_SCENES[key] = detect_map.make_map_scene(freq, dpc, pixel_arcsec=pix, npix=npix, **kw)
    return _MAP_SCENES[key]


# --------------------------------------------------------------- the set, registered
DETECT_QUANTITIES = (
    _scan.Quantity("snr_spiral", "", "float64", "matched-filter S/N of the spiral (docs/detect.md eq. 2)"),
    _scan.Quantity("p_detect_spiral", "", "float64",
                   "p(detected) of the paper-like arm check on the noisy image, calibrated on the oracle S/N_spiral "
                   "(docs/detect.md section 3)"),
    _scan.Quantity("p_detect_blind", "", "float64",
                   "the blind search's surrogate p_blind(S/N_spiral), 0 where the arms are unresolvable "
                   "(detect.blind_probability; beam mode; docs/detect.md)"),
    _scan.Quantity("p_detect_model_lo", "", "float64",
                   "p(detected) at S/N_spiral x (1 - model error): 25 % for semi-analytic temperatures (docs/fidelity.md)"),
    _scan.Quantity("p_detect_model_hi", "", "float64", "p(detected) at S/N_spiral x (1 + model error)"),
    _scan.Quantity("verdict_robust", "", "bool", "p >= 0.5 holds at both ends of the model range, or at neither"),
    _scan.Quantity("peak_snr", "", "float64", "peak / sigma of the noise-free observation"),
    _scan.Quantity("rms_jy_beam", "Jy/beam", "float64", "image noise RMS"),
    _scan.Quantity("flux_model_jy", "Jy", "float64", "model (sky) flux"),
    _scan.Quantity("flux_recovered_jy", "Jy", "float64", "flux recovered by the observation"),
    _scan.Quantity("arm_detected", "", "bool", "arm-interarm > 3 sigma over >= 1 beam in the noisy image"),
    _scan.Quantity("arm_fraction", "", "float64", "fraction of the disc's rings with arm-interarm > 3 sigma"),
    _scan.Quantity("disc_mass_msun", "Msun", "float64", "disc mass"),
    _scan.Quantity("fragments", "", "bool", "the disc fragments inside r_out"),
    _scan.Quantity("alpha_grav_max", "", "float64", "maximum over radii of alpha_grav"),
    _scan.Quantity("irradiated_mass_fraction", "", "float64",
                   "fraction of the disc mass at irradiation-dominated radii (alpha_grav = 0: no spiral)"),
    _scan.Quantity("spiral_erased", "", "bool",
                   "irradiation erases the spiral: irradiated_mass_fraction > 0.5 (docs/detect.md)"),
    _scan.Quantity("fidelity_path", "", "int32",
                   "how the point was computed: 0 thin-batched (detect_map), 1 pipeline.run auto, "
                   "2 pipeline.run max", fill=-1),
)
DETECT_SET = _scan.register_quantity_set(_scan.QuantitySet(
    name="detect",
    quantities=DETECT_QUANTITIES,
    parameters=("mdot_msun_yr", "r_out_au", "t_irr_k", "mstar_msun", "r_in_au", "alpha_visc", "m", "a_max_um",
                "trapping", "freq_ghz", "distance_pc"),
    compute=_detect_compute,
    vmappable=True,
    needs_index=True,
    status_codes=DETECT_STATUS,
    options=DETECT_OPTIONS,
    check_options=_detect_check_options,
    description="detectability per point: S/N_spiral, p(detected), arm check, peak/sigma, flux, fragmentation, "
                "spiral erased; fidelity 'auto' batches thin-disc beam-mode points (sgdisc.detect_map), "
                "others run sgdisc.pipeline.run per point",
))
