"""Batched detectability: many discs, one scene (docs/detect.md, "Detectability maps").

For a scene (frequency, distance, array, time, PWV, weighting, declination, inclination, PA;
beam mode) a batch of disc parameters (Mdot, R_out, T_irr, M*, ...) goes through

    solve_disc_cgs (one batched call) -> thin-disc sky image per disc (sgdisc.rt.thin's formal
    solution I = B_nu(T(R)) [1 - exp(-kappa f Sigma(R, phi)/cos i)]) -> beam mode
    ((sky x PB) * beam + beam-correlated noise, sgdisc.observe.make_beam_observer) ->
    S/N_spiral (sgdisc.detect.spiral_signal / matched_filter_snr / beam_noise_power),
    peak/sigma, fluxes, p(detected) from the stored calibrations (the oracle arm-check table and
    the blind search's surrogate, detect.blind_probability), and the arm check on the noisy
    image (sgdisc.detect.contrast_rings / spiral_check)

with the same definitions as ``sgdisc.pipeline.run`` in beam mode. The per-disc image and
detection are one jitted program per (scene, image size), mapped over the batch with
``jax.lax.map`` (``batch_size`` discs vectorised at a time).

The thin-disc image is evaluated through radial tables: Sigma(R), the spiral amplitude A(R) and
B_nu(T(R)) of each disc are tabulated once on ``n_table`` log-spaced radii (with the public
``structure.profile_at``, ``structure.spiral_amplitude_at`` and
``rt.temperature.semi_analytic_midplane``, so stellar heating through ``star`` is picked up),
and each sub-pixel reads them by linear interpolation at precomputed table positions (the
sub-pixel radii are the same for every disc of a scene). Sigma(R, phi) = Sigma(R)
[1 + A(R) cos(m (ln(R/a)/b - phi))] (Hall et al. 2016 Eq. 10), the disc's edges applied exactly.
It agrees with ``thin.thin_disc_image`` on the same sub-pixels to 1e-7 in flux and in every pixel
(tests/test_detect_map.py) at about a tenth of the cost.

The intensity is rt.thin's one definition (``thin.midplane_planck`` for B_nu(T(R)) on the table,
``thin.formal_solution`` for I_nu); only Sigma, A and B_nu are read from tables (per-sub-pixel
``thin_disc_intensity`` costs ~2x the batch time). The spiral signal is eq. (1) of docs/detect.md
with the exact spiral-free image (``exact_axi``; ``detect.spiral_signal(..., spiral_free=)``, as in
pipeline.run): the A = 0 image, rendered on the same sub-pixels, is subtracted before the azimuthal
average, so an axisymmetric disc gives S/N_spiral = 0 on any grid.

Flags per disc: ``fragments`` (alpha_grav > alpha_crit somewhere inside R_out; Hall et al. 2016
Fig. 6.5's boundary), and ``spiral_erased``: the irradiation-dominated radii (T_irr > the
accretion-heated T, so Q > 2, alpha_grav = 0 and no spiral, STATUS_IRRADIATED) hold more than
``ERASED_MASS_FRACTION`` (one half) of the disc mass; ``irradiated_mass_fraction`` is stored so
that another threshold can be applied.

    scene = make_map_scene(680.0, 140.0)
    out = detect_batch(scene, mdot_msun_yr=[2.8e-7, 1e-7], r_out_au=[100.0, 100.0])
    out["snr_spiral"], out["p_detect_spiral"], out["p_detect_blind"], out["spiral_erased"]
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const
from . import detect
from .blackbody import planck_nu
from .config import pwv_for
from .rt.thin import formal_solution

__all__ = ["MapScene", "make_map_scene", "map_grid", "scene_pixel", "field_for", "MIN_SUB_PER_RADIUS", "detect_batch", "npix_for", "NPIX_LADDER", "ERASED_MASS_FRACTION",
           "QUANTITIES", "sky_images"]

ERASED_MASS_FRACTION = 0.5
# image sizes (even, 2^a 3^b 5^c), ~1.25 apart: images are rounded up to one of these so that a map
# compiles one program per rung, not one per R_out
NPIX_LADDER = (32, 40, 48, 64, 80, 96, 128, 160, 200, 256, 320, 400, 500, 640, 800, 1000, 1280, 1600, 2000,
               2500, 3200, 4000, 5000, 6400)

QUANTITIES = ("snr_spiral", "p_detect_spiral", "p_detect_blind", "peak_snr", "rms_jy_beam", "flux_model_jy", "flux_recovered_jy",
              "arm_detected", "arm_fraction", "disc_mass_msun", "fragments", "r_edge_au", "alpha_grav_max",
              "irradiated_mass_fraction", "spiral_erased")


def npix_for(field_arcsec: float, pixel_arcsec: float) -> int:
    """Smallest ladder size >= field/pixel (``NPIX_LADDER``)."""
    need = field_arcsec / pixel_arcsec
    for n in NPIX_LADDER:
        if n >= need:
            return n
    raise ValueError(f"image of {need:.0f} pixels exceeds the largest size {NPIX_LADDER[-1]}")


@dataclasses.dataclass(frozen=True, eq=False)
class MapScene:
    """Scene constants for beam-mode detectability of many discs on one npix^2 image grid.

    freq_ghz, distance_pc, incl_deg, pa_deg; obs_scene: the sgdisc.observe.Scene (beam mode);
    pixel_arcsec, npix, n_sub (sub-samples per pixel side); beam, rms_jy_beam (of the beam
    observer for this grid, as pipeline.run's observe call computes them), beam_area_pix;
    observer: jitted fn(sky, key) -> (noisy, noiseless) [Jy/beam]; pb: primary beam; geom:
    detect.DiscGeometry; noise_power: P(k) of the beam noise; ln_r_table (n_table,) [ln cm]; ln R
    [ln cm] and phi [rad] of every sub-pixel (flat, float32: 8 bytes per sub-pixel)."""

    freq_ghz: float
    distance_pc: float
    incl_deg: float
    pa_deg: float
    obs_scene: object
    pixel_arcsec: float
    npix: int
    n_sub: int
    beam: object
    rms_jy_beam: float
    beam_area_pix: float
    observer: object
    pb: np.ndarray
    geom: object
    noise_power: np.ndarray
    ln_r_table: np.ndarray
    ln_r: np.ndarray
    phi: np.ndarray

    @property
    def field_arcsec(self) -> float:
        return self.npix * self.pixel_arcsec


def _pwv(freq_ghz, pwv_mm):
    return pwv_for(freq_ghz, pwv_mm)


@functools.lru_cache(maxsize=8)
def _predicted_beam(scene):
    """The beam pipeline.run predicts for its fidelity choices (weights on 256^2 of 0.01")."""
    from .observe import coverage
    from .observe.simulate import _weights, predict_beam

    cov = coverage(scene)
    return cov, predict_beam(cov, _weights(cov, scene, 256, 0.01)), float(np.max(np.hypot(cov.u, cov.v)))


def scene_pixel(freq_ghz: float, distance_pc: float, *, array: str = "C40-8", time_s: float = 3600.0,
                pwv_mm="paper", dec_deg: float = -24.0, weighting: str = "briggs:0.5",
                pixels_per_bmin: float = 4.0):
    """(pixel [arcsec], bmaj [arcsec]) of the predicted beam's grid (bmin/pixels_per_bmin)."""
    from .observe import Scene

    sc = Scene(freq_ghz=float(freq_ghz), array=array, time_s=float(time_s), pwv_mm=_pwv(freq_ghz, pwv_mm),
               dec_deg=float(dec_deg), weighting=weighting, mode="beam", distance_pc=float(distance_pc))
    _, b0, _ = _predicted_beam(sc)
    return b0.bmin / float(pixels_per_bmin), b0.bmaj


MIN_SUB_PER_RADIUS = 24  # sub-pixels across the disc radius, at least (see map_grid)


def map_grid(freq_ghz: float, distance_pc: float, r_edge_au: float, *, n_sub: int = 2,
             pixels_per_bmin: float = 4.0, **scene_kw):
    """(pixel [arcsec], npix) of a disc of edge radius r_edge: pixel = bmin/pixels_per_bmin, halved
    until the disc radius spans >= MIN_SUB_PER_RADIUS sub-pixels (a disc a few pixels across
    samples its sharp edge and its arms too coarsely: S/N_spiral off by up to ~20 %, measured on
    a 30 au disc at 50 pc with C40-3); npix from the field 2 (1.15 r_edge/d + 2 bmaj) on the ladder."""
    pix, bmaj = scene_pixel(freq_ghz, distance_pc, pixels_per_bmin=pixels_per_bmin, **scene_kw)
    r_arcsec = float(r_edge_au) / distance_pc
    while r_arcsec / (pix / n_sub) < MIN_SUB_PER_RADIUS:
        pix /= 2.0
    return pix, npix_for(field_for(r_edge_au, distance_pc, bmaj), pix)


def make_map_scene(freq_ghz: float, distance_pc: float, r_field_au: float = 200.0, *, array: str = "C40-8",
                   time_s: float = 3600.0, pwv_mm="paper", dec_deg: float = -24.0, weighting: str = "briggs:0.5",
                   incl_deg: float = 0.0, pa_deg: float = 0.0, pixels_per_bmin: float = 4.0, n_sub: int = 2,
                   pixel_arcsec: float | None = None, npix: int | None = None, n_table: int = 4096) -> MapScene:
    """Scene constants (uv coverage, beam, RMS, primary beam, geometry, table positions).

    Pixel = bmin/``pixels_per_bmin`` of the predicted beam (``pixel_arcsec`` overrides); the
    field is 2 (1.15 r_field/d + 2 bmaj) as in pipeline.choose_fidelity, rounded up to
    ``NPIX_LADDER`` (``npix`` overrides). Each pixel is the mean of n_sub^2 sub-samples."""
    from .observe import Scene, make_beam_observer
    from .observe import uv as uvm
    from .rt import thin

    if not (distance_pc > 0 and r_field_au > 0):
        raise ValueError("distance_pc and r_field_au must be positive")
    if not 0.0 <= incl_deg < 90.0:
        raise ValueError(f"incl_deg must lie in [0, 90), got {incl_deg}")
    sc = Scene(freq_ghz=float(freq_ghz), array=array, time_s=float(time_s), pwv_mm=_pwv(freq_ghz, pwv_mm),
               dec_deg=float(dec_deg), weighting=weighting, mode="beam", distance_pc=float(distance_pc))
    cov, b0, _ = _predicted_beam(sc)
    pix = float(pixel_arcsec) if pixel_arcsec is not None else b0.bmin / float(pixels_per_bmin)
    field = 2.0 * (1.15 * r_field_au / distance_pc + 2.0 * b0.bmaj)
    n = int(npix) if npix is not None else npix_for(field, pix)
    fn, info = make_beam_observer(sc, n, pix, cov)
    beam, rms = info["beam"], float(info["rms_jy_beam"])
    geom = detect.disc_geometry((n, n), pix, incl_deg, pa_deg)
    P = detect.beam_noise_power((n, n), beam, pix, rms)
    pb = uvm.primary_beam((n, n), pix, freq_ghz)
    X, Y = thin.PixelGrid(n, pix, n_sub).subsample_xy()
    x, y = thin.sky_to_disc(X, Y, distance_pc, incl_deg, pa_deg)
    x, y = np.asarray(x), np.asarray(y)
    R = np.hypot(x, y)
    lnR = np.log(np.maximum(R, 1e-3 * const.AU))
    lo, hi = float(lnR.min()), float(lnR.max()) + 1e-9
    lnt = np.linspace(lo, hi, int(n_table))
    return MapScene(freq_ghz=float(freq_ghz), distance_pc=float(distance_pc), incl_deg=float(incl_deg),
                    pa_deg=float(pa_deg), obs_scene=sc, pixel_arcsec=pix, npix=n, n_sub=int(n_sub), beam=beam,
                    rms_jy_beam=rms, beam_area_pix=float(info["beam_area_pix"]), observer=fn, pb=np.asarray(pb),
                    geom=geom, noise_power=np.asarray(P), ln_r_table=lnt,
                    ln_r=lnR.ravel().astype(np.float32),
                    phi=np.mod(np.arctan2(y, x), 2 * np.pi).ravel().astype(np.float32))


# ------------------------------------------------------------------------ per-disc kernels
def _radial_tables(profile, R_t, nu_hz, kappa_fdg, t_irr, star, amplitude):
    """Sigma(R) kappa f_dg [cm^-1 * cm = optical depth face-on], A(R), B_nu(T(R)) on the table."""
    from .rt.thin import midplane_planck
    from .structure import SpiralParams, profile_at, spiral_amplitude_at

    loc = profile_at(profile, R_t)
    A, _ = spiral_amplitude_at(loc, SpiralParams(amplitude=amplitude))
    B = midplane_planck(profile, R_t, nu_hz, t_irr=t_irr, star=star)
    return loc["sigma"] * kappa_fdg, A, jnp.where(loc["sigma"] > 0, B, 0.0)


def _sky_image(consts, profile, m, a_cm, b, t_irr, kappa_fdg, *, nu_hz, star, amplitude, npix, n_sub, omega_pix,
               cos_i, f_star, with_axi=False):
    """Thin-disc sky image [Jy/pixel] (npix, npix) of one disc from the radial tables."""
    lnt, lnR, phi = consts
    # the disc's edges enter exactly: tables on radii clipped to [r_0, r_edge] (the last radius
    # with Sigma > 0: R_out or the fragmentation radius), sub-pixels outside masked
    healthy = (profile.sigma > 0) & (profile.h_sg > 0)
    r_lo = profile.r[0]
    r_hi = jnp.max(jnp.where(healthy, profile.r, r_lo))
    tau_t, A_t, B_t = _radial_tables(profile, jnp.clip(jnp.exp(lnt), r_lo, r_hi), nu_hz, kappa_fdg, t_irr, star,
                                     amplitude)
    lnR = lnR.astype(jnp.float64)
    inside = (lnR >= jnp.log(r_lo)) & (lnR <= jnp.log(r_hi))
    phi = phi.astype(jnp.float64)
    u = (lnR - lnt[0]) / (lnt[1] - lnt[0])  # uniform table in ln R: the position is arithmetic
    idx = jnp.clip(jnp.floor(u), 0, lnt.size - 2).astype(jnp.int32)
    w = jnp.clip(u - idx, 0.0, 1.0)

    def lerp(t):
        return t[idx] * (1.0 - w) + t[idx + 1] * w

    pattern = jnp.cos(m * ((lnR - jnp.log(a_cm)) / b - phi))  # Hall et al. 2016 Eq. 9-10
    tau0 = jnp.where(inside, lerp(tau_t), 0.0) / cos_i
    Bs = lerp(B_t)
    inten = formal_solution(Bs, tau0 * (1.0 + lerp(A_t) * pattern))  # rt.thin's I_nu, one definition
    pix = lambda a: a.reshape(npix, n_sub, npix, n_sub).mean(axis=(1, 3)) * omega_pix / const.JY  # noqa: E731
    img = pix(inten)
    if f_star is not None:  # star at the centre, a pixel corner for even npix: 1/4 in each of 4 pixels
        c = npix // 2
        img = img.at[c - 1:c + 1, c - 1:c + 1].add(0.25 * f_star)
    if not with_axi:
        return img
    img_axi = pix(formal_solution(Bs, tau0))  # the same disc with A = 0, on the same sub-pixels
    if f_star is not None:  # the spiral-free scene holds the star too (pipeline.run's spiral-free image does)
        img_axi = img_axi.at[c - 1:c + 1, c - 1:c + 1].add(0.25 * f_star)
    return img, img_axi


def _kernel(scene: MapScene, star, amplitude, exact_axi=True):
    """jit(lax.map) of the per-disc program for this scene (cached on the scene)."""
    key = (star, amplitude, exact_axi)
    cache = scene.__dict__.setdefault("_kernels", {})
    if key in cache:
        return cache[key]
    geom, beam, pix, n = scene.geom, scene.beam, scene.pixel_arcsec, scene.npix
    nu = scene.freq_ghz * 1e9
    f_star = None
    if star is not None:
        f_star = float(np.pi * (star.rstar_cm / (scene.distance_pc * const.PC)) ** 2
                       * float(planck_nu(nu, star.teff_k)) / const.JY)
    sky_fn = functools.partial(_sky_image, nu_hz=nu, star=star, amplitude=amplitude, npix=n, n_sub=scene.n_sub,
                               omega_pix=(pix * const.ARCSEC) ** 2, cos_i=float(np.cos(np.radians(scene.incl_deg))),
                               f_star=f_star)
    observer = scene.observer
    rms, area = scene.rms_jy_beam, scene.beam_area_pix

    def one(consts, pb, P, garr, item):
        # the geometry's arrays enter as arguments, not constants (XLA would constant-fold the
        # azimuthal average's searchsorted at compile time)
        geom_t = dataclasses.replace(geom, r=garr[0], bin_index=garr[1], bin_r=garr[2], bin_count=garr[3])
        prof, m, a_cm, b, t_irr, kfdg, key = item
        sky, sky_axi = sky_fn(consts, prof, m, a_cm, b, t_irr, kfdg, with_axi=True)
        # the spiral signal of the pipeline's eq. (1) without the sub-pixel sampling's leak of the
        # axisymmetric disc: x - <x> = (x - x_axi) - <x - x_axi> + (x_axi - <x_axi>), and the last
        # term (pixels at one radius average different sub-pixel radii) is dropped
        s = detect.spiral_signal(sky, geom_t, beam, pix, pb, spiral_free=sky_axi if exact_axi else None)
        snr = detect.matched_filter_snr(s, P)
        noisy, clean = observer(sky, key)
        return {"snr_spiral": snr, "peak_snr": jnp.max(clean) / rms, "flux_model_jy": jnp.sum(sky),
                "flux_recovered_jy": jnp.sum(noisy) / area, "template": s, "noisy": noisy}

    @functools.partial(jax.jit, static_argnames=("batch_size", "images"))
    def run(consts, pb, P, garr, items, batch_size=None, images=True):
        def f(item):
            out = one(consts, pb, P, garr, item)
            if not images:
                out = {k: v for k, v in out.items() if k not in ("template", "noisy")}
            return out

        return jax.lax.map(f, items, batch_size=batch_size)

    cache[key] = run
    return run


def sky_images(scene: MapScene, profile, *, m=10, a_au=13.5, b=0.38, t_irr=0.0, a_max_um=2000.0,
               dust_to_gas=0.01, star=None, amplitude="alpha"):
    """Sky images [Jy/pixel] (B, npix, npix) of a batch of discs (``profile`` batched, or one)."""
    prof = profile if profile.r.ndim == 2 else jax.tree_util.tree_map(lambda x: x[None], profile)
    B = prof.r.shape[0]
    items = _items(prof, B, m, a_au, b, t_irr, a_max_um, dust_to_gas, scene)
    consts = _consts(scene)
    nu = scene.freq_ghz * 1e9
    f_star = None
    if star is not None:
        f_star = float(np.pi * (star.rstar_cm / (scene.distance_pc * const.PC)) ** 2
                       * float(planck_nu(nu, star.teff_k)) / const.JY)
    fn = jax.jit(lambda c, it: jax.lax.map(lambda x: _sky_image(
        c, *x[:6], nu_hz=nu, star=star, amplitude=amplitude, npix=scene.npix, n_sub=scene.n_sub,
        omega_pix=(scene.pixel_arcsec * const.ARCSEC) ** 2, cos_i=float(np.cos(np.radians(scene.incl_deg))),
        f_star=f_star), it))
    return np.asarray(fn(consts, items[:6]))


def _consts(scene):
    return tuple(jnp.asarray(a) for a in (scene.ln_r_table, scene.ln_r, scene.phi))


def _bcast(x, B, dtype=np.float64):
    return jnp.asarray(np.broadcast_to(np.asarray(x, dtype=dtype), (B,)))


def _items(prof, B, m, a_au, b, t_irr, a_max_um, dust_to_gas, scene, keys=None):
    from .rt import thin

    amax = np.broadcast_to(np.asarray(a_max_um, np.float64), (B,))
    kap = {v: float(thin.dust_kappa_abs([scene.freq_ghz], v * 1e-4)[0]) for v in np.unique(amax)}
    kfdg = np.array([kap[v] for v in amax]) * np.broadcast_to(np.asarray(dust_to_gas, np.float64), (B,))
    if keys is None:
        keys = jax.random.split(jax.random.PRNGKey(0), B)
    return (prof, _bcast(m, B), _bcast(a_au, B) * const.AU, _bcast(b, B), _bcast(t_irr, B), jnp.asarray(kfdg), keys)


def _disc_flags(prof):
    """Per disc: mass [Msun], fragments, r_edge [au], alpha_grav_max, irradiated mass fraction."""
    from . import disc as _disc

    sig = np.asarray(prof.sigma)
    r = np.asarray(prof.r)
    st = np.asarray(prof.status)
    f = 2.0 * np.pi * r**2 * sig  # dM/dln r
    dl = np.diff(np.log(r), axis=-1)
    mass = np.sum(0.5 * (f[:, 1:] + f[:, :-1]) * dl, axis=-1)
    irr = st == _disc.STATUS_IRRADIATED
    fi = np.where(irr, f, 0.0)
    m_irr = np.sum(0.5 * (fi[:, 1:] + fi[:, :-1]) * dl, axis=-1)
    has = sig > 0
    last = np.where(has.any(-1), has.shape[-1] - 1 - np.argmax(has[:, ::-1], axis=-1), 0)
    r_edge = np.where(has.any(-1), r[np.arange(r.shape[0]), last], 0.0) / const.AU
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(mass > 0, m_irr / np.where(mass > 0, mass, 1.0), np.nan)
    return {"disc_mass_msun": mass / const.M_SUN, "fragments": np.asarray(_disc.fragments(prof)),
            "r_edge_au": r_edge, "alpha_grav_max": np.max(np.asarray(prof.alpha_grav), axis=-1),
            "irradiated_mass_fraction": frac, "spiral_erased": np.nan_to_num(frac, nan=0.0) > ERASED_MASS_FRACTION,
            "has_disc": has.any(-1)}


def detect_batch(scene: MapScene, mdot_msun_yr, r_out_au, t_irr_k=0.0, *, mstar_msun=1.0, r_in_au=1.0,
                 alpha_visc=0.01, m=10, a_au=13.5, b=0.38, a_max_um=2000.0, dust_to_gas=0.01, preset="physical",
                 n_radii=256, star=None, amplitude="alpha", seeds=None, arm_check=True, batch_size=None,
                 profile=None, calibration=None, calibration_blind=None, exact_axi=True) -> dict:
    """Detectability of a batch of discs in one scene (beam mode); arrays (B,) per quantity.

    Parameters broadcast to the batch (plain units: Msun/yr, au, K, Msun, um). ``star``: a
    ``rt.Star`` (heats the disc through semi_analytic_midplane and adds its flux at the centre, as
    pipeline.run's images do). ``seeds`` (B,): noise seed of each disc; its key is
    fold_in(PRNGKey(seed), 0), as pipeline.run's first frequency. ``arm_check``: the paper-like
    check on the noisy image (numpy, per disc). ``profile``: an already solved batched profile.
    ``exact_axi``: subtract the axisymmetric (A = 0) image, rendered on the same sub-pixels,
    before the azimuthal average (removes the sampling leak; pipeline.run does the same, so the two
    agree: tests/test_detect_paths.py; False: eq. (1) of the image itself, without it).

    Two verdicts from the same oracle S/N_spiral (the matched filter of the true spiral: an upper
    bound on the significance): ``p_detect_spiral``, the calibration of the paper-like arm check on
    the noisy image (docs/detect.md section 3; ``calibration``, default the beam table); and
    ``p_detect_blind``, the blind search's surrogate (``detect.blind_probability``;
    ``calibration_blind``, default ``load_calibration(mode="blind")``): the band's p_blind(S/N)
    where the disc edge lies beyond r_res = 2 FWHM m / (2 pi sin p) (docs/detect.md, "The maps'
    blind-search surrogate"), else 0, with FWHM = sqrt(bmaj bmin) of this scene's beam, d its
    distance, and the disc's own m and b. NaN where no blind table is stored.
    Returns QUANTITIES plus ``status`` (0 ok, 1 no disc)."""
    from .disc import solve_disc_cgs

    if profile is not None:
        B = int(profile.r.shape[0])
    else:
        shp = np.broadcast_shapes(*(np.shape(x) for x in (mdot_msun_yr, r_out_au, t_irr_k, mstar_msun)))
        B = int(shp[0]) if shp else 1
    if profile is None:
        bc = lambda x: np.broadcast_to(np.asarray(x, np.float64), (B,))  # noqa: E731
        profile = solve_disc_cgs(bc(mdot_msun_yr) * const.MSUN_PER_YR, bc(mstar_msun) * const.M_SUN, bc(t_irr_k),
                                 bc(alpha_visc), bc(r_in_au) * const.AU, bc(r_out_au) * const.AU, preset=preset,
                                 n_radii=int(n_radii))
    flags = _disc_flags(profile)
    seeds = np.zeros(B, np.int64) if seeds is None else np.broadcast_to(np.asarray(seeds, np.int64), (B,))
    keys = jnp.stack([jax.random.fold_in(jax.random.PRNGKey(int(s)), 0) for s in seeds])
    items = _items(profile, B, m, a_au, b, t_irr_k, a_max_um, dust_to_gas, scene, keys)
    run = _kernel(scene, star, amplitude, exact_axi)
    g = scene.geom
    garr = (jnp.asarray(g.r), jnp.asarray(g.bin_index), jnp.asarray(g.bin_r), jnp.asarray(g.bin_count))
    out = run(_consts(scene), jnp.asarray(scene.pb), jnp.asarray(scene.noise_power), garr, items,
              batch_size=batch_size, images=bool(arm_check))
    out = {k: np.asarray(v) for k, v in out.items()}
    # the beam observer's calibration (obs_scene.mode is "beam" for every MapScene)
    cal = calibration if calibration is not None else detect.load_calibration(mode=scene.obs_scene.mode)
    res = {k: out[k] for k in ("snr_spiral", "peak_snr", "flux_model_jy", "flux_recovered_jy")}
    res["p_detect_spiral"] = (np.asarray(cal.probability(res["snr_spiral"], scene.freq_ghz)) if cal is not None
                              else np.full(B, np.nan))
    cal_b = calibration_blind if calibration_blind is not None else detect.load_calibration(mode="blind")
    fwhm = float(np.sqrt(scene.beam.bmaj * scene.beam.bmin))
    bc_f = lambda x: np.broadcast_to(np.asarray(x, np.float64), (B,))  # noqa: E731
    res["p_detect_blind"] = (detect.blind_probability(res["snr_spiral"], scene.freq_ghz, flags["r_edge_au"],
                                                      scene.distance_pc, fwhm, m=bc_f(m), b=bc_f(b), calibration=cal_b)
                             if cal_b is not None else np.full(B, np.nan))
    res["rms_jy_beam"] = np.full(B, scene.rms_jy_beam)
    res["arm_detected"] = np.zeros(B, bool)
    res["arm_fraction"] = np.full(B, np.nan)
    res["resolved"] = np.ones(B, bool)  # False: no contrast ring at this beam (detect.NOT_RESOLVED)
    if arm_check:
        for i in range(B):
            if not flags["has_disc"][i]:
                continue
            rings = detect.contrast_rings(out["template"][i], scene.geom, scene.beam,
                                          r_max=flags["r_edge_au"][i] / scene.distance_pc)
            chk = detect.spiral_check(out["noisy"][i], rings, scene.rms_jy_beam)
            res["arm_detected"][i] = bool(chk["detected"])
            res["arm_fraction"][i] = float(chk["fraction"])
            res["resolved"][i] = bool(chk["resolved"])
    res.update({k: v for k, v in flags.items() if k != "has_disc"})
    status = np.where(flags["has_disc"], 0, 1).astype(np.int32)
    for k in res:
        if res[k].dtype.kind == "f":
            res[k] = np.where(status == 0, res[k], np.nan)
    res["status"] = status
    return res


def field_for(r_edge_au, distance_pc, bmaj_arcsec):
    """Field of view [arcsec] that pipeline.choose_fidelity gives a disc of edge radius r_edge."""
    return 2.0 * (1.15 * np.asarray(r_edge_au) / distance_pc + 2.0 * bmaj_arcsec)
