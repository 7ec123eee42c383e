"""Thin-disc images: the exact formal solution for a geometrically thin, vertically isothermal disc.

When the dust temperature does not vary along a line of sight through the disc (the
``semi-analytic`` model is vertically isothermal at T(R)), the formal solution needs no ray
tracing: a ray that meets the disc plane at (R, phi) sees

    I_nu = B_nu(T(R)) [1 - exp(-tau_nu / cos i)],   tau_nu = kappa_abs,nu(a_max) f_dg Sigma(R, phi),

(Sigma from Hall et al. 2016 Eq. 10, the spiral included; kappa per gram of dust, f_dg the
dust-to-gas ratio; well-mixed dust). Face-on this is exact for the vertically isothermal model;
inclined, it neglects the disc's thickness (a ray crosses R +- H tan i), an error of order
(H/R) tan i in where emission lands, not in how much. ``sgdisc.pipeline`` uses it where the scene
allows (fidelity 'auto'); ``tests/test_rt_thin.py`` compares it with the 3D ray tracer.

The image is a pure ``jnp`` function of the disc profile, the spiral, the viewing geometry
(inclination, PA, centre offset), a_max, f_dg and T_irr: differentiable in all of them and
``vmap``-able over batches of discs. Sky conventions are those of :func:`sgdisc.rt.render_image`
(docs/rt.md): array (n_freq, ny, nx), row index to the north, column index to the **west**
(RA decreasing), the disc major axis (model x) at position angle PA east of north, i = 0
face-on seen from +z. Each pixel is the mean of ``n_sub`` x ``n_sub`` sub-samples.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from .. import constants as const
from ..blackbody import planck_nu
from ..disc import DiscProfile
from ..structure import SpiralParams, profile_at, surface_density
from .sources import Star

__all__ = ["PixelGrid", "thin_disc_image", "thin_disc_intensity", "dust_kappa_abs", "sky_to_disc", "midplane_planck",
           "formal_solution"]


@dataclasses.dataclass(frozen=True)
class PixelGrid:
    """Image pixels: npix x npix of pixel_arcsec, each sampled n_sub x n_sub times (static)."""

    npix: int
    pixel_arcsec: float
    n_sub: int = 3

    def __post_init__(self):
        if not (isinstance(self.npix, (int, np.integer)) and self.npix >= 1):
            raise ValueError(f"npix must be an integer >= 1, got {self.npix!r}")
        if not (np.isfinite(self.pixel_arcsec) and self.pixel_arcsec > 0):
            raise ValueError(f"pixel_arcsec must be positive, got {self.pixel_arcsec!r}")
        if not (isinstance(self.n_sub, (int, np.integer)) and self.n_sub >= 1):
            raise ValueError(f"n_sub must be an integer >= 1, got {self.n_sub!r}")

    def subsample_xy(self):
        """Sub-sample centres (X west, Y north) [arcsec], shape (npix * n_sub, npix * n_sub) each."""
        n, k, p = self.npix, self.n_sub, self.pixel_arcsec
        c = (np.arange(n * k) + 0.5) / k - n / 2.0  # pixel units, 0 at the image centre
        X, Y = np.meshgrid(c * p, c * p, indexing="xy")  # [row = y, col = x]
        return X, Y


def sky_to_disc(X, Y, distance_pc, incl_deg, pa_deg, dx_arcsec=0.0, dy_arcsec=0.0):
    """Disc-plane Cartesian (x, y) [cm] where the ray through sky point (X west, Y north) [arcsec]
    meets the midplane; the disc centre sits at (RA, Dec) offset (dx east, dy north) [arcsec].

    Camera basis of ``sgdisc.rt.raytrace``: major axis m = (-sin PA, cos PA) in (X, Y), the
    projected minor axis m' = (-cos PA, -sin PA); x = u, y = v / cos i (u, v: sky coordinates
    along m, m' at the source distance)."""
    pa = jnp.deg2rad(pa_deg)
    ci = jnp.cos(jnp.deg2rad(incl_deg))
    Xc = X + dx_arcsec  # an offset to the east (+RA) moves the centre to -X (X points west)
    Yc = Y - dy_arcsec
    u = -Xc * jnp.sin(pa) + Yc * jnp.cos(pa)
    v = -Xc * jnp.cos(pa) - Yc * jnp.sin(pa)
    scale = const.ARCSEC * distance_pc * const.PC
    return u * scale, v * scale / ci


def dust_kappa_abs(freq_ghz, a_max_cm, a_min_cm: float = 0.1e-4, q: float = 3.5, table=None):
    """kappa_abs(nu) [cm^2 per g of dust] of the MRN distribution on [a_min, a_max] (D03 Mie
    table, sgdisc.dust), log-log interpolated in wavelength; differentiable in a_max."""
    from .. import dust as _dust

    table = table if table is not None else _dust.load_opacity_table()
    kabs, _, _ = _dust.size_averaged_opacity(a_min_cm, a_max_cm, q, table)
    lam = const.C_LIGHT / (np.atleast_1d(np.asarray(freq_ghz, dtype=np.float64)) * 1e9) * 1e4
    order = np.argsort(table.lam_um)
    lt = np.log(table.lam_um[order])
    return jnp.exp(jnp.interp(jnp.asarray(np.log(lam)), jnp.asarray(lt), jnp.log(kabs[order])))


def thin_disc_intensity(profile: DiscProfile, spiral: SpiralParams, nu_hz, R, phi, kappa, *, dust_to_gas=0.01,
                        t_irr=0.0, star: Star | None = None, cos_i=1.0, t_scale=1.0, t_table=None):
    """I_nu(R, phi) [erg s^-1 cm^-2 Hz^-1 sr^-1], shape (n_freq,) + R.shape; kappa (n_freq,)
    [cm^2 per g of dust]. T(R) = t_scale x ``temperature.semi_analytic_midplane`` (t_scale = 1:
    the model itself; the fit's temperature nuisance otherwise). ``t_table`` = (R_cm, T_K) arrays:
    T(R) log-log interpolated from that table instead (e.g. a Monte Carlo temperature; end values
    beyond it), times t_scale.

    The density's and the temperature model's node values are interpolated to the samples in one
    pass (``structure.profile_at`` with the temperature's ``midplane_columns`` as extra columns):
    the same numbers as ``surface_density`` and ``midplane_planck`` sample by sample, at a
    reverse-mode cost of one row scatter instead of one per interpolated quantity."""
    from .temperature import midplane_columns, midplane_from_columns

    extra = midplane_columns(profile, star) if t_table is None else {}
    loc = profile_at(profile, R, ("sigma", "alpha_grav", "beta"), extra=extra)
    sig = surface_density(profile, R, phi, spiral, local=loc)
    nu = jnp.reshape(jnp.asarray(nu_hz), (-1,) + (1,) * R.ndim)
    tau = jnp.reshape(kappa, nu.shape) * dust_to_gas * sig[None] / cos_i
    if t_table is None:
        T = t_scale * midplane_from_columns(loc, R, profile.r[0], t_irr, star)
        B = planck_nu(nu, jnp.maximum(T, 1e-3)[None])
    else:
        B = midplane_planck(profile, R, nu, t_irr=t_irr, star=star, t_scale=t_scale, t_table=t_table)
    return jnp.where(sig[None] > 0, formal_solution(B, tau), 0.0)


def midplane_planck(profile: DiscProfile, R, nu_hz, *, t_irr=0.0, star: Star | None = None, t_scale=1.0,
                    t_table=None):
    """B_nu(T(R)) [erg s^-1 cm^-2 Hz^-1 sr^-1] of the thin disc's midplane at radii R [cm]; nu_hz
    broadcasts against R. T(R) = t_scale x ``temperature.semi_analytic_midplane(profile, R, t_irr,
    star)``, or with ``t_table`` = (R_cm, T_K) log-log interpolated from that table (end values
    beyond it), times t_scale; floored at 1e-3 K. The one definition of the thin disc's source
    function, shared by :func:`thin_disc_intensity` (which evaluates the same T from columns it
    interpolates with the density) and the radial tables of ``sgdisc.detect_map``."""
    from .temperature import semi_analytic_midplane

    if t_table is None:
        T = t_scale * semi_analytic_midplane(profile, R, t_irr, star)
    else:
        r_t, T_t = (jnp.asarray(x, jnp.float64) for x in t_table)
        T = t_scale * jnp.exp(jnp.interp(jnp.log(jnp.maximum(R, r_t[0])), jnp.log(r_t), jnp.log(T_t)))
    return planck_nu(nu_hz, jnp.maximum(T, 1e-3))


def formal_solution(b_nu, tau_los):
    """I_nu = B_nu [1 - exp(-tau_los)] (written with expm1, accurate for tau << 1): the formal
    solution through an isothermal slab of line-of-sight optical depth tau_los = tau_face-on / cos i
    (Rybicki & Lightman 1979 Eq. 1.30). The one definition of the thin-disc intensity, shared by
    :func:`thin_disc_intensity` and ``sgdisc.detect_map``'s tabulated images."""
    return b_nu * (-jnp.expm1(-tau_los))


# The disc's centre in the fit's model (thin_disc_image(centre_quadrature=True)): within R_c of the
# centre the point sub-samples are faded out (weight 0 inside R_0, a C^1 smoothstep to 1 at R_c) and
# the rest of the intensity there is integrated in R (Gauss-Legendre in ln R, two panels) and over
# azimuth, and put at the centre as a compact source. [sub-pixels]; quadrature nodes per panel, azimuths.
CENTRE_R0_SUB, CENTRE_RC_SUB = 1.0, 3.0
CENTRE_N_R, CENTRE_N_PHI = 24, 24


def centre_weight(R, sub_cm):
    """The point samples' share of the intensity at disc radius R [cm]: 0 inside R_0 = CENTRE_R0_SUB
    sub-pixels, 1 beyond R_c = CENTRE_RC_SUB, the C^1 smoothstep 3x^2 - 2x^3 between."""
    r0, rc = CENTRE_R0_SUB * sub_cm, CENTRE_RC_SUB * sub_cm
    x = jnp.clip((R - r0) / (rc - r0), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _centre_flux(profile, spiral, nu, kappa, sub_cm, distance_pc, incl_deg, **kw):
    """(n_freq,) [Jy]: the flux the point samples leave out, cos i / d^2 int_0^R_c (1 - w(R)) <I>(R)
    2 pi R dR (:func:`centre_weight`; <I> the mean over CENTRE_N_PHI azimuths, exact for the spiral's
    first CENTRE_N_PHI - 1 harmonics; I = 0 inside the profile's first radius). The steep inner disc
    (a hot optically thick rim on a few au, below one sub-pixel of a uv model grid) seen by one point
    sample made the model's flux depend on where that sample fell: chi^2 jumped when it crossed the
    profile's first radius, and case C's loop stalled there."""
    r0, rc = CENTRE_R0_SUB * sub_cm, CENTRE_RC_SUB * sub_cm
    x, wq = np.polynomial.legendre.leggauss(CENTRE_N_R)
    r_lo = jnp.minimum(profile.r[0], r0)
    lnR, wlnR = [], []
    for a, b in ((jnp.log(r_lo), jnp.log(r0)), (jnp.log(r0), jnp.log(rc))):
        lnR.append(a + (b - a) * (x + 1.0) / 2.0)
        wlnR.append((b - a) / 2.0 * wq)
    lnR, wlnR = jnp.concatenate(lnR), jnp.concatenate(wlnR)
    Rq = jnp.exp(lnR)
    phi = (np.arange(CENTRE_N_PHI) + 0.5) * (2.0 * np.pi / CENTRE_N_PHI)
    RR, PP = jnp.broadcast_arrays(Rq[:, None], jnp.asarray(phi)[None, :])
    ci = jnp.cos(jnp.deg2rad(incl_deg))
    I = thin_disc_intensity(profile, spiral, jnp.ravel(nu), RR, PP, kappa, cos_i=ci, **kw).mean(axis=-1)
    area = 2.0 * jnp.pi * Rq * Rq * wlnR * (1.0 - centre_weight(Rq, sub_cm))  # 2 pi R dR = 2 pi R^2 dlnR
    return jnp.sum(I * area[None], axis=-1) * ci / (distance_pc * const.PC) ** 2 / const.JY


def splat_quadratic(img, cx, cy, flux):
    """img (n_freq, n, n) plus a point source of ``flux`` (n_freq,) [Jy] at fractional pixel (column
    cx, row cy), spread over 3 x 3 pixels by the quadratic B-spline (weights (1/2 - t)^2/2,
    3/4 - t^2, (1/2 + t)^2/2, t the offset from the nearest pixel): flux and centroid exact, C^1 in
    the position (a bilinear share is only C^0); outside the image it is dropped."""
    n = img.shape[-1]

    def weights(c):
        i = jnp.round(c)
        t = c - i
        return i.astype(jnp.int32), jnp.stack([0.5 * (0.5 - t) ** 2, 0.75 - t * t, 0.5 * (0.5 + t) ** 2])

    ix, wx = weights(cx)
    iy, wy = weights(cy)
    for a in range(3):
        for b in range(3):
            jx, jy = ix + b - 1, iy + a - 1
            inside = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
            img = img.at[:, jnp.clip(jy, 0, n - 1), jnp.clip(jx, 0, n - 1)].add(
                jnp.where(inside, wy[a] * wx[b], 0.0) * flux)
    return img


def thin_disc_image(profile: DiscProfile, spiral: SpiralParams, freq_ghz, pixels: PixelGrid, *, distance_pc,
                    incl_deg=0.0, pa_deg=0.0, dx_arcsec=0.0, dy_arcsec=0.0, a_max_cm=0.2, dust_to_gas=0.01,
                    t_irr=0.0, star: Star | None = None, kappa_abs=None, star_in_image: bool = True,
                    t_scale=1.0, t_table=None, centre_quadrature: bool = False):
    """Sky image [Jy/pixel], shape (n_freq, npix, npix), of a thin vertically isothermal disc.

    profile: one disc (``sgdisc.solve_disc`` / ``solve_disc_cgs``); spiral: ``SpiralParams``;
    freq_ghz: frequencies (static); pixels: ``PixelGrid``; distance_pc; incl_deg, pa_deg;
    dx_arcsec, dy_arcsec: disc centre offset (east, north); a_max_cm, dust_to_gas: well-mixed
    MRN dust (kappa from the D03 table unless ``kappa_abs`` (n_freq,) is given); t_irr [K];
    star: its temperature heats the disc (through ``semi_analytic_midplane``) and, with
    ``star_in_image``, its blackbody flux pi R*^2 B_nu(T*)/d^2 is added at the disc centre,
    shared bilinearly between the four nearest pixels (differentiable in the offset);
    t_scale, t_table: a factor on the disc temperature, a tabulated T(R) (:func:`thin_disc_intensity`);
    centre_quadrature: integrate the disc within a few sub-pixels of its centre by quadrature in R
    instead of the point sub-samples (:func:`_centre_flux`; the fit's model uses it).
    """
    freq = np.atleast_1d(np.asarray(freq_ghz, dtype=np.float64))
    nu = freq * 1e9
    kappa = dust_kappa_abs(freq, a_max_cm) if kappa_abs is None else jnp.atleast_1d(jnp.asarray(kappa_abs))
    X, Y = pixels.subsample_xy()
    x, y = sky_to_disc(jnp.asarray(X), jnp.asarray(Y), distance_pc, incl_deg, pa_deg, dx_arcsec, dy_arcsec)
    R = jnp.hypot(x, y)
    phi = jnp.mod(jnp.arctan2(y, x), 2 * jnp.pi)
    I = thin_disc_intensity(profile, spiral, nu, R, phi, kappa, dust_to_gas=dust_to_gas, t_irr=t_irr, star=star,
                            cos_i=jnp.cos(jnp.deg2rad(incl_deg)), t_scale=t_scale, t_table=t_table)
    n, k = pixels.npix, pixels.n_sub
    if centre_quadrature:
        sub_cm = pixels.pixel_arcsec / k * const.ARCSEC * distance_pc * const.PC
        I = I * centre_weight(R, sub_cm)[None]
    I = I.reshape(freq.size, n, k, n, k).mean(axis=(2, 4))
    omega_pix = (pixels.pixel_arcsec * const.ARCSEC) ** 2
    img = I * omega_pix / const.JY
    # the disc centre in pixel index units (column index grows west = -RA)
    cx = (n - 1) / 2.0 - dx_arcsec / pixels.pixel_arcsec
    cy = (n - 1) / 2.0 + dy_arcsec / pixels.pixel_arcsec
    if centre_quadrature:
        f_c = _centre_flux(profile, spiral, nu, kappa, sub_cm, distance_pc, incl_deg, dust_to_gas=dust_to_gas,
                           t_irr=t_irr, star=star, t_scale=t_scale, t_table=t_table)
        img = splat_quadratic(img, cx, cy, f_c)
    if star is not None and star_in_image:
        f_star = jnp.pi * (star.rstar_cm / (distance_pc * const.PC)) ** 2 * planck_nu(jnp.asarray(nu), star.teff_k) / const.JY
        x0, y0 = jnp.floor(cx), jnp.floor(cy)
        fx, fy = cx - x0, cy - y0
        ix, iy = x0.astype(jnp.int32), y0.astype(jnp.int32)
        for ddx, ddy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            jx, jy = ix + ddx, iy + ddy
            inside = (jx >= 0) & (jx < n) & (jy >= 0) & (jy < n)
            img = img.at[:, jnp.clip(jy, 0, n - 1), jnp.clip(jx, 0, n - 1)].add(
                jnp.where(inside, w, 0.0) * f_star)
    return img
