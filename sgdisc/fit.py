"""Gradient-based fitting of the self-gravitating disc model to an observed image or visibilities
(docs/fit.md).

    from sgdisc import fit
    data = fit.read_image_data("obs_345GHz.fits")                 # or fit.read_vis_data("vis.npz")
    model = fit.ThinDiscModel.for_data(data, distance_pc=140.0, mstar_msun=1.0, r_out_max_au=200.0)
    prob = fit.FitProblem(model, data, free=("log_mdot", "r_out_au", "incl_deg", "pa_deg"),
                          init={"log_mdot": -7.0, "r_out_au": 80.0, "incl_deg": 30.0, "pa_deg": 40.0})
    res = fit.fit(prob, m_values=(2, 4, 8), n_starts=4, key=jax.random.PRNGKey(0))
    res.best.params, res.best.errors, res.best.gof          # physical best fit, 1-sigma, chi^2/dof

Forward model: theta -> Q = 2 disc profile (:func:`sgdisc.disc.solve_disc_cgs`, implicit gradients)
-> smooth outer edge at R_out -> thin-disc image (:mod:`sgdisc.rt.thin`, Jy/pixel) -> primary beam ->
either the restoring beam (image plane, Jy/beam) or a type-2 NUFFT at the observed (u, v).

Losses (both chi^2, i.e. -2 ln L up to a constant, Gaussian noise):

- uv plane: chi^2 = sum_i |V_i - V(u_i, v_i)|^2 / sigma_i^2, sigma_i per real/imaginary part.
- image plane: chi^2 = r^T C^-1 r for the beam-correlated noise of the observe stage (white noise
  convolved with the beam, periodic on the image grid, pixel RMS sigma), which is diagonal in
  Fourier space: chi^2 = (1/N) sum_{k in K} |r~_k|^2 / P_k, P_k = sigma^2 |B~_k|^2 / mean_k |B~|^2,
  restricted to the measured band K = {k : |B~_k|^2 >= band_cut} (the beam's transfer below
  band_cut carries no information; dividing by it would amplify round-off and model pixelisation
  by up to 1/|B~|^2 ~ e^(+4 pi^2 f^T C f)). For pure noise chi^2 ~ chi^2(|K|) exactly, so the
  effective number of data is |K| (about 3.5 per beam area at band_cut = 1e-3).

Parameters live in unconstrained coordinates z (logistic maps onto [lo, hi], optionally in log x);
the Laplace approximation is the Gaussian exp(-1/2 dz^T H dz) with H the Hessian of chi^2/2 in z at
the optimum (a flat prior in z), mapped to the physical parameters by the Jacobian dx/dz.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from . import constants as const
from .disc import disc_mass, solve_disc_cgs
from .structure import SpiralParams

__all__ = [
    "PARAM_NAMES", "ParamSpec", "DEFAULT_SPECS", "ImageData", "VisData", "ThinDiscModel", "ImageLoss", "UVLoss", "GriddedUVLoss",
    "UV_LOSSES", "choose_uv_loss", "estimate_fit_bytes", "reduce_image_to_budget",
    "FitProblem", "StartResult", "MFit", "FitResult", "fit", "fit_m", "laplace", "goodness_of_fit",
    "read_image_data", "read_vis_data", "write_vis_data", "vis_data_from_observation", "image_data_from_observation",
    "image_noise_power_off_source",
    "edge_taper", "corner_plot",
]

C_M_S = 2.99792458e8


from .observe import uv as _uv  # noqa: F401,E402  (restores jax-finufft's vmap rule on JAX 0.10)

PARAM_NAMES = ("log_mdot", "r_out_au", "t_irr_k", "incl_deg", "pa_deg", "a_max_mm", "dust_to_gas",
               "dx_arcsec", "dy_arcsec", "t_scale")


# ---------------------------------------------------------------------------- parameters
@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One fit parameter: bounds [lo, hi] in physical units and the map from the unconstrained z.

    transform: "logit" x = lo + (hi - lo) s(z); "log-logit" ln x = ln lo + (ln hi - ln lo) s(z)
    (s the logistic function); "linear" x = scale z (unbounded; lo/hi only bound the random starts)."""

    name: str
    lo: float
    hi: float
    transform: str = "logit"
    unit: str = ""
    label: str = ""
    scale: float = 1.0

    def __post_init__(self):
        if self.transform not in ("logit", "log-logit", "linear"):
            raise ValueError(f"{self.name}: transform must be 'logit', 'log-logit' or 'linear'")
        if not (np.isfinite(self.lo) and np.isfinite(self.hi) and self.hi > self.lo):
            raise ValueError(f"{self.name}: bounds must be finite with hi > lo, got [{self.lo}, {self.hi}]")
        if self.transform == "log-logit" and self.lo <= 0:
            raise ValueError(f"{self.name}: a log-logit map needs lo > 0, got {self.lo}")

    def to_x(self, z):
        """Physical value x(z)."""
        if self.transform == "logit":
            return self.lo + (self.hi - self.lo) * jax.nn.sigmoid(z)
        if self.transform == "log-logit":
            return jnp.exp(math.log(self.lo) + (math.log(self.hi) - math.log(self.lo)) * jax.nn.sigmoid(z))
        return self.scale * z

    def to_z(self, x):
        """Unconstrained z(x) (numpy; x strictly inside (lo, hi) for the bounded maps)."""
        x = float(x)
        if self.transform == "linear":
            return x / self.scale
        if not self.lo < x < self.hi:
            raise ValueError(f"{self.name}: initial value {x:g} must lie strictly inside ({self.lo:g}, {self.hi:g})")
        if self.transform == "logit":
            s = (x - self.lo) / (self.hi - self.lo)
        else:
            s = (math.log(x) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return math.log(s / (1.0 - s))

    def dx_dz(self, z):
        """Jacobian dx/dz (jnp)."""
        return jax.grad(lambda t: self.to_x(t))(jnp.asarray(z, jnp.float64))

    def replace(self, **kw) -> "ParamSpec":
        return dataclasses.replace(self, **kw)


DEFAULT_SPECS = {
    "log_mdot": ParamSpec("log_mdot", -10.0, -5.0, "logit", "log10(Msun/yr)", "log Mdot"),
    "r_out_au": ParamSpec("r_out_au", 5.0, 1000.0, "log-logit", "au", "R_out"),
    "t_irr_k": ParamSpec("t_irr_k", 0.0, 300.0, "logit", "K", "T_irr"),
    "incl_deg": ParamSpec("incl_deg", 0.0, 85.0, "logit", "deg", "i"),
    "pa_deg": ParamSpec("pa_deg", 0.0, 180.0, "linear", "deg", "PA", scale=10.0),
    "a_max_mm": ParamSpec("a_max_mm", 1e-3, 100.0, "log-logit", "mm", "a_max"),
    "dust_to_gas": ParamSpec("dust_to_gas", 1e-4, 1.0, "log-logit", "", "dust/gas"),
    "dx_arcsec": ParamSpec("dx_arcsec", -0.5, 0.5, "logit", "arcsec", "dx (E)"),
    "dy_arcsec": ParamSpec("dy_arcsec", -0.5, 0.5, "logit", "arcsec", "dy (N)"),
    # the temperature nuisance: T(R) -> t_scale T(R) (docs/fit.md, "The temperature as a systematic")
    "t_scale": ParamSpec("t_scale", 0.25, 4.0, "log-logit", "", "T scale"),
}
DEFAULT_SPREAD = {"log_mdot": 0.5, "r_out_au": 1.5, "t_irr_k": 10.0, "incl_deg": 15.0, "pa_deg": 30.0,
                  "a_max_mm": 3.0, "dust_to_gas": 3.0, "dx_arcsec": 0.05, "dy_arcsec": 0.05, "t_scale": 1.3}
DEFAULT_INIT = {"log_mdot": -7.0, "r_out_au": 100.0, "t_irr_k": 0.0, "incl_deg": 0.0, "pa_deg": 0.0,
                "a_max_mm": 2.0, "dust_to_gas": 0.01, "dx_arcsec": 0.0, "dy_arcsec": 0.0, "t_scale": 1.0}


# ---------------------------------------------------------------------------------- data
@dataclasses.dataclass(frozen=True, eq=False)
class ImageData:
    """An observed image [Jy/beam] (``image[j, i]`` = [Dec, RA], phase centre pixel (n//2, n//2)),
    its restoring beam, thermal pixel RMS [Jy/beam], frequency; ``mode``: the observe stage's mode
    (beam: the noise model of the image loss is exact; uv: approximate, see docs/fit.md)."""

    image: np.ndarray
    pixel_arcsec: float
    beam: object
    rms_jy_beam: float
    freq_ghz: float
    mode: str = "beam"
    header: Optional[dict] = None

    @property
    def npix(self) -> int:
        return int(self.image.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class VisData:
    """Stokes-I visibilities: u, v [wavelengths], vis [Jy] (sgdisc sign, V = sum I e^{-2 pi i (ul + vm)}),
    sigma [Jy] per real and per imaginary part, at freq_ghz. ``beam``/``rms_jy_beam``/``pixel_arcsec``
    optional (for plots of the residual image)."""

    u: np.ndarray
    v: np.ndarray
    vis: np.ndarray
    sigma: np.ndarray
    freq_ghz: float

    @property
    def n_vis(self) -> int:
        return int(np.size(self.u))

    @property
    def qmax(self) -> float:
        return float(np.max(np.hypot(self.u, self.v)))


def vis_data_from_observation(obs) -> VisData:
    """The noisy visibilities of a uv-mode :class:`sgdisc.observe.Observation` with their sigma
    (the scene's radiometer sigma per visibility, Stokes I, per part: sigma_vis / sqrt(2 n_chan))."""
    from .observe import coverage

    if obs.mode != "uv" or "vis" not in obs.extras:
        raise ValueError("obs: needs a uv-mode observation (it carries the visibilities)")
    cov = coverage(obs.scene)
    sig = np.asarray(cov.sigma_vis) / np.sqrt(2.0 * obs.scene.n_channels)
    return VisData(u=np.ravel(cov.u), v=np.ravel(cov.v), vis=np.ravel(np.asarray(obs.extras["vis"])),
                   sigma=np.ravel(sig), freq_ghz=float(obs.freq_ghz))


def image_data_from_observation(obs) -> ImageData:
    """An :class:`ImageData` from an in-memory observation (as :func:`read_image_data` from its FITS)."""
    return ImageData(image=np.asarray(obs.image, np.float64), pixel_arcsec=float(obs.pixel_arcsec), beam=obs.beam,
                     rms_jy_beam=float(obs.rms_jy_beam), freq_ghz=float(obs.freq_ghz), mode=obs.mode)


def write_vis_data(path, data: VisData, run_id=None) -> None:
    """Save visibilities as .npz: u, v [lambda], vis (complex), sigma [Jy per part], freq_ghz, and
    ``run_id`` (``sgdisc run``'s config + version hash) when given."""
    extra = {} if run_id is None else {"run_id": str(run_id)}
    np.savez(path, u=np.asarray(data.u), v=np.asarray(data.v), vis=np.asarray(data.vis, np.complex128),
             sigma=np.asarray(data.sigma), freq_ghz=float(data.freq_ghz), **extra)


def file_run_id(path):
    """The sgdisc run id a file carries (FITS keyword SGRUNID of an image or UVFITS file, key
    ``run_id`` of an .npz), or None (files from other tools, or from before run ids)."""
    if _is_fits(path):
        from astropy.io import fits as _fits

        with _fits.open(path) as hdul:
            v = hdul[0].header.get("SGRUNID")
        return None if v is None else str(v)
    try:
        with np.load(path) as z:
            return str(z["run_id"]) if "run_id" in z.files else None
    except (OSError, ValueError):
        return None


def _is_fits(path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(9) == b"SIMPLE  ="
    except OSError:
        return False


def read_vis_data(path) -> VisData:
    """Read visibilities: a .npz (keys u, v, vis, sigma, freq_ghz; see :func:`write_vis_data`) or a
    random-groups UVFITS file (``sgdisc observe --vis-out``, ``sgdisc run``'s vis_<tag>.uvfits, or
    CASA's exportuvfits of a one-channel continuum MS; read by :func:`sgdisc.observe.uvfits.read_uvfits`,
    which turns its uvw and weights into sgdisc's u, v [lambda] and sigma per part of Stokes I), or a
    one-channel Measurement Set directory (:func:`sgdisc.observe.ms.read_ms`, python-casacore)."""
    if os.path.isdir(path) or _is_fits(path):
        if os.path.isdir(path):
            from .observe.ms import read_ms as read_table
        else:
            from .observe.uvfits import read_uvfits as read_table

        t = read_table(path)
        return VisData(u=np.asarray(t.u, float), v=np.asarray(t.v, float), vis=np.asarray(t.vis, np.complex128),
                       sigma=np.asarray(t.sigma, float), freq_ghz=float(t.freq_ghz))
    try:
        with np.load(path) as d:
            missing = [k for k in ("u", "v", "vis", "sigma", "freq_ghz") if k not in d]
            if missing:
                raise ValueError(f"{path}: visibility file lacks {missing} (needs u, v, vis, sigma, freq_ghz)")
            u, v = np.ravel(d["u"]).astype(float), np.ravel(d["v"]).astype(float)
            vis = np.ravel(d["vis"]).astype(np.complex128)
            sig = np.broadcast_to(np.asarray(d["sigma"], float), np.shape(d["u"])).ravel().copy()
            f = float(d["freq_ghz"])
    except (OSError, KeyError) as exc:
        raise ValueError(f"{path}: cannot read visibilities ({exc})") from None
    if not (u.size == v.size == vis.size == sig.size) or u.size == 0:
        raise ValueError(f"{path}: u, v, vis and sigma must have the same non-zero length")
    if not np.all(sig > 0):
        raise ValueError(f"{path}: sigma must be positive")
    return VisData(u, v, vis, sig, f)


def _is_cleaned(h) -> bool:
    """A CLEANed interferometer image: sgdisc's OBSMODE = 'uv', or CASA's (ORIGIN 'CASA ...', or a
    tclean/clean HISTORY line; CASA writes no OBSMODE)."""
    if str(h.get("OBSMODE", "")).strip().lower() == "uv":
        return True
    if str(h.get("ORIGIN", "")).strip().upper().startswith("CASA"):
        return True
    hist = h.get("HISTORY", [])
    hist = [hist] if isinstance(hist, str) else list(hist)
    return any("clean" in str(x).lower() for x in hist)


def read_image_data(path, rms_jy_beam: Optional[float] = None) -> ImageData:
    """Read an observed image FITS written by ``sgdisc run`` / ``sgdisc observe`` or by CASA's
    exportfits (BUNIT Jy/beam, BMAJ/BMIN/BPA, FREQ axis or RESTFRQ). The image RMS [Jy/beam] is
    ``rms_jy_beam`` when given, else the NOISERMS keyword (CASA writes none: then rms_jy_beam is
    required). ``mode`` is 'uv' for a CLEANed image (:func:`_is_cleaned`), else OBSMODE or 'beam'."""
    from .observe.beam import Beam
    from .observe.fits import read_image

    data, h = read_image(path)
    if str(h.get("BUNIT", "")).strip().lower().replace(" ", "") != "jy/beam":
        raise ValueError(f"{path}: BUNIT must be Jy/beam (an observed image), got {h.get('BUNIT')!r}")
    for k in ("BMAJ", "BMIN"):
        if k not in h:
            raise ValueError(f"{path}: no {k} keyword (restoring beam)")
    if "NOISERMS" not in h and rms_jy_beam is None:
        raise ValueError(f"{path}: no NOISERMS keyword (the image RMS [Jy/beam]); give it with --image-rms "
                         "or [fit] image_rms_jy_beam")
    if data.shape[0] != data.shape[1]:
        raise ValueError(f"{path}: the image must be square, got {data.shape}")
    cd1, cd2 = float(h["CDELT1"]), float(h["CDELT2"])
    px = abs(cd1) * 3600.0
    if abs(abs(cd2) * 3600.0 - px) > 1e-6 * px:
        raise ValueError(f"{path}: non-square pixels are not supported")
    if cd1 > 0:
        data = data[:, ::-1]
    if cd2 < 0:
        data = data[::-1, :]
    if "CRVAL3" in h and str(h.get("CTYPE3", "")).upper().startswith("FREQ"):
        f = float(h["CRVAL3"]) / 1e9
    elif "RESTFRQ" in h:
        f = float(h["RESTFRQ"]) / 1e9
    else:
        raise ValueError(f"{path}: no frequency (FREQ axis or RESTFRQ)")
    beam = Beam(float(h["BMAJ"]) * 3600.0, float(h["BMIN"]) * 3600.0, float(h.get("BPA", 0.0)))
    rms = float(h["NOISERMS"]) if rms_jy_beam is None else float(rms_jy_beam)
    if not (np.isfinite(rms) and rms > 0):
        raise ValueError(f"{path}: the image RMS must be positive, got {rms!r} "
                         f"({'NOISERMS' if rms_jy_beam is None else 'image_rms_jy_beam'})")
    mode = "uv" if _is_cleaned(h) else str(h.get("OBSMODE", "beam")).strip()
    return ImageData(image=np.ascontiguousarray(data), pixel_arcsec=float(f"{px:.12g}"), beam=beam, rms_jy_beam=rms,
                     freq_ghz=f, mode=mode, header=dict(h))


# --------------------------------------------------------------------------------- model
def edge_taper(profile, r_out_cm, width_cm, r_in_cm=None, width_in_cm=None):
    """Profile with Sigma(r) multiplied by erfc((r - R_out)/w)/2 (a smooth outer edge at R_out) and,
    with ``r_in_cm``, by erfc((R_in - r)/w_in)/2 (a smooth inner edge). The Q = 2 solution is local,
    so the profile between the edges does not depend on where the solver started or stopped. A hard
    edge has no derivative with respect to its radius or to the disc's position on a pixel image."""
    t = 0.5 * jax.scipy.special.erfc((profile.r - r_out_cm) / width_cm)
    if r_in_cm is not None:
        t = t * 0.5 * jax.scipy.special.erfc((r_in_cm - profile.r) / width_in_cm)
    return dataclasses.replace(profile, sigma=profile.sigma * t)


# uv fits: the model pixel is lambda/(UV_PIXEL_K B_max) (ThinDiscModel.for_data). A coarser pixel
# (2.2: 0.55 x the sub-samples) moves a C40-8 optimum by ~5 Laplace sigma and doubles case C's
# flux error against a fine grid (docs/fit.md "Fits in minutes"): the thin model's inner edge is
# tapered over one sub-pixel, so the sub-sample spacing is part of the model
UV_PIXEL_K = 3.0


@dataclasses.dataclass(frozen=True, eq=False)
class ThinDiscModel:
    """Static setup of the forward model (everything that is not fitted).

    grid: :class:`sgdisc.rt.thin.PixelGrid` of the model image; freq_ghz; distance_pc; mstar_msun;
    r_in_au, alpha_visc, preset: the disc solver's; spiral_a_au, spiral_b, amplitude, beta_fixed: the
    spiral's; star: optional :class:`sgdisc.rt.Star` (a point source, as in ``sgdisc run``);
    t_table: optional (R_cm, T_K) arrays, a fixed temperature T(R) replacing the semi-analytic one
    (a Monte Carlo temperature of the outer loop, docs/fit.md);
    edge_margin: the solver runs to (1 + margin) R_out and Sigma is tapered at R_out over
    w = max(edge_width R_out, one sub-pixel), and likewise at R_in (the solver starting at
    max(R_in - 4 w_in, R_in/4)); n_radii: solver radii; centre_quadrature: the disc within three
    sub-pixels of its centre integrated in R, not point-sampled (``thin.thin_disc_image``; with
    point samples only, one sub-sample near the steep inner disc set the model's flux and chi^2
    jumped as it crossed the profile's first radius)."""

    grid: object
    freq_ghz: float
    distance_pc: float = 140.0
    mstar_msun: float = 1.0
    r_in_au: float = 1.0
    alpha_visc: float = 0.01
    preset: str = "physical"
    spiral_a_au: float = 13.5
    spiral_b: float = 0.38
    amplitude: str = "alpha"
    beta_fixed: float = 6.0
    star: object = None
    edge_margin: float = 0.3
    edge_width: float = 0.02
    n_radii: int = 256
    t_table: Optional[tuple] = None  # (R_cm, T_K): a fixed T(R) (e.g. Monte Carlo) instead of the semi-analytic one
    # a fixed additive sky correction in the disc frame (sgdisc.fit_mc.DiscFrameCorrection: the Monte
    # Carlo outer loop's D = full(theta_k) - thin(theta_k)); None: the thin model alone
    sky_correction: object = None
    centre_quadrature: bool = True

    @classmethod
    def for_data(cls, data, *, r_out_max_au: float = 200.0, n_sub: int = 3, npix: Optional[int] = None, **kw):
        """Model grid for the data: the observed image's own grid (image data), or, for
        visibilities, pixels of lambda/(UV_PIXEL_K B_max) on a field 2.3 r_out_max + 0.4" wide
        (even size). UVLoss needs only q_max p < 1/2, but the sub-sample spacing p / n_sub is
        part of the model (the inner edge's taper width, the sampling of the hot inner disc):
        docs/fit.md, "Fits in minutes", measures what a coarser or finer grid changes."""
        from .observe.beam import fft_size
        from .rt import thin

        if isinstance(data, ImageData):
            return cls(grid=thin.PixelGrid(npix=data.npix, pixel_arcsec=data.pixel_arcsec, n_sub=n_sub),
                       freq_ghz=data.freq_ghz, **kw)
        d_pc = kw.get("distance_pc", 140.0)
        pix = float(np.degrees(1.0 / (UV_PIXEL_K * data.qmax)) * 3600.0)
        if npix is None:
            field = 2.3 * r_out_max_au / d_pc + 0.4
            npix = fft_size(int(math.ceil(field / pix)))
            while npix % 2:
                npix = fft_size(npix + 1)
        else:
            pix = min(pix, 2.3 * r_out_max_au / d_pc / npix)
        return cls(grid=thin.PixelGrid(npix=int(npix), pixel_arcsec=pix, n_sub=n_sub), freq_ghz=data.freq_ghz, **kw)

    @property
    def centre_offset_arcsec(self):
        """(l0, m0): where the image centre ((n-1)/2, (n-1)/2), the thin model's origin, lies
        relative to the phase centre pixel n//2 (East, North) [arcsec]."""
        n, p = self.grid.npix, self.grid.pixel_arcsec
        c = n // 2 - (n - 1) / 2.0
        return c * p, -c * p

    def profile(self, p):
        """Tapered disc profile for physical parameters p (dict of jnp scalars)."""
        mdot = 10.0 ** p["log_mdot"] * const.MSUN_PER_YR
        r_out = p["r_out_au"] * const.AU
        r_in = self.r_in_au * const.AU
        sub_cm = self.grid.pixel_arcsec / self.grid.n_sub * const.ARCSEC * self.distance_pc * const.PC
        w_in = max(self.edge_width * r_in, sub_cm)
        prof = solve_disc_cgs(mdot, self.mstar_msun * const.M_SUN, p["t_irr_k"], self.alpha_visc,
                              max(r_in - 4.0 * w_in, 0.25 * r_in), r_out * (1.0 + self.edge_margin),
                              preset=self.preset, n_radii=self.n_radii)
        return edge_taper(prof, r_out, jnp.maximum(self.edge_width * r_out, sub_cm), r_in, w_in)

    def spiral(self, m):
        return SpiralParams(m=jnp.asarray(m, jnp.float64), a=self.spiral_a_au * const.AU, b=self.spiral_b,
                            beta_fixed=self.beta_fixed, amplitude=self.amplitude)

    def thin_image(self, p, m, grid=None, star_in_image: bool = True, phase_centre: bool = True):
        """The thin disc alone (no ``sky_correction``) [Jy/pixel], (npix, npix) on ``grid`` (default
        the model's), for physical parameters p; phase_centre: the disc centre at (dx, dy) from the
        phase centre (False: from the grid centre, as the Monte Carlo loop's reference images)."""
        from .rt import thin

        l0, m0 = self.centre_offset_arcsec if phase_centre else (0.0, 0.0)
        img = thin.thin_disc_image(self.profile(p), self.spiral(m), [self.freq_ghz], grid or self.grid,
                                   distance_pc=self.distance_pc, incl_deg=p["incl_deg"], pa_deg=p["pa_deg"],
                                   dx_arcsec=p["dx_arcsec"] - l0, dy_arcsec=p["dy_arcsec"] - m0,
                                   a_max_cm=p["a_max_mm"] * 0.1, dust_to_gas=p["dust_to_gas"], t_irr=p["t_irr_k"],
                                   star=self.star, star_in_image=star_in_image, t_scale=p["t_scale"],
                                   t_table=self.t_table, centre_quadrature=self.centre_quadrature)
        return img[0]

    def sky(self, p, m):
        """Model sky [Jy/pixel], (npix, npix), disc centre at (dx, dy) from the phase centre."""
        img = self.thin_image(p, m)
        if self.sky_correction is not None:
            return img + self.sky_correction.sky(self.grid, p, self.distance_pc, *self.centre_offset_arcsec)
        return img

    def primary_beam(self):
        from .observe import uv as uvm

        n = self.grid.npix
        return uvm.primary_beam((n, n), self.grid.pixel_arcsec, self.freq_ghz)


# -------------------------------------------------------------------------------- losses
class ImageLoss:
    """chi^2 = r^T C^-1 r for beam-correlated noise, in Fourier space on the measured band
    (module docstring). ``model_image(sky)`` = (sky x PB) * beam [Jy/beam] on the padded grid
    (as the observe stage's beam mode)."""

    def __init__(self, data: ImageData, model: ThinDiscModel, band_cut: float = 1e-3, noise_power=None):
        """``noise_power``: None for the beam-correlated thermal noise (P_k = rms^2 |B~_k|^2 / mean |B~|^2),
        or the image's own noise power spectrum (N, N), numpy FFT order, mean_k P = pixel variance
        (:func:`image_noise_power_off_source`: a CLEANed image's residual sidelobes and deconvolution
        errors as well as its thermal noise), used on the same measured band."""
        from .detect import _beam_ft_full
        from .observe.beam import _kernel_ft, padded_shape

        if model.grid.npix != data.npix or abs(model.grid.pixel_arcsec - data.pixel_arcsec) > 1e-9 * data.pixel_arcsec:
            raise ValueError("model grid: the image loss needs the model on the observed image's grid")
        if not 0.0 < band_cut < 1.0:
            raise ValueError(f"band_cut must lie in (0, 1), got {band_cut}")
        n = data.npix
        self.band_cut = float(band_cut)
        self.noise_power = noise_power  # as given (None: thermal); a refit with another model reuses it
        self.data = jnp.asarray(data.image)
        b2 = _beam_ft_full((n, n), data.beam, data.pixel_arcsec) ** 2
        if noise_power is None:
            P = data.rms_jy_beam**2 * b2 / b2.mean()
        else:
            P = np.asarray(noise_power, dtype=np.float64)
            if P.shape != (n, n) or not np.all(np.isfinite(P)) or not np.all(P >= 0) or not P.max() > 0:
                raise ValueError(f"noise_power: must be a finite non-negative (n, n) = ({n}, {n}) power spectrum")
            P = np.maximum(P, 1e-6 * P.max())  # a periodogram's near-zero cells would get unbounded weight
        mask = b2 >= band_cut
        if n % 2 == 0:
            # the Nyquist row and column: f = -1/2 is its own partner, so a rotated elliptical beam's
            # |B~(f)| is not symmetric under f -> -f there and the real filter's power is ill
            # defined; a well-sampled beam has |B~|^2 ~ 0 there anyway: never part of the band
            mask[n // 2, :] = False
            mask[:, n // 2] = False
        self.n_data = int(mask.sum())
        nr = n // 2 + 1
        mult = np.full(nr, 2.0)
        mult[0] = 1.0
        if n % 2 == 0:
            mult[-1] = 1.0
        Pr, mr = P[:, :nr], mask[:, :nr]
        w = np.where(mr, mult[None, :] / (n * n * np.where(mr, Pr, 1.0)), 0.0)
        self.weights = jnp.asarray(w)
        self.sqrt_w = jnp.asarray(np.sqrt(w)[mr])
        self.keep = np.nonzero(mr.ravel())[0]
        self.pb = jnp.asarray(model.primary_beam())
        self.big = padded_shape((n, n), data.beam, data.pixel_arcsec)
        self.kconv = jnp.asarray(_kernel_ft(self.big, data.beam, data.pixel_arcsec, real=True))
        self.n = n
        self.power = P

    def model_image(self, sky):
        n = self.n
        pad = jnp.zeros(self.big, jnp.float64).at[:n, :n].set(sky * self.pb)
        return jnp.fft.irfft2(jnp.fft.rfft2(pad) * self.kconv, s=self.big)[:n, :n]

    def residual(self, sky):
        return self.data - self.model_image(sky)

    def chi2(self, sky):
        R = jnp.fft.rfft2(self.residual(sky))
        return jnp.sum(self.weights * (R.real**2 + R.imag**2))

    def whitened(self, sky):
        """Vector whose squared norm is chi^2 (real and imaginary parts of the kept modes)."""
        R = jnp.fft.rfft2(self.residual(sky)).ravel()[self.keep]
        return jnp.concatenate([self.sqrt_w * R.real, self.sqrt_w * R.imag])


class UVLoss:
    """chi^2 = sum_i |V_i - V_model(u_i, v_i)|^2 / sigma_i^2 (sigma_i per part); V_model the type-2
    NUFFT of sky x PB (``sgdisc.observe.uv.visibilities_nufft``), divided by the transfer function
    of the model's n_sub x n_sub point sampling of each pixel, D(u) D(v),
    D(u) = sin(pi u p) / (n_sub sin(pi u p / n_sub)), so that V_model approximates the visibilities of
    the continuous sky rather than those of its pixelisation."""

    def __init__(self, data: VisData, model: ThinDiscModel, eps: float = 1e-9):
        g = model.grid
        self.dx = float(np.radians(g.pixel_arcsec / 3600.0))
        if data.qmax * self.dx >= 0.5:
            raise ValueError(f"model grid: pixel {g.pixel_arcsec:g}\" too coarse for the longest baseline "
                             f"(needs < {np.degrees(0.5 / data.qmax) * 3600:.3g}\")")
        self.u, self.v = jnp.asarray(data.u), jnp.asarray(data.v)
        self.vis = jnp.asarray(data.vis)
        self.inv_sigma = jnp.asarray(1.0 / np.asarray(data.sigma))
        self.n_data = 2 * data.n_vis
        self.eps = eps
        self.pb = jnp.asarray(model.primary_beam())

        def d(x):
            a = np.pi * np.asarray(x) * self.dx
            s = g.n_sub
            small = np.abs(a) < 1e-12
            return np.where(small, 1.0, np.sin(a) / np.where(small, 1.0, s * np.sin(a / s)))

        self.transfer = jnp.asarray(d(data.u) * d(data.v))

    def model_vis(self, sky):
        from .observe.uv import visibilities_nufft

        return visibilities_nufft(sky * self.pb, self.u, self.v, self.dx, eps=self.eps) / self.transfer

    def chi2(self, sky):
        r = (self.vis - self.model_vis(sky)) * self.inv_sigma
        return jnp.sum(r.real**2 + r.imag**2)

    def whitened(self, sky):
        r = (self.vis - self.model_vis(sky)) * self.inv_sigma
        return jnp.concatenate([r.real, r.imag])

    def gauss_newton(self, sky, jac):
        """(chi^2, g, H) for the image sky and its Jacobian jac (k, n, n) = d sky / d z_k:
        g = J_r^T r (half the gradient of chi^2), H = J_r^T J_r (the Gauss-Newton Hessian of chi^2/2)
        of the whitened residuals r, J_r = -(A (J x PB) / T) / sigma."""
        r = self.whitened(sky)
        Jm = jax.vmap(self.model_vis)(jac) * self.inv_sigma
        Jr = -jnp.concatenate([Jm.real, Jm.imag], axis=1)  # (k, 2 N_vis)
        return jnp.sum(r * r), Jr @ r, Jr @ Jr.T


UV_LOSSES = ("auto", "direct", "gridded")
# "auto" picks the gridded chi^2 from this many visibilities per model pixel on (below it the
# direct NUFFT is as cheap and its chi^2 has no cancellation; docs/fit.md "Fits in minutes")
GRIDDED_MIN_VIS_PER_PIXEL = 1.0


def choose_uv_loss(uv_loss: str, n_vis: int, npix: int) -> str:
    """'direct' or 'gridded' for the key ``fit.uv_loss`` ('auto': gridded where
    n_vis >= GRIDDED_MIN_VIS_PER_PIXEL npix^2)."""
    if uv_loss not in UV_LOSSES:
        raise ValueError(f"fit.uv_loss: must be 'auto', 'direct' or 'gridded', got {uv_loss!r}")
    if uv_loss == "auto":
        return "gridded" if n_vis >= GRIDDED_MIN_VIS_PER_PIXEL * npix * npix else "direct"
    return uv_loss


class GriddedUVLoss(UVLoss):
    """The uv chi^2 of :class:`UVLoss`, exactly, at a cost O(n^2 log n) on the model grid and
    independent of the number of visibilities (docs/fit.md, "Fits in minutes: the gridded chi^2").

    With I = sky x PB (n x n, real), A_ip = exp(-2 pi i (u_i l_p + v_i m_p)) the type-2 NUFFT and
    T_i the pixel transfer function, the model is M_i = (A I)_i / T_i and

        chi^2 = sum_i |V_i - M_i|^2 / sigma_i^2 = sum_i w_i |V~_i - (A I)_i|^2,
                w_i = 1 / (sigma_i T_i)^2,  V~_i = T_i V_i,
              = c - 2 <I, D> + <I, G I>,
        c = sum_i |V_i|^2 / sigma_i^2,   D = Re A^H (w V~)      (the weighted dirty image),
        G_pq = sum_i w_i cos(2 pi u_i . (x_p - x_q))             (the weighted dirty beam),

    G is Toeplitz: G I is the linear convolution of I with the PSF, done as a circular convolution
    on a 2n x 2n grid by FFT (offsets |dx| <= n - 1 never wrap). D and the PSF come from two type-1
    NUFFTs at setup (``eps_setup``). No cell-centre approximation is made: the only errors are the
    setup NUFFTs' (eps_setup relative to sum w |V|^2) and float64 round-off in the cancellation of c
    against the other two terms. ``whitened``/``model_vis`` stay the direct ones (plots, checks)."""

    def __init__(self, data: VisData, model: ThinDiscModel, eps: float = 1e-9, eps_setup: float = 1e-13):
        from jax_finufft import nufft1

        from .observe.uv import _points

        super().__init__(data, model, eps)
        n = int(model.grid.npix)
        self.n = n
        sig = np.asarray(data.sigma, float)
        T = np.asarray(self.transfer)
        w = 1.0 / (sig * T) ** 2
        wv = np.asarray(data.vis, np.complex128) / (sig**2 * T)  # w_i V~_i = V_i / (sigma_i^2 T_i)
        self.c0 = float(np.sum(np.abs(np.asarray(data.vis)) ** 2 / sig**2))
        x0, x1 = _points(jnp.asarray(data.u), jnp.asarray(data.v), self.dx)
        # A^H y = sum_i y_i exp(+2 pi i (u l + v m)): type 1, the opposite sign of visibilities_nufft
        dirty = nufft1((n, n), jnp.asarray(wv), x0, x1, iflag=-1, eps=eps_setup)
        psf = np.array(np.real(nufft1((2 * n, 2 * n), jnp.asarray(w + 0j), x0, x1, iflag=-1, eps=eps_setup)))
        # offset -n (row/column 0) never enters a product on the n x n support; zeroed, the kernel is
        # symmetric under dx -> -dx (mod 2n) and its FFT real
        psf[0, :] = 0.0
        psf[:, 0] = 0.0
        self.dirty = jnp.asarray(np.real(np.asarray(dirty)))
        self.psf_ft = jnp.asarray(np.real(np.fft.rfft2(np.fft.ifftshift(psf))))
        self.psf_peak = float(psf[n, n])  # sum_i w_i

    def apply_g(self, img):
        """G img: the (n, n) image convolved with the weighted PSF (exact linear convolution)."""
        n = self.n
        pad = jnp.zeros((2 * n, 2 * n), jnp.float64).at[:n, :n].set(img)
        return jnp.fft.irfft2(jnp.fft.rfft2(pad) * self.psf_ft, s=(2 * n, 2 * n))[:n, :n]

    def chi2(self, sky):
        img = sky * self.pb
        return self.c0 + jnp.sum(img * (self.apply_g(img) - 2.0 * self.dirty))

    def gauss_newton(self, sky, jac):
        """(chi^2, g, H): g = J^T (G I - D) (half the gradient), H = J^T G J (the Gauss-Newton
        Hessian of chi^2/2, identical to J_r^T J_r of the direct residuals), J = d I / d z."""
        img = sky * self.pb
        Ji = jac * self.pb[None]
        r = self.apply_g(img) - self.dirty
        GJ = jax.vmap(self.apply_g)(Ji)
        c2 = self.c0 + jnp.sum(img * (r - self.dirty))
        g = jnp.einsum("kij,ij->k", Ji, r)
        H = jnp.einsum("kij,lij->kl", Ji, GJ)
        return c2, g, 0.5 * (H + H.T)


def image_noise_power_off_source(data: ImageData, source_radius_arcsec: float, smooth: int = 5) -> np.ndarray:
    """The observed image's own noise power spectrum: the masked periodogram of the image off the
    source (outside a circle of ``source_radius_arcsec`` about the centre grown by one beam, inside
    the primary beam above 0.2: :func:`sgdisc.observe.noise_image.off_source_region`), its edges
    tapered over a beam, smoothed over ``smooth`` x ``smooth`` uv cells; mean = the off-source
    pixel variance. For a CLEANed image this is the noise the image carries
    (thermal noise plus deconvolution errors), not the thermal RMS of the visibility weights."""
    from scipy import ndimage

    from .observe.noise_image import off_source_region

    n = data.npix
    if not (np.isfinite(source_radius_arcsec) and source_radius_arcsec > 0):
        raise ValueError(f"source_radius_arcsec must be positive, got {source_radius_arcsec!r}")
    yy, xx = (np.mgrid[0:n, 0:n] - n // 2) * data.pixel_arcsec
    src = np.hypot(xx, yy) <= source_radius_arcsec
    region = off_source_region((n, n), src, data.beam, data.pixel_arcsec, data.freq_ghz)
    if region.sum() < 25 * max(1.0, (data.beam.bmaj / data.pixel_arcsec) ** 2):
        raise ValueError(f"image noise: fewer than 25 beams off the source (source radius {source_radius_arcsec:.3g}\" "
                         f"in a {n * data.pixel_arcsec:.3g}\" field); image a larger field or use the thermal noise")
    # A sharp mask leaks the strong large-scale power of a CLEANed image's errors into the band's
    # outer cells (4-5 decades lower). So: prewhiten with the high-pass H = 1 - exp(-q^2 / 2 q0^2)
    # (q0 = the beam's Fourier width), measure the periodogram of the prewhitened map over the
    # region (eroded by the filter's reach, edges tapered over a beam, normalised by mean(w^2))
    # and divide by |H|^2; where |H|^2 < 0.1 (the lowest q, far above any leakage) the plain
    # tapered periodogram is used.
    b = max(1, int(round(data.beam.bmaj / data.pixel_arcsec)))
    img = np.asarray(data.image, float)
    f = np.fft.fftfreq(n)
    q2 = f[:, None] ** 2 + f[None, :] ** 2
    sig_px = b / 2.3548
    q0 = 1.0 / (2 * np.pi * sig_px)
    H = 1.0 - np.exp(-q2 / (2 * q0**2))
    y = np.real(np.fft.ifft2(np.fft.fft2(img) * H))
    reach = ndimage.binary_erosion(region, iterations=2 * b) if region.sum() > 0 else region
    if reach.sum() < 0.25 * region.sum():
        reach = region

    def taper(reg):
        w = ndimage.uniform_filter(reg.astype(float), size=b, mode="constant") * reg
        return ndimage.uniform_filter(w, size=b, mode="constant")

    def periodogram(x, w):
        x = (x - np.sum(w * x) / np.sum(w)) * w
        return np.abs(np.fft.fft2(x)) ** 2 / x.size / np.mean(w**2)

    p_plain = periodogram(img, taper(region))
    p_white = periodogram(y, taper(reach))
    h2 = H**2
    p = np.where(h2 >= 0.1, p_white / np.maximum(h2, 0.1), p_plain)
    if smooth <= 1:
        return p
    # smooth P / |B~|^2 (a restored image's errors are all shaped by the restoring beam, so the
    # ratio is flat), not P itself: box-averaging the steeply falling P over 5 x 5 cells would
    # overestimate it at the band's edge by ~60 %
    from .detect import _beam_ft_full

    b2 = np.maximum(_beam_ft_full((n, n), data.beam, data.pixel_arcsec) ** 2, 1e-8)
    return b2 * ndimage.uniform_filter(p / b2, size=smooth, mode="wrap")


# ------------------------------------------------------------------- image memory budget
DEFAULT_MEMORY_BUDGET_GB = 4.0  # [fit] memory_budget_gb: what an image-plane fit may hold
MIN_PIXELS_PER_BEAM = 3.0  # a reduced image keeps >= 3 pixels per minor-axis FWHM (|B~|^2 < 1e-7 at Nyquist)


def estimate_fit_bytes(npix: int, n_sub: int, n_free: int, n_data: Optional[int] = None) -> float:
    """Peak memory [bytes] of a fit on an npix^2 model grid (:func:`sgdisc.plan.plan_fit`: ~30
    float64 intermediates per sub-pixel and forward tangent, the Jacobian n_data x n_free, the
    imported stack); n_data defaults to npix^2 (an image loss's band holds fewer)."""
    from .plan import Limits, plan_fit

    nd = int(npix) ** 2 if n_data is None else int(n_data)
    return float(plan_fit(int(npix), int(n_sub), int(n_free), nd, limits=Limits(math.inf, math.inf)).peak_bytes)


def _fourier_downsample(img: np.ndarray, f: int) -> np.ndarray:
    """Band-limited resampling of an (N, N) image onto every f-th pixel (N/f even): the DFT cut to
    the central (N/f)^2 frequencies. Samples stay point samples of the same function, at old pixel
    f k, so the phase centre N/2 goes to N/(2f)."""
    n = img.shape[0]
    k = n // f
    idx = np.r_[0 : k // 2, n - k // 2 : n]
    F = np.fft.fft2(img)[np.ix_(idx, idx)]
    return np.real(np.fft.ifft2(F)) / f**2


def reduce_image_to_budget(data: ImageData, n_sub: int = 3, n_free: int = 6,
                           budget_gb: float = DEFAULT_MEMORY_BUDGET_GB, field_arcsec: Optional[float] = None):
    """(ImageData, info): the image as it is if its fit's estimate (:func:`estimate_fit_bytes`) fits
    ``budget_gb``; else cropped about the phase centre to ``field_arcsec`` (the disc's field; even
    size), then, if still over, Fourier-downsampled by the smallest integer factor that fits while
    the beam keeps MIN_PIXELS_PER_BEAM pixels per minor FWHM (the Jy/beam values and the RMS are those
    of the same band-limited map). ValueError naming ``fit.memory_budget_gb`` where nothing fits.
    Nothing is compiled. info: npix, factor, pixel_arcsec, bytes, bytes_before."""
    if not (isinstance(budget_gb, (int, float)) and math.isfinite(budget_gb) and budget_gb > 0):
        raise ValueError(f"fit.memory_budget_gb: must be a positive number [GiB], got {budget_gb!r}")
    budget = float(budget_gb) * 2.0**30
    n0, pix = data.npix, data.pixel_arcsec
    est = lambda n: estimate_fit_bytes(n, n_sub, n_free)  # noqa: E731
    b0 = est(n0)
    info = {"npix": n0, "factor": 1, "pixel_arcsec": pix, "bytes": b0, "bytes_before": b0, "cropped": False}
    if b0 <= budget:
        return data, info
    nc = n0
    if field_arcsec is not None:
        nc = min(n0, 2 * int(math.ceil(0.5 * field_arcsec / pix)))
    f_max = int(math.floor(data.beam.bmin / pix / MIN_PIXELS_PER_BEAM))
    f = 1
    while est(nc // f) > budget:
        f += 1
        if f > f_max:
            need = est(int(math.ceil(nc * pix / (data.beam.bmin / MIN_PIXELS_PER_BEAM))))
            raise ValueError(f"fit.memory_budget_gb: the image fit needs ~{need / 2**30:.3g} GiB even cropped to "
                             f"{nc * pix:.3g}\" at {MIN_PIXELS_PER_BEAM:g} pixels per beam > the budget {budget_gb:g} GiB "
                             "(raise fit.memory_budget_gb, or lower fit.n_sub or fit.r_out_max_au)")
    if f > 1:  # a multiple of 2f, so that the downsampled grid is even with the centre on a sample
        nc = min(2 * f * int(math.ceil(nc / (2 * f))), 2 * f * (n0 // (2 * f)))
    c, h = n0 // 2, nc // 2
    img = np.asarray(data.image, np.float64)[c - h : c - h + nc, c - h : c - h + nc]
    if f > 1:
        img = _fourier_downsample(img, f)
    n1 = img.shape[0]
    red = dataclasses.replace(data, image=np.ascontiguousarray(img), pixel_arcsec=pix * f)
    info.update(npix=n1, factor=f, pixel_arcsec=pix * f, bytes=est(n1), cropped=nc < n0)
    return red, info


# ---------------------------------------------------------------------------- the problem
class FitProblem:
    """Model + data + which parameters are free. ``init``: physical starting values (and the values
    of the fixed parameters), defaulting to DEFAULT_INIT; ``specs``: overrides of DEFAULT_SPECS
    (bounds, maps); ``loss``: "image" or "uv" (default from the data type); ``noise_power``: the
    image loss's noise model (None: beam-correlated thermal; see :class:`ImageLoss`); ``uv_loss``:
    the uv loss, "direct" (:class:`UVLoss`, a NUFFT at every visibility), "gridded"
    (:class:`GriddedUVLoss`, the same chi^2 in O(grid)) or "auto" (:func:`choose_uv_loss`)."""

    def __init__(self, model: ThinDiscModel, data, free=("log_mdot", "r_out_au", "incl_deg", "pa_deg"),
                 init: Optional[dict] = None, specs: Optional[dict] = None, band_cut: float = 1e-3,
                 noise_power=None, uv_loss: str = "auto"):
        bad = [n for n in free if n not in PARAM_NAMES]
        if bad:
            raise ValueError(f"free: unknown parameter(s) {bad}; choose from {list(PARAM_NAMES)}")
        if len(set(free)) != len(free) or not free:
            raise ValueError("free: list each parameter once, at least one")
        init = dict(init or {})
        bad = [n for n in init if n not in PARAM_NAMES]
        if bad:
            raise ValueError(f"init: unknown parameter(s) {bad}")
        sp = dict(DEFAULT_SPECS)
        for k, v in (specs or {}).items():
            if k not in PARAM_NAMES:
                raise ValueError(f"specs: unknown parameter {k!r}")
            sp[k] = v if isinstance(v, ParamSpec) else sp[k].replace(**v)
        self.specs = sp
        self.free = tuple(free)
        self.init = {**DEFAULT_INIT, **{k: float(v) for k, v in init.items()}}
        self.model = model
        self.data = data
        if isinstance(data, ImageData):
            self.loss = ImageLoss(data, model, band_cut, noise_power=noise_power)
            self.kind = "image"
            self.uv_loss = None
        elif isinstance(data, VisData):
            self.uv_loss = choose_uv_loss(uv_loss, data.n_vis, model.grid.npix)
            self.loss = (GriddedUVLoss if self.uv_loss == "gridded" else UVLoss)(data, model)
            self.kind = "uv"
        else:
            raise ValueError("data must be ImageData or VisData")
        self.z_init = np.array([sp[n].to_z(self.init[n]) for n in self.free])
        self._chi2 = jax.jit(self.chi2)
        self._vg = jax.jit(jax.value_and_grad(self.chi2))

    @property
    def n_free(self) -> int:
        return len(self.free)

    @property
    def n_data(self) -> int:
        return self.loss.n_data

    def params(self, z):
        """Physical parameters (dict of jnp scalars) for the free z."""
        p = {n: jnp.asarray(self.init[n], jnp.float64) for n in PARAM_NAMES}
        for k, n in enumerate(self.free):
            p[n] = self.specs[n].to_x(z[k])
        return p

    def sky(self, z, m):
        return self.model.sky(self.params(z), m)

    def chi2(self, z, m):
        return self.loss.chi2(self.sky(z, m))

    def whitened(self, z, m):
        return self.loss.whitened(self.sky(z, m))

    @property
    def gridded(self) -> bool:
        return isinstance(self.loss, GriddedUVLoss)

    def gauss_newton(self, z, m):
        """(chi^2, g, H) at z: g = half the gradient of chi^2, H = the Gauss-Newton Hessian of
        chi^2/2 (J_r^T J_r of the whitened residuals; J^T G J for the gridded uv loss), in z."""
        if not self.gridded:
            r, Jr = jax.jacfwd(lambda t: (self.whitened(t, m),) * 2, has_aux=True)(z)[::-1]
            Jr = Jr.T
            return jnp.sum(r * r), Jr @ r, Jr @ Jr.T
        jac, sky = jax.jacfwd(lambda t: (self.sky(t, m),) * 2, has_aux=True)(z)
        return self.loss.gauss_newton(sky, jnp.moveaxis(jac, -1, 0))

    def with_model(self, model, init: Optional[dict] = None, free=None) -> "FitProblem":
        """This problem (data, free parameters, specs, band cut, image noise power, uv loss) with
        another model and starting point: the Monte Carlo loop's refits, the preset refit."""
        kw = {"band_cut": self.loss.band_cut, "noise_power": self.loss.noise_power} if self.kind == "image" else \
            {"uv_loss": self.uv_loss}
        return FitProblem(model, self.data, free=self.free if free is None else tuple(free),
                          init=self.init if init is None else init, specs=self.specs, **kw)

    def random_starts(self, key, n: int, spread: Optional[dict] = None) -> np.ndarray:
        """n starting points in z: the first is ``init``, the others drawn around it, uniformly within
        ``spread`` (physical units; a factor for the log-mapped parameters: DEFAULT_SPREAD), kept
        5 % of the range inside the bounds. (Starts over the whole box waste time in dead regions,
        e.g. discs too cold for the solver's 1 K floor, whose chi^2 has zero gradient.)"""
        sp = {**DEFAULT_SPREAD, **(spread or {})}
        z = [self.z_init]
        for k in range(1, n):
            u = np.asarray(jax.random.uniform(jax.random.fold_in(key, k), (self.n_free,), minval=-1.0, maxval=1.0))
            row = []
            for j, name in enumerate(self.free):
                s, x0 = self.specs[name], self.init[name]
                if s.transform == "log-logit":
                    lo, hi = math.log(s.lo), math.log(s.hi)
                    t = math.log(x0) + math.log(sp[name]) * u[j]
                    x = math.exp(min(max(t, lo + 0.05 * (hi - lo)), hi - 0.05 * (hi - lo)))
                else:
                    x = x0 + sp[name] * u[j]
                    if s.transform == "logit":
                        x = min(max(x, s.lo + 0.05 * (s.hi - s.lo)), s.hi - 0.05 * (s.hi - s.lo))
                row.append(s.to_z(x))
            z.append(np.array(row))
        return np.stack(z)


def inside_bounds(values: dict, specs: dict, names, margin: float) -> dict:
    """``values`` with each of ``names`` whose map is bounded (logit, log-logit) moved at least
    ``margin`` x (hi - lo) inside its bounds, where its z is finite (a start on a bound is not)."""
    out = dict(values)
    for n in names:
        s = specs[n]
        if s.transform != "linear":
            eps = margin * (s.hi - s.lo)
            out[n] = min(max(out[n], s.lo + eps), s.hi - eps)
    return out


# ---------------------------------------------------------------------------- goodness of fit
def goodness_of_fit(chi2: float, n_data: int, n_free: int) -> dict:
    """chi^2, dof = n_data - n_free, reduced chi^2, z = (chi^2 - dof)/sqrt(2 dof) and the p-value
    P(chi^2_dof >= chi^2); ``acceptable`` if p >= 1e-3 (z below ~3)."""
    from scipy import stats

    dof = int(n_data - n_free)
    chi2 = float(chi2)
    p = float(stats.chi2.sf(chi2, dof)) if dof > 0 else float("nan")
    z = (chi2 - dof) / math.sqrt(2.0 * dof) if dof > 0 else float("nan")
    return {"chi2": chi2, "n_data": int(n_data), "n_free": int(n_free), "dof": dof,
            "chi2_reduced": chi2 / dof if dof > 0 else float("nan"), "z_score": z, "p_value": p,
            "acceptable": bool(p >= 1e-3)}


# ------------------------------------------------------------------------------ optimisers
@dataclasses.dataclass
class StartResult:
    """One optimiser run: start z0 and physical x0, final z and physical x, chi^2, steps, status."""

    start: int
    z0: np.ndarray
    x0: dict
    z: np.ndarray
    x: dict
    chi2: float
    n_steps: int
    converged: bool
    message: str
    wall_s: float


def _result_message(res) -> tuple[str, str]:
    """(name, message) of an optimistix result code (message empty on success)."""
    import optimistix as optx

    val = int(np.asarray(res._value)) if hasattr(res, "_value") else int(np.asarray(res))
    name = next((k for k, it in optx.RESULTS._name_to_item.items() if int(np.asarray(it._value)) == val), str(val))
    try:
        msg = str(optx.RESULTS[res])
    except Exception:  # noqa: BLE001  (message table layout differs between versions)
        msg = ""
    return name, msg or name


def _make_solver(problem: FitProblem, solver: str, rtol: float, atol: float, max_steps: int):
    """A jitted function z0, m -> (z, chi2, n_steps, result) for the named optimiser."""
    import optimistix as optx

    # minimise chi^2/n_data (O(1) at a good fit), so that absolute tolerances mean the same
    # for any data size; the optimum is the same as that of chi^2
    scale = 1.0 / problem.n_data

    if solver == "bfgs":
        opt = optx.BFGS(rtol=rtol, atol=atol)

        def run(z0, m):
            sol = optx.minimise(lambda z, a: scale * problem.chi2(z, a), opt, z0, m, max_steps=max_steps,
                                throw=False)
            return sol.value, problem.chi2(sol.value, m), sol.stats["num_steps"], sol.result
    elif solver == "lm" and problem.gridded:
        # the gridded chi^2 has no residual vector: Levenberg-Marquardt on the normal equations
        return jax.jit(_lm_normal(problem, rtol, atol, max_steps))
    elif solver == "lm":
        opt = optx.LevenbergMarquardt(rtol=rtol, atol=atol)

        def run(z0, m):
            sol = optx.least_squares(lambda z, a: math.sqrt(scale) * problem.whitened(z, a), opt, z0, m,
                                     max_steps=max_steps, throw=False)
            return sol.value, problem.chi2(sol.value, m), sol.stats["num_steps"], sol.result
    elif solver == "lbfgs":
        import optax

        tx = optax.lbfgs()

        def run(z0, m):
            f = lambda z: scale * problem.chi2(z, m)  # noqa: E731
            vg = optax.value_and_grad_from_state(f)

            def body(c):
                z, st, k, _, _ = c
                val, g = vg(z, state=st)
                upd, st = tx.update(g, st, z, value=val, grad=g, value_fn=f)
                zn = optax.apply_updates(z, upd)
                return zn, st, k + 1, jnp.max(jnp.abs(zn - z)), jnp.max(jnp.abs(g))

            def cond(c):
                _, _, k, dz, g = c
                return (k < max_steps) & ((dz > atol + rtol) | (g > atol)) & jnp.isfinite(dz)

            st0 = tx.init(z0)
            z, _, k, dz, gmax = jax.lax.while_loop(cond, body, (z0, st0, 0, jnp.asarray(1e30), jnp.asarray(1e30)))
            res = jnp.where(k < max_steps, 0, 1)
            return z, problem.chi2(z, m), k, res
    else:
        raise ValueError(f"solver must be 'bfgs', 'lm' or 'lbfgs', got {solver!r}")
    return jax.jit(run)


LM_STATUS = {0: "successful", 1: "max_steps_reached", 2: "stalled", 3: "non_finite"}
# _lm_normal keeps the Gauss-Newton H of the last Jacobian (and takes the exact gradient by reverse
# mode) after an accepted step whose gain ratio rho reached this: there the quadratic model of the
# old H predicted the decrease to within 1 - rho, and a new Jacobian (5 forward tangents of the
# image, ~3 x the gradient's cost) would change little. None: a new Jacobian at every accepted step.
LM_REUSE_RHO = 0.9


def _lm_normal(problem: FitProblem, rtol: float, atol: float, max_steps: int, reuse_rho: Optional[float] = LM_REUSE_RHO,
               with_jacobians: bool = False):
    """Levenberg-Marquardt on the Gauss-Newton normal equations, for a loss given as (chi^2, g, H)
    rather than residuals (the gridded uv chi^2). It follows ``optimistix.LevenbergMarquardt``'s
    damping and trust region (so that both land in the same basin of a multimodal chi^2), on
    f = chi^2 / (2 n_data):

        (s H + (1/t) 1) delta = -s g,   s = 1/n_data,  g = J^T (G I - D),  H = J^T G J,

    t the trust-region step size (1 at the start); the gain ratio rho = (f - f(z + delta)) / pred,
    pred = -s (g.delta + delta^T H delta / 2): the step is accepted for rho >= 0.01, t *= 3.5 for rho > 0.99, t *= 0.25 on rejection (optimistix.ClassicalTrustRegion's Gould
    et al. constants). Terminates on an accepted step with max |dz| / (atol + rtol |z|) < 1 and
    |df| < atol + rtol f (optimistix's Cauchy test, on f instead of each residual), or when the
    Gauss-Newton decrement g^T H^-1 g (the chi^2 decrease a full step would give) is below
    n_data (atol + rtol f); 'stalled' when t falls below 1e-12 (a kink: no step lowers chi^2);
    'non_finite' when chi^2, g or H at an accepted point (or the start) is not finite.
    The Jacobian is computed only at accepted points (optimistix recomputes it at every trial), and
    with ``reuse_rho`` only where the last accepted step had rho < reuse_rho; else g is the exact
    gradient, by reverse mode, and H the last Jacobian's with the BFGS update from the step s and
    y = g(z + s) - g(z), H += y y^T / y.s - H s s^T H / s^T H s (Nocedal & Wright 2006, eq. 6.19;
    skipped unless y.s > 0). A rejected step with such an H gets a new Jacobian at the current
    point. g is always exact, so the optimum is the same; the path differs by the H it uses.
    ``with_jacobians``: also return the number of Jacobians computed."""
    n = float(problem.n_data)
    sc = 1.0 / n
    reuse = reuse_rho is not None

    def decrement(g, H):
        d = jnp.maximum(jnp.diag(H), 1e-300)
        s = 1.0 / jnp.sqrt(d)  # Jacobi scaling: the decrement is invariant, the solve better conditioned
        Hs = H * s[:, None] * s[None, :]
        return jnp.dot(g * s, jnp.linalg.solve(Hs + 1e-12 * jnp.eye(g.size), g * s))

    def run(z0, m):
        c0, g0, H0 = problem.gauss_newton(z0, m)

        def cond(st):
            return st[6] < 0

        def body(st):
            z, c, g, H, t, k, status, stale, n_jac = st
            delta = jnp.linalg.solve(sc * H + jnp.eye(g.size) / t, -sc * g)
            zt = z + delta
            ct = problem.chi2(zt, m)
            pred = -sc * (jnp.dot(g, delta) + 0.5 * delta @ H @ delta)  # predicted decrease of f
            df = 0.5 * sc * (c - ct)  # actual decrease of f
            ok = jnp.isfinite(ct) & (df >= 0.01 * pred)
            good = ok & (df > 0.99 * pred)
            if reuse:
                keep_h = ok & (df >= reuse_rho * pred)  # accepted, and the old H predicted it well
                refresh_here = ~ok & stale  # rejected with an old H: a new Jacobian at z
                # 0: nothing new (rejected, H current); 1: a new Jacobian at q (zt if accepted, else
                # z); 2: the gradient at zt, H kept (one traced Jacobian program for both points)
                branch = jnp.where(ok, jnp.where(keep_h, 2, 1), jnp.where(refresh_here, 1, 0))
                q = jnp.where(ok, zt, z)

                def grad_only(q):
                    cq, gq = jax.value_and_grad(problem.chi2)(q, m)
                    gq = 0.5 * gq
                    # BFGS update of H with the step and the change of the exact gradient (kept
                    # positive definite: skipped unless y.s > 0), so that H follows the curvature
                    y, Hs = gq - g, H @ delta
                    ys, sHs = jnp.dot(y, delta), jnp.dot(delta, Hs)
                    upd = (ys > 1e-12 * jnp.sqrt(jnp.dot(y, y) * jnp.dot(delta, delta))) & (sHs > 0)
                    Hq = H - jnp.outer(Hs, Hs) / jnp.where(upd, sHs, 1.0) + jnp.outer(y, y) / jnp.where(upd, ys, 1.0)
                    return cq, gq, jnp.where(upd, 0.5 * (Hq + Hq.T), H)

                c2, g2, H2 = jax.lax.switch(branch, [lambda q: (c, g, H), lambda q: problem.gauss_newton(q, m), grad_only], q)
                stale2 = jnp.where(ok, keep_h, stale & ~refresh_here)
                n_jac2 = n_jac + (branch == 1)
            else:
                c2, g2, H2 = jax.lax.cond(ok, lambda q: problem.gauss_newton(q, m), lambda q: (c, g, H), zt)
                stale2, n_jac2 = stale, n_jac + ok
            finite = jnp.all(jnp.isfinite(g2)) & jnp.all(jnp.isfinite(H2)) & jnp.isfinite(c2)
            t2 = t * jnp.where(ok, jnp.where(good, 3.5, 1.0), 0.25)
            f2 = 0.5 * sc * c2
            cauchy = ok & (jnp.max(jnp.abs(delta) / (atol + rtol * jnp.abs(zt))) < 1.0) & (
                jnp.abs(df) < atol + rtol * jnp.abs(f2))
            done = cauchy | (decrement(g2, H2) <= n * atol + rtol * c2)
            k2 = k + 1
            status2 = jnp.where(~finite, 3, jnp.where(done, 0, jnp.where(t2 < 1e-12, 2, jnp.where(k2 >= max_steps, 1, -1))))
            return jnp.where(ok, zt, z), c2, g2, H2, t2, k2, status2, stale2, n_jac2

        s0 = jnp.where(jnp.isfinite(c0) & jnp.all(jnp.isfinite(g0)) & jnp.all(jnp.isfinite(H0)), -1, 3)
        st = (z0, c0, g0, H0, jnp.asarray(1.0), 0, s0, jnp.asarray(False), 1)
        z, c, g, H, t, k, status, stale, n_jac = jax.lax.while_loop(cond, body, st)
        return (z, c, k, status, n_jac) if with_jacobians else (z, c, k, status)

    return run


def _phys(problem, z) -> dict:
    p = problem.params(jnp.asarray(z))
    return {n: float(p[n]) for n in PARAM_NAMES}


# ----------------------------------------------------------------------------- Laplace
def laplace(problem: FitProblem, z, m, hessian: str = "gauss-newton", gn_hessian: Optional[Callable] = None) -> dict:
    """Laplace approximation at the optimum z: H = Hessian of chi^2/2 in z ("exact": Hessian-vector
    products, jvp of grad;
    "gauss-newton": J^T J of the whitened residuals, the Fisher matrix); cov_z = H^-1;
    physical covariance J cov_z J^T with J = diag(dx/dz); 1-sigma errors; the interval
    [x(z - sigma_z), x(z + sigma_z)] (the map is nonlinear near the bounds); the correlation matrix.
    Falls back to Gauss-Newton if the exact Hessian is not positive definite. ``gn_hessian``: an
    already compiled z -> Gauss-Newton H (the outer loop's refits share one program)."""
    z = jnp.asarray(z, jnp.float64)
    used = hessian
    if hessian == "exact":
        # forward-over-reverse Hessian-vector products, one column per free parameter, one
        # compilation (jax.hessian's vmapped tangents gave NaN through the disc solver here)
        hvp = jax.jit(lambda t, v: jax.jvp(jax.grad(lambda s: 0.5 * problem.chi2(s, m)), (t,), (v,))[1])
        eye = np.eye(z.size)
        H = np.stack([np.asarray(hvp(z, jnp.asarray(eye[k]))) for k in range(z.size)], axis=1)
    elif hessian == "gauss-newton":
        H = None
    else:
        raise ValueError(f"hessian must be 'exact' or 'gauss-newton', got {hessian!r}")
    H_exact = H
    why = ""
    ok = H is not None and bool(np.all(np.isfinite(H)))
    if H is not None and not ok:
        why = "not finite"
    if ok:
        H = 0.5 * (H + H.T)
        ok = bool(np.all(np.linalg.eigvalsh(H) > 0))
        why = "" if ok else "not positive definite"
    if not ok and gn_hessian is not None:
        H = np.asarray(gn_hessian(z))
        used = "gauss-newton" if hessian == "gauss-newton" else f"gauss-newton (exact Hessian {why})"
    elif not ok:
        if problem.gridded:  # J^T G J of the gridded chi^2 (= J_r^T J_r of the direct residuals)
            H = np.asarray(jax.jit(lambda t: problem.gauss_newton(t, m)[2])(z))
        else:
            J = np.asarray(jax.jit(jax.jacfwd(lambda t: problem.whitened(t, m)))(z))
            H = J.T @ J
        used = "gauss-newton" if hessian == "gauss-newton" else f"gauss-newton (exact Hessian {why})"
    evals = np.linalg.eigvalsh(H)
    cov_z = np.linalg.pinv(H) if evals.min() <= 0 else np.linalg.inv(H)
    sig_z = np.sqrt(np.clip(np.diag(cov_z), 0.0, None))
    jac = np.array([float(problem.specs[n].dx_dz(z[k])) for k, n in enumerate(problem.free)])
    cov_x = jac[:, None] * cov_z * jac[None, :]
    err = np.sqrt(np.clip(np.diag(cov_x), 0.0, None))
    lo = [float(problem.specs[n].to_x(z[k] - sig_z[k])) for k, n in enumerate(problem.free)]
    hi = [float(problem.specs[n].to_x(z[k] + sig_z[k])) for k, n in enumerate(problem.free)]
    d = np.sqrt(np.clip(np.diag(cov_x), 1e-300, None))
    return {"hessian": used, "hessian_z": H, "hessian_exact": H_exact, "cov_z": cov_z, "sigma_z": sig_z, "jacobian": jac, "cov": cov_x,
            "errors": dict(zip(problem.free, err.tolist())),
            "interval": {n: (lo[k], hi[k]) for k, n in enumerate(problem.free)},
            "corr": cov_x / np.outer(d, d), "min_eigenvalue": float(evals.min())}


# -------------------------------------------------------------------------------- results
@dataclasses.dataclass
class MFit:
    """Best fit at one m: all starts, the best one, Laplace uncertainties, goodness of fit."""

    m: int
    starts: list
    best: StartResult
    params: dict
    errors: dict
    laplace: dict
    gof: dict
    disc: dict

    def summary(self) -> dict:
        return {"m": self.m, "params": self.params, "errors": self.errors,
                "interval_1sigma": {k: list(v) for k, v in self.laplace["interval"].items()},
                "cov": self.laplace["cov"].tolist(), "corr": self.laplace["corr"].tolist(),
                "hessian": self.laplace["hessian"], "gof": self.gof, "disc": self.disc,
                "starts": [{"start": s.start, "x0": s.x0, "x": s.x, "chi2": s.chi2, "n_steps": s.n_steps,
                            "converged": s.converged, "message": s.message, "wall_s": s.wall_s} for s in self.starts]}


@dataclasses.dataclass
class FitResult:
    """Fits for every candidate m (profile over the discrete arm number) and the best one."""

    fits: list
    best: MFit
    free: tuple
    kind: str
    timings: dict

    def m_profile(self) -> list:
        c0 = self.best.gof["chi2"]
        return [{"m": f.m, "chi2": f.gof["chi2"], "delta_chi2": f.gof["chi2"] - c0,
                 "chi2_reduced": f.gof["chi2_reduced"]} for f in self.fits]

    def summary(self) -> dict:
        return {"loss": self.kind, "free": list(self.free), "best_m": self.best.m, "best": self.best.summary(),
                "m_profile": self.m_profile(), "per_m": [f.summary() for f in self.fits], "timings_s": self.timings,
                "verdict": ("consistent with a self-gravitating disc (chi^2 acceptable)" if self.best.gof["acceptable"]
                            else f"poor fit: chi^2/dof = {self.best.gof['chi2_reduced']:.4g}, "
                                 f"z = {self.best.gof['z_score']:.3g}, p = {self.best.gof['p_value']:.3g}: no "
                                 "self-gravitating disc of this model family explains the data")}


def _disc_summary(problem, z) -> dict:
    p = problem.params(jnp.asarray(z))
    prof = problem.model.profile(p)
    md = float(disc_mass(prof)) / const.M_SUN
    ag = np.asarray(prof.alpha_grav)
    r = np.asarray(prof.r)
    inside = r <= float(p["r_out_au"]) * const.AU
    status = np.asarray(prof.status)[inside]
    return {"mass_msun": md, "q": md / problem.model.mstar_msun,
            "max_alpha_grav": float(ag[inside].max()) if inside.any() else 0.0,
            "fragments_inside_r_out": bool(np.any((status == 1) | (status == 2)))}


def fit_m(problem: FitProblem, m: int, z_starts: np.ndarray, solver: str = "lm", rtol: float = 1e-7,
          atol: float = 1e-7, max_steps: int = 200, hessian: str = "gauss-newton", runner=None, log=None,
          gn_hessian: Optional[Callable] = None) -> MFit:
    """Fit at a fixed arm number m from each start; the best (lowest chi^2) start gets the Laplace
    approximation. ``runner`` (z0, m) -> (z, chi2, n_steps, status) and ``gn_hessian`` z -> H:
    already compiled programs to use instead of compiling this problem's own."""
    runner = runner or _make_solver(problem, solver, rtol, atol, max_steps)
    starts = []
    for k, z0 in enumerate(z_starts):
        t0 = time.perf_counter()
        z, c2, ns, res = runner(jnp.asarray(z0, jnp.float64), float(m))
        z = np.asarray(z)
        c2 = float(c2)
        if solver == "lbfgs" or (solver == "lm" and problem.gridded):  # integer codes (LM_STATUS)
            name = LM_STATUS.get(int(res), "max_steps_reached")
            msg = {"successful": name, "stalled": "stalled: no step lowers chi^2 (a kink)",
                   "non_finite": "stopped: a non-finite chi^2, gradient or Gauss-Newton Hessian"}.get(
                name, f"the maximum number of steps ({max_steps}) was reached")
        else:
            name, msg = _result_message(res)
        conv = name == "successful" and np.isfinite(c2)
        sr = StartResult(k, np.asarray(z0), _phys(problem, z0), z, _phys(problem, z), c2, int(ns), bool(conv), msg,
                         round(time.perf_counter() - t0, 3))
        starts.append(sr)
        if log:
            log(f"    m={m} start {k}: chi2 {c2:.6g} after {int(ns)} steps ({msg}, {sr.wall_s:.1f} s)")
    finite = [s for s in starts if np.isfinite(s.chi2)]
    if not finite:
        raise ValueError(f"m={m}: every start ended with a non-finite chi^2")
    best = min(finite, key=lambda s: s.chi2)
    lap = laplace(problem, best.z, float(m), hessian, gn_hessian)
    gof = goodness_of_fit(best.chi2, problem.n_data, problem.n_free)
    return MFit(m=int(m), starts=starts, best=best, params=best.x, errors=lap["errors"], laplace=lap, gof=gof,
                disc=_disc_summary(problem, best.z))


def fit(problem: FitProblem, m_values=(4,), n_starts: int = 4, key=None, solver: str = "lm", rtol: float = 1e-7,
        atol: float = 1e-7, max_steps: int = 200, hessian: str = "gauss-newton", log=None) -> FitResult:
    """Fit for each candidate m (the same starts for each), report the best m and the profile."""
    if n_starts < 1:
        raise ValueError("n_starts must be >= 1")
    ms = [int(m) for m in m_values]
    if not ms or any(m < 1 for m in ms):
        raise ValueError(f"m_values must be integers >= 1, got {m_values!r}")
    key = jax.random.PRNGKey(0) if key is None else key
    zs = problem.random_starts(key, n_starts)
    t0 = time.perf_counter()
    runner = _make_solver(problem, solver, rtol, atol, max_steps)
    fits = []
    for m in ms:
        fits.append(fit_m(problem, m, zs, solver, rtol, atol, max_steps, hessian, runner, log))
    t1 = time.perf_counter()
    best = min(fits, key=lambda f: f.gof["chi2"])
    return FitResult(fits=fits, best=best, free=problem.free, kind=problem.kind,
                     timings={"total": round(t1 - t0, 3), "per_m": [round(sum(s.wall_s for s in f.starts), 3)
                                                                    for f in fits]})


# ------------------------------------------------------------------------------- plots
def corner_plot(path, mfit: MFit, free, specs=None, truth: Optional[dict] = None, title: str = ""):
    """Corner-style plot of the Laplace approximation: 1D Gaussians on the diagonal, 1- and 2-sigma
    ellipses of each pair below it (physical parameters, linearised)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    specs = specs or DEFAULT_SPECS
    n = len(free)
    mu = np.array([mfit.params[k] for k in free])
    cov = mfit.laplace["cov"]
    sd = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    fig, axes = plt.subplots(n, n, figsize=(2.1 * n + 0.6, 2.1 * n + 0.6), squeeze=False)
    for i in range(n):
        for j in range(n):
            ax = axes[i, j]
            if j > i:
                ax.axis("off")
                continue
            if i == j:
                x = np.linspace(mu[i] - 4 * sd[i], mu[i] + 4 * sd[i], 200)
                ax.plot(x, np.exp(-0.5 * ((x - mu[i]) / sd[i]) ** 2), "k-")
                ax.set_yticks([])
                ax.set_title(f"{specs[free[i]].label or free[i]} = {mu[i]:.4g} ± {sd[i]:.2g}", fontsize=7)
                if truth and free[i] in truth:
                    ax.axvline(truth[free[i]], color="C3", lw=1)
                ax.set_xlim(x[0], x[-1])
            else:
                c = cov[np.ix_([j, i], [j, i])]
                w, v = np.linalg.eigh(c)
                ang = np.degrees(np.arctan2(v[1, 1], v[0, 1]))
                for k, col in ((1, "C0"), (2, "C0")):
                    ax.add_patch(Ellipse((mu[j], mu[i]), 2 * k * np.sqrt(max(w[1], 0)), 2 * k * np.sqrt(max(w[0], 0)),
                                         angle=ang, fill=False, color=col, lw=1.0 if k == 1 else 0.6))
                ax.plot(mu[j], mu[i], "k+")
                if truth and free[i] in truth and free[j] in truth:
                    ax.plot(truth[free[j]], truth[free[i]], "x", color="C3")
                ax.set_xlim(mu[j] - 3.5 * sd[j], mu[j] + 3.5 * sd[j])
                ax.set_ylim(mu[i] - 3.5 * sd[i], mu[i] + 3.5 * sd[i])
            ax.tick_params(labelsize=6)
            if i == n - 1:
                ax.set_xlabel(f"{specs[free[j]].label or free[j]} [{specs[free[j]].unit}]", fontsize=7)
            else:
                ax.set_xticklabels([])
            if j == 0 and i > 0:
                ax.set_ylabel(f"{specs[free[i]].label or free[i]}", fontsize=7)
            elif j > 0:
                ax.set_yticklabels([])
    fig.suptitle(title or f"Laplace approximation, m = {mfit.m}, chi2/dof = {mfit.gof['chi2_reduced']:.4g}",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
