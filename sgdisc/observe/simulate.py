"""Synthetic ALMA observations of a sky model: beam mode, interferometer (uv) mode, auto choice.

    obs = observe(sky, scene, key)            # sky: SkyModel (Jy/pixel), scene: Scene

Beam mode: image = (sky x PB) * Gaussian beam + beam-correlated noise of the predicted RMS.
uv mode: Earth-rotation uv tracks of the configuration -> NUFFT visibilities of sky x PB ->
radiometer noise per visibility -> imaging weights -> dirty image and PSF (NUFFT adjoint on the
image grid: ``Scene.imsize`` x ``Scene.cell_arcsec``, default twice the model's size, as CASA's
tclean run with 1024^2 for a 512^2 model) -> fitted restoring beam -> CLEAN (Hogbom or multiscale)
in a circular mask to a threshold, with major cycles from the visibilities
(``sgdisc.observe.clean``) -> restored image -> the image's own noise (``noise_image``).

The scene's declination defines the observation (uv tracks, elevations and the output WCS);
the sky model's RA is kept. Pixel positions are kept: model pixel i is output pixel i (beam
mode) or i + n/2 (uv mode, default 2n grid), so the source centre stays at the array centre, FITS
CRPIX = (N + 1)/2; the phase centre is pixel N//2 (see ``sgdisc.observe.fits``). With another
cell the source lies at N//2 + ((n-1)/2 - n//2) pixel/cell (``extras["source_pixel"]``, CRPIX).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import arrays, noise
from . import uv as uvm
from .beam import Beam, _kernel_ft, beam_area_pixels, fit_psf, noise_kernel_ft, padded_shape
from . import noise_image
from .clean import circular_mask, restore
from .clean import clean as clean_image
from .scene import Scene, SkyModel

__all__ = ["Coverage", "Observation", "coverage", "make_beam_observer", "make_uv_observer", "predict_beam", "predict_rms", "choose_mode",
           "observe", "observe_beam", "observe_uv"]

C_M_S = 2.99792458e8
MIN_ELEVATION_DEG = 3.0


@dataclasses.dataclass(frozen=True, eq=False)
class Coverage:
    """uv coverage of a scene: u, v [wavelengths] (n_time, n_bl), per-visibility sigma [Jy]
    (per pol, per part, by time), elevations [deg], MRS [arcsec]."""

    u: np.ndarray
    v: np.ndarray
    sigma_vis: np.ndarray
    elevation_deg: np.ndarray
    mrs_arcsec: float
    n_baselines: int

    @property
    def n_vis(self) -> int:
        return int(self.u.size)

    @property
    def sigma_vis_rms(self) -> float:
        return float(np.sqrt(np.mean(self.sigma_vis**2)))


@dataclasses.dataclass(frozen=True, eq=False)
class Observation:
    """Result of :func:`observe`. ``image`` is in Jy/beam; ``extras`` holds mode-specific arrays
    (dirty image, PSF, model, residual, visibilities...)."""

    image: np.ndarray
    pixel_arcsec: float
    freq_ghz: float
    beam: Beam
    rms_jy_beam: float
    sigma_vis_jy: float
    mode: str
    mode_reason: str
    flux_model_jy: float
    flux_recovered_jy: float
    scene: Scene
    ra_deg: float = 0.0
    dec_deg: float = -24.0
    extras: dict = dataclasses.field(default_factory=dict)

    def summary(self) -> dict:
        d = {
            "beam_bmaj_arcsec": self.beam.bmaj,
            "beam_bmin_arcsec": self.beam.bmin,
            "beam_pa_deg": self.beam.bpa,
            "rms_jy_beam": self.rms_jy_beam,
            "sigma_vis_jy": self.sigma_vis_jy,
            "mode": self.mode,
            "mode_reason": self.mode_reason,
            "flux_model_jy": self.flux_model_jy,
            "flux_recovered_jy": self.flux_recovered_jy,
            "peak_jy_beam": float(np.max(self.image)),
            "freq_ghz": self.freq_ghz,
            "pixel_arcsec": self.pixel_arcsec,
            "npix": int(self.image.shape[0]),
        }
        for k in ("rms_measured_jy_beam", "n_visibilities", "mrs_arcsec", "clean_iterations",
                  "elevation_min_deg", "elevation_max_deg", "tsys_k", "sigma_thermal_jy_beam",
                  "sigma_image_jy_beam", "mask_radius_arcsec"):
            if k in self.extras:
                d[k] = float(self.extras[k]) if not isinstance(self.extras[k], int) else self.extras[k]
        if "clean" in self.extras:
            d["clean"] = dict(self.extras["clean"])
        return d


def coverage(scene: Scene) -> Coverage:
    """uv tracks, elevations and radiometer noise for a scene (numpy; scene constants)."""
    cfg = arrays.load_config(scene.array)
    ha = uvm.hour_angles(scene.time_s, scene.integration_s, scene.ha_center_h)
    el = uvm.elevation_deg(scene.latitude_deg, scene.dec_deg, ha)
    if np.min(el) < MIN_ELEVATION_DEG:
        raise ValueError(
            f"dec_deg/ha_center_h/time_s: the source is below {MIN_ELEVATION_DEG:g} deg elevation "
            f"(min {np.min(el):.1f} deg) during the track"
        )
    bl = arrays.baseline_enu(cfg.enu_m)
    u_m, v_m, _ = uvm.uvw_tracks(bl, scene.latitude_deg, scene.dec_deg, ha)
    lam = C_M_S / (scene.freq_ghz * 1e9)
    sig = noise.sigma_visibility(scene.freq_ghz, scene.pwv_mm, el, scene.integration_s,
                                 scene.bandwidth_ghz / scene.n_channels, scene.trx)
    sig = np.broadcast_to(np.asarray(sig)[:, None], u_m.shape)
    return Coverage(u=u_m / lam, v=v_m / lam, sigma_vis=np.array(sig), elevation_deg=el,
                    mrs_arcsec=uvm.max_recoverable_scale_arcsec(u_m, v_m, scene.freq_ghz),
                    n_baselines=cfg.n_baselines)


def _weights(cov: Coverage, scene: Scene, npix: int, pixel_arcsec: float):
    return uvm.imaging_weights(jnp.asarray(cov.u), jnp.asarray(cov.v), jnp.asarray(cov.sigma_vis),
                               scene.weighting, npix, np.radians(pixel_arcsec / 3600.0))


def predict_rms(cov: Coverage, weights, n_channels: int = 1) -> float:
    """Stokes-I image RMS [Jy/beam] for the imaging weights (noise.weighted_image_rms)."""
    return noise.weighted_image_rms(np.asarray(weights), cov.sigma_vis) / np.sqrt(n_channels)


def predict_beam(cov: Coverage, weights, pixel_arcsec: Optional[float] = None) -> Beam:
    """Restoring beam fitted to the PSF of the weighted coverage (computed on a 256^2 grid with
    ~12 pixels across the synthesised beam unless ``pixel_arcsec`` is given)."""
    if pixel_arcsec is None:
        qmax = np.max(np.hypot(cov.u, cov.v))
        pixel_arcsec = np.degrees(1.0 / qmax) * 3600.0 / 12.0
    psf = uvm.dirty_beam(weights, jnp.asarray(cov.u), jnp.asarray(cov.v), 256,
                         np.radians(pixel_arcsec / 3600.0), eps=1e-7)
    return fit_psf(np.asarray(psf), pixel_arcsec)


def _largest_scale_arcsec(sky: SkyModel, frac=0.9) -> float:
    """Diameter [arcsec] of the centred circle enclosing ``frac`` of |flux|."""
    img = np.abs(sky.image)
    n = sky.npix
    y = np.arange(n)[:, None] - n // 2
    x = np.arange(n)[None, :] - n // 2
    r = np.hypot(x, y).ravel()
    order = np.argsort(r)
    c = np.cumsum(img.ravel()[order])
    if c[-1] <= 0:
        return 0.0
    k = np.searchsorted(c, frac * c[-1])
    return float(2.0 * r[order][min(k, r.size - 1)] * sky.pixel_arcsec)


def choose_mode(sky: SkyModel, scene: Scene, cov: Coverage):
    """Beam mode if the model keeps >= (1 - auto_tolerance) of its flux at the array's short
    baselines: |V| averaged on the ring at the 5th-percentile baseline L5 (the baseline that
    defines the maximum recoverable scale 0.983 lambda/L5) over the total flux."""
    q5 = np.percentile(np.hypot(cov.u, cov.v), 5.0)
    ang = np.linspace(0.0, np.pi, 32, endpoint=False)
    vis = uvm.visibilities_nufft(sky.image, q5 * np.cos(ang), q5 * np.sin(ang),
                                 np.radians(sky.pixel_arcsec / 3600.0), eps=1e-7)
    flux = sky.flux_jy
    frac = float(np.mean(np.abs(np.asarray(vis))) / flux) if flux != 0 else 1.0
    las = _largest_scale_arcsec(sky)
    ok = frac >= 1.0 - scene.auto_tolerance
    reason = (f"largest scale (90% flux diameter) {las:.3g}\" vs MRS {cov.mrs_arcsec:.3g}\"; "
              f"|V(L5)|/F = {frac:.3f} {'>=' if ok else '<'} 1 - tolerance ({1 - scene.auto_tolerance:.2f})"
              f" -> {'beam' if ok else 'uv'} mode")
    return ("beam" if ok else "uv"), reason


@functools.partial(jax.jit, static_argnames=("big",))
def _beam_apply(image, key, pb, kconv, knoise, rms, big):
    """(image x PB) * beam on the padded grid, plus periodic beam-correlated noise of RMS ``rms``."""
    n = image.shape[0]
    pad = jnp.zeros(big, jnp.float64).at[:n, :n].set(image * pb)
    sm = jnp.fft.irfft2(jnp.fft.rfft2(pad) * kconv, s=big)[:n, :n]
    white = jax.random.normal(key, (n, n))
    return sm + rms * jnp.fft.irfft2(jnp.fft.rfft2(white) * knoise, s=(n, n)), sm


def make_beam_observer(scene: Scene, npix: int, pixel_arcsec: float, cov: Optional[Coverage] = None):
    """Factory for beam mode: the scene constants (coverage, imaging weights, predicted RMS, beam,
    primary beam, transfer functions) are computed once; returns ``(fn, info)`` where the jitted
    ``fn(image_jy_per_pixel, key) -> (image, noiseless)`` [Jy/beam] is pure and differentiable in
    the image (for scans over many models with one setup)."""
    cov = coverage(scene) if cov is None else cov
    w = _weights(cov, scene, 2 * npix, pixel_arcsec)
    rms = predict_rms(cov, w, scene.n_channels)
    beam = Beam(*scene.beam) if scene.beam is not None else predict_beam(cov, w)
    pb = jnp.asarray(uvm.primary_beam((npix, npix), pixel_arcsec, scene.freq_ghz))
    big = padded_shape((npix, npix), beam, pixel_arcsec)
    kconv = jnp.asarray(_kernel_ft(big, beam, pixel_arcsec, real=True))
    knoise = jnp.asarray(noise_kernel_ft((npix, npix), beam, pixel_arcsec))

    def fn(image, key):
        return _beam_apply(image, key, pb, kconv, knoise, rms, big)

    info = {"beam": beam, "rms_jy_beam": rms, "coverage": cov, "beam_area_pix": beam_area_pixels(beam, pixel_arcsec)}
    return fn, info


def observe_beam(sky: SkyModel, scene: Scene, key, cov: Optional[Coverage] = None, reason="requested",
                 add_noise: bool = True):
    """Beam mode: (sky x PB) convolved with the beam [Jy/beam] plus beam-correlated noise."""
    fn, info = make_beam_observer(scene, sky.npix, sky.pixel_arcsec, cov)
    cov, beam, rms = info["coverage"], info["beam"], info["rms_jy_beam"]
    img, sm = fn(jnp.asarray(sky.image), key)
    img = np.asarray(img) if add_noise else np.asarray(sm)
    return Observation(
        image=img, pixel_arcsec=sky.pixel_arcsec, freq_ghz=scene.freq_ghz, beam=beam, rms_jy_beam=rms,
        sigma_vis_jy=cov.sigma_vis_rms, mode="beam", mode_reason=reason, flux_model_jy=sky.flux_jy,
        flux_recovered_jy=float(img.sum() / info["beam_area_pix"]), scene=scene, ra_deg=sky.ra_deg,
        dec_deg=scene.dec_deg,
        extras={"noiseless": np.asarray(sm), "mrs_arcsec": cov.mrs_arcsec, "n_visibilities": cov.n_vis,
                "elevation_min_deg": float(cov.elevation_deg.min()),
                "elevation_max_deg": float(cov.elevation_deg.max())},
    )


@jax.jit
def _noisy_vis(vis, sigma_i, key):
    k1, k2 = jax.random.split(key)
    n = (jax.random.normal(k1, vis.shape) + 1j * jax.random.normal(k2, vis.shape)) * sigma_i
    return vis + n, n


def image_grid(scene: Scene, npix: int, pixel_arcsec: float):
    """(N, cell [arcsec]) of the uv-mode image: ``scene.imsize`` / ``scene.cell_arcsec``, else twice
    the model's size at the model's pixel (as tclean run at 1024^2 for a 512^2 model)."""
    N = 2 * npix if scene.imsize is None else int(scene.imsize)
    cell = pixel_arcsec if scene.cell_arcsec is None else float(scene.cell_arcsec)
    return N, cell


def scales_pixels(scene: Scene, beam: Beam, cell_arcsec: float) -> tuple:
    """Multiscale scale sizes [pixels] from ``scene.scales`` (beam FWHMs, sqrt(bmaj bmin), or pixels)."""
    if scene.scales_unit == "pixel":
        return tuple(float(s) for s in scene.scales)
    fwhm = np.sqrt(beam.bmaj * beam.bmin) / cell_arcsec
    return tuple(float(s) * fwhm for s in scene.scales)


def make_uv_observer(scene: Scene, npix: int, pixel_arcsec: float, mask_radius_arcsec: float,
                     cov: Optional[Coverage] = None, eps: float = 1e-6):
    """Factory for interferometer mode: the scene constants (coverage, imaging weights, PSF, fitted
    restoring beam, predicted RMS, clean mask) are computed once for an ``npix``^2 model of
    ``pixel_arcsec`` pixels; returns ``(fn, info)`` with
    ``fn(image_jy_per_pixel, key, add_noise=True, clean=True) -> dict`` of numpy arrays
    (image, dirty, model, residual, noise_image, vis) and scalars (clean_iterations,
    flux_recovered_jy, sigma_image_jy_beam) and the CLEAN record ``clean`` (dict).

    The image grid is ``scene.imsize`` x ``scene.cell_arcsec`` (default 2 npix x the model's
    pixel). CLEAN (``sgdisc.observe.clean.clean``) runs to ``scene.clean_threshold_rms`` x the
    predicted RMS in the mask, major cycles from the visibilities."""
    cov = coverage(scene) if cov is None else cov
    qmax = float(np.max(np.hypot(cov.u, cov.v)))
    dx = np.radians(pixel_arcsec / 3600.0)
    N, cell = image_grid(scene, npix, pixel_arcsec)
    dxo = np.radians(cell / 3600.0)
    lim = np.degrees(0.5 / qmax) * 3600
    if qmax * dx >= 0.5:
        raise ValueError(
            f"pixel_arcsec = {pixel_arcsec:g} is too coarse for the longest baseline: uv mode "
            f"needs pixel < {lim:.3g}\" (lambda / 2 B_max)"
        )
    if qmax * dxo >= 0.5:
        raise ValueError(f"cell_arcsec = {cell:g} is too coarse for the longest baseline: the image needs "
                         f"cell < {lim:.3g}\" (lambda / 2 B_max)")
    r_pix = mask_radius_arcsec / cell
    if r_pix > N // 2 - 2:
        raise ValueError(f"clean_mask_arcsec: the mask radius {mask_radius_arcsec:.4g}\" reaches outside the "
                         f"{N} x {cell:.4g}\" image (half-width {(N // 2 - 2) * cell:.4g}\"); enlarge imsize or "
                         "shrink the mask")
    if r_pix < 0.5:
        raise ValueError(f"clean_mask_arcsec: the mask radius {mask_radius_arcsec:.4g}\" is below half a cell "
                         f"({cell:.4g}\")")
    pb = jnp.asarray(uvm.primary_beam((npix, npix), pixel_arcsec, scene.freq_ghz))
    u, v = jnp.asarray(cov.u), jnp.asarray(cov.v)
    sigma_i = jnp.asarray(cov.sigma_vis) / np.sqrt(2.0 * scene.n_channels)  # Stokes I, per part
    w = _weights(cov, scene, N, cell)
    psf = uvm.dirty_beam(w, u, v, N, dxo, eps=eps)
    h = min(64, N // 2)
    beam = fit_psf(np.asarray(psf[N // 2 - h : N // 2 + h, N // 2 - h : N // 2 + h]), cell)
    rms = predict_rms(cov, w, scene.n_channels)
    mask = circular_mask((N, N), r_pix)
    m_box = 2 * int(np.ceil(r_pix)) + 1
    scales = scales_pixels(scene, beam, cell) if scene.deconvolver == "multiscale" else (0.0,)
    need = 2 * (m_box + 2 * int(np.ceil(max(scales))))
    psf_c = psf if need <= N else uvm.dirty_beam(w, u, v, need + need % 2, dxo, eps=eps)
    area = beam_area_pixels(beam, cell)
    threshold = scene.clean_threshold_rms * rms
    region = noise_image.off_source_region((N, N), mask, beam, cell, scene.freq_ghz)
    n_mod = (npix - 1) / 2.0 - npix // 2  # source centre - phase centre, model pixels (0 or -1/2)
    source_pixel = N // 2 + n_mod * pixel_arcsec / cell  # 0-based, both axes

    def fn(image, key, add_noise: bool = True, clean: bool = True) -> dict:
        vis0 = uvm.visibilities_nufft(jnp.asarray(image) * pb, u, v, dx, eps=eps)
        vis, nvis = _noisy_vis(vis0, sigma_i if add_noise else jnp.zeros_like(sigma_i), key)
        dirty = uvm.dirty_image(vis, w, u, v, N, dxo, eps=eps)
        noise_img = uvm.dirty_image(nvis, w, u, v, N, dxo, eps=eps) if add_noise else jnp.zeros_like(dirty)
        if clean:
            def residual_fn(model):  # exact major cycle: dirty image of V - V_model
                vm = uvm.visibilities_nufft(model, u, v, dxo, eps=eps)
                return uvm.dirty_image(vis - vm, w, u, v, N, dxo, eps=eps)

            res = clean_image(dirty, psf_c, mask, threshold, residual_fn=residual_fn, gain=scene.clean_gain,
                              niter=scene.clean_niter, cyclefactor=scene.cyclefactor,
                              deconvolver=scene.deconvolver, scales_pix=scales,
                              smallscalebias=scene.smallscalebias)
            model, resid = res.model, res.residual
            restored = np.asarray(restore(model, resid, beam, cell))
            rec = res.record(mask)
        else:
            model, resid = np.zeros(dirty.shape), np.asarray(dirty)
            restored = np.asarray(dirty)
            rec = {"iterations": 0, "n_major_cycles": 0, "stop_reason": "not_cleaned", "clean_flux_jy": 0.0,
                   "threshold_jy_beam": float(threshold), "deconvolver": "none",
                   "peak_residual_in_mask_jy_beam": float(np.max(np.abs(resid[mask]))),
                   "residual_rms_in_mask_jy_beam": float(np.sqrt(np.mean(resid[mask] ** 2))),
                   "residual_rms_outside_mask_jy_beam": float(np.sqrt(np.mean(resid[~mask] ** 2)))}
        resid = np.asarray(resid)
        return {"image": restored, "dirty": np.asarray(dirty), "model": np.asarray(model),
                "residual": resid, "noise_image": np.asarray(noise_img), "vis": np.asarray(vis),
                "clean_iterations": int(rec["iterations"]), "clean": rec,
                "sigma_image_jy_beam": noise_image.sigma_image(restored, region),
                "noise_power_image": noise_image.image_noise_power(resid, region),
                "flux_recovered_jy": float(np.sum(restored[mask]) / area)}

    info = {"beam": beam, "rms_jy_beam": rms, "coverage": cov, "psf": np.asarray(psf), "weights": np.asarray(w),
            "mask": mask, "beam_area_pix": area, "off_source_region": region, "imsize": N, "cell_arcsec": cell,
            "scales_pix": scales, "source_pixel": source_pixel,
            "noise_power_thermal": noise_image.thermal_noise_power(np.asarray(w), cov.sigma_vis, cov.u, cov.v, N,
                                                                   cell, rms)}
    return fn, info


def clean_mask_radius_arcsec(sky: SkyModel, scene: Scene, cov: Coverage) -> float:
    """The clean mask radius of ``observe_uv`` [arcsec]: ``scene.clean_mask_arcsec`` if set, else
    1.2 x the radius holding 99 % of the sky's flux plus one synthesised-beam scale 1/B_max."""
    if scene.clean_mask_arcsec is not None:
        return float(scene.clean_mask_arcsec)
    q = np.max(np.hypot(cov.u, cov.v))
    return float(0.5 * _largest_scale_arcsec(sky, 0.99) * 1.2 + np.degrees(1.0 / q) * 3600.0)


def observe_uv(sky: SkyModel, scene: Scene, key, cov: Optional[Coverage] = None, reason="requested",
               eps: float = 1e-6, clean: bool = True, add_noise: bool = True):
    """Interferometer mode (see module docstring). Image ``scene.imsize`` x ``scene.cell_arcsec``
    (default 2 n x 2 n of the model's pixels).

    ``eps``: NUFFT relative tolerance; ``clean=False`` returns the dirty image; ``add_noise=False``
    leaves the thermal noise out (the CLEAN threshold still uses the predicted RMS). The clean
    mask radius is ``scene.clean_mask_arcsec`` or 1.2 x the 99 %-flux radius plus one beam.

    ``extras`` holds the arrays (vis, weights, psf, dirty, model, residual, noise_image, mask,
    off_source_region, noise_power_image, noise_power_thermal), the CLEAN record ``clean``
    (iterations, n_major_cycles, stop_reason, clean_flux_jy, threshold_jy_beam, deconvolver,
    residual_rms_in/outside_mask_jy_beam, peak_residual_in_mask_jy_beam...),
    ``sigma_thermal_jy_beam`` (= rms_jy_beam, predicted) and ``sigma_image_jy_beam`` (robust RMS
    of the restored image off the source, ``sgdisc.observe.noise_image``)."""
    cov = coverage(scene) if cov is None else cov
    r_mask = clean_mask_radius_arcsec(sky, scene, cov)
    fn, info = make_uv_observer(scene, sky.npix, sky.pixel_arcsec, r_mask, cov, eps)
    out = fn(sky.image, key, add_noise=add_noise, clean=clean)
    tsys = noise.system_temperature(scene.freq_ghz, scene.pwv_mm, float(np.max(cov.elevation_deg)), scene.trx)
    noise_img = out.pop("noise_image")
    return Observation(
        image=out.pop("image"), pixel_arcsec=info["cell_arcsec"], freq_ghz=scene.freq_ghz, beam=info["beam"],
        rms_jy_beam=info["rms_jy_beam"], sigma_vis_jy=cov.sigma_vis_rms, mode="uv", mode_reason=reason,
        flux_model_jy=sky.flux_jy, flux_recovered_jy=out.pop("flux_recovered_jy"), scene=scene,
        ra_deg=sky.ra_deg, dec_deg=scene.dec_deg,
        extras={**out, "psf": info["psf"], "weights": info["weights"], "noise_image": noise_img,
                "mask": info["mask"], "off_source_region": info["off_source_region"],
                "noise_power_thermal": info["noise_power_thermal"],
                "sigma_thermal_jy_beam": info["rms_jy_beam"],
                "rms_measured_jy_beam": float(np.std(noise_img)), "mask_radius_arcsec": r_mask,
                "source_pixel": info["source_pixel"],
                "n_visibilities": cov.n_vis, "mrs_arcsec": cov.mrs_arcsec,
                "elevation_min_deg": float(cov.elevation_deg.min()),
                "elevation_max_deg": float(cov.elevation_deg.max()), "tsys_k": float(tsys)},
    )


def observe(sky: SkyModel, scene: Scene, key=None, mode: Optional[str] = None, add_noise: bool = True) -> Observation:
    """Observe ``sky`` with ``scene``; ``mode`` overrides ``scene.mode`` ('beam', 'uv', 'auto').

    ``key`` is a JAX PRNG key (default ``jax.random.PRNGKey(0)``); ``add_noise=False`` gives the
    noise-free observation (same beam, weights and CLEAN depth)."""
    if not isinstance(sky, SkyModel):
        raise ValueError("sky must be a SkyModel (image in Jy/pixel, pixel_arcsec, freq_ghz)")
    if abs(sky.freq_ghz - scene.freq_ghz) > 1e-6 * scene.freq_ghz:
        raise ValueError(f"sky model frequency {sky.freq_ghz:g} GHz differs from the scene's "
                         f"{scene.freq_ghz:g} GHz")
    if abs(sky.dec_deg - scene.dec_deg) > 1e-6:  # 4 mas: the uv tracks and the output header use one declination
        raise ValueError(f"dec_deg: the sky model is at declination {sky.dec_deg:+.6f} deg but the scene observes "
                         f"{scene.dec_deg:+.6f} deg (Scene.dec_deg sets the uv tracks and the output's position); "
                         f"give both the same declination")
    key = jax.random.PRNGKey(0) if key is None else key
    mode = scene.mode if mode is None else mode
    if mode not in ("beam", "uv", "auto"):
        raise ValueError(f"mode must be 'beam', 'uv' or 'auto', got {mode!r}")
    cov = coverage(scene)
    reason = "requested"
    if mode == "auto":
        mode, reason = choose_mode(sky, scene, cov)
    if mode == "beam":
        return observe_beam(sky, scene, key, cov, reason, add_noise=add_noise)
    return observe_uv(sky, scene, key, cov, reason, add_noise=add_noise)
