"""What to model for a scene, each choice with its reason (docs/fidelity.md).

``choose_fidelity`` makes the choices of ``sgdisc.pipeline.run`` (and of the dry run's plan,
``sgdisc.plan``): temperature model, Monte Carlo packets, dust size bins, grid cell size, image
pixel and field, imaging method (thin-disc formal solution or 3D ray trace) and observation mode.
``apply_force`` overrides them (``run(force=...)``); ``build_capped`` builds the 3D model on the
chosen grid, coarsened where it exceeds the cell limit. The Monte Carlo helpers measure the image
noise of an MC temperature (``mc_image_noise``), rescale the packets until it is below
``MC_NOISE_TARGET`` of the scene's sigma (``packets_needed``) and remove the MC noise's power from
the spiral statistic (``debiased_snr``).
"""

from __future__ import annotations

import math

import numpy as np

from .config import TEMPERATURES, _choice, _num

__all__ = ["choose_fidelity", "apply_force", "fft_even", "build_capped", "mc_image_noise", "debiased_snr",
           "packets_needed", "record_rescaled", "record_convergence", "note_diffusion", "mc_config",
           "FORCEABLE", "MC_NOISE_TARGET", "MC_MAX_PACKETS", "MC_TAU_ALL", "PUFFED_H_OVER_R", "THIN_N_SUB",
           "THIN_MAX_INCL_DEG", "SEMI_ANALYTIC_SNR_REL_ERROR"]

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


def fft_even(n):
    """The smallest even FFT-friendly size (sgdisc.observe.beam.fft_size) >= n."""
    from .observe.beam import fft_size

    n = fft_size(int(math.ceil(n)))
    while n % 2:
        n = fft_size(n + 1)
    return n


def choose_fidelity(cfg: dict, beams: dict, qmax: dict, r_edge_au: float, profile=None) -> dict:
    """What to model for this scene, each choice with its reason.

    beams: freq -> Beam (predicted for the scene's array/weighting); qmax: freq -> longest
    baseline [wavelengths]; r_edge_au: outer edge of the disc's gas (truncation); profile: the
    disc (its thickness decides whether the semi-analytic temperature is good enough).
    Returns {choice: {"value": ..., "reason": ...}} for temperature, n_photons (MC only),
    n_sizes, grid_beam_au, image, imaging and mode."""
    fid = cfg["fidelity"]
    choice = {"temperature": _temperature_choice(cfg, profile)}
    t_model = choice["temperature"]["value"]
    if t_model != "semi-analytic":  # packets (MC only)
        n_ph = int(cfg["rt"]["n_photons"])
        choice["n_photons"] = {"value": n_ph, "reason": "rt.n_photons (MC temperature error ~1 % at 1e5 packets "
                                                        "on the reference disc, docs/rt.md)"}
    choice["n_sizes"] = _sizes_choice(cfg, t_model)
    choice.update(_grid_and_image_choices(cfg, beams, qmax, r_edge_au))
    choice["imaging"] = _imaging_choice(cfg, t_model)
    mode = "uv" if fid == "max" else cfg["scene"]["mode"]
    choice["mode"] = {"value": mode, "reason": ("fidelity='max' forces interferometer mode" if fid == "max" else
                                                f"scene.mode = {mode!r}" + (" (observe's auto mode decides per frequency "
                                                                            "from the flux at the MRS baseline)" if mode == "auto" else ""))}
    return choice


def _temperature_choice(cfg, profile) -> dict:
    """The temperature model: max forces mcrt-3d; auto keeps rt.temperature unless the disc is puffed."""
    if cfg["fidelity"] == "max":
        t_model = "mcrt-3d"
        why = ("fidelity='max' forces the full chain: Monte Carlo on the full 3D density, heated by the star, the "
               "disc's own dissipation (the heating the Q = 2 solver balances) and T_irr; the absorbed energy is "
               "averaged over phi in each (r, theta) ring above tau_R = 3 (a 3D cell's T(E) is biased low by packet "
               "starvation, the ring's energy is not) and the interior below is re-solved by 3D diffusion with the "
               "arm-following heating (docs/rt.md, 'A 3D hybrid')")
        return {"value": t_model, "reason": why}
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
    return {"value": t_model, "reason": why}


def _sizes_choice(cfg, t_model) -> dict:
    """Dust size bins: one where well-mixed dust at one temperature makes them give the same image."""
    fid = cfg["fidelity"]
    n_sizes = int(cfg["dust"]["n_sizes"])
    if fid == "auto" and t_model == "semi-analytic" and not cfg["dust"]["trapping"]:
        return {"value": 1, "reason": (
            "well-mixed dust at one temperature for all sizes: the image depends only on "
            "sum_i rho_i kappa_i = rho_d <kappa>, which the mass-weighted bin opacities preserve exactly, so one "
            f"size bin gives the same image as {n_sizes}")}
    return {"value": n_sizes, "reason": ("dust.n_sizes: sizes differ in temperature or in "
                                         "spatial distribution (trapping / MC)" if fid == "auto"
                                         else "fidelity='max': dust.n_sizes as configured")}


def _grid_and_image_choices(cfg, beams, qmax, r_edge_au) -> dict:
    """grid_beam_au (cells below one beam (auto) or beam/3 (max) at the outer edge) and the image:
    pixel from the beam and, in uv mode, lambda/(2 B_max); field = 2.3 x disc radius."""
    fid = cfg["fidelity"]
    d_pc = cfg["scene"]["distance_pc"]
    bmin = min(b.bmin for b in beams.values())
    fmin = min(beams, key=lambda f: beams[f].bmin)
    beam_au = bmin * d_pc
    per_beam = 3.0 if fid == "max" else 1.0
    choice = {"grid_beam_au": {"value": beam_au * 3.0 / per_beam, "reason": (
        f"finest beam (bmin {bmin:.4g}\" at {fmin:g} GHz) = {beam_au:.3g} au at {d_pc:g} pc: cells at the outer "
        f"edge kept below {'beam/3' if fid == 'max' else 'one beam'} in r and phi (sgdisc.grid.choose_grid "
        "beam_au), on top of the default 8 cells per arm spacing in r and 12 per arm in phi")}}
    pix_beam = bmin / 5.0
    pix_uv = min(np.degrees(1.0 / (2.2 * q)) * 3600.0 for q in qmax.values())
    pix = min(pix_beam, pix_uv)
    bmaj = max(b.bmaj for b in beams.values())
    field = 2.0 * (1.15 * r_edge_au / d_pc + 2.0 * bmaj)
    npix = fft_even(field / pix)
    choice["image"] = {"value": {"pixel_arcsec": pix, "npix": npix}, "reason": (
        f"pixel = min(bmin/5 = {pix_beam:.3g}\", lambda/(2.2 B_max) = {pix_uv:.3g}\" for uv imaging); field "
        f"{npix} px = 2 x (1.15 x disc radius ({r_edge_au:.3g} au) + 2 bmaj) so that the beam-convolved disc "
        "stays inside; one camera for all frequencies")}
    return choice


def _imaging_choice(cfg, t_model) -> dict:
    """The thin-disc formal solution where it is exact enough (sgdisc.rt.thin), else the 3D ray trace."""
    fid = cfg["fidelity"]
    incl = float(cfg["scene"]["inclination_deg"])
    if fid == "auto" and t_model == "semi-analytic" and not cfg["dust"]["trapping"] and incl <= THIN_MAX_INCL_DEG:
        return {"value": "thin", "reason": (
            "semi-analytic temperature (vertically isothermal) and well-mixed dust: the thin-disc formal solution "
            "I = B(T)(1 - exp(-kappa f Sigma / cos i)) is exact face-on and needs no 3D grid; it matches the 3D "
            f"ray trace to <= 1 % in total flux (0.07 % at 220 GHz face-on) up to i = {THIN_MAX_INCL_DEG:g} deg "
            "(tests/test_rt_thin.py), ~300x faster")}
    why = ("fidelity='max': 3D ray trace" if fid == "max" else
           "3D ray trace: " + ("the temperature varies along the line of sight" if t_model != "semi-analytic"
                               else "dust sizes are not well mixed (trapping)" if cfg["dust"]["trapping"]
                               else f"inclination {incl:g} deg > {THIN_MAX_INCL_DEG:g} deg (disc thickness matters)"))
    return {"value": "ray-trace", "reason": why}


def build_capped(prof, spiral, dustp, fid, grow: float = 1.15, n_try: int = 60, **grid_kwargs):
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


def note_diffusion(fid, T):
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


def debiased_snr(sig, sig_mc, P):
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


def mc_config():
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

# ------------------------------------------------------------------ forced choices
FORCEABLE = ("temperature", "n_photons", "n_sizes", "grid_beam_au", "imaging", "mode")


def apply_force(fid: dict, force: dict, cfg: dict) -> dict:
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


# ------------------------------------------------------------------ Monte Carlo packets
def _per_tag(ratio: dict) -> dict:
    return {f"{f:g}GHz": r for f, r in ratio.items()}


def packets_needed(fid: dict, ratio: dict, rescale: bool):
    """Record the MC image noise of the first try (``ratio``: freq -> noise / sigma, from
    ``mc_image_noise``) and return the packet count auto reruns with (``None``: no rerun). The
    noise falls as N^-1/2, so N is scaled by (worst / MC_NOISE_TARGET)^2 x 1.1, capped at MC_MAX_PACKETS."""
    n_ph = int(fid["n_photons"]["value"])
    worst = max(ratio.values())
    fid["n_photons"]["mc_noise_over_sigma"] = _per_tag(ratio)
    if rescale and worst > MC_NOISE_TARGET and n_ph < MC_MAX_PACKETS:
        return int(min(MC_MAX_PACKETS, math.ceil(n_ph * (worst / MC_NOISE_TARGET) ** 2 * 1.1)))
    return None


def record_rescaled(fid: dict, n_first: int, n_new: int, worst_first: float, ratio: dict) -> None:
    """The n_photons choice after the rescaled rerun (``ratio``: the rerun's image noise / sigma)."""
    fid["n_photons"] = {"value": n_new, "first_try": n_first, "mc_noise_over_sigma": _per_tag(ratio),
                        "reason": (f"{n_first} packets left MC image noise of {worst_first:.3g} sigma (> "
                                   f"{MC_NOISE_TARGET:g}); the noise falls as N^-1/2, so N was scaled by "
                                   f"({worst_first:.3g}/{MC_NOISE_TARGET:g})^2 x 1.1" +
                                   (f", capped at {MC_MAX_PACKETS:.0e}" if n_new == MC_MAX_PACKETS else ""))}


def record_convergence(fid: dict, ratio: dict, log) -> None:
    """Whether the final MC image noise is below MC_NOISE_TARGET sigma (a warning through ``log`` if not)."""
    fid["n_photons"]["converged"] = bool(max(ratio.values()) <= MC_NOISE_TARGET)
    if not fid["n_photons"]["converged"]:
        log(f"  WARNING: Monte Carlo image noise {max(ratio.values()):.3g} sigma > {MC_NOISE_TARGET:g} sigma at "
            f"{fid['n_photons']['value']} packets: the temperatures are not converged for this scene "
            "(raise rt.n_photons; S/N_spiral is debiased for it, fluxes are not)")
    fid["n_photons"]["noise_estimate"] = ("scatter of 4 independent part runs (N/4 packets each), "
                                          "beam-convolved, rms over the emitting pixels / sigma")
