"""The model side of ``sgdisc run`` (sgdisc.pipeline): disc -> scene constants and fidelity ->
3D structure -> dust temperatures -> sky images, one stage function each.

Each stage takes the validated config and the earlier stages' results and returns a frozen result
with its wall time (``seconds``). The fidelity choices (``sgdisc.fidelity.choose_fidelity``, a dict
of {choice: {"value", "reason", ...}}) are made in the scene stage and threaded through the later
ones, which record in them what they decided on the way (a coarsened grid, the diffusion fill-in,
rescaled Monte Carlo packets): they end up in summary.json's ``fidelity``.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from . import fidelity
from .config import scene_for
from .fidelity import MC_TAU_ALL, THIN_N_SUB

__all__ = ["DiscResult", "SceneSetup", "StructureResult", "TemperatureStage", "SkyImages", "disc_stage",
           "scene_stage", "structure_stage", "temperature_stage", "images_stage"]


@dataclasses.dataclass(frozen=True)
class DiscResult:
    """The Q = 2 disc (``profile``: sgdisc.disc.DiscProfile), its mass [Msun] and gas edge [au]."""

    profile: object
    mass_msun: float
    r_edge_au: float
    seconds: float


@dataclasses.dataclass(frozen=True)
class SceneSetup:
    """Per frequency: the observe Scene, uv coverage, predicted beam, longest baseline [wavelengths]
    and predicted RMS [Jy/beam]; ``choices``: the fidelity choices (dict, see the module docstring)."""

    freqs: list
    scenes: dict
    coverages: dict
    beams: dict
    qmax: dict
    rms: dict
    choices: dict
    seconds: float


@dataclasses.dataclass(frozen=True)
class StructureResult:
    """The 3D model (sgdisc.structure; None for thin-disc images without outputs), its spiral
    (m resolved) and dust parameters."""

    model: object
    spiral: object
    dust: object
    seconds: float


@dataclasses.dataclass(frozen=True)
class TemperatureStage:
    """Dust temperatures: ``model`` (the temperature model's name), ``result`` (sgdisc.rt's
    TemperatureResult, None for thin images), ``temperature`` (ndarray or None), the star and the
    per-species opacities the ray trace uses (None without a 3D model)."""

    model: str
    result: object
    temperature: np.ndarray | None
    star: object
    opacities: list | None
    seconds: float


@dataclasses.dataclass(frozen=True)
class SkyImages:
    """Sky images (n_freq, npix, npix) [Jy/pixel] on one camera; ``images_axi``: the same disc without
    its spiral (A = 0) on the same camera, the spiral signal's ``spiral_free`` image; ``mc_noise``: the
    scaled MC part deviations (fidelity.mc_image_noise; MC temperatures only); ``temperature``: the final temperature stage
    (auto may have rerun it with more packets)."""

    images: np.ndarray
    images_axi: np.ndarray | None
    mc_noise: np.ndarray | None
    pixel_arcsec: float
    npix: int
    n_rays: int
    temperature: TemperatureStage
    seconds: float


def disc_stage(cfg) -> DiscResult:
    """1. The disc (sgdisc.disc.solve_disc); refused (ValueError) without a solution or without gas."""
    from . import constants as const
    from .disc import disc_mass, solution_report, solve_disc

    t0 = time.perf_counter()
    d, st = cfg["disc"], cfg["star"]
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
    return DiscResult(prof, m_disc, r_edge_au, time.perf_counter() - t0)


def scene_stage(cfg, disc: DiscResult, force=None) -> SceneSetup:
    """2. Scene constants per frequency (coverage, predicted beam and RMS), then the fidelity choices."""
    from .observe import coverage
    from .observe.simulate import _weights, predict_beam, predict_rms

    t0 = time.perf_counter()
    freqs = [float(f) for f in cfg["scene"]["freq_ghz"]]
    scenes, covs, beams, qmax, rms_pred = {}, {}, {}, {}, {}
    for f in freqs:
        sc = scene_for(cfg, f)
        cov = coverage(sc)
        w = _weights(cov, sc, 256, 0.01)
        scenes[f], covs[f] = sc, cov
        beams[f] = predict_beam(cov, w)
        rms_pred[f] = predict_rms(cov, w, sc.n_channels)
        qmax[f] = float(np.max(np.hypot(cov.u, cov.v)))
    fid = fidelity.choose_fidelity(cfg, beams, qmax, disc.r_edge_au, profile=disc.profile)
    if force:
        fid = fidelity.apply_force(fid, dict(force), cfg)
    return SceneSetup(freqs, scenes, covs, beams, qmax, rms_pred, fid, time.perf_counter() - t0)


def structure_stage(cfg, disc: DiscResult, fid: dict, write: bool) -> StructureResult:
    """3. The 3D model on the chosen grid. Thin-disc images need no grid: without outputs only
    m = 'auto' is resolved; with outputs the grid feeds model.h5 only (the arm-resolving grid where
    the beam's is over the cell limit)."""
    from . import dust as _dust, structure

    t0 = time.perf_counter()
    prof = disc.profile
    sp = cfg["spiral"]
    spiral = structure.make_spiral_params(m=sp["m"], a=sp["a_au"], b=sp["b"], amplitude=sp["amplitude"])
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
        model = fidelity.build_capped(prof, spiral, dustp, fid)
        spiral = model.spiral
    return StructureResult(model, spiral, dustp, time.perf_counter() - t0)


def _mc_temperature(cfg, disc, struct, star, opac, t_model, n_packets):
    """Monte Carlo temperatures: star + accretion heating + T_irr, diffusion fill-in (docs/rt.md)."""
    from . import rt

    model = struct.model
    return rt.dust_temperature(t_model, model.grid, rho=model.rho_dust, opacities=opac, star=star,
                               t_irr=cfg["disc"]["t_irr_k"], n_packets=n_packets, seed=int(cfg["seed"]),
                               profile=disc.profile, accretion_heating=True, rho_gas=model.rho_gas,
                               config=fidelity.mc_config(), diffusion=True, tau_all=MC_TAU_ALL)


def temperature_stage(cfg, disc: DiscResult, struct: StructureResult, fid: dict) -> TemperatureStage:
    """4. Dust temperatures on the 3D grid (thin-disc images evaluate the semi-analytic T(R) themselves)."""
    from . import constants as const
    from . import rt

    t0 = time.perf_counter()
    st = cfg["star"]
    star = rt.Star(st["radius_rsun"] * const.R_SUN, st["teff_k"], st["mass_msun"] * const.M_SUN)
    t_model = fid["temperature"]["value"]
    model, opac = struct.model, None
    if model is not None:
        kabs, ksca, g, lam = model.dust_opacities()
        opac = [dict(lam_um=lam, kabs=kabs[i], ksca=ksca[i], g=g[i]) for i in range(kabs.shape[0])]
    if model is None:
        T = None
    elif t_model == "semi-analytic":
        T = rt.dust_temperature(t_model, model.grid, rho=model.rho_dust, profile=disc.profile,
                                t_irr=cfg["disc"]["t_irr_k"], star=star)
    else:
        T = _mc_temperature(cfg, disc, struct, star, opac, t_model, int(fid["n_photons"]["value"]))
    fidelity.note_diffusion(fid, T)
    return TemperatureStage(t_model, T, None if T is None else np.asarray(T.temperature), star, opac,
                            time.perf_counter() - t0)


def _spiral_free(spiral):
    """The spiral parameters with amplitude A = 0 (beta -> inf): the spiral-free disc."""
    return dataclasses.replace(spiral, amplitude="fixed_beta", beta_fixed=float("inf"))


def images_stage(cfg, disc: DiscResult, scn: SceneSetup, struct: StructureResult, temp: TemperatureStage,
                 fid: dict, force=None, log=None) -> SkyImages:
    """5. Sky images, one camera for all frequencies: the thin-disc formal solution (sgdisc.rt.thin)
    or the 3D ray trace; for MC temperatures the image's MC noise, and under auto a rerun with
    more packets where it exceeds fidelity.MC_NOISE_TARGET of the scene's sigma."""
    from . import rt, structure

    log = log or (lambda *a, **k: None)
    t0 = time.perf_counter()
    s, freqs = cfg["scene"], scn.freqs
    pix = fid["image"]["value"]["pixel_arcsec"]
    npix = fid["image"]["value"]["npix"]
    model, star = struct.model, temp.star
    mc_noise = imgs_axi = None
    if fid["imaging"]["value"] == "thin":
        from .rt import thin

        pgrid = thin.PixelGrid(npix, pix, THIN_N_SUB)

        def thin_render(spiral):
            return np.asarray(thin.thin_disc_image(
                disc.profile, spiral, freqs, pgrid, distance_pc=s["distance_pc"], incl_deg=s["inclination_deg"],
                pa_deg=s["pa_deg"], a_max_cm=cfg["dust"]["a_max_um"] * 1e-4, dust_to_gas=struct.dust.dust_to_gas,
                t_irr=cfg["disc"]["t_irr_k"], star=star))

        imgs, imgs_axi = thin_render(struct.spiral), thin_render(_spiral_free(struct.spiral))
        return SkyImages(imgs, imgs_axi, None, pix, npix, npix * npix * THIN_N_SUB ** 2, temp,
                         time.perf_counter() - t0)
    cam = rt.make_camera(model.grid, npix, pixel_arcsec=pix, distance_pc=s["distance_pc"],
                         incl_deg=s["inclination_deg"], pa_deg=s["pa_deg"])

    def render(rho, temperature):
        return np.asarray(rt.render_image(cam, rho, temperature, temp.opacities, freq_ghz=freqs, star=star))

    imgs = render(model.rho_dust, temp.temperature)
    # the same disc without its spiral, for the spiral signal (detect.spiral_signal's spiral_free:
    # neither an inclined thick disc's near/far-side asymmetry nor pixel sampling is a spiral)
    axi = structure.build_disc_model(disc.profile, model.grid, spiral=_spiral_free(struct.spiral), dust=struct.dust)
    imgs_axi = render(axi.rho_dust, temp.temperature)
    if temp.result.mc is not None:  # Monte Carlo noise in the image, in units of the scene's noise
        def noise(T):
            return fidelity.mc_image_noise(cam, model.rho_dust, T.parts, temp.opacities, freqs, scn.beams, scn.rms,
                                           pix, star=star)

        ratio, mc_noise = noise(temp.result)
        n_ph = int(fid["n_photons"]["value"])
        worst = max(ratio.values())
        n_new = fidelity.packets_needed(fid, ratio, cfg["fidelity"] == "auto" and not (force and "n_photons" in force))
        if n_new is not None:
            log(f"  MC image noise {worst:.3g} sigma > {fidelity.MC_NOISE_TARGET:g} sigma at {n_ph} packets: rerun "
                f"with {n_new}")
            T = _mc_temperature(cfg, disc, struct, star, temp.opacities, temp.model, n_new)
            temp = dataclasses.replace(temp, result=T, temperature=np.asarray(T.temperature))
            fidelity.note_diffusion(fid, T)
            imgs = render(model.rho_dust, temp.temperature)
            ratio, mc_noise = noise(T)
            fidelity.record_rescaled(fid, n_ph, n_new, worst, ratio)
        fidelity.record_convergence(fid, ratio, log)
    return SkyImages(imgs, imgs_axi, mc_noise, pix, npix, cam.n_rays, temp, time.perf_counter() - t0)
