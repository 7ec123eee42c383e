"""The observing side of ``sgdisc run`` (sgdisc.pipeline), one frequency at a time: the synthetic
ALMA observation (sgdisc.observe; noisy and noise-free), the detectability measures (sgdisc.detect:
S/N_spiral with its model range and p(detected), the arm-interarm check, peak/sigma), the blind
search (sgdisc.blind) and the per-frequency entry of summary.json (docs/detect.md).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from . import fidelity
from .fidelity import SEMI_ANALYTIC_SNR_REL_ERROR

__all__ = ["FrequencyResult", "observe_frequency", "verdict_line", "log_line"]


@dataclasses.dataclass(frozen=True)
class FrequencyResult:
    """One frequency's observation: ``sky`` (SkyModel), ``obs`` (Observation, noisy), ``sky_null``
    (the spiral-free sky of the blind search's null), ``blind`` (BlindResult or None) and its extras,
    ``entry`` (the summary.json entry), ``sigma_image`` [Jy/beam], and ``seconds``: wall time of
    the observe, detect and blind steps."""

    tag: str
    sky: object
    obs: object
    sky_null: np.ndarray
    blind: object
    blind_extras: dict
    entry: dict
    sigma_image: float
    seconds: dict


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


def verdict_line(res) -> str:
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


def _spiral_measures(sky_img, sky_free, obs, obs0, mc_noise, k, geom_sky, pix, npix, f, s, r_edge_au):
    """S/N_spiral (MC-debiased where the temperature is Monte Carlo), the arm check on the noisy and
    the noise-free image, and the axisymmetric detection (docs/detect.md sections 1, 2 and 4)."""
    from . import detect
    from .observe import uv as uvm
    from .observe.beam import beam_area_pixels

    n_out = obs.image.shape[0]
    pb = uvm.primary_beam((npix, npix), pix, f)
    sig_img = np.asarray(detect.spiral_signal(sky_img, geom_sky, obs.beam, pix, pb, n_out=n_out,
                                              spiral_free=sky_free))
    P = detect.beam_noise_power((n_out, n_out), obs.beam, pix, obs.rms_jy_beam)
    snr = float(detect.matched_filter_snr(sig_img, P))
    snr_raw = snr
    if mc_noise is not None:  # remove the Monte Carlo noise's contribution to the spiral statistic
        sig_mc = np.stack([np.asarray(detect.spiral_signal(d[k], geom_sky, obs.beam, pix, pb, n_out=n_out))
                           for d in mc_noise])
        snr = fidelity.debiased_snr(sig_img, sig_mc, P)
    geom_obs = detect.disc_geometry((n_out, n_out), pix, s["inclination_deg"], s["pa_deg"])
    rings = detect.contrast_rings(sig_img, geom_obs, obs.beam, r_max=r_edge_au / s["distance_pc"])
    chk = detect.spiral_check(obs.image, rings, obs.rms_jy_beam)
    chk0 = detect.spiral_check(obs0.image, rings, obs.rms_jy_beam)
    area = beam_area_pixels(obs.beam, pix)
    axi = detect.axisymmetric_detection(obs0.image, obs.rms_jy_beam, area, obs.image)
    return snr, snr_raw, chk, chk0, axi


def _check_json(chk) -> dict:
    return {"detected": bool(chk["detected"]), "fraction": float(chk["fraction"]), "run_arcsec": float(chk["run_arcsec"])}


def observe_frequency(cfg, k: int, f: float, scn, sky_imgs, r_edge_au: float, cals: dict, geom_sky,
                      key) -> FrequencyResult:
    """6. + 7. The k-th frequency f: observe (noise key fold_in(key, k)), measure, blind search
    (key fold_in(fold_in(key, k), 1)); ``scn``: the scene stage, ``sky_imgs``: the images stage,
    ``cals``: {mode: Calibration or None}."""
    import jax

    from . import detect
    from .observe import SkyModel, observe

    s = cfg["scene"]
    imgs, imgs_axi, pix, npix = sky_imgs.images, sky_imgs.images_axi, sky_imgs.pixel_arcsec, sky_imgs.npix
    t0 = time.perf_counter()
    sky = SkyModel(imgs[k], pixel_arcsec=pix, freq_ghz=f, dec_deg=s["dec_deg"])
    kf = jax.random.fold_in(key, k)
    obs = observe(sky, scn.scenes[f], kf, mode=scn.choices["mode"]["value"])
    obs0 = observe(sky, scn.scenes[f], kf, mode=obs.mode, add_noise=False)
    t_obs = time.perf_counter() - t0
    t0 = time.perf_counter()
    sky_free = None if imgs_axi is None else imgs_axi[k]  # the spiral-free sky (detect.spiral_signal)
    snr, snr_raw, chk, chk0, axi = _spiral_measures(imgs[k], sky_free, obs, obs0, sky_imgs.mc_noise, k, geom_sky,
                                                    pix, npix, f, s, r_edge_au)
    cal = cals[obs.mode]
    p_det = float(cal.probability(snr, f)) if cal is not None else None
    model_err = SEMI_ANALYTIC_SNR_REL_ERROR if sky_imgs.temperature.model == "semi-analytic" else 0.0
    snr_range = [snr * (1 - model_err), snr * (1 + model_err)]
    p_range = [float(cal.probability(x, f)) for x in snr_range] if cal is not None else None
    t_det = time.perf_counter() - t0
    t0 = time.perf_counter()
    sky_null = (imgs_axi[k] if imgs_axi is not None  # the spiral-free sky of the blind search's null
                else np.asarray(detect.azimuthal_average(imgs[k], geom_sky)))
    blind_res, blind_ex = (_blind(obs, sky, sky_null, scn.scenes[f], scn.coverages[f], s, r_edge_au, cfg["detect"],
                                  jax.random.fold_in(kf, 1)) if cfg["detect"]["blind"] else (None, {}))
    sigma_img = _sigma_image(obs, r_edge_au / s["distance_pc"])
    t_blind = time.perf_counter() - t0
    entry = {
        "freq_ghz": f, "mode": obs.mode, "mode_reason": obs.mode_reason,
        "beam_arcsec": [obs.beam.bmaj, obs.beam.bmin], "beam_pa_deg": obs.beam.bpa,
        "rms_jy_beam": obs.rms_jy_beam, "pwv_mm": scn.scenes[f].pwv_mm,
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
        "snr_spiral_raw": snr_raw, "snr_spiral_mc_debiased": sky_imgs.mc_noise is not None,
        "calibration": (f"{obs.mode} mode" + (f", {cal.band_for(f):g} GHz table" if cal.bands else "")
                        + f": {cal.source}" if cal is not None
                        else f"none for {obs.mode} mode: run experiments/detect_calibration.py --mode {obs.mode}"),
        "resolved": bool(chk["resolved"]), "spiral_status": chk["status"],
        "spiral_check_noisy": _check_json(chk), "spiral_check_noiseless": _check_json(chk0),
    }
    return FrequencyResult(f"{f:g}GHz", sky, obs, sky_null, blind_res, blind_ex, entry, sigma_img,
                           {"observe": t_obs, "detect": t_det, "blind": t_blind})


def log_line(fr: FrequencyResult, model_err: float) -> str:
    """The run's log line of one frequency."""
    o, e = fr.obs, fr.entry
    p_range, p_det = e["p_detect_spiral_model_range"], e["p_detect_spiral"]
    chk = e["spiral_check_noisy"]
    return (f"  {fr.tag}: {o.mode} mode, beam {o.beam.bmaj:.3g}\"x{o.beam.bmin:.3g}\", rms {o.rms_jy_beam * 1e6:.3g} "
            f"uJy/beam, peak/sigma {e['peak_snr']:.3g}, S/N_spiral {e['snr_spiral']:.3g}, arm check "
            f"{'not resolved' if not e['resolved'] else 'yes' if chk['detected'] else 'no'}"
            f" (fraction {chk['fraction']:.2f})"
            + ("" if p_range is None or model_err == 0 else
               f", p {p_det:.2f} (model range {p_range[0]:.2f}-{p_range[1]:.2f})"))
