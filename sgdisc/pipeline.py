"""The main job: one scene through the whole chain (``sgdisc run``; docs/detect.md).

disc (Q = 2 solver) -> 3D structure + dust -> dust temperatures -> ray-traced images (Jy/pixel)
-> synthetic ALMA observation (Jy/beam) -> detectability (S/N_spiral, p(detected), arm-interarm
check, peak/sigma, flux). Outputs in ``output.dir``: model.h5, sky_<freq>GHz.fits,
obs_<freq>GHz.fits, vis_<freq>GHz.npz (uv mode: the visibilities, for ``sgdisc fit --uv``),
preview_<freq>GHz.png and summary.json.

    from sgdisc import pipeline
    cfg = pipeline.load_config("examples/default_scene.toml")   # or pipeline.default_config()
    summary = pipeline.run(cfg, out_dir="run1")

The configuration is a nested dict (TOML tables): ``[star]``, ``[disc]``, ``[spiral]``, ``[dust]``,
``[rt]``, ``[scene]``, ``[output]`` and the top-level keys ``fidelity`` and ``seed``. Unknown keys
and bad values raise ``ValueError`` naming the key. The built-in default is the disc of Hall et
al. (2016) Fig. 6.8a (1 Msun, R = 100 au, Mdot = 2.8e-7 Msun/yr, m = 10) at 140 pc, observed at
220 and 680 GHz with C40-8 for 1 h.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import os
import pathlib
import time
import tomllib

import numpy as np

__all__ = ["DEFAULT_CONFIG", "default_config", "load_config", "validate_config", "choose_fidelity", "run",
           "PAPER_PWV_MM", "run_id", "RANGES"]

# Hall et al. 2016 ch. 7: PWV per band centre [mm] (sgdisc.observe.PAPER_BANDS); "paper" applies a band's
# value to every frequency in that ALMA band (pwv_for)
PAPER_PWV_MM = {220.0: 2.784, 345.0: 1.262, 460.0: 1.262, 680.0: 0.472}
DEFAULT_PWV_MM = 1.262  # for bands the paper did not use
MIN_FREQ_SEPARATION_GHZ = 1.0  # two scene frequencies closer than this are one observation (continuum 7.5 GHz wide)

DEFAULT_CONFIG = {
    "fidelity": "auto",
    "seed": 0,
    "star": {"mass_msun": 1.0, "radius_rsun": 2.325, "teff_k": 4350.0},
    "disc": {"mdot_msun_yr": 2.8e-7, "r_out_au": 100.0, "r_in_au": 1.0, "t_irr_k": 0.0, "preset": "physical",
             "alpha_visc": 0.01},
    "spiral": {"m": 10, "a_au": 13.5, "b": 0.38, "amplitude": "alpha"},
    "dust": {"a_max_um": 2000.0, "n_sizes": 20, "trapping": False},
    "rt": {"temperature": "semi-analytic", "n_photons": 100000},
    "scene": {"freq_ghz": [220.0, 680.0], "distance_pc": 140.0, "inclination_deg": 0.0, "pa_deg": 0.0,
              "array": "C40-8", "time_s": 3600.0, "pwv_mm": "paper", "dec_deg": -24.0,
              "weighting": "briggs:0.5", "mode": "auto", "allow_any_frequency": False, "trx": "casa6.7",
              "clean_threshold_rms": 3.0, "clean_niter": 100000, "clean_mask_arcsec": "auto",
              "deconvolver": "hogbom", "scales": [0.0, 1.0, 3.0], "cyclefactor": 1.0},
    "detect": {"blind": True, "n_null": 200, "n_real": 100},
    "output": {"dir": "sgdisc_run"},
}
TOP_LEVEL = ("fidelity", "seed")
FIDELITIES = ("auto", "max")
TEMPERATURES = ("semi-analytic", "mcrt-2d", "mcrt-3d")
MC_NOISE_TARGET = 0.2  # auto: Monte Carlo image noise below this fraction of the scene's sigma
MC_MAX_PACKETS = 1_000_000  # auto rescales no further: ~5 min of mcrt-2d on 2 cores (bright scenes stay unconverged)
MC_TAU_ALL = 3.0  # the fill-in also re-solves every cell deeper than this Rosseland depth (pole and inner edge):
#                  seed-to-seed flux scatter 3.9 % -> 0.85 % on a 30 au disc at 1e5 packets (docs/rt.md)
PUFFED_H_OVER_R = 0.3  # auto: thicker discs get Monte Carlo (mcrt-2d) temperatures
THIN_N_SUB = 3  # sub-samples per pixel side for thin-disc images
THIN_MAX_INCL_DEG = 30.0  # auto uses thin-disc images up to this inclination (docs/detect.md, fidelity)
# relative error of S/N_spiral from the semi-analytic temperature against Monte Carlo (mcrt-2d with star +
# accretion heating, diffusion fill-in, all sizes): -12 % on Hall et al. Fig. 6.8a at 220 GHz
# (experiments/fidelity_ladder.py); image fluxes 0.84-0.99 (220 GHz) and 0.75-0.95 (680 GHz) of MC on the
# paper's discs (experiments/temperature_models.py): 0.25 covers both (docs/fidelity.md, "the ladder")
SEMI_ANALYTIC_SNR_REL_ERROR = 0.25


def default_config() -> dict:
    """A deep copy of the built-in default scene (Hall et al. 2016 Fig. 6.8a)."""
    return copy.deepcopy(DEFAULT_CONFIG)


# ---------------------------------------------------------------------------- validation
def _num(where, v, *, positive=False, nonneg=False, lo=None, hi=None, integer=False):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where}: must be a number, got {v!r}")
    if integer and (not isinstance(v, int) and not float(v).is_integer()):
        raise ValueError(f"{where}: must be an integer, got {v!r}")
    v = int(v) if integer else float(v)
    if not math.isfinite(v):
        raise ValueError(f"{where}: must be finite, got {v!r}")
    if positive and not v > 0:
        raise ValueError(f"{where}: must be positive, got {v!r}")
    if nonneg and v < 0:
        raise ValueError(f"{where}: must be >= 0, got {v!r}")
    if lo is not None and v < lo:
        raise ValueError(f"{where}: must be >= {lo}, got {v!r}")
    if hi is not None and v > hi:
        raise ValueError(f"{where}: must be <= {hi}, got {v!r}")
    return v


def _choice(where, v, options):
    if not isinstance(v, str) or v not in options:
        raise ValueError(f"{where}: must be one of {list(options)}, got {v!r}")
    return v


def _bool(where, v):
    if not isinstance(v, bool):
        raise ValueError(f"{where}: must be true or false, got {v!r}")
    return v


def _str(where, v):
    if not isinstance(v, str) or not v:
        raise ValueError(f"{where}: must be a non-empty string, got {v!r}")
    return v


# Physical ranges [lo, hi] of the numeric keys (issue 14: every key bounded; the plan (sgdisc.plan) bounds
# the cost of what remains). Protostars: brown-dwarf to B-star masses, radii and T_eff; accretion rates from
# a quiescent T Tauri disc to above an FU Ori outburst; irradiation below dust sublimation (~1500 K).
RANGES = {
    ("star", "mass_msun"): (0.05, 20.0), ("star", "radius_rsun"): (0.1, 100.0), ("star", "teff_k"): (1000.0, 50000.0),
    ("disc", "mdot_msun_yr"): (1e-12, 1e-2), ("disc", "r_out_au"): (0.1, 1e4), ("disc", "r_in_au"): (0.01, 1e3),
    ("disc", "t_irr_k"): (0.0, 1500.0), ("disc", "alpha_visc"): (0.0, 1.0),
    ("spiral", "a_au"): (1e-3, 1e4), ("spiral", "b"): (1e-3, 10.0), ("spiral", "m"): (1, 100),
    ("dust", "a_max_um"): (0.1, 1e5),
    ("rt", "n_photons"): (1000, 10**10),
    # 1 pc: the nearest stars; 1e5 pc: beyond the Local Group a disc is a point at any ALMA beam
    ("scene", "distance_pc"): (1.0, 1e5),
    # 10 s: one integration; one day: the source sets below 20 deg elevation long before
    ("scene", "time_s"): (10.0, 86400.0),
    ("scene", "pa_deg"): (-360.0, 360.0),
    ("scene", "trx"): (1.0, 1e5),
}


def _ranged(section, key, v, **kw):
    lo, hi = RANGES[(section, key)]
    return _num(f"{section}.{key}", v, lo=lo, hi=hi, **kw)


def _check_value(section, key, v, cfg):
    w = f"{section}.{key}"
    if section == "star":
        return _ranged(section, key, v)
    if section == "disc":
        if key == "preset":
            return _choice(w, v, ("physical", "hall2016"))
        if (section, key) in RANGES:
            return _ranged(section, key, v)
        return _num(w, v, positive=True)
    if section == "spiral":
        if key == "m":
            if v == "auto":
                return v
            return _ranged(section, key, v, integer=True)
        if key == "amplitude":
            return _choice(w, v, ("alpha", "beta", "fixed_beta"))
        if (section, key) in RANGES:
            return _ranged(section, key, v)
        return _num(w, v, positive=True)
    if section == "dust":
        if key == "trapping":
            return _bool(w, v)
        if key == "n_sizes":
            return _num(w, v, integer=True, lo=1, hi=200)
        if (section, key) in RANGES:
            return _ranged(section, key, v)
        return _num(w, v, positive=True)
    if section == "rt":
        if key == "temperature":
            return _choice(w, v, TEMPERATURES)
        return _ranged(section, key, v, integer=True)
    if section == "scene":
        if key == "freq_ghz":
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise ValueError(f"{w}: must list at least one frequency")
            return [_num(f"{w}[{i}]", x, lo=35.0, hi=950.0) for i, x in enumerate(vals)]
        if key == "allow_any_frequency":
            return _bool(w, v)
        if key == "trx":
            if isinstance(v, str):
                return _choice(w, v, ("casa6.7", "casa4"))
            return _ranged(section, key, v)
        if key == "pwv_mm":
            if v == "paper":
                return v
            if isinstance(v, list):
                return [_num(f"{w}[{i}]", x, positive=True) for i, x in enumerate(v)]
            return _num(w, v, positive=True)
        if key == "inclination_deg":
            return _num(w, v, lo=0.0, hi=89.0)
        if key == "pa_deg":
            return _ranged(section, key, v)
        if key == "dec_deg":
            return _num(w, v, lo=-90.0, hi=90.0)
        if key in ("array", "weighting"):
            return _str(w, v)
        if key == "mode":
            return _choice(w, v, ("auto", "beam", "uv"))
        if key == "clean_threshold_rms":  # CLEAN threshold in units of the thermal RMS (sgdisc.observe.Scene)
            return _num(w, v, lo=1.0)
        if key == "clean_niter":
            return _num(w, v, integer=True, lo=1)
        if key == "clean_mask_arcsec":
            return v if v == "auto" else _num(w, v, positive=True)
        if key == "deconvolver":
            return _choice(w, v, ("hogbom", "multiscale"))
        if key == "scales":
            vals = v if isinstance(v, list) else [v]
            if not vals:
                raise ValueError(f"{w}: must list at least one scale (beam FWHMs, 0 = point)")
            return [_num(f"{w}[{i}]", x, nonneg=True) for i, x in enumerate(vals)]
        if key == "cyclefactor":
            return _num(w, v, positive=True)
        if (section, key) in RANGES:
            return _ranged(section, key, v)
        return _num(w, v, positive=True)
    if section == "detect":  # the blind search (sgdisc.blind)
        if key == "blind":
            return _bool(w, v)
        if key == "n_null":
            return _num(w, v, integer=True, lo=20, hi=100000)
        return _num(w, v, integer=True, lo=0, hi=100000)  # n_real
    if section == "output":
        return _str(w, v)
    raise ValueError(f"{w}: unknown key")  # pragma: no cover


def _keyname(k) -> str:
    """A key as a message shows it: plain if it is a name, else quoted (one line, whatever it holds)."""
    return k if isinstance(k, str) and k.replace("-", "_").isidentifier() and k.isascii() else repr(k)


def validate_config(doc: dict) -> dict:
    """Defaults filled in, every key and value checked (``ValueError`` naming ``section.key``)."""
    if not isinstance(doc, dict):
        raise ValueError("config: must be a table")
    cfg = default_config()
    for k, v in doc.items():
        if k in TOP_LEVEL:
            if k == "fidelity":
                cfg[k] = _choice("fidelity", v, FIDELITIES)
            else:
                cfg[k] = _num("seed", v, integer=True, nonneg=True, hi=2**32 - 1)
            continue
        if k not in DEFAULT_CONFIG:
            raise ValueError(f"{_keyname(k)}: unknown key (allowed: {', '.join(list(TOP_LEVEL) + [s for s in DEFAULT_CONFIG if s not in TOP_LEVEL])})")
        if not isinstance(v, dict):
            raise ValueError(f"{k}: must be a table [{k}]")
        for kk, vv in v.items():
            if kk not in DEFAULT_CONFIG[k]:
                raise ValueError(f"{k}.{_keyname(kk)}: unknown key (allowed in [{k}]: {', '.join(DEFAULT_CONFIG[k])})")
            cfg[k][kk] = _check_value(k, kk, vv, cfg)
    d = cfg["disc"]
    if d["r_out_au"] <= d["r_in_au"]:
        raise ValueError(f"disc.r_out_au: must exceed disc.r_in_au ({d['r_in_au']:g}), got {d['r_out_au']:g}")
    _check_frequencies(cfg["scene"])
    pw = cfg["scene"]["pwv_mm"]
    if isinstance(pw, list) and len(pw) != len(cfg["scene"]["freq_ghz"]):
        raise ValueError(f"scene.pwv_mm: {len(pw)} values for {len(cfg['scene']['freq_ghz'])} frequencies")
    # scene-level checks by the observe stage (array name, weighting, band range)
    for f in cfg["scene"]["freq_ghz"]:
        try:
            sc = _scene(cfg, f)
            _check_sky(sc)
        except ValueError as exc:
            msg = str(exc)
            found = [(msg.find(k), k) for k in ("array", "weighting", "dec_deg", "time_s", "pwv_mm", "freq_ghz", "trx")
                     if k in msg]
            key = min(found)[1] if found else "freq_ghz"  # the key the message names first
            raise ValueError(f"scene.{key}: {msg}") from None
    return cfg


def _check_sky(sc) -> None:
    """T_sys at the source's transit elevation: refuses an opaque atmosphere (noise.TAU_MAX) before any work."""
    from .observe import noise
    from .observe.arrays import ALMA_LATITUDE_DEG

    from .observe.atmosphere import atm_table
    from .observe.simulate import MIN_ELEVATION_DEG

    el_min = max(MIN_ELEVATION_DEG, math.degrees(math.asin(1.0 / float(atm_table()["airmass"][-1]))))
    el = 90.0 - abs(sc.dec_deg - ALMA_LATITUDE_DEG)
    if el < el_min:
        raise ValueError(f"dec_deg = {sc.dec_deg:g}: the source transits at {el:.3g} deg elevation at ALMA, below "
                         f"{el_min:.3g} deg (the lowest the noise model covers)")
    noise.system_temperature(sc.freq_ghz, sc.pwv_mm, el, sc.trx)


def _check_frequencies(sc: dict) -> None:
    """Each frequency inside an ALMA band (unless ``allow_any_frequency`` with a receiver temperature
    ``trx`` in K); no two closer than MIN_FREQ_SEPARATION_GHZ or with the same output tag f"{f:g}GHz"."""
    from .observe import noise

    freqs = sc["freq_ghz"]
    if sc["allow_any_frequency"] and isinstance(sc["trx"], str):
        raise ValueError("scene.allow_any_frequency: needs a receiver temperature scene.trx in K (the CASA tables "
                         f"{sc['trx']!r} hold ALMA's receivers only)")
    if not sc["allow_any_frequency"]:
        for i, f in enumerate(freqs):
            try:
                noise.check_in_band(f, hint="set scene.allow_any_frequency = true and scene.trx in K to observe "
                                            "anyway")
            except ValueError as exc:
                raise ValueError(f"scene.freq_ghz[{i}]: {exc}") from None
    for i, f in enumerate(freqs):
        for j in range(i):
            g = freqs[j]
            if abs(f - g) < MIN_FREQ_SEPARATION_GHZ or f"{f:g}" == f"{g:g}":
                raise ValueError(f"scene.freq_ghz: {g!r} and {f!r} GHz are the same observation (closer than "
                                 f"{MIN_FREQ_SEPARATION_GHZ:g} GHz; outputs are tagged {f:g}GHz); list each once")


def read_toml(source) -> dict:
    """The TOML document at ``source`` (a path), with clear errors for a missing file or bad TOML."""
    path = pathlib.Path(source)
    if not path.is_file():
        raise ValueError(f"config: file {str(source)!r} not found")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"config: {source}: invalid TOML ({exc})") from None


def load_config(source) -> dict:
    """Read and validate a TOML config (a path, or None for the default scene)."""
    return validate_config({} if source is None else read_toml(source))


def pwv_for(freq_ghz, pwv_mm, freqs=None) -> float:
    """PWV [mm] of one frequency from a ``scene.pwv_mm`` setting: "paper" (Hall et al. 2016's
    value per band, DEFAULT_PWV_MM elsewhere), one number, or a list matching ``freqs``."""
    if pwv_mm == "paper":  # by ALMA band: 230 GHz is observed with band 6's 2.784 mm, like 220 GHz
        from .observe.noise import alma_band

        band = alma_band(freq_ghz)
        by_band = {alma_band(f): p for f, p in PAPER_PWV_MM.items()}
        return by_band.get(band, DEFAULT_PWV_MM) if band is not None else DEFAULT_PWV_MM
    if isinstance(pwv_mm, list):
        return pwv_mm[list(freqs).index(freq_ghz)]
    return float(pwv_mm)


def _pwv(cfg, freq):
    return pwv_for(freq, cfg["scene"]["pwv_mm"], cfg["scene"]["freq_ghz"])


def _scene(cfg, freq, mode=None):
    from .observe import Scene

    s = cfg["scene"]
    return Scene(freq_ghz=freq, array=s["array"], time_s=s["time_s"], pwv_mm=_pwv(cfg, freq), dec_deg=s["dec_deg"],
                 weighting=s["weighting"], mode=mode or s["mode"], distance_pc=s["distance_pc"],
                 trx=s.get("trx", "casa6.7"), clean_threshold_rms=s.get("clean_threshold_rms", 3.0),
                 clean_niter=s.get("clean_niter", 100000),
                 clean_mask_arcsec=None if s.get("clean_mask_arcsec", "auto") == "auto" else s["clean_mask_arcsec"],
                 deconvolver=s.get("deconvolver", "hogbom"), scales=tuple(s.get("scales", (0.0, 1.0, 3.0))),
                 cyclefactor=s.get("cyclefactor", 1.0))


# ------------------------------------------------------------------------------ fidelity
def _fft_even(n):
    from .observe.beam import fft_size

    n = fft_size(int(math.ceil(n)))
    while n % 2:
        n = fft_size(n + 1)
    return n


def choose_fidelity(cfg: dict, beams: dict, qmax: dict, r_edge_au: float, profile=None) -> dict:
    """What to model for this scene, each choice with its reason.

    beams: freq -> Beam (predicted for the scene's array/weighting); qmax: freq -> longest
    baseline [wavelengths]; r_edge_au: outer edge of the disc's gas (truncation); profile: the
    disc (its thickness decides whether the semi-analytic temperature is good enough)."""
    fid = cfg["fidelity"]
    d_pc = cfg["scene"]["distance_pc"]
    choice = {}
    bmin = min(b.bmin for b in beams.values())
    fmin = min(beams, key=lambda f: beams[f].bmin)
    # temperature model
    if fid == "max":
        t_model = "mcrt-3d"
        why = ("fidelity='max' forces the full chain: Monte Carlo on the full 3D density, heated by the star, the "
               "disc's own dissipation (the heating the Q = 2 solver balances) and T_irr; the absorbed energy is "
               "averaged over phi in each (r, theta) ring above tau_R = 3 (a 3D cell's T(E) is biased low by packet "
               "starvation, the ring's energy is not) and the interior below is re-solved by 3D diffusion with the "
               "arm-following heating (docs/rt.md, 'A 3D hybrid')")
    else:
        t_model = cfg["rt"]["temperature"]
        why = (f"rt.temperature = {t_model!r} (auto keeps the configured model)")
        hr = _max_thickness(profile) if profile is not None else 0.0
        if t_model == "semi-analytic" and hr > PUFFED_H_OVER_R:
            t_model = "mcrt-2d"
            why = (f"the disc is puffed (max h_sg/R = {hr:.2f} > {PUFFED_H_OVER_R:g}): the thin, vertically isothermal "
                   "semi-analytic picture fails there (docs/rt.md, 'Temperature models compared'), so axisymmetric "
                   "Monte Carlo with the star, accretion heating and T_irr")
        elif t_model == "semi-analytic":
            why = ("semi-analytic: T^4 = T_acc^4 + (phi/2)(R*/R)^2 T_eff^4, the solver's accretion-heated midplane plus "
                   "the star's grazing-angle heating (Chiang & Goldreich 1997), floor T_irr, vertically isothermal; "
                   "its 220/680 GHz fluxes are 0.84-0.99 / 0.75-0.95 of axisymmetric Monte Carlo with star + accretion "
                   "heating on the paper's discs, spiral contrast within 0.01 (experiments/temperature_models.py); "
                   f"S/N_spiral is quoted with a +-{SEMI_ANALYTIC_SNR_REL_ERROR:.0%} model range and whether the "
                   "verdict survives it (snr_spiral_model_range, verdict_robust; experiments/fidelity_ladder.py)")
    choice["temperature"] = {"value": t_model, "reason": why}
    # packets (MC only)
    if t_model != "semi-analytic":
        n_ph = int(cfg["rt"]["n_photons"])
        choice["n_photons"] = {"value": n_ph, "reason": "rt.n_photons (MC temperature error ~1 % at 1e5 packets "
                                                        "on the reference disc, docs/rt.md)"}
    # dust sizes
    n_sizes = int(cfg["dust"]["n_sizes"])
    if fid == "auto" and t_model == "semi-analytic" and not cfg["dust"]["trapping"]:
        choice["n_sizes"] = {"value": 1, "reason": (
            "well-mixed dust at one temperature for all sizes: the image depends only on "
            "sum_i rho_i kappa_i = rho_d <kappa>, which the mass-weighted bin opacities preserve exactly, so one "
            f"size bin gives the same image as {n_sizes}")}
    else:
        choice["n_sizes"] = {"value": n_sizes, "reason": ("dust.n_sizes: sizes differ in temperature or in "
                                                          "spatial distribution (trapping / MC)" if fid == "auto"
                                                          else "fidelity='max': dust.n_sizes as configured")}
    # grid: cells below beam/2 (auto) or beam/3 (max) at the outer edge
    beam_au = bmin * d_pc
    per_beam = 3.0 if fid == "max" else 1.0
    choice["grid_beam_au"] = {"value": beam_au * 3.0 / per_beam, "reason": (
        f"finest beam (bmin {bmin:.4g}\" at {fmin:g} GHz) = {beam_au:.3g} au at {d_pc:g} pc: cells at the outer "
        f"edge kept below {'beam/3' if fid == 'max' else 'one beam'} in r and phi (sgdisc.grid.choose_grid "
        "beam_au), on top of the default 8 cells per arm spacing in r and 12 per arm in phi")}
    # image: pixel from the beam and, in uv mode, lambda/(2 B_max); field = 2.3 x disc radius
    pix_beam = bmin / 5.0
    pix_uv = min(np.degrees(1.0 / (2.2 * q)) * 3600.0 for q in qmax.values())
    pix = min(pix_beam, pix_uv)
    bmaj = max(b.bmaj for b in beams.values())
    field = 2.0 * (1.15 * r_edge_au / d_pc + 2.0 * bmaj)
    npix = _fft_even(field / pix)
    choice["image"] = {"value": {"pixel_arcsec": pix, "npix": npix}, "reason": (
        f"pixel = min(bmin/5 = {pix_beam:.3g}\", lambda/(2.2 B_max) = {pix_uv:.3g}\" for uv imaging); field "
        f"{npix} px = 2 x (1.15 x disc radius ({r_edge_au:.3g} au) + 2 bmaj) so that the beam-convolved disc "
        "stays inside; one camera for all frequencies")}
    # imaging: the thin-disc formal solution where it is exact enough (sgdisc.rt.thin)
    incl = float(cfg["scene"]["inclination_deg"])
    if fid == "auto" and t_model == "semi-analytic" and not cfg["dust"]["trapping"] and incl <= THIN_MAX_INCL_DEG:
        choice["imaging"] = {"value": "thin", "reason": (
            "semi-analytic temperature (vertically isothermal) and well-mixed dust: the thin-disc formal solution "
            "I = B(T)(1 - exp(-kappa f Sigma / cos i)) is exact face-on and needs no 3D grid; it matches the 3D "
            f"ray trace to <= 1 % in total flux (0.07 % at 220 GHz face-on) up to i = {THIN_MAX_INCL_DEG:g} deg "
            "(tests/test_rt_thin.py), ~300x faster")}
    else:
        why = ("fidelity='max': 3D ray trace" if fid == "max" else
               "3D ray trace: " + ("the temperature varies along the line of sight" if t_model != "semi-analytic"
                                   else "dust sizes are not well mixed (trapping)" if cfg["dust"]["trapping"]
                                   else f"inclination {incl:g} deg > {THIN_MAX_INCL_DEG:g} deg (disc thickness matters)"))
        choice["imaging"] = {"value": "ray-trace", "reason": why}
    mode = "uv" if fid == "max" else cfg["scene"]["mode"]
    choice["mode"] = {"value": mode, "reason": ("fidelity='max' forces interferometer mode" if fid == "max" else
                                                f"scene.mode = {mode!r}" + (" (observe's auto mode decides per frequency "
                                                                            "from the flux at the MRS baseline)" if mode == "auto" else ""))}
    return choice


def _build_capped(prof, spiral, dustp, fid, grow: float = 1.15, n_try: int = 60, **grid_kwargs):
    """The 3D model on the chosen beam grid; where that grid exceeds choose_grid's cell limit
    (e.g. max's beam/3 cells at 680 GHz and 50 pc), the coarsest step that fits: the cell size is
    raised by 15 % at a time and the choice records the cells per beam actually used."""
    from . import structure

    beam_au = float(fid["grid_beam_au"]["value"])
    for i in range(n_try):
        try:
            model = structure.build_disc_model(prof, spiral=spiral, dust=dustp, beam_au=beam_au * grow ** i,
                                               **grid_kwargs)
        except ValueError as exc:
            if "max_cells" not in str(exc) or i == n_try - 1:
                raise
            continue
        if i:
            asked = fid["grid_beam_au"]["value"]
            fid["grid_beam_au"].update(value=beam_au * grow ** i, asked=asked, reason=fid["grid_beam_au"]["reason"] + (
                f"; the grid for {asked:.3g} au exceeds choose_grid's cell limit, so the cells were coarsened to "
                f"{beam_au * grow ** i:.3g} au ({grow:g}^{i}), the finest that fits"))
        return model


def mc_image_noise(camera, rho, parts, opacities, freqs, beams, rms, pixel_arcsec, star=None):
    """Monte Carlo noise of the image from the run's independent part estimates.

    parts: (P,) + temperature shape, the temperatures of P independent part runs (each N/P packets,
    filled in on the full run's cells; ``TemperatureResult.parts``). With I_p their images, the full
    run's image noise has the per-pixel variance sum_p (I_p - I_mean)^2 / (P (P - 1)) (unbiased, P - 1
    degrees of freedom), cell-to-cell correlations of the MC error, starved cells and the
    nonlinearity of T(E) included (an independent-cell linearised estimate was 2.5-6x too small;
    docs/rt.md).
    Returns ({freq: sqrt(mean over the emitting pixels of that variance, beam-convolved) / sigma},
    d (P, n_freq, ny, nx) [Jy/pixel]) with d_p = (I_p - I_mean)/sqrt(P (P - 1)), so that
    E[sum_p d_p^T A d_p] = tr(A Cov_MC) for any A (used to debias the spiral statistic)."""
    from .observe.beam import convolve_beam
    from .rt import render_image

    imgs = np.stack([np.asarray(render_image(camera, rho, tp, opacities, freq_ghz=freqs, star=star)) for tp in parts])
    P = imgs.shape[0]
    mean = imgs.mean(0)
    dev = (imgs - mean[None]) / math.sqrt(P * (P - 1))
    out = {}
    for k, f in enumerate(freqs):
        var = sum(np.asarray(convolve_beam(dev[p, k], beams[f], pixel_arcsec)) ** 2 for p in range(P))
        emit = np.asarray(convolve_beam(mean[k], beams[f], pixel_arcsec))
        mask = emit > 0.01 * emit.max()
        out[f] = float(np.sqrt(np.mean(var[mask])) / rms[f]) if np.any(mask) else 0.0
    return out, dev


def _note_diffusion(fid, T):
    """Record what the diffusion fill-in of a Monte Carlo temperature did (fidelity choices)."""
    info = getattr(T, "diffusion", None)
    if info is None:
        return
    fid["temperature"]["diffusion"] = {
        "cells_filled": info.n_filled, "fraction_of_dust_cells": info.fraction, "picard_iterations": info.iterations,
        "heat_in_erg_s": info.heat_in, "flux_out_erg_s": info.flux_out, "wall_s": info.wall_s,
        "reason": ("optically thick cells that the Monte Carlo samples poorly (Rosseland tau from the pole > 3 and "
                   "relative error > 0.1 or < 30 packet events), and every cell deeper than tau_R = "
                   f"{MC_TAU_ALL:g} from both the pole and the inner edge, take the radiative-diffusion solution with "
                   "the other cells as boundary values (sgdisc.rt.diffusion; Min et al. 2009)")}


def _debiased_snr(sig, sig_mc, P):
    """Matched-filter S/N with the Monte Carlo noise's power removed: the template s = s_true + n_mc
    has E|s|^2 = |s_true|^2 + E|n_mc|^2 (and the same for s^T C s); sig_mc is a stack of MC-noise
    images whose summed sums estimate those expectations (one independent draw, or the scaled part
    deviations of ``mc_image_noise``); S/N = (s.s - n.n)/sqrt(sCs - nCn)."""
    from .detect import matched_filter_sums

    n1, v1 = (float(x) for x in matched_filter_sums(sig, P))
    n0 = v0 = 0.0
    for d in sig_mc:
        a, b = (float(x) for x in matched_filter_sums(d, P))
        n0, v0 = n0 + a, v0 + b
    num, var = n1 - n0, v1 - v0
    return float(num / math.sqrt(var)) if (num > 0 and var > 0) else 0.0


def _mc_config():
    """Two concurrent Monte Carlo streams on a multi-core CPU (1e6 packets of the RADMC-3D
    reference disc: 6.3 s with 2 streams vs 14.4 s with 1 on an idle 2-core machine), one elsewhere."""
    import os

    import jax

    from .rt import MCConfig

    cpu = jax.default_backend() == "cpu" and (os.cpu_count() or 1) >= 2
    return MCConfig(n_streams=2 if cpu else 1)


def _max_thickness(profile) -> float:
    """max h_sg/R over the radii where the disc has gas."""
    sig = np.asarray(profile.sigma)
    ok = sig > 0
    if not np.any(ok):
        return 0.0
    return float(np.max(np.asarray(profile.h_sg)[ok] / np.asarray(profile.r)[ok]))


# ------------------------------------------------------------------------------- outputs
def _contour_levels(peak, rms):
    """3 sigma multiples: 3, 6, 9 ... sigma (every k-th multiple so that at most 10 levels)."""
    if not (rms > 0 and peak > 3 * rms):
        return []
    n = int(peak / (3 * rms))
    step = max(1, int(math.ceil(n / 10)))
    return [3 * rms * k for k in range(1, n + 1, step)]


def _jsonable(d):
    """A copy of a (nested) dict of scalars / small arrays that json can write (None stays None)."""
    if d is None:
        return None
    if isinstance(d, dict):
        return {str(k): _jsonable(v) for k, v in d.items()}
    if isinstance(d, (list, tuple)):
        return [_jsonable(v) for v in d]
    if isinstance(d, np.ndarray):
        return d.tolist() if d.size <= 64 else f"array{list(d.shape)}"
    if isinstance(d, (np.floating, np.integer, np.bool_)):
        return d.item()
    return d


def _sigma_image(obs, r_out_arcsec: float) -> float:
    """sigma of the image actually made [Jy/beam]: the observation's ``sigma_image_jy_beam`` when the
    observe stage measured it; beam mode, the thermal RMS; else the RMS of the restored image
    outside 1.2 disc radii (and inside the inner 90 % of the field, away from the edges)."""
    v = obs.extras.get("sigma_image_jy_beam")
    if v is not None and np.isfinite(v) and v > 0:
        return float(v)
    if obs.mode == "beam":  # beam mode: the image noise is the thermal, beam-correlated noise itself
        return float(obs.rms_jy_beam)
    n = obs.image.shape[0]
    c = (n - 1) / 2.0
    y, x = np.mgrid[:n, :n]
    r = np.hypot(y - c, x - c) * obs.pixel_arcsec
    off = (r > 1.2 * r_out_arcsec) & (r < 0.45 * n * obs.pixel_arcsec)
    if off.sum() < 100:
        return float(obs.rms_jy_beam)
    return float(np.std(obs.image[off]))


def _blind(obs, sky, sky_null, scene, cov, s, r_edge_au, opts, key):
    """The blind search (sgdisc.blind) on this observation; (BlindResult, extras)."""
    from . import blind
    from .observe.simulate import make_beam_observer

    r_out = r_edge_au / s["distance_pc"]
    fwhm = float(np.sqrt(obs.beam.bmaj * obs.beam.bmin))
    kw = dict(n_null=int(opts["n_null"]), n_real=int(opts["n_real"]))
    if obs.mode == "uv":
        w = obs.extras.get("weights")
        if w is None:
            from .observe.simulate import _weights

            w = _weights(cov, scene, obs.image.shape[0], sky.pixel_arcsec)
        return blind.observer_search_uv(sky, sky_null, scene, cov, np.asarray(w), obs.extras["vis"], key,
                                        s["inclination_deg"], s["pa_deg"], r_out, fwhm, **kw)
    fn, _ = make_beam_observer(scene, sky.npix, sky.pixel_arcsec, cov)
    return blind.observer_search_beam(fn, sky.image, sky_null, obs.image, key, sky.pixel_arcsec,
                                      s["inclination_deg"], s["pa_deg"], r_out, fwhm, **kw)


def _verdict(res) -> str:
    """One line: the blind search's verdict."""
    if res is None:
        return "blind search off"
    if res.status != "ok":
        return f"{res.status} ({res.method})"
    fap = res.false_alarm_probability
    fap_s = f"< {fap:.0e}" if "gumbel-floor" in res.method else f"{fap:.2g}"  # blind.FAP_FLOOR: beyond the tail
    return (f"{'DETECTED' if res.detected else 'not detected'}: statistic {res.statistic:.3g}, FAP "
            f"{fap_s} (threshold {res.fap_threshold:g}, 3 sigma), best m = {res.best_m}; "
            f"p_detected = {res.p_detected:.2f} +- {res.p_detected_error:.2f} ({res.n_real} realisations, "
            f"{res.n_null} null)")


def _residual_map(obs, sky_null, blind_ex, scene, geom_sky):
    """Image minus the axisymmetric model, for the preview: uv mode, the dirty image of the residual
    visibilities V - V_axi (the blind search's fit); beam mode, the image minus its ring average."""
    fn = blind_ex.get("residual_fn") if blind_ex else None
    if fn is None:
        return None
    if obs.mode == "uv":
        return fn(obs.extras["vis"], obs.image.shape[0])
    return fn(obs.image)


def _preview(path, sky, obs, pixel_arcsec, rms, beam, title, residual=None, verdict=None, r_out_arcsec=None):
    """Three panels as the paper's figures would look: the sky model on an asinh stretch (spirals
    visible), the observed image with +-3 sigma_image contours, the residual map (image minus the
    axisymmetric model) with +-3 sigma contours and the blind search's verdict."""
    from matplotlib.figure import Figure  # no pyplot: the caller's matplotlib backend is left alone
    from matplotlib.patches import Ellipse

    npan = 3 if residual is not None else 2
    fig = Figure(figsize=(5.0 * npan, 4.9))
    ax = fig.subplots(1, npan)
    n_sky, n_obs = sky.shape[0], obs.shape[0]
    hs, ho = n_sky * pixel_arcsec / 2, n_obs * pixel_arcsec / 2
    zoom = min(ho, 1.25 * r_out_arcsec) if r_out_arcsec else ho
    img = sky * 1e3
    soft = max(float(np.percentile(img[img > 0], 50)) * 0.1, 1e-30) if np.any(img > 0) else 1.0
    im = ax[0].imshow(np.arcsinh(img / soft), origin="lower", extent=(hs, -hs, -hs, hs), cmap="inferno")
    cb = fig.colorbar(im, ax=ax[0], fraction=0.046)
    cb.set_label(f"asinh(I / {soft:.2g} mJy/pixel)")
    ax[0].set_title("sky model (asinh stretch)", fontsize=9)
    im = ax[1].imshow(obs * 1e3, origin="lower", extent=(ho, -ho, -ho, ho), cmap="inferno")
    fig.colorbar(im, ax=ax[1], fraction=0.046, label="observed [mJy/beam]")
    lev = _contour_levels(float(np.max(obs)), rms)
    if lev:
        ax[1].contour(obs * 1e3, levels=np.array(lev) * 1e3, colors="w", linewidths=0.4, origin="lower",
                      extent=(ho, -ho, -ho, ho))
    if rms > 0:
        ax[1].contour(obs * 1e3, levels=[-3 * rms * 1e3], colors="c", linewidths=0.5, linestyles="--",
                      origin="lower", extent=(ho, -ho, -ho, ho))
    ax[1].set_title(f"observed; contours -3σ (cyan), 3σ multiples (σ_image = {rms * 1e6:.3g} µJy/beam)", fontsize=8)
    if residual is not None:
        off = np.ones(residual.shape, bool)
        if r_out_arcsec:
            c = (residual.shape[0] - 1) / 2.0
            yy, xx = np.mgrid[:residual.shape[0], :residual.shape[1]]
            rr = np.hypot(yy - c, xx - c) * pixel_arcsec
            off = (rr > 1.2 * r_out_arcsec) & (rr < 0.45 * residual.shape[0] * pixel_arcsec)
        sr = float(np.std(residual[off])) if off.sum() > 100 else float(np.std(residual))
        vmax = float(np.max(np.abs(residual))) * 1e3 or 1.0
        im = ax[2].imshow(residual * 1e3, origin="lower", extent=(ho, -ho, -ho, ho), cmap="RdBu_r", vmin=-vmax,
                          vmax=vmax)
        fig.colorbar(im, ax=ax[2], fraction=0.046, label="residual [mJy/beam]")
        if sr > 0:
            ax[2].contour(residual * 1e3, levels=[-3 * sr * 1e3, 3 * sr * 1e3], colors=["b", "k"], linewidths=0.5,
                          origin="lower", extent=(ho, -ho, -ho, ho))
        import textwrap

        ax[2].set_title(textwrap.fill(verdict or "", 75) + "\nresidual (image - axisymmetric model), ±3σ "
                        f"(σ = {sr * 1e6:.3g} µJy/beam)", fontsize=7)
    for a in ax:
        a.set_xlabel("ΔRA [arcsec]")
        a.set_ylabel("ΔDec [arcsec]")
        a.set_xlim(zoom, -zoom)
        a.set_ylim(-zoom, zoom)
    for a in ax[1:]:
        a.add_patch(Ellipse((0.8 * zoom, -0.8 * zoom), beam.bmin, beam.bmaj, angle=-beam.bpa, color="c"))
    fig.suptitle(title + ("" if residual is not None or not verdict else f"\nblind search: {verdict}"), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)

# ----------------------------------------------------------------------------------- run
FORCEABLE = ("temperature", "n_photons", "n_sizes", "grid_beam_au", "imaging", "mode")


def _apply_force(fid: dict, force: dict, cfg: dict) -> dict:
    """Override fidelity choices (``run(force=...)``), e.g. to walk from ``auto`` to ``max`` one
    choice at a time (experiments/fidelity_ladder.py). Each forced choice says so in its reason."""
    bad = sorted(set(force) - set(FORCEABLE))
    if bad:
        raise ValueError(f"force: unknown fidelity choice(s) {bad}; forceable: {list(FORCEABLE)}")
    why = "forced by the caller (pipeline.run(force=...))"
    for k, v in force.items():
        if k == "temperature":
            _choice("force.temperature", v, TEMPERATURES)
        elif k == "imaging":
            _choice("force.imaging", v, ("thin", "ray-trace"))
        elif k == "mode":
            _choice("force.mode", v, ("auto", "beam", "uv"))
        elif k in ("n_photons", "n_sizes"):
            v = int(_num(f"force.{k}", v, positive=True, integer=True))
        else:
            v = float(_num(f"force.{k}", v, positive=True))
        fid[k] = {"value": v, "reason": why}
    t_model = fid["temperature"]["value"]
    if t_model != "semi-analytic" and fid["imaging"]["value"] == "thin" and "imaging" not in force:
        fid["imaging"] = {"value": "ray-trace", "reason": "3D ray trace: the forced Monte Carlo temperature varies "
                                                          "along the line of sight"}
    if t_model != "semi-analytic" and "n_photons" not in fid:
        fid["n_photons"] = {"value": int(cfg["rt"]["n_photons"]), "reason": "rt.n_photons"}
    if fid["imaging"]["value"] == "thin" and (t_model != "semi-analytic" or cfg["dust"]["trapping"]):
        raise ValueError("force: thin-disc images need the semi-analytic temperature and well-mixed dust")
    return fid


RUN_MARKER = ".sgdisc_run"  # written into every run directory: --overwrite replaces only such directories


def run_id(cfg: dict) -> str:
    """The run's id: sha256 of the validated config (canonical JSON) and the sgdisc version, 16 hex digits."""
    import hashlib

    from . import __version__

    text = json.dumps(cfg, sort_keys=True, default=_json_default) + "\n" + __version__
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _prepare_out(out: pathlib.Path, overwrite: bool) -> pathlib.Path:
    """Check the output directory and create the temporary sibling the run writes into."""
    import tempfile

    where = f"output.dir: {str(out)!r}"
    if out.exists() and not out.is_dir():
        raise ValueError(f"{where} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise ValueError(f"{where} is not empty (an earlier run?); pass --overwrite to replace it, or choose "
                             "another directory")
        if not ((out / RUN_MARKER).is_file() or (out / "summary.json").is_file()):
            raise ValueError(f"{where} holds files that are not an sgdisc run: not replaced even with --overwrite; "
                             "choose another directory")
    parent = out.resolve().parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        return pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.part-", dir=parent))
    except OSError as exc:
        raise ValueError(f"{where}: cannot write in {str(parent)!r} ({exc.strerror or exc})") from None


def _commit_out(tmp: pathlib.Path, out: pathlib.Path) -> None:
    """Move the finished run into place: the old directory (if any) aside, the new one in, the old one removed."""
    import shutil

    (tmp / RUN_MARKER).write_text("sgdisc run output; replaced as a whole by `sgdisc run --overwrite`\n")
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 -> a normal directory's mode
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.old-{tmp.name.rsplit('-', 1)[-1]}")
        out.rename(old)
    tmp.rename(out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def run(cfg: dict | None = None, out_dir=None, *, write=True, previews=True, log=print, stop_after=None,
        force: dict | None = None, overwrite: bool = True, limits=None, plan_only: bool = False) -> dict:
    """Run one scene through the chain; returns the summary dict (also written to summary.json).

    ``force`` overrides fidelity choices ({choice: value} for choices in ``FORCEABLE``), recorded
    as forced in ``summary["fidelity"]``; under ``fidelity="auto"`` the MC packet rescaling still
    applies unless ``n_photons`` is forced.

    ``stop_after="images"`` stops after ray tracing (nothing written) and returns the state instead:
    profile, model, fidelity, scenes, beams, freqs, images (n_freq, npix, npix) [Jy/pixel],
    pixel_arcsec, r_edge_au, timings (used by the calibration and figure scripts).

    Before any work the plan (``sgdisc.plan.plan_run``: cells, pixels, visibilities, packets, bytes,
    rough time per stage) is checked against ``limits`` (``sgdisc.plan.Limits``; default half of the
    machine's memory and 6 h) and the run refused in one line over them; ``plan_only`` returns
    {"plan": ...} without running (``sgdisc run --dry-run``). Outputs are atomic: the run writes into a
    temporary sibling of ``out_dir`` and renames it into place when complete, so a killed run leaves
    the earlier directory untouched; an existing non-empty ``out_dir`` is replaced as a whole only
    with ``overwrite`` (the CLI's ``--overwrite``) and only if it is an earlier run's. summary.json
    carries ``run_id`` (``run_id(cfg)``: config + version) and the plan."""
    from . import plan as _plan

    if stop_after not in (None, "images"):
        raise ValueError(f"stop_after must be None or 'images', got {stop_after!r}")
    cfg = validate_config(cfg if cfg is not None else {})
    pl = _plan.plan_run(cfg, limits, write=write)
    extra = {"run_id": run_id(cfg), "plan": pl.to_json()}
    if plan_only:
        return extra
    if not write or stop_after is not None:
        return _run_stages(cfg, out_dir, write=write, previews=previews, log=log, stop_after=stop_after, force=force,
                           extra=extra)
    out = pathlib.Path(out_dir if out_dir is not None else cfg["output"]["dir"])
    tmp = _prepare_out(out, overwrite)
    try:
        summary = _run_stages(cfg, tmp, write=True, previews=previews, log=log, stop_after=None, force=force,
                              extra=extra)
        _commit_out(tmp, out)
    finally:
        if tmp.exists():
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
    return summary


def _run_stages(cfg, out_dir, *, write, previews, log, stop_after, force, extra) -> dict:
    """The chain itself (``run``); writes into ``out_dir`` as it goes."""
    import jax

    from . import constants as const
    from . import detect, dust as _dust, io, rt, structure
    from .disc import disc_mass, fragmentation_radius, fragments, solution_report, solve_disc
    from .observe import SkyModel, coverage, observe, write_observation, write_sky_model
    from .observe import uv as uvm
    from .observe.beam import beam_area_pixels
    from .observe.simulate import _weights, predict_beam, predict_rms

    out = pathlib.Path(out_dir if out_dir is not None else cfg["output"]["dir"])
    if write and stop_after is None:
        out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda *a, **k: None)
    timings = {}
    t_all = time.perf_counter()

    def tick(name, t0):
        timings[name] = round(time.perf_counter() - t0, 3)
        log(f"  {name:<12s} {timings[name]:8.2f} s")

    # 1. disc
    t0 = time.perf_counter()
    d, s, st = cfg["disc"], cfg["scene"], cfg["star"]
    prof = solve_disc(d["mdot_msun_yr"], d["r_out_au"], mstar=st["mass_msun"], t_irr=d["t_irr_k"],
                      r_in=d["r_in_au"], alpha_visc=d["alpha_visc"], preset=d["preset"])
    sol = solution_report(prof)
    if not sol.ok:  # no solution anywhere, or holes inside the disc: refused (sgdisc disc shows the radii)
        raise ValueError(f"disc.mdot_msun_yr: {sol.message}")
    m_disc = float(disc_mass(prof)) / const.M_SUN
    sig = np.asarray(prof.sigma)
    if not np.any(sig > 0):
        raise ValueError("disc: the solver found no disc (Sigma = 0 everywhere) for these parameters")
    r_edge_au = float(np.asarray(prof.r)[np.nonzero(sig > 0)[0][-1]]) / const.AU
    tick("disc", t0)

    # 2. scene constants (beam per frequency) -> fidelity
    t0 = time.perf_counter()
    freqs = [float(f) for f in s["freq_ghz"]]
    scenes, covs, beams, qmax, rms_pred = {}, {}, {}, {}, {}
    for f in freqs:
        sc = _scene(cfg, f)
        cov = coverage(sc)
        w = _weights(cov, sc, 256, 0.01)
        scenes[f], covs[f] = sc, cov
        beams[f] = predict_beam(cov, w)
        rms_pred[f] = predict_rms(cov, w, sc.n_channels)
        qmax[f] = float(np.max(np.hypot(cov.u, cov.v)))
    fid = choose_fidelity(cfg, beams, qmax, r_edge_au, profile=prof)
    if force:
        fid = _apply_force(fid, dict(force), cfg)
    tick("scene", t0)

    # 3. structure
    t0 = time.perf_counter()
    m_arms = cfg["spiral"]["m"]
    spiral = structure.make_spiral_params(m=m_arms, a=cfg["spiral"]["a_au"], b=cfg["spiral"]["b"],
                                          amplitude=cfg["spiral"]["amplitude"])
    dustp = _dust.make_dust_params(a_max=cfg["dust"]["a_max_um"], n_dust=int(fid["n_sizes"]["value"]),
                                   mode="trapping" if cfg["dust"]["trapping"] else "mixed")
    thin_images = fid["imaging"]["value"] == "thin"
    if thin_images and not write:  # nothing needs the 3D grid: resolve m = 'auto' only
        if np.isnan(spiral.m):
            from .disc import mass_ratio

            spiral = dataclasses.replace(spiral, m=float(structure.arms_from_mass(float(mass_ratio(prof)))))
        model = None
    elif thin_images:  # the 3D grid only feeds model.h5: fall back to the arm-resolving grid if the beam's is too big
        try:
            model = structure.build_disc_model(prof, spiral=spiral, dust=dustp, beam_au=fid["grid_beam_au"]["value"])
        except ValueError as exc:
            if "max_cells" not in str(exc):
                raise
            model = structure.build_disc_model(prof, spiral=spiral, dust=dustp)
            fid["grid_beam_au"]["model_h5"] = ("the beam-resolving grid exceeds choose_grid's cell limit; model.h5 holds "
                                               "the default arm-resolving grid (thin-disc images do not use it)")
        spiral = model.spiral
    else:
        model = _build_capped(prof, spiral, dustp, fid)
        spiral = model.spiral
    tick("structure", t0)

    # 4. temperatures
    t0 = time.perf_counter()
    star = rt.Star(st["radius_rsun"] * const.R_SUN, st["teff_k"], st["mass_msun"] * const.M_SUN)
    t_model = fid["temperature"]["value"]
    if model is not None:
        kabs, ksca, g, lam = model.dust_opacities()
        opac = [dict(lam_um=lam, kabs=kabs[i], ksca=ksca[i], g=g[i]) for i in range(kabs.shape[0])]

    def mc_temperature(n_packets):  # star + accretion heating + T_irr, diffusion fill-in
        return rt.dust_temperature(t_model, model.grid, rho=model.rho_dust, opacities=opac, star=star,
                                   t_irr=d["t_irr_k"], n_packets=n_packets, seed=int(cfg["seed"]), profile=prof,
                                   accretion_heating=True, rho_gas=model.rho_gas, config=_mc_config(),
                                   diffusion=True, tau_all=MC_TAU_ALL)

    if model is None:
        T = None  # thin images evaluate the semi-analytic T(R) themselves
    elif t_model == "semi-analytic":
        T = rt.dust_temperature(t_model, model.grid, rho=model.rho_dust, profile=prof, t_irr=d["t_irr_k"], star=star)
    else:
        T = mc_temperature(int(fid["n_photons"]["value"]))
    temperature = None if T is None else np.asarray(T.temperature)
    _note_diffusion(fid, T)
    tick("temperature", t0)

    # 5. images (one camera for all frequencies)
    t0 = time.perf_counter()
    pix = fid["image"]["value"]["pixel_arcsec"]
    npix = fid["image"]["value"]["npix"]
    mc_noise = imgs_axi = None
    if thin_images:
        from .rt import thin

        pgrid = thin.PixelGrid(npix, pix, THIN_N_SUB)
        imgs = np.asarray(thin.thin_disc_image(
            prof, spiral, freqs, pgrid, distance_pc=s["distance_pc"], incl_deg=s["inclination_deg"],
            pa_deg=s["pa_deg"], a_max_cm=cfg["dust"]["a_max_um"] * 1e-4, dust_to_gas=dustp.dust_to_gas,
            t_irr=d["t_irr_k"], star=star))
        n_rays = npix * npix * THIN_N_SUB ** 2
    else:
        cam = rt.make_camera(model.grid, npix, pixel_arcsec=pix, distance_pc=s["distance_pc"],
                             incl_deg=s["inclination_deg"], pa_deg=s["pa_deg"])
        imgs = np.asarray(rt.render_image(cam, model.rho_dust, temperature, opac, freq_ghz=freqs, star=star))
        n_rays = cam.n_rays
        if s["inclination_deg"] > 0:  # the same disc without its spiral, for the spiral signal
            # (an inclined thick disc's near/far-side asymmetry is not a spiral; see docs/detect.md)
            axi = structure.build_disc_model(prof, model.grid, spiral=dataclasses.replace(
                spiral, amplitude="fixed_beta", beta_fixed=float("inf")), dust=dustp)
            imgs_axi = np.asarray(rt.render_image(cam, axi.rho_dust, temperature, opac, freq_ghz=freqs, star=star))
        if T.mc is not None:  # Monte Carlo noise in the image, in units of the scene's noise
            ratio, mc_noise = mc_image_noise(cam, model.rho_dust, T.parts, opac, freqs, beams, rms_pred, pix,
                                             star=star)
            n_ph = int(fid["n_photons"]["value"])
            worst = max(ratio.values())
            fid["n_photons"]["mc_noise_over_sigma"] = {f"{f:g}GHz": r for f, r in ratio.items()}
            rescale = cfg["fidelity"] == "auto" and not (force and "n_photons" in force)
            if rescale and worst > MC_NOISE_TARGET and n_ph < MC_MAX_PACKETS:
                n_new = int(min(MC_MAX_PACKETS, math.ceil(n_ph * (worst / MC_NOISE_TARGET) ** 2 * 1.1)))
                log(f"  MC image noise {worst:.3g} sigma > {MC_NOISE_TARGET:g} sigma at {n_ph} packets: rerun with {n_new}")
                T = mc_temperature(n_new)
                temperature = np.asarray(T.temperature)
                _note_diffusion(fid, T)
                imgs = np.asarray(rt.render_image(cam, model.rho_dust, temperature, opac, freq_ghz=freqs, star=star))
                ratio, mc_noise = mc_image_noise(cam, model.rho_dust, T.parts, opac, freqs, beams, rms_pred, pix,
                                                 star=star)
                fid["n_photons"] = {"value": n_new, "first_try": n_ph,
                                    "mc_noise_over_sigma": {f"{f:g}GHz": r for f, r in ratio.items()},
                                    "reason": (f"{n_ph} packets left MC image noise of {worst:.3g} sigma (> "
                                               f"{MC_NOISE_TARGET:g}); the noise falls as N^-1/2, so N was scaled by "
                                               f"({worst:.3g}/{MC_NOISE_TARGET:g})^2 x 1.1" +
                                               (f", capped at {MC_MAX_PACKETS:.0e}" if n_new == MC_MAX_PACKETS else ""))}
            fid["n_photons"]["converged"] = bool(max(ratio.values()) <= MC_NOISE_TARGET)
            if not fid["n_photons"]["converged"]:
                log(f"  WARNING: Monte Carlo image noise {max(ratio.values()):.3g} sigma > {MC_NOISE_TARGET:g} sigma at "
                    f"{fid['n_photons']['value']} packets: the temperatures are not converged for this scene "
                    "(raise rt.n_photons; S/N_spiral is debiased for it, fluxes are not)")
            fid["n_photons"]["noise_estimate"] = ("scatter of 4 independent part runs (N/4 packets each), "
                                                  "beam-convolved, rms over the emitting pixels / sigma")
    tick("images", t0)
    if stop_after == "images":
        return {"profile": prof, "model": model, "fidelity": fid, "scenes": scenes, "beams": beams, "freqs": freqs,
                "images": imgs, "pixel_arcsec": pix, "r_edge_au": r_edge_au, "timings": timings, "config": cfg,
                "star": star, "temperature": temperature}

    # 6. observations and 7. detectability
    t_obs = t_det = t_blind = 0.0
    cals = {m: detect.load_calibration(mode=m) for m in ("beam", "uv")}  # p(detected) of the observation's mode
    geom_sky = detect.disc_geometry((npix, npix), pix, s["inclination_deg"], s["pa_deg"])
    per_freq = {}
    key = jax.random.PRNGKey(int(cfg["seed"]))
    for k, f in enumerate(freqs):
        t0 = time.perf_counter()
        sky = SkyModel(imgs[k], pixel_arcsec=pix, freq_ghz=f, dec_deg=s["dec_deg"])
        mode = fid["mode"]["value"]
        kf = jax.random.fold_in(key, k)
        obs = observe(sky, scenes[f], kf, mode=mode)
        obs0 = observe(sky, scenes[f], kf, mode=obs.mode, add_noise=False)
        t_obs += time.perf_counter() - t0
        t0 = time.perf_counter()
        n_out = obs.image.shape[0]
        pb = uvm.primary_beam((npix, npix), pix, f)
        spiral_sky = sky.image if imgs_axi is None else imgs[k] - imgs_axi[k]
        sig_img = np.asarray(detect.spiral_signal(spiral_sky, geom_sky, obs.beam, pix, pb, n_out=n_out))
        P = detect.beam_noise_power((n_out, n_out), obs.beam, pix, obs.rms_jy_beam)
        snr = float(detect.matched_filter_snr(sig_img, P))
        snr_raw = snr
        if mc_noise is not None:  # remove the Monte Carlo noise's contribution to the spiral statistic
            sig_mc = np.stack([np.asarray(detect.spiral_signal(d[k], geom_sky, obs.beam, pix, pb, n_out=n_out))
                               for d in mc_noise])
            snr = _debiased_snr(sig_img, sig_mc, P)
        geom_obs = detect.disc_geometry((n_out, n_out), pix, s["inclination_deg"], s["pa_deg"])
        rings = detect.contrast_rings(sig_img, geom_obs, obs.beam, r_max=r_edge_au / s["distance_pc"])
        chk = detect.spiral_check(obs.image, rings, obs.rms_jy_beam)
        chk0 = detect.spiral_check(obs0.image, rings, obs.rms_jy_beam)
        area = beam_area_pixels(obs.beam, pix)
        axi = detect.axisymmetric_detection(obs0.image, obs.rms_jy_beam, area, obs.image)
        cal = cals[obs.mode]
        p_det = float(cal.probability(snr, f)) if cal is not None else None
        model_err = SEMI_ANALYTIC_SNR_REL_ERROR if t_model == "semi-analytic" else 0.0
        snr_range = [snr * (1 - model_err), snr * (1 + model_err)]
        p_range = [float(cal.probability(x, f)) for x in snr_range] if cal is not None else None
        t_det += time.perf_counter() - t0
        t0 = time.perf_counter()
        sky_null = (imgs_axi[k] if imgs_axi is not None  # the spiral-free sky of the blind search's null
                    else np.asarray(detect.azimuthal_average(imgs[k], geom_sky)))
        blind_res, blind_ex = (_blind(obs, sky, sky_null, scenes[f], covs[f], s, r_edge_au, cfg["detect"],
                                      jax.random.fold_in(kf, 1)) if cfg["detect"]["blind"] else (None, {}))
        sigma_img = _sigma_image(obs, r_edge_au / s["distance_pc"])
        t_blind += time.perf_counter() - t0
        tag = f"{f:g}GHz"
        per_freq[tag] = {
            "freq_ghz": f, "mode": obs.mode, "mode_reason": obs.mode_reason,
            "beam_arcsec": [obs.beam.bmaj, obs.beam.bmin], "beam_pa_deg": obs.beam.bpa,
            "rms_jy_beam": obs.rms_jy_beam, "pwv_mm": scenes[f].pwv_mm,
            "flux_model_jy": obs.flux_model_jy, "flux_recovered_jy": obs.flux_recovered_jy,
            "peak_snr": axi["peak_snr"], "peak_jy_beam": axi["peak_jy_beam"], "disc_detected": axi["detected"],
            "snr_spiral": snr, "p_detect_spiral": p_det,
            "snr_spiral_note": ("oracle upper bound: an analysis that knew the spiral's shape (the true spiral as "
                                "matched filter, thermal noise); 'blind' is what an observer could claim"),
            "sigma_thermal_jy_beam": float(obs.extras.get("sigma_thermal_jy_beam", obs.rms_jy_beam)),
            "sigma_image_jy_beam": sigma_img,
            "clean": _jsonable(obs.extras.get("clean")),
            "blind": None if blind_res is None else blind_res.to_json(),
            "snr_spiral_model_range": snr_range, "p_detect_spiral_model_range": p_range,
            "verdict_robust": (None if p_range is None else bool((p_range[0] >= 0.5) == (p_range[1] >= 0.5))),
            "snr_spiral_raw": snr_raw, "snr_spiral_mc_debiased": mc_noise is not None,
            "calibration": (f"{obs.mode} mode" + (f", {cal.band_for(f):g} GHz table" if cal.bands else "")
                            + f": {cal.source}" if cal is not None
                            else f"none for {obs.mode} mode: run experiments/detect_calibration.py --mode {obs.mode}"),
            "resolved": bool(chk["resolved"]), "spiral_status": chk["status"],
            "spiral_check_noisy": {"detected": bool(chk["detected"]), "fraction": float(chk["fraction"]),
                                   "run_arcsec": float(chk["run_arcsec"])},
            "spiral_check_noiseless": {"detected": bool(chk0["detected"]), "fraction": float(chk0["fraction"]),
                                       "run_arcsec": float(chk0["run_arcsec"])},
        }
        if write:
            write_sky_model(out / f"sky_{tag}.fits", sky, object_name="sgdisc run")
            write_observation(out / f"obs_{tag}.fits", obs, run_id=(extra or {}).get("run_id"))
            if obs.mode == "uv":  # the visibilities, for `sgdisc fit --uv`
                from . import fit as _fit

                _fit.write_vis_data(out / f"vis_{tag}.npz", _fit.vis_data_from_observation(obs),
                                 run_id=(extra or {}).get("run_id"))
                from .observe import uvfits as _uvfits  # the same visibilities as UVFITS (CASA, pyuvdata)

                _uvfits.write_uvfits(out / f"vis_{tag}.uvfits", _uvfits.from_observation(obs, object_name="sgdisc run"))
                if (extra or {}).get("run_id"):  # the run id, as in the image (sgdisc fit checks they match)
                    from astropy.io import fits as _afits

                    _afits.setval(out / f"vis_{tag}.uvfits", "SGRUNID", value=str(extra["run_id"]),
                                  comment="sgdisc run id (config + version hash)")
            if previews:
                resid = _residual_map(obs, sky_null, blind_ex, scenes[f], geom_sky)
                _preview(out / f"preview_{tag}.png", sky.image, obs.image, pix, sigma_img, obs.beam,
                         f"{f:g} GHz, {s['array']}, {s['time_s'] / 3600:g} h, {s['distance_pc']:g} pc; "
                         f"Mdot = {d['mdot_msun_yr']:.3g} Msun/yr, R = {d['r_out_au']:g} au; oracle S/N_spiral = "
                         f"{snr:.3g}" + (f", p = {p_det:.2f}" if p_det is not None else ""),
                         residual=resid, verdict=_verdict(blind_res), r_out_arcsec=r_edge_au / s["distance_pc"])
        log(f"  {tag}: {obs.mode} mode, beam {obs.beam.bmaj:.3g}\"x{obs.beam.bmin:.3g}\", rms {obs.rms_jy_beam * 1e6:.3g} uJy/beam, "
            f"peak/sigma {axi['peak_snr']:.3g}, S/N_spiral {snr:.3g}, arm check "
            f"{'not resolved' if not chk['resolved'] else 'yes' if chk['detected'] else 'no'}"
            f" (fraction {float(chk['fraction']):.2f})"
            + ("" if p_range is None or model_err == 0 else
               f", p {p_det:.2f} (model range {p_range[0]:.2f}-{p_range[1]:.2f})"))
        if blind_res is not None:
            log(f"  {tag}: blind search: {_verdict(blind_res)}")
    timings["observe"] = round(t_obs, 3)
    timings["detect"] = round(t_det, 3)
    timings["blind"] = round(t_blind, 3)
    t0 = time.perf_counter()
    if write:
        io.write_model(model, out / "model.h5")
        import h5py

        with h5py.File(out / "model.h5", "a") as h:
            ds = h.create_dataset("temperature", data=temperature[:1] if np.allclose(temperature, temperature[:1]) else temperature)
            ds.attrs["units"] = "K"
            ds.attrs["model"] = t_model
    timings["write"] = round(time.perf_counter() - t0, 3)
    timings["total"] = round(time.perf_counter() - t_all, 3)
    frag = bool(np.asarray(fragments(prof)))
    summary = {
        "config": cfg,
        "disc": {"mass_msun": m_disc, "q": m_disc / st["mass_msun"], "fragments": frag,
                 "r_frag_au": float(fragmentation_radius(prof)) / const.AU if frag else None,
                 "r_edge_au": r_edge_au},
        "structure": ({"grid_shape": list(model.grid.shape), "n_dust": model.n_dust, "m": int(model.spiral.m),
                       "mass_gas_rel_error": model.info.get("mass_gas_rel_error")} if model is not None else
                      {"grid_shape": None, "n_dust": 1, "m": int(spiral.m), "mass_gas_rel_error": None}),
        "image": {"npix": npix, "pixel_arcsec": pix, "n_rays": n_rays, "method": fid["imaging"]["value"]},
        "fidelity": {"level": cfg["fidelity"], "choices": fid},
        "observations": per_freq,
        "timings_s": timings,
    }
    summary.update(extra or {})  # run_id and plan (run)
    if write:
        (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    return summary


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    return str(o)


# --------------------------------------------------------------------- scan quantity set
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
    s = run(validate_config(doc), write=False, previews=False, log=None)
    return next(iter(s["observations"].values())), s


def _detect_compute(points, options):
    """The 'detect' quantity set for a chunk of points.

    fidelity 'auto': the points whose scene allows it (_detect_batched_ok) go through
    sgdisc.detect_map in batches (one solve_disc_cgs call for the chunk, then one compiled
    image + detection program per (frequency, distance, M*, image size), mapped over the discs);
    the others, and every point under 'run' / 'max', through pipeline.run one at a time.
    ``fidelity_path`` records which (DETECT_PATHS)."""
    import jax

    from . import constants as const
    from . import detect_map
    from .disc import solve_disc_cgs
    from .rt import Star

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
    st = DEFAULT_CONFIG["star"]
    sp = DEFAULT_CONFIG["spiral"]
    groups = {}
    for i in np.nonzero(batched)[0]:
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
            for q in ("snr_spiral", "p_detect_spiral", "peak_snr", "rms_jy_beam", "flux_model_jy",
                      "flux_recovered_jy", "arm_detected", "arm_fraction"):
                vals[q][part] = r[q][:k]
            status[part] = np.where((r["status"][:k] == 0) & ~r["resolved"][:k], DETECT_NOT_RESOLVED, r["status"][:k])
            vals["fidelity_path"][part] = 0
            model_err[part] = SEMI_ANALYTIC_SNR_REL_ERROR
    uv_point = np.zeros(n, bool)  # observed in uv mode (pipeline.run points): the uv calibration
    for i in np.nonzero(~batched & ~invalid)[0]:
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
        for q in ("peak_snr", "rms_jy_beam", "flux_model_jy", "flux_recovered_jy"):
            vals[q][i] = o[q]
        vals["arm_detected"][i] = o["spiral_check_noisy"]["detected"]
        vals["arm_fraction"][i] = o["spiral_check_noisy"]["fraction"]
        vals["disc_mass_msun"][i] = s["disc"]["mass_msun"]
        vals["fragments"][i] = s["disc"]["fragments"]
        vals["fidelity_path"][i] = 2 if options["fidelity"] == "max" else 1
        rng = o.get("snr_spiral_model_range")
        model_err[i] = (rng[1] / o["snr_spiral"] - 1.0) if (rng and o["snr_spiral"] > 0) else 0.0
    from . import detect as _det

    cal, cal_uv = _det.load_calibration(mode="beam"), _det.load_calibration(mode="uv")
    if cal is not None and cal_uv is not None:
        snr = vals["snr_spiral"]
        fq = f64("freq_ghz")
        prob = lambda x: np.where(uv_point, cal_uv.probability(x, fq), cal.probability(x, fq))  # noqa: E731
        lo, hi = prob(snr * (1 - model_err)), prob(snr * (1 + model_err))
        vals["p_detect_model_lo"], vals["p_detect_model_hi"] = lo, hi
        vals["verdict_robust"] = (lo >= 0.5) == (hi >= 0.5)
    status[invalid] = -3  # sgdisc.scan.STATUS_INVALID_INPUT: r_out <= r_in
    for q in DETECT_QUANTITIES:  # no values where the point failed (an unresolved disc is an answer: kept)
        if q.name != "fidelity_path":
            vals[q.name] = np.where((status == 0) | (status == DETECT_NOT_RESOLVED), vals[q.name], q.fill_value)
    return vals, status


_MAP_SCENES: dict = {}


def _detect_scene_kw(options):
    return dict(array=options["array"], time_s=float(options["time_s"]), pwv_mm="paper",
                dec_deg=float(options["dec_deg"]), weighting=options["weighting"],
                incl_deg=float(options["inclination_deg"]), pa_deg=float(options["pa_deg"]),
                pixels_per_bmin=float(options["pixels_per_bmin"]), n_sub=int(options["n_sub"]))


def _detect_map_grid(freq, dpc, r_edge_au, options):
    """(pixel [arcsec], npix) of the detect_map scene for a disc of edge radius r_edge."""
    from . import detect_map

    kw = _detect_scene_kw(options)
    return detect_map.map_grid(freq, dpc, r_edge_au, **{k: kw[k] for k in ("array", "time_s", "pwv_mm", "dec_deg",
                                                                           "weighting", "pixels_per_bmin", "n_sub")})


def _detect_map_scene(freq, dpc, pix, npix, options):
    """Scene constants, kept per process (a few at a time: the largest hold ~100 MB)."""
    from . import detect_map

    key = (freq, dpc, pix, npix, tuple(sorted(_detect_scene_kw(options).items())))
    if key not in _MAP_SCENES:
        while len(_MAP_SCENES) >= 12:
            _MAP_SCENES.pop(next(iter(_MAP_SCENES)))
        kw = {k: v for k, v in _detect_scene_kw(options).items() if k != "pixels_per_bmin"}
        _MAP_SCENES[key] = detect_map.make_map_scene(freq, dpc, pixel_arcsec=pix, npix=npix, **kw)
    return _MAP_SCENES[key]


try:  # register with the scan stage (sgdisc.scan) when it is there
    from . import scan as _scan

    DETECT_QUANTITIES = (
        _scan.Quantity("snr_spiral", "", "float64", "matched-filter S/N of the spiral (docs/detect.md eq. 2)"),
        _scan.Quantity("p_detect_spiral", "", "float64", "detection probability from the stored calibration"),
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
except (ImportError, AttributeError, TypeError):  # pragma: no cover - scan stage absent or its API changed
    DETECT_QUANTITIES = ()
    DETECT_SET = None
