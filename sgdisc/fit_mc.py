"""The Monte Carlo outer loop of the fit: a defect correction for the thin-disc forward model
(docs/fit.md, "Data sgdisc did not make"; issue 16).

The fit's forward model ``thin(theta)`` (:class:`sgdisc.fit.ThinDiscModel`: one semi-analytic
temperature per radius, the exact formal solution of a thin vertically isothermal disc) is fast
and differentiable but not the model ``sgdisc run`` computes at high fidelity, ``full(theta)``:
the 3D density of :mod:`sgdisc.structure`, Monte Carlo radiative-equilibrium temperatures
(:func:`sgdisc.rt.dust_temperature`, diffusion fill-in of the optically thick interior, as in
``sgdisc.run_model``) and the ray-traced image (:func:`sgdisc.rt.render_image`). The outer loop
fits with the cheap model and corrects it with the expensive one, held fixed:

    theta_{k+1} = argmin_theta chi^2[ thin(theta) + D_k ],    D_k = full(theta_k) - thin(theta_k)

(defect correction, e.g. Stetter 1978, Numer. Math. 29, 425; Boehmer, Hemker & Stetter 1984). A
fixed point theta* has thin(theta*) + D = full(theta*) and J_thin^T W r = 0 for the full model's
residual r = data - full(theta*): it is the full model's best fit where that residual is noise
or the two Jacobians agree, reached without differentiating through the Monte Carlo (otherwise it
is off by ~ (J^T W J)^-1 (J_full - J_thin)^T W r). It converges where the thin model's Jacobian is
close to the full one's (contraction factor ~ ||1 - J_thin^+ J_full||).

Where D lives (``correction="image"``): in the **disc frame**. full and thin are rendered face-on
at PA = 0 and no offset, on a grid ``oversample`` times finer than the model's, and D is carried
as surface brightness in disc-plane coordinates: at parameters theta each sub-sample of the
model's pixels is mapped to the disc plane (:func:`sgdisc.rt.thin.sky_to_disc`) and D is sampled
there (Keys' cubic convolution, C^1: :func:`cubic_sample`). So D turns and moves with the disc when PA, dx, dy change (a correction fixed in
the sky frame, or a fixed visibility offset, would pin the spiral's phase and the centre to
theta_k's values and pull the refit towards them); it is exact for rotations and shifts and
first-order for changes of inclination (the thin model's 1/cos i optical depth is not applied to
D). The star is left out of D (both models put it at the disc centre). Resampling the fine
reference image onto the model's coarse sub-samples is not the model's own coarse rendering (the
thin model's n_sub = 3 point samples of 12 au pixels miss part of the steep inner disc: 7 % rms
on case C), so D also carries a fixed sky-frame term S_k[thin_ref(theta_k)] - thin(theta_k)
(S_k: the sampler at theta_k): with it, thin(theta_k) + D = S_k[full(theta_k)] exactly, and a
fixed point is a best fit of the sampled full model.

``correction="t_table"`` is the simpler variant: the thin model takes the Monte Carlo's
**emission temperature** at theta_k as a fixed T(R) (:func:`emission_temperature_table`:
B(T_em)(1 - e^-tau) = the column's formal solution face-on at the observing frequency); it
corrects the temperature, not the structure. ``"both"``: the t_table in the thin model plus D of
what remains (the thin model's Jacobian then carries the Monte Carlo temperature).

Stopping rule: stop after iteration k >= 1 when |log Mdot_k - log Mdot_(k-1)| < the Laplace 1-sigma
of log Mdot_k (or ``tol_log_mdot``, if larger), or after ``n_outer`` corrections; a refit whose
optimiser did not converge stops the loop unconverged. Every iteration (0: the plain thin fit) is
recorded with its parameters, errors, chi^2/dof, Monte Carlo packets and noise, and times.

Monte Carlo noise: the temperature's K/2 independent part runs (``TemperatureResult.parts``) give
the image noise of D (:func:`sgdisc.fidelity.mc_image_noise`'s estimator); its expected chi^2 in
the loss, ``mc_noise_chi2`` = E[chi^2(n_MC)], is recorded: packets are enough when it is small
against the number of data (the MC noise then does not move the fit).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const
from . import fit as _fit

__all__ = ["DiscFrameCorrection", "FullImage", "OuterIteration", "MCLoopResult", "full_model_image",
           "disc_frame_correction", "sky_image_as_full_image",
           "thin_reference_image", "thin_sky_no_star", "emission_temperature_table", "fit_with_mc_correction", "CORRECTIONS"]

CORRECTIONS = ("image", "t_table", "both")


# ------------------------------------------------------------------------ the model discrepancy
DISCREPANCY_FILE = "data/fit/model_discrepancy.json"


def model_discrepancy(preset: str, correction: str = "image") -> Optional[dict]:
    """The loop's model discrepancy, calibrated on data sgdisc did not make (Hyperion temperatures
    and images, CASA visibilities: tests/data/othercode) by ``experiments/othercode_calibrate.py``:
    the 1-sigma error of the loop's fixed point that its statistical, Monte Carlo and loop terms
    leave out (the root of mean_i r_i^2 / (s_i^2 + sigma_model^2) = 1 over the calibration fits,
    r_i = fit - truth, s_i the other terms; floor 0), for log_mdot [dex] and r_out_au [fraction of
    R_out]. Returns
    the file's record for this correction ({"sigma": {...}, "datasets": [...], ...}), or None
    where it was not calibrated. ``preset`` is recorded with it: the calibration pools the fits
    of each preset to its own data (the preset as such is a separate systematic: refit with the
    other one)."""
    import json
    from importlib import resources

    try:
        doc = json.loads(resources.files("sgdisc").joinpath(DISCREPANCY_FILE).read_text())
    except FileNotFoundError:
        return None
    rec = doc.get("corrections", {}).get(correction)
    if rec is None:
        return None
    return {**rec, "preset": preset, "source": doc.get("source", ""), "made_by": doc.get("made_by", "")}


# ------------------------------------------------------------------------------ the correction
@dataclasses.dataclass(frozen=True, eq=False)
class DiscFrameCorrection:
    """A fixed additive correction D to the thin model's sky, in the disc frame.

    image: (n, n) [Jy per pixel of ``pixel_arcsec``], the disc seen face-on at PA = 0 with its
    centre at the image centre ((n - 1)/2, (n - 1)/2), column index to the west, row to the north
    (the thin model's conventions, :mod:`sgdisc.rt.thin`). :meth:`sky` samples it on a model grid
    for parameters p: pixel (i, j) of the reference image holds the disc-plane point
    x = Y_ref, y = -X_ref (``sky_to_disc`` at PA = 0, i = 0), X_ref = (i - (n - 1)/2) px.
    sky_fixed: optional (npix, npix) [Jy/pixel] added on the model grid as it is (the loop's
    resampling term, which makes thin + D equal the sampled full model exactly at theta_k)."""

    image: np.ndarray
    pixel_arcsec: float
    sky_fixed: Optional[np.ndarray] = None

    @property
    def flux_jy(self) -> float:
        return float(np.sum(self.image)) + (0.0 if self.sky_fixed is None else float(np.sum(self.sky_fixed)))

    def sky(self, grid, p, distance_pc, l0=0.0, m0=0.0):
        """D on ``grid`` (:class:`sgdisc.rt.thin.PixelGrid`) [Jy/pixel] for physical parameters p
        (incl_deg, pa_deg, dx_arcsec, dy_arcsec; jnp, differentiable): the mean over each pixel's
        n_sub x n_sub sub-samples of the interpolated surface brightness of D at the
        disc-plane point the sub-sample sees (:func:`cubic_sample`: C^1 in theta); (l0, m0): the grid centre's offset from the phase
        centre (``ThinDiscModel.centre_offset_arcsec``)."""
        from .rt.thin import sky_to_disc

        X, Y = grid.subsample_xy()
        x, y = sky_to_disc(jnp.asarray(X), jnp.asarray(Y), distance_pc, p["incl_deg"], p["pa_deg"],
                           p["dx_arcsec"] - l0, p["dy_arcsec"] - m0)
        scale = const.ARCSEC * distance_pc * const.PC
        x_ref, y_ref = -y / scale, x / scale  # (X_ref, Y_ref) [arcsec] in the face-on, PA = 0 frame
        n = self.image.shape[0]
        col = x_ref / self.pixel_arcsec + (n - 1) / 2.0
        row = y_ref / self.pixel_arcsec + (n - 1) / 2.0
        s = cubic_sample(jnp.asarray(self.image), row, col)
        s = s * (grid.pixel_arcsec / self.pixel_arcsec) ** 2  # Jy per reference pixel -> per model pixel
        k, nm = grid.n_sub, grid.npix
        out = s.reshape(nm, k, nm, k).mean(axis=(1, 3))
        return out if self.sky_fixed is None else out + jnp.asarray(self.sky_fixed)


def _keys_weights(f):
    """The four weights of Keys' cubic convolution (a = -1/2, Catmull-Rom) for the taps at offsets
    -1, 0, 1, 2 from floor(u), f = u - floor(u) in [0, 1): W(f + 1), W(f), W(1 - f), W(2 - f) with
    W(t) = 3/2 |t|^3 - 5/2 |t|^2 + 1 (|t| <= 1), -1/2 |t|^3 + 5/2 |t|^2 - 4 |t| + 2 (1 < |t| < 2)."""
    f2, f3 = f * f, f * f * f
    return jnp.stack([-0.5 * f3 + f2 - 0.5 * f, 1.5 * f3 - 2.5 * f2 + 1.0, -1.5 * f3 + 2.0 * f2 + 0.5 * f,
                      0.5 * f3 - 0.5 * f2], axis=-1)


def cubic_sample(image, row, col):
    """``image`` (n, n) at fractional pixel coordinates (row, col) (any shape; pixel centres at
    integers), zero outside: Keys' cubic convolution (Keys 1981, IEEE Trans. ASSP 29, 1153; a = -1/2),
    separable over 4 x 4 taps. It interpolates (exact at pixel centres), reproduces quadratics, and
    is C^1 in the coordinates. Bilinear sampling (order 1) is only C^0: its derivative jumps each
    time a sample crosses a pixel centre, and with the loop's n_sub sub-samples on the reference
    pixels' own lattice (n_sub = oversample) every sample crosses at once when the disc moves, so
    chi^2 had kinks one reference pixel apart in dx, dy that stalled the refits (case C)."""
    n0, n1 = image.shape
    pad = jnp.pad(image, 2)  # zeros: taps outside the image contribute nothing (mode 'constant', cval 0)
    r0, c0 = jnp.floor(row), jnp.floor(col)
    wr, wc = _keys_weights(row - r0), _keys_weights(col - c0)
    taps = jnp.arange(-1, 3)
    ir = jnp.clip(r0.astype(jnp.int32)[..., None] + taps + 2, 0, n0 + 3)  # (..., 4) into the padded image
    ic = jnp.clip(c0.astype(jnp.int32)[..., None] + taps + 2, 0, n1 + 3)
    vals = pad[ir[..., :, None], ic[..., None, :]]  # (..., 4, 4)
    return jnp.einsum("...a,...b,...ab->...", wr, wc, vals)


# ---------------------------------------------------------------------------- the two models
@dataclasses.dataclass(frozen=True, eq=False)
class FullImage:
    """sgdisc's full model at one theta, face-on at PA = 0 in the disc frame: ``image`` (n, n)
    [Jy/pixel of ``pixel_arcsec``, the star left out], ``noise`` (P, n, n) the Monte Carlo part
    deviations (sum_p noise_p noise_p^T estimates the image's MC covariance; None without parts),
    ``t_table`` (R_cm, T_em) the emission temperature, the packets, grid shape and wall times."""

    image: np.ndarray
    pixel_arcsec: float
    noise: Optional[np.ndarray]
    t_table: Optional[tuple]
    n_packets: int
    grid_shape: tuple
    mc_seconds: float
    image_seconds: float
    info: dict = dataclasses.field(default_factory=dict)


def _reference_grid(model, oversample: int):
    from .rt import thin

    g = model.grid
    return thin.PixelGrid(npix=int(g.npix * oversample), pixel_arcsec=g.pixel_arcsec / oversample, n_sub=g.n_sub)


def _face_on(p: dict) -> dict:
    return {**p, "incl_deg": jnp.asarray(0.0), "pa_deg": jnp.asarray(0.0), "dx_arcsec": jnp.asarray(0.0),
            "dy_arcsec": jnp.asarray(0.0)}


def thin_reference_image(model, p: dict, m, oversample: int = 3) -> np.ndarray:
    """thin(theta) face-on at PA = 0, centred, without the star, on the reference grid (the model's
    pixels / ``oversample``) [Jy/pixel]: the thin half of D."""
    return np.asarray(model.thin_image(_face_on(p), m, grid=_reference_grid(model, oversample), star_in_image=False,
                                       phase_centre=False))


def thin_sky_no_star(model, p: dict, m) -> np.ndarray:
    """thin(theta) on the model grid [Jy/pixel] without the star (``ThinDiscModel.sky`` less the star)."""
    return np.asarray(model.thin_image(p, m, star_in_image=False))


def emission_temperature_table(grid, rho_dust, temperature, kappa_abs: float, freq_ghz: float):
    """(R_cm, T_em): a temperature field on a spherical grid as the face-on thin-disc emission
    temperature at one frequency. Along each column (the cells of one radius from pole to pole,
    path r dtheta; a mirrored grid's lower half is the upper one reflected) I = sum_j B(T_j)
    e^(-tau_<j) (1 - e^(-tau_j)), and B(T_em)(1 - e^(-tau)) = I (Rybicki & Lightman 1979 Eq. 1.30).
    rho_dust, temperature: (n_species, n_r, n_theta, n_phi); the dust is summed over species and
    averaged over phi (T weighted by rho). kappa_abs [cm^2/g of dust] at freq_ghz."""
    from .blackbody import planck_nu

    rho = np.asarray(rho_dust, float)
    T = np.asarray(temperature, float)
    rho = rho[None] if rho.ndim == 3 else rho
    T = T[None] if T.ndim == 3 else T
    w = rho.sum(axis=(0, 3))  # (n_r, n_theta)
    t_col = np.where(w > 0, np.sum(rho * T, axis=(0, 3)) / np.where(w > 0, w, 1.0), 0.0)
    rho_col = w / rho.shape[3]
    tw = np.asarray(grid.theta_walls)
    dth = np.diff(tw)
    if grid.mirror:  # pole -> midplane, then the reflection midplane -> pole
        rho_col = np.concatenate([rho_col, rho_col[:, ::-1]], axis=1)
        t_col = np.concatenate([t_col, t_col[:, ::-1]], axis=1)
        dth = np.concatenate([dth, dth[::-1]])
    r = np.asarray(grid.r_centres)
    dtau = kappa_abs * rho_col * r[:, None] * dth[None, :]
    nu = freq_ghz * 1e9
    B = np.asarray(planck_nu(nu, np.maximum(t_col, 1e-3)))
    tau_before = np.cumsum(dtau, axis=1) - dtau
    intensity = np.sum(B * np.exp(-tau_before) * -np.expm1(-dtau), axis=1)
    tau = dtau.sum(axis=1)
    b_em = intensity / np.maximum(-np.expm1(-tau), 1e-300)
    h, k, c = const.H_PLANCK, const.K_B, const.C_LIGHT
    with np.errstate(over="ignore", divide="ignore"):
        t_em = h * nu / k / np.log1p(2 * h * nu**3 / c**2 / np.maximum(b_em, 1e-300))
    ok = (tau > 0) & np.isfinite(t_em) & (t_em > 0)
    if ok.sum() < 2:
        raise ValueError("temperature: fewer than two radii with dust, no emission temperature table")
    return r[ok], t_em[ok]


def loop_grid_cells(problem, m, grid_kwargs: Optional[dict] = None) -> int:
    """A bound on the cells of the grid :func:`full_model_image` builds during the loop on
    ``problem`` (a :class:`sgdisc.fit.FitProblem`) at arm number m: ``sgdisc.grid.choose_grid``
    on the model's profile at the start, R_out at its upper bound where it is free; nothing is
    built. For the plan (``sgdisc.plan.plan_fit``) before the loop runs."""
    from .grid import choose_grid

    p = {n: float(v) for n, v in problem.params(problem.z_init).items()}
    if "r_out_au" in problem.free:
        p["r_out_au"] = float(problem.specs["r_out_au"].hi)
    model = problem.model
    q = _face_on({k: jnp.asarray(v, jnp.float64) for k, v in p.items()})
    prof = jax.tree_util.tree_map(lambda a: np.asarray(a) if isinstance(a, jax.Array) else a, model.profile(q))
    sp = model.spiral(m)
    g = choose_grid(prof, m=float(np.asarray(sp.m)), b=float(np.asarray(sp.b)), **(grid_kwargs or {}))
    return int(np.prod(g.shape))


def full_model_image(model, p: dict, m, *, key, n_packets: int = 200_000, temperature: str = "mcrt-2d",
                     accretion_heating=True, n_dust: int = 1, oversample: int = 3, grid_kwargs: Optional[dict] = None,
                     want_t_table: bool = True) -> FullImage:
    """sgdisc's full model at physical parameters p (dict, as ``FitProblem.params``) and m, face-on
    at PA = 0 in the disc frame on the reference grid (the model's pixels / ``oversample``).

    The chain of ``sgdisc.run_model`` at high fidelity: the tapered profile of the fit
    (``ThinDiscModel.profile``, so that full and thin describe the same disc), the 3D density
    (:func:`sgdisc.structure.build_disc_model` on :func:`sgdisc.grid.choose_grid`'s arm-resolving
    grid, ``grid_kwargs`` go there; n_dust well-mixed size bins, a_max and dust/gas from p; one
    bin is the thin model's size-averaged opacity), Monte Carlo temperatures
    (:func:`sgdisc.rt.dust_temperature` with ``temperature`` 'mcrt-2d' or 'mcrt-3d', the model's
    star, T_irr, ``accretion_heating`` (True: the solver's dissipation, as the pipeline; False:
    the star alone), the diffusion fill-in with tau_all = ``fidelity.MC_TAU_ALL``; PRNG ``key``)
    and the ray trace at the model's frequency (:func:`sgdisc.rt.render_image`, absorption only,
    without the star)."""
    from . import dust as _dust
    from . import fidelity, rt, structure

    if temperature not in ("mcrt-2d", "mcrt-3d"):
        raise ValueError(f"temperature must be 'mcrt-2d' or 'mcrt-3d', got {temperature!r}")
    if not (isinstance(n_packets, (int, np.integer)) and n_packets >= 1000):
        raise ValueError(f"n_packets must be an integer >= 1000, got {n_packets!r}")
    if model.star is None and accretion_heating is False:
        raise ValueError("model.star: the Monte Carlo needs a source (a star, or accretion_heating)")
    q = _face_on({k: jnp.asarray(v, jnp.float64) for k, v in p.items()})
    prof = model.profile(q)
    prof = jax.tree_util.tree_map(lambda a: np.asarray(a) if isinstance(a, jax.Array) else a, prof)
    sp = model.spiral(m)
    sp = dataclasses.replace(sp, m=float(np.asarray(sp.m)))
    dustp = _dust.make_dust_params(n_dust=int(n_dust), a_max=float(q["a_max_mm"]) * 1e3,
                                   dust_to_gas=float(q["dust_to_gas"]))
    t0 = time.perf_counter()
    dm = structure.build_disc_model(prof, spiral=sp, dust=dustp, **(grid_kwargs or {}))
    kabs, ksca, g, lam = dm.dust_opacities()
    opac = [dict(lam_um=lam, kabs=kabs[i], ksca=ksca[i], g=g[i]) for i in range(kabs.shape[0])]
    T = rt.dust_temperature(temperature, dm.grid, rho=dm.rho_dust, opacities=opac, star=model.star,
                            t_irr=float(q["t_irr_k"]), n_packets=int(n_packets), key=key, profile=prof,
                            accretion_heating=accretion_heating, rho_gas=dm.rho_gas, config=fidelity.mc_config(),
                            diffusion=True, tau_all=fidelity.MC_TAU_ALL)
    t1 = time.perf_counter()
    ref = _reference_grid(model, oversample)
    cam = rt.make_camera(dm.grid, ref.npix, pixel_arcsec=ref.pixel_arcsec, distance_pc=model.distance_pc,
                         incl_deg=0.0, pa_deg=0.0)
    f = [model.freq_ghz]
    img = np.asarray(rt.render_image(cam, dm.rho_dust, np.asarray(T.temperature), opac, freq_ghz=f))[0]
    noise = None
    if T.parts is not None:
        parts = np.stack([np.asarray(rt.render_image(cam, dm.rho_dust, tp, opac, freq_ghz=f))[0] for tp in T.parts])
        P = parts.shape[0]
        noise = (parts - parts.mean(0)[None]) / math.sqrt(P * (P - 1))
    t_tab = None
    if want_t_table:
        from .rt.thin import dust_kappa_abs

        kap = float(np.asarray(dust_kappa_abs(np.array([model.freq_ghz]), float(q["a_max_mm"]) * 0.1))[0])
        t_tab = emission_temperature_table(dm.grid, dm.rho_dust, T.temperature, kap, model.freq_ghz)
    info = {"temperature": temperature, "accretion_heating": accretion_heating, "n_dust": int(n_dust),
            "flux_jy": float(img.sum())}
    if T.diffusion is not None:
        info["diffusion_fraction"] = float(T.diffusion.fraction)
    return FullImage(img, ref.pixel_arcsec, noise, t_tab, int(n_packets), tuple(dm.grid.shape), t1 - t0,
                     time.perf_counter() - t1, info)


def disc_frame_correction(model, full: FullImage, p: dict, m, oversample: int = 3) -> DiscFrameCorrection:
    """The loop's correction at theta_k = p: D = full(theta_k) - thin(theta_k) in the disc frame,
    with the resampling term S_k[thin_ref(theta_k)] - thin(theta_k) on the model grid, so that at
    theta_k thin + D = S_k[full] exactly (S_k: the disc-frame sampler at theta_k). ``model``: the
    thin model without a sky correction (with the t_table of the 'both' variant, if any)."""
    t_ref = thin_reference_image(model, p, m, oversample)
    D = np.asarray(full.image - t_ref, float)
    l0, m0 = model.centre_offset_arcsec
    fixed = np.asarray(DiscFrameCorrection(t_ref, float(full.pixel_arcsec)).sky(model.grid, p, model.distance_pc,
                                                                                l0, m0)) - thin_sky_no_star(model, p, m)
    return DiscFrameCorrection(D, float(full.pixel_arcsec), fixed)


def sky_image_as_full_image(sky, sky_pixel_arcsec: float, model, p: dict, oversample: int = 3,
                            sub: int = 6) -> FullImage:
    """Another model's sky image as the loop's ``full`` image: ``sky`` (N, N) [Jy/pixel of
    ``sky_pixel_arcsec``; column index to the west, row to the north, the phase centre at pixel
    ((N-1)/2, (N-1)/2), as a sky-model FITS with CRPIX = N/2 + 0.5 and RA increasing to the left]
    turned into the disc frame of p (face-on only: PA and offsets) on the reference grid (the
    model's pixels / ``oversample``; each reference pixel the mean of sub x sub bilinear samples).
    With it, :func:`disc_frame_correction` makes thin + D equal that image at p: e.g. another
    radiative-transfer code's image of the same disc (experiments/othercode_discrepancy.py)."""
    from scipy.ndimage import map_coordinates

    sky = np.asarray(sky, float)
    if sky.ndim != 2 or sky.shape[0] != sky.shape[1]:
        raise ValueError(f"sky: a square 2D image, got shape {sky.shape}")
    if abs(float(p["incl_deg"])) > 1e-9:
        raise ValueError("p.incl_deg: a sky image can be turned into the disc frame only for a face-on disc")
    ref = _reference_grid(model, oversample)
    n, px = ref.npix, ref.pixel_arcsec
    f = (np.arange(n * sub) + 0.5) / sub - n / 2.0
    Xr, Yr = np.meshgrid(f * px, f * px, indexing="xy")
    u, v = Yr, -Xr  # the disc-plane point (x, y) = (Y_ref, -X_ref) of each sample [arcsec]
    pa = np.deg2rad(float(p["pa_deg"]))
    X = -u * np.sin(pa) - v * np.cos(pa) - float(p["dx_arcsec"])  # rt.thin.sky_to_disc inverted at i = 0
    Y = u * np.cos(pa) - v * np.sin(pa) + float(p["dy_arcsec"])
    N = sky.shape[0]
    col, row = X / sky_pixel_arcsec + (N - 1) / 2.0, Y / sky_pixel_arcsec + (N - 1) / 2.0
    s = map_coordinates(sky, [row.ravel(), col.ravel()], order=1, mode="constant").reshape(row.shape)
    img = s.reshape(n, sub, n, sub).mean(axis=(1, 3)) * (px / sky_pixel_arcsec) ** 2
    return FullImage(img, px, None, None, 0, (), 0.0, 0.0, {"source": "sky image", "flux_jy": float(img.sum())})


def discrepancy_shifts(prog, model, full: FullImage, p: dict, m, z, arrs: dict, params: dict, patterns: dict,
                       solver: str = "lm", rtol: float = 1e-7, atol: float = 1e-7, max_steps: int = 200,
                       oversample: int = 3) -> dict:
    """How far this fit moves if the full model carries a measured brightness error.

    patterns: {name: (R_au, ratio)}, the axisymmetric ratio other-code image / sgdisc full model
    measured at the truth of a calibration dataset (annulus means; experiments/othercode_discrepancy.py,
    stored in sgdisc/data/fit/model_discrepancy.json). For each, the full image at p times
    ratio(R) (R the reference pixel's radius in the disc frame [au]; 1 beyond the pattern's last
    radius, its first value inside its first), its correction D_j, and a refit from z with the
    shared program: the shift of every free parameter from ``params`` (the refit with D itself).
    model: the thin model without a sky correction; arrs: the refit's arrays (a t_table kept).
    Returns {name: {param: shift}} (physical units)."""
    n = full.image.shape[0]
    y, x = np.indices(full.image.shape)
    r_au = np.hypot(x - (n - 1) / 2, y - (n - 1) / 2) * full.pixel_arcsec * model.distance_pc
    prob = prog.template
    out = {}
    for name, (r_j, q_j) in patterns.items():
        q = np.interp(r_au, np.asarray(r_j, float), np.asarray(q_j, float), right=1.0)
        cj = disc_frame_correction(model, dataclasses.replace(full, image=np.asarray(full.image * q, float)), p, m,
                                   oversample)
        aj = {**arrs, "D": jnp.asarray(cj.image), "fixed": jnp.asarray(cj.sky_fixed)}
        rj, _, _ = _refit(prog, int(m), np.asarray(z), aj, solver, rtol, atol, max_steps)
        out[name] = {k: float(rj.best.params[k]) - float(params[k]) for k in prob.free}
    return out


# -------------------------------------------------------------------------------- the loop
@dataclasses.dataclass(frozen=True)
class OuterIteration:
    """One outer iteration: k (0 = the plain thin fit), the best-fit params/errors (physical),
    chi^2 and chi^2/dof, the change of log Mdot from iteration k - 1 (NaN for k = 0), the full
    model's packets, flux and MC noise chi^2 (its expected chi^2 in the loss; 0/NaN for k = 0),
    the correction's flux [Jy] and the wall times of the full model and of the refit [s]."""

    k: int
    params: dict
    errors: dict
    chi2: float
    chi2_reduced: float
    dlog_mdot: float
    n_packets: int
    full_flux_jy: float
    correction_flux_jy: float
    mc_noise_chi2: float
    full_seconds: float
    fit_seconds: float
    info: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True, eq=False)
class MCLoopResult:
    """The outer loop: ``history`` (tuple of :class:`OuterIteration`, the plain fit first),
    ``fit`` (the last :class:`sgdisc.fit.FitResult`), ``problem`` (its FitProblem, the correction
    in its model), ``converged`` (the stopping rule was met), ``correction`` (the variant),
    ``mc_cov`` (the physical covariance of the free parameters from the Monte Carlo noise of the
    last D, :func:`_mc_parameter_covariance`; None without part runs), ``stop_reason``."""

    history: tuple
    fit: object
    problem: object
    converged: bool
    correction: str
    mc_cov: Optional[np.ndarray] = None
    stop_reason: str = ""
    # {pattern name: {param: shift}}: the last refit's move when the full model carries each measured
    # brightness error (:func:`discrepancy_shifts`); None where not computed
    discrepancy_shifts: Optional[dict] = None

    def discrepancy_sigma(self) -> Optional[dict]:
        """The rms of ``discrepancy_shifts`` over the patterns, per free parameter (log_mdot in dex;
        r_out_au as a fraction of R_out, as :meth:`error_budget` takes a discrepancy): the
        radiative-transfer systematic that ``sgdisc fit`` quotes beside the budget (docs/fit.md);
        None where no shifts were computed."""
        if not self.discrepancy_shifts:
            return None
        names = list(self.discrepancy_shifts)
        out = {}
        for n in self.problem.free:
            v = np.array([float(self.discrepancy_shifts[j][n]) for j in names])
            out[n] = float(np.sqrt(np.mean(v**2)))
        if "r_out_au" in out:
            out["r_out_au"] /= float(self.params["r_out_au"])
        return out

    @property
    def params(self) -> dict:
        return self.history[-1].params

    @property
    def errors(self) -> dict:
        return self.history[-1].errors

    def table(self) -> list:
        return [dataclasses.asdict(h) for h in self.history]

    def error_budget(self, discrepancy: Optional[dict] = None) -> dict:
        """1-sigma error per free parameter, by source, added in quadrature:

        - ``statistical``: the last refit's Laplace error (thermal noise of the data);
        - ``monte_carlo``: the Monte Carlo noise of the last correction D propagated to the
          parameters (``mc_cov``);
        - ``loop``: |x_k - x_(k-1)|, the last outer step (what the loop may still move);
        - ``model``: the model discrepancy, ``discrepancy[name]`` (log_mdot in dex; r_out_au as a
          fraction of R_out), calibrated on data sgdisc did not make
          (:func:`model_discrepancy`); 0 where none is given.

        Returns {name: {"statistical", "monte_carlo", "loop", "model", "total"}}."""
        disc = dict(discrepancy or {})
        last = self.history[-1]
        prev = self.history[-2] if len(self.history) > 1 else None
        free = tuple(self.problem.free)
        mc = np.sqrt(np.clip(np.diag(self.mc_cov), 0.0, None)) if self.mc_cov is not None else np.zeros(len(free))
        out = {}
        for j, n in enumerate(free):
            st = float(last.errors.get(n, 0.0))
            lp = abs(float(last.params[n]) - float(prev.params[n])) if prev is not None else 0.0
            md = float(disc.get(n, 0.0))
            if n == "r_out_au":
                md *= float(last.params[n])
            tot = math.sqrt(st**2 + float(mc[j]) ** 2 + lp**2 + md**2)
            out[n] = {"statistical": st, "monte_carlo": float(mc[j]), "loop": lp, "model": md, "total": tot}
        return out


def _record(k, res, prev, n_packets=0, full_flux=float("nan"), corr_flux=0.0, mc_chi2=float("nan"), t_full=0.0,
            t_fit=0.0, info=None) -> OuterIteration:
    b = res.best
    lm = float(b.params["log_mdot"])
    d = float("nan") if prev is None else lm - float(prev.params["log_mdot"])
    return OuterIteration(k, dict(b.params), dict(b.errors), float(b.gof["chi2"]), float(b.gof["chi2_reduced"]), d,
                          int(n_packets), float(full_flux), float(corr_flux), float(mc_chi2), float(t_full),
                          float(t_fit), dict(info or {}))


def _mc_noise_chi2(problem, corr_grid_noise) -> float:
    """E[chi^2] of the Monte Carlo noise of D in the loss: sum_p |W A d_p|^2 over the part
    deviations d_p (sampled on the model grid at the best fit), A the loss's linear sky -> data map."""
    loss = problem.loss
    tot = 0.0
    for d in corr_grid_noise:
        if isinstance(loss, _fit.UVLoss):
            r = loss.model_vis(jnp.asarray(d)) * loss.inv_sigma
            tot += float(jnp.sum(r.real**2 + r.imag**2))
        else:
            R = jnp.fft.rfft2(loss.model_image(jnp.asarray(d)))
            tot += float(jnp.sum(loss.weights * (R.real**2 + R.imag**2)))
    return tot


T_TABLE_POINTS = 160  # the Monte Carlo T(R) table, resampled to a fixed shape for the shared refit program


def fixed_shape_t_table(t_table, n: int = T_TABLE_POINTS) -> tuple:
    """(R_cm, T_K) resampled log-log onto n radii geometrically spaced over its own span (the thin
    model interpolates it log-log with the end values held): a table of one shape for every outer
    iteration, so that the refits' compiled program takes it as an argument."""
    r, T = (np.asarray(x, float) for x in t_table)
    rr = np.geomspace(r[0], r[-1], int(n))
    return rr, np.exp(np.interp(np.log(rr), np.log(r), np.log(T)))


class _RefitProgram:
    """The outer loop's refits as one compiled program. The correction's arrays (D, the resampling
    term, the Monte Carlo T table) are arguments of the jitted optimiser and Gauss-Newton functions,
    not constants baked into them: every outer iteration after the first reuses the program, and JAX's
    persistent compilation cache serves a rerun of the same fit. ``template``: a FitProblem whose
    model holds arrays of the right shapes (the first iteration's)."""

    def __init__(self, template, solver: str, rtol: float, atol: float, max_steps: int):
        self.template = template

        def problem_of(arrs):
            model = template.model
            if "D" in arrs:
                model = dataclasses.replace(model, sky_correction=DiscFrameCorrection(
                    arrs["D"], model.sky_correction.pixel_arcsec, arrs["fixed"]))
            if "t_r" in arrs:
                model = dataclasses.replace(model, t_table=(arrs["t_r"], arrs["t_T"]))
            q = copy.copy(template)
            q.model = model
            return q

        def sky_cotangents(z, m, arrs, extras):  # d/dsky chi^2/2 with each extra sky added, minus without
            q = problem_of(arrs)
            sky = q.sky(z, m)
            gs = jax.grad(lambda s: 0.5 * q.loss.chi2(s))
            g0 = gs(sky)
            return jax.vmap(lambda e: gs(sky + e) - g0)(extras)

        def sky_jacobian(z, m, arrs):  # forward mode, as the Gauss-Newton Hessian (reverse mode through
            q = problem_of(arrs)       # the disc solver's implicit derivatives gave NaN here)
            return jax.jacfwd(lambda t: q.sky(t, m))(z)

        self.run = jax.jit(lambda z0, m, arrs: _fit._make_solver(problem_of(arrs), solver, rtol, atol, max_steps)(z0, m))
        self.gauss_newton = jax.jit(lambda z, m, arrs: problem_of(arrs).gauss_newton(z, m))
        self.sky_cotangents = jax.jit(sky_cotangents)
        self.sky_jacobian = jax.jit(sky_jacobian)

    def grads_with(self, z, m, arrs, extras) -> np.ndarray:
        """(P, n_free): the change of d/dz chi^2/2 that adding each extra sky (model grid) makes,
        J_sky^T (dchi^2/2 dsky at sky + e_p minus at sky)."""
        W = np.asarray(self.sky_cotangents(z, m, arrs, extras))
        J = np.asarray(self.sky_jacobian(z, m, arrs))  # (n, n, n_free)
        return np.einsum("ijk,pij->pk", J, W)


def _refit(prog, m: int, z0, arrs, solver, rtol, atol, max_steps):
    """One refit from z0 with the shared program: (FitResult, chi^2 at z0, the Gauss-Newton
    decrement g^T H^-1 g at z0: the decrease of chi^2 a full Gauss-Newton step from z0 predicts)."""
    prob = prog.template
    c_start, g, H = (np.asarray(x) for x in prog.gauss_newton(jnp.asarray(z0), float(m), arrs))
    dec_start = float(g @ np.linalg.lstsq(H, g, rcond=None)[0])
    t0 = time.perf_counter()
    mf = _fit.fit_m(prob, int(m), np.asarray(z0)[None], solver, rtol, atol, max_steps, "gauss-newton",
                    runner=lambda z, mm: prog.run(z, mm, arrs),
                    gn_hessian=lambda z: prog.gauss_newton(jnp.asarray(z), float(m), arrs)[2])
    res = _fit.FitResult(fits=[mf], best=mf, free=prob.free, kind=prob.kind,
                         timings={"total": round(time.perf_counter() - t0, 3), "per_m": [mf.best.wall_s]})
    return res, float(c_start), dec_start


def _mc_parameter_covariance(prog, arrs, z, m, noise_sky) -> np.ndarray:
    """Physical covariance of the free parameters from the Monte Carlo noise of D. Each part
    deviation n_p (on the model grid, at the best fit; sum_p n_p n_p^T estimates the covariance
    of D's noise) moves the optimum by dz_p = -H^-1 g_p, g_p the change of the gradient of chi^2/2
    that adding n_p makes (exact for the quadratic losses), H the Gauss-Newton Hessian; so
    cov_z = sum_p dz_p dz_p^T and cov_x = diag(dx/dz) cov_z diag(dx/dz)."""
    dx = _linear_shifts(prog, arrs, z, m, noise_sky)
    return dx.T @ dx


def _linear_shifts(prog, arrs, z, m, extra_sky) -> np.ndarray:
    """(P, n_free) physical shifts of the optimum z that adding each extra sky (model grid) to the
    model makes, to first order: dx_p = diag(dx/dz) (-H^-1 g_p)."""
    prob = prog.template
    z = jnp.asarray(z, jnp.float64)
    _, _, H = prog.gauss_newton(z, float(m), arrs)
    G = np.asarray(prog.grads_with(z, float(m), arrs, jnp.asarray(np.stack(extra_sky))))
    dz = -np.linalg.solve(np.asarray(H), G.T).T
    jac = np.array([float(prob.specs[n].dx_dz(z[k])) for k, n in enumerate(prob.free)])
    return dz * jac[None, :]


def fit_with_mc_correction(problem, m: int, *, key, n_outer: int = 4, correction: str = "image",
                           n_packets: int = 200_000, n_starts: int = 2, full_image: Optional[Callable] = None,
                           full_kwargs: Optional[dict] = None, oversample: int = 3, fit_kwargs: Optional[dict] = None,
                           initial=None, make_problem: Optional[Callable] = None, tol_log_mdot: float = 0.0,
                           refit_free: Optional[tuple] = None, discrepancy_patterns: Optional[dict] = None,
                           log=None) -> MCLoopResult:
    """Fit ``problem`` (a :class:`sgdisc.fit.FitProblem`) at arm number m with the Monte Carlo
    outer loop (module docstring).

    key: PRNG key (explicit): split into the starts of the plain fit and one Monte Carlo key per
    iteration. n_outer: most corrections; correction: 'image' (D in the disc frame), 't_table'
    (the MC emission temperature as the thin model's T(R)) or 'both'; n_packets: Monte Carlo
    packets per iteration; n_starts: starts of the plain fit (the refits start from theta_k);
    full_image: callable(model, p, m, key=...) -> :class:`FullImage` replacing
    :func:`full_model_image` (whose extra keyword arguments are ``full_kwargs``; e.g.
    accretion_heating=False for star-heated data); fit_kwargs: for :func:`sgdisc.fit.fit`
    (solver, rtol, atol, max_steps, hessian; the refits use Gauss-Newton Laplace errors);
    initial: an already computed plain fit (FitResult at this m) to start from; make_problem:
    callable(model, init) -> FitProblem for the refits (default: ``problem.with_model``, the same
    data, loss and noise model with the corrected model);
    tol_log_mdot: the stopping rule's floor, |Delta log Mdot| < max(sigma_Laplace, tol_log_mdot)
    [dex] (the Laplace sigma omits the Monte Carlo noise of D, which moves Mdot too); refit_free:
    the parameters the refits free (default: problem.free; e.g. ("log_mdot", "r_out_au") holds PA
    and the offsets at theta_k); discrepancy_patterns: {name: (R_au, ratio)} measured brightness
    errors of the full model (:func:`discrepancy_shifts`; the 'image' and 'both' corrections): after
    the loop, the last refit is redone once per pattern and the shifts are kept
    (``MCLoopResult.discrepancy_shifts``, ``discrepancy_sigma``); log: callable.

    The refits share one compiled program (:class:`_RefitProgram`). A refit is accepted as a step
    of the loop only if its optimiser converged, it did not end above the chi^2 of its start, and,
    where it did not move, no Gauss-Newton step from its start would have lowered chi^2 by more
    than 1 (a stalled optimiser is not a fixed point); otherwise the loop stops unconverged."""
    if correction not in CORRECTIONS:
        raise ValueError(f"correction must be one of {CORRECTIONS}, got {correction!r}")
    if not (isinstance(n_outer, (int, np.integer)) and n_outer >= 1):
        raise ValueError(f"n_outer must be an integer >= 1, got {n_outer!r}")
    if "log_mdot" not in problem.free:
        raise ValueError("problem.free: the outer loop's stopping rule needs log_mdot free")
    if getattr(problem.model, "sky_correction", None) is not None:
        raise ValueError("problem.model: already carries a sky_correction; give the uncorrected thin model")
    log = log or (lambda *a, **k: None)
    fit_kwargs = dict(fit_kwargs or {})
    full_kwargs = dict(full_kwargs or {})
    k_fit, k_mc = jax.random.split(key)
    base = problem.model
    free = tuple(refit_free) if refit_free is not None else problem.free
    if "log_mdot" not in free or any(n not in problem.free for n in free):
        raise ValueError(f"refit_free: must include log_mdot and be a subset of problem.free {problem.free}")
    specs = {n: problem.specs[n] for n in problem.specs}
    solver = fit_kwargs.get("solver", "lm")
    rtol, atol = float(fit_kwargs.get("rtol", 1e-7)), float(fit_kwargs.get("atol", 1e-7))
    max_steps = int(fit_kwargs.get("max_steps", 200))

    t0 = time.perf_counter()
    res = initial if initial is not None else _fit.fit(problem, m_values=(int(m),), n_starts=n_starts, key=k_fit,
                                                      **fit_kwargs)
    hist = [_record(0, res, None, t_fit=time.perf_counter() - t0)]
    prob = problem
    log(f"  outer 0 (thin): log Mdot {hist[0].params['log_mdot']:.4f} +- {hist[0].errors.get('log_mdot', 0):.4f}, "
        f"R_out {hist[0].params['r_out_au']:.2f}, chi2/dof {hist[0].chi2_reduced:.4f} ({hist[0].fit_seconds:.0f} s)")
    converged, stop = False, f"n_outer = {n_outer} corrections made"
    prog, arrs, dn = None, None, None
    for k in range(1, n_outer + 1):
        pk = {n: jnp.asarray(v, jnp.float64) for n, v in res.best.params.items()}
        kk = jax.random.fold_in(k_mc, k)
        t1 = time.perf_counter()
        if full_image is None:
            full = full_model_image(base, pk, m, key=kk, n_packets=n_packets, oversample=oversample,
                                    want_t_table=correction != "image", **full_kwargs)
        else:
            full = full_image(base, pk, m, key=kk)
        t_full = time.perf_counter() - t1
        model_k = base
        arrs = {}
        if correction in ("t_table", "both"):
            if full.t_table is None:
                raise ValueError("full_image: the t_table variants need FullImage.t_table")
            tt = fixed_shape_t_table(full.t_table)
            model_k = dataclasses.replace(base, t_table=tt)
            arrs["t_r"], arrs["t_T"] = (jnp.asarray(x) for x in tt)
        corr, model_pre = None, model_k  # model_pre: the thin model of this iteration without D
        if correction in ("image", "both"):
            if full.image.shape[0] % oversample or abs(full.pixel_arcsec * oversample - base.grid.pixel_arcsec) > \
                    1e-9 * base.grid.pixel_arcsec:
                raise ValueError("full_image: the image must be on the reference grid (model pixels / oversample)")
            corr = disc_frame_correction(model_k, full, pk, m, oversample)
            model_k = dataclasses.replace(model_k, sky_correction=corr)
            arrs["D"], arrs["fixed"] = jnp.asarray(corr.image), jnp.asarray(corr.sky_fixed)
        init = _fit.inside_bounds({**problem.init, **{n: float(res.best.params[n]) for n in problem.free}}, specs,
                                  free, 1e-9)
        if prog is None:  # the template of the shared program (its init holds the parameters not refitted)
            prob = make_problem(model_k, init) if make_problem is not None else \
                problem.with_model(model_k, init, free)
            prog = _RefitProgram(prob, solver, rtol, atol, max_steps)
        z0 = np.array([prob.specs[n].to_z(init[n]) for n in prob.free])
        t2 = time.perf_counter()
        res, c_start, dec_start = _refit(prog, int(m), z0, arrs, solver, rtol, atol, max_steps)
        t_fit = time.perf_counter() - t2
        mc_chi2, dn = float("nan"), None
        if full.noise is not None and corr is not None:  # D's MC noise on the model grid, at the refit's optimum
            pb = {n: jnp.asarray(v, jnp.float64) for n, v in res.best.params.items()}
            dn = [np.asarray(DiscFrameCorrection(np.asarray(d, float), corr.pixel_arcsec).sky(
                base.grid, pb, base.distance_pc, *base.centre_offset_arcsec)) for d in full.noise]
            mc_chi2 = _mc_noise_chi2(prob, dn)
        h = _record(k, res, hist[-1], full.n_packets, full.info.get("flux_jy", float(np.sum(full.image))),
                    0.0 if corr is None else corr.flux_jy, mc_chi2, t_full, t_fit,
                    {**full.info, "grid_shape": list(full.grid_shape), "mc_s": full.mc_seconds,
                     "image_s": full.image_seconds})
        sb = res.best.best  # the refit's StartResult (optimiser steps and status)
        moved = float(np.max(np.abs(np.asarray(sb.z) - z0)))
        uphill = sb.chi2 > c_start * (1.0 + 1e-9) + 1e-9
        stuck = moved < 1e-8 and dec_start > 1.0
        refit_ok = bool(sb.converged) and not uphill and not stuck
        why = ("" if refit_ok else sb.message if not sb.converged else
               f"ended at chi2 {sb.chi2:.8g} above its start's {c_start:.8g}" if uphill else
               f"did not move, but a Gauss-Newton step from its start would lower chi2 by {dec_start:.3g}")
        h.info.update(refit_steps=int(sb.n_steps), refit_converged=refit_ok, refit_message=str(sb.message),
                      refit_chi2_start=float(c_start), refit_decrement_start=dec_start, refit_moved_z=moved,
                      refit_rejected=why)
        hist.append(h)
        log(f"  outer {k} ({correction}): log Mdot {h.params['log_mdot']:.4f} +- {h.errors.get('log_mdot', 0):.4f} "
            f"(moved {h.dlog_mdot:+.4f}), R_out {h.params['r_out_au']:.2f}, chi2/dof {h.chi2_reduced:.4f}; full model "
            f"{h.full_flux_jy:.4g} Jy, D {h.correction_flux_jy:+.4g} Jy, MC noise chi2 {mc_chi2:.3g} "
            f"({full.n_packets} packets, {t_full:.0f} s), refit {t_fit:.0f} s ({sb.n_steps} steps)")
        if not refit_ok:  # a refit that failed is not a fixed point: stop, unconverged
            stop = f"outer {k}: the refit is not a fixed point ({why})"
            log(f"  {stop}; stopping")
            break
        if abs(h.dlog_mdot) < max(h.errors.get("log_mdot", 0.0), float(tol_log_mdot)):
            converged = True
            stop = (f"outer {k}: log Mdot moved {h.dlog_mdot:+.4f} dex < max(1 sigma, tol_log_mdot = "
                    f"{float(tol_log_mdot):g})")
            break
    mc_cov = None if dn is None else _mc_parameter_covariance(prog, arrs, res.best.best.z, m, dn)
    shifts = None
    if discrepancy_patterns and corr is not None:
        t3 = time.perf_counter()
        shifts = discrepancy_shifts(prog, model_pre, full, pk, m, res.best.best.z, arrs, res.best.params,
                                    discrepancy_patterns, solver, rtol, atol, max_steps, oversample)
        lm = np.array([v["log_mdot"] for v in shifts.values()])
        log(f"  radiative-transfer systematic: {len(shifts)} measured brightness errors move log Mdot by "
            f"{', '.join(f'{x:+.3f}' for x in lm)} dex (rms {float(np.sqrt(np.mean(lm**2))):.3f}; "
            f"{time.perf_counter() - t3:.0f} s)")
    return MCLoopResult(tuple(hist), res, prob, converged, correction, mc_cov, stop, shifts)
