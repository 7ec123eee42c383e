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
``[rt]``, ``[scene]``, ``[output]`` and the top-level keys ``fidelity`` and ``seed``; its schema and
validation live in ``sgdisc.config``. Unknown keys and bad values raise ``ValueError`` naming the
key. The built-in default is the disc of Hall et al. (2016) Fig. 6.8a (1 Msun, R = 100 au,
Mdot = 2.8e-7 Msun/yr, m = 10) at 140 pc, observed at 220 and 680 GHz with C40-8 for 1 h.

``run`` is a composition of stage functions, each returning a frozen result with its wall time:
``sgdisc.run_model`` (disc, scene + fidelity choices (``sgdisc.fidelity``), structure,
temperature, images), ``sgdisc.run_observe`` (observation and detection per frequency),
``sgdisc.run_io`` (output directory and files) and ``sgdisc.previews`` (the preview PNG).
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from . import plan as _plan
from .config import (DEFAULT_CONFIG, DEFAULT_PWV_MM, FIDELITIES, MIN_FREQ_SEPARATION_GHZ, PAPER_PWV_MM,  # noqa: F401
                     RANGES, TEMPERATURES, TOP_LEVEL, _bool, _check_frequencies, _check_sky, _choice, _keyname, _num,
                     _str, default_config, load_config, pwv_for, read_toml, validate_config)
from .config import scene_for as _scene  # noqa: F401
from .fidelity import (FORCEABLE, MC_MAX_PACKETS, MC_NOISE_TARGET, MC_TAU_ALL, PUFFED_H_OVER_R,  # noqa: F401
                       SEMI_ANALYTIC_SNR_REL_ERROR, THIN_MAX_INCL_DEG, THIN_N_SUB, _max_thickness, choose_fidelity,
                       mc_image_noise)
from .fidelity import apply_force as _apply_force  # noqa: F401
from .fidelity import build_capped as _build_capped  # noqa: F401
from .fidelity import debiased_snr as _debiased_snr  # noqa: F401
from .fidelity import fft_even as _fft_even  # noqa: F401
from .fidelity import mc_config as _mc_config  # noqa: F401
from .fidelity import note_diffusion as _note_diffusion  # noqa: F401
from .previews import contour_levels as _contour_levels  # noqa: F401
from .previews import preview as _preview
from .previews import residual_map as _residual_map
from .run_io import RUN_MARKER, run_id  # noqa: F401
from .run_io import commit_out as _commit_out
from .run_io import json_default as _json_default  # noqa: F401
from .run_io import prepare_out as _prepare_out
from .run_model import (DiscResult, SceneSetup, SkyImages, StructureResult, TemperatureStage,  # noqa: F401
                        disc_stage, images_stage, scene_stage, structure_stage, temperature_stage)
from .run_observe import FrequencyResult, log_line, observe_frequency  # noqa: F401
from .run_observe import _blind, _jsonable, _sigma_image  # noqa: F401
from .run_observe import verdict_line as _verdict

__all__ = ["DEFAULT_CONFIG", "default_config", "load_config", "validate_config", "choose_fidelity", "run",
           "PAPER_PWV_MM", "run_id", "RANGES"]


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
    """The chain itself (``run``): the stages in order, writing into ``out_dir`` as it goes."""
    out = pathlib.Path(out_dir if out_dir is not None else cfg["output"]["dir"])
    if write and stop_after is None:
        out.mkdir(parents=True, exist_ok=True)
    log = log or (lambda *a, **k: None)
    timings = {}
    t_all = time.perf_counter()

    def tick(name, result):
        timings[name] = round(result.seconds, 3)
        log(f"  {name:<12s} {timings[name]:8.2f} s")
        return result

    disc = tick("disc", disc_stage(cfg))
    scn = tick("scene", scene_stage(cfg, disc, force))
    fid = scn.choices  # the stages below record what they decide in the choices
    struct = tick("structure", structure_stage(cfg, disc, fid, write))
    temp = tick("temperature", temperature_stage(cfg, disc, struct, fid))
    sky = tick("images", images_stage(cfg, disc, scn, struct, temp, fid, force=force, log=log))
    if stop_after == "images":
        return {"profile": disc.profile, "model": struct.model, "fidelity": fid, "scenes": scn.scenes,
                "beams": scn.beams, "freqs": scn.freqs, "images": sky.images, "pixel_arcsec": sky.pixel_arcsec,
                "r_edge_au": disc.r_edge_au, "timings": timings, "config": cfg, "star": sky.temperature.star,
                "temperature": sky.temperature.temperature}
    per_freq = _observe_all(cfg, out, disc, scn, sky, timings, write=write, previews=previews, log=log,
                            rid=(extra or {}).get("run_id"))
    t0 = time.perf_counter()
    if write:
        from .run_io import write_model

        write_model(out, struct.model, sky.temperature.temperature, sky.temperature.model)
    timings["write"] = round(time.perf_counter() - t0, 3)
    timings["total"] = round(time.perf_counter() - t_all, 3)
    summary = _summary(cfg, disc, struct, sky, fid, per_freq, timings)
    summary.update(extra or {})  # run_id and plan (run)
    if write:
        from .run_io import write_summary

        write_summary(out, summary)
    return summary


def _observe_all(cfg, out, disc, scn, sky, timings, *, write, previews, log, rid) -> dict:
    """6. + 7. Observation and detectability per frequency (sgdisc.run_observe), each frequency's files
    and preview as it is done; {tag: summary entry}. Adds the observe / detect / blind timings."""
    import jax

    from . import detect

    cals = {m: detect.load_calibration(mode=m) for m in ("beam", "uv")}  # p(detected) of the observation's mode
    s = cfg["scene"]
    geom_sky = detect.disc_geometry((sky.npix, sky.npix), sky.pixel_arcsec, s["inclination_deg"], s["pa_deg"])
    key = jax.random.PRNGKey(int(cfg["seed"]))
    model_err = SEMI_ANALYTIC_SNR_REL_ERROR if sky.temperature.model == "semi-analytic" else 0.0
    per_freq, secs = {}, {"observe": 0.0, "detect": 0.0, "blind": 0.0}
    for k, f in enumerate(scn.freqs):
        fr = observe_frequency(cfg, k, f, scn, sky, disc.r_edge_au, cals, geom_sky, key)
        for name, t in fr.seconds.items():
            secs[name] += t
        per_freq[fr.tag] = fr.entry
        if write:
            from .run_io import write_frequency

            write_frequency(out, fr, rid)
            resid = _residual_map(fr.obs, fr.sky_null, fr.blind_extras, scn.scenes[f], geom_sky)
            if resid is not None:
                _write_residual(out / f"resid_{fr.tag}.fits", fr.obs, resid, rid)
            if previews:
                _write_preview(out, cfg, fr, sky, disc, resid)
        log(log_line(fr, model_err))
        if fr.blind is not None:
            log(f"  {fr.tag}: blind search: {_verdict(fr.blind)}")
    timings.update({name: round(t, 3) for name, t in secs.items()})
    return per_freq


def _write_residual(path, obs, resid, rid) -> None:
    """resid_<freq>GHz.fits: the residual map (image minus the axisymmetric model, as the blind
    search sees it: uv mode, the dirty image of V - V_axi; beam mode, the image minus its ring
    average) on the observation's grid and WCS [Jy/beam]."""
    import dataclasses

    from astropy.io import fits

    from .observe import write_observation

    write_observation(path, dataclasses.replace(obs, image=np.asarray(resid, dtype=np.float64)), run_id=rid)
    with fits.open(path, mode="update") as hdul:
        h = hdul[0].header
        h["OBJECT"] = "sgdisc residual map"
        h["IMTYPE"] = ("residual", "image - axisymmetric model (blind search)")
        h.add_history("residual map: " + ("dirty image of V - V_axi (the visibility ring fit)" if obs.mode == "uv"
                                          else "observed image minus its ring average"))


def _write_preview(out, cfg, fr, sky, disc, resid) -> None:
    """preview_<freq>GHz.png (sgdisc.previews)."""
    s, d, e = cfg["scene"], cfg["disc"], fr.entry
    f, p_det = e["freq_ghz"], e["p_detect_spiral"]
    _preview(out / f"preview_{fr.tag}.png", fr.sky.image, fr.obs.image, sky.pixel_arcsec, fr.sigma_image, fr.obs.beam,
             f"{f:g} GHz, {s['array']}, {s['time_s'] / 3600:g} h, {s['distance_pc']:g} pc; "
             f"Mdot = {d['mdot_msun_yr']:.3g} Msun/yr, R = {d['r_out_au']:g} au; oracle S/N_spiral = "
             f"{e['snr_spiral']:.3g}" + (f", p = {p_det:.2f}" if p_det is not None else ""),
             residual=resid, verdict=_verdict(fr.blind), r_out_arcsec=disc.r_edge_au / s["distance_pc"])


def _summary(cfg, disc: DiscResult, struct: StructureResult, sky: SkyImages, fid: dict, per_freq: dict,
             timings: dict) -> dict:
    """summary.json (without run_id and plan, which ``run`` adds)."""
    from . import constants as const
    from .disc import fragmentation_radius, fragments

    prof, model = disc.profile, struct.model
    frag = bool(np.asarray(fragments(prof)))
    m_disc = disc.mass_msun
    return {
        "config": cfg,
        "disc": {"mass_msun": m_disc, "q": m_disc / cfg["star"]["mass_msun"], "fragments": frag,
                 "r_frag_au": float(fragmentation_radius(prof)) / const.AU if frag else None,
                 "r_edge_au": disc.r_edge_au},
        "structure": ({"grid_shape": list(model.grid.shape), "n_dust": model.n_dust, "m": int(model.spiral.m),
                       "mass_gas_rel_error": model.info.get("mass_gas_rel_error")} if model is not None else
                      {"grid_shape": None, "n_dust": 1, "m": int(struct.spiral.m), "mass_gas_rel_error": None}),
        "image": {"npix": sky.npix, "pixel_arcsec": sky.pixel_arcsec, "n_rays": sky.n_rays,
                  "method": fid["imaging"]["value"]},
        "fidelity": {"level": cfg["fidelity"], "choices": fid},
        "observations": per_freq,
        "timings_s": timings,
    }
