"""uv coverage, visibilities (NUFFT and direct DFT), imaging weights, dirty image and PSF.

Conventions (docs/observe.md):

- image arrays are ``[j, i]`` = ``[Dec, RA]`` with FITS axis 1 (RA) along ``i``;
  l (towards East) = -(i - n//2) * pixel, m (towards North) = (j - n//2) * pixel; the phase
  centre is pixel ``(n//2, n//2)`` (the FFT convention). The source centre of sgdisc's images
  is the array centre ``((n-1)/2, (n-1)/2)``, FITS CRPIX = (n + 1)/2 (``sgdisc.observe.fits``):
  half a pixel east and south of the phase centre for even n. Imaging on a grid N = 2n keeps
  pixel positions (model i -> i + n/2), so the source lands at (N-1)/2, again at CRPIX.
- visibility V(u, v) = sum_pixels I(l, m) exp(-2 pi i (u l + v m)) (Bracewell / TMS sign);
  u, v in wavelengths, baselines b = x_ant2 - x_ant1 as in a CASA MeasurementSet.
- uvw from a local ENU baseline (TMS 2017 eqs. 4.1-4.3) at latitude phi, hour angle H,
  declination delta.

The NUFFT is jax-finufft (Barnett et al. 2019, SIAM J. Sci. Comput. 41, C479), whose JAX
primitives are differentiable; :func:`visibilities_dft` is the exact sum used to check it.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

__all__ = [
    "SIDEREAL_RATE",
    "enu_to_equatorial",
    "uvw_tracks",
    "elevation_deg",
    "hour_angles",
    "visibilities_nufft",
    "visibilities_dft",
    "parse_weighting",
    "imaging_weights",
    "dirty_image",
    "dirty_beam",
    "max_recoverable_scale_arcsec",
    "primary_beam_fwhm_arcsec",
    "primary_beam",
]

SIDEREAL_RATE = 2.0 * np.pi / 86164.0905  # Earth rotation [rad/s] (sidereal day)


def enu_to_equatorial(enu, lat_rad):
    """Local (E, N, U) -> equatorial (X towards H=0 dec=0, Y towards H=-6h, Z to the pole) [TMS 4.3]."""
    e, n, u = enu[..., 0], enu[..., 1], enu[..., 2]
    sl, cl = np.sin(lat_rad), np.cos(lat_rad)
    return np.stack([-sl * n + cl * u, e, cl * n + sl * u], axis=-1)


def hour_angles(time_s: float, integration_s: float, ha_center_h: float = 0.0):
    """Hour angles [rad] of integration mid-points for a track centred on ``ha_center_h``."""
    n = int(round(time_s / integration_s))
    if n < 1:
        raise ValueError(f"time_s ({time_s}) must be at least one integration ({integration_s} s)")
    t = (np.arange(n) + 0.5 - 0.5 * n) * integration_s
    return ha_center_h * np.pi / 12.0 + SIDEREAL_RATE * t


def uvw_tracks(baselines_enu_m, lat_deg, dec_deg, ha_rad):
    """Baseline (u, v, w) [m] for each hour angle: arrays shaped (n_time, n_baseline) [TMS eq. 4.1]."""
    xyz = enu_to_equatorial(np.asarray(baselines_enu_m, float), np.radians(lat_deg))
    X, Y, Z = (xyz[None, :, k] for k in range(3))
    h = np.asarray(ha_rad, float)[:, None]
    sd, cd = np.sin(np.radians(dec_deg)), np.cos(np.radians(dec_deg))
    u = np.sin(h) * X + np.cos(h) * Y
    v = -sd * np.cos(h) * X + sd * np.sin(h) * Y + cd * Z
    w = cd * np.cos(h) * X - cd * np.sin(h) * Y + sd * Z
    return u, v, w


def elevation_deg(lat_deg, dec_deg, ha_rad):
    """Source elevation: sin(el) = sin(phi) sin(delta) + cos(phi) cos(delta) cos(H)."""
    p, d = np.radians(lat_deg), np.radians(dec_deg)
    s = np.sin(p) * np.sin(d) + np.cos(p) * np.cos(d) * np.cos(np.asarray(ha_rad, float))
    return np.degrees(np.arcsin(np.clip(s, -1.0, 1.0)))


def _points(u, v, pixel_rad):
    # finufft convention: c = sum_k f[k0, k1] exp(i iflag (k0 x + k1 y)), k centred on n//2;
    # our phase -2 pi (u l + v m) with l = -(i - c) dx, m = (j - c) dx gives, for iflag = +1,
    # x (axis 0 = Dec) = -2 pi v dx and y (axis 1 = RA) = +2 pi u dx.
    return -2.0 * jnp.pi * v * pixel_rad, 2.0 * jnp.pi * u * pixel_rad


def _finufft_vmap_compat() -> None:
    """jax-finufft 1.3's batching rule (vmap, jacfwd, jax.hessian, Levenberg-Marquardt Jacobians)
    tests ``bdim is jax._src.interpreters.batching.not_mapped``, a name JAX 0.10 removed (an
    unmapped axis is ``None`` there now). Restore the alias where it is missing."""
    try:
        from jax._src.interpreters import batching
    except ImportError:  # pragma: no cover
        return
    if not hasattr(batching, "not_mapped"):
        batching.not_mapped = None


_finufft_vmap_compat()


def pixel_transfer(u, v, pixel_rad):
    """Fourier transform of the square pixel (box of side pixel_rad): sinc(u dx) sinc(v dx).

    An image in Jy/pixel holds pixel *integrals* of the sky, so its NUFFT is the sky's transform
    times this factor; dividing by it recovers the continuous sky's visibilities (at
    |u dx| < 1/2, the uv-mode limit, the factor is >= 2/pi)."""
    return jnp.sinc(u * pixel_rad) * jnp.sinc(v * pixel_rad)


def visibilities_nufft(image, u, v, pixel_rad, eps=1e-9):
    """V(u, v) of an image in Jy/pixel by type-2 NUFFT; u, v in wavelengths (any shape)."""
    from jax_finufft import nufft2

    shape = jnp.shape(u)
    x, y = _points(jnp.ravel(u), jnp.ravel(v), pixel_rad)
    vis = nufft2(jnp.asarray(image, jnp.complex128), x, y, iflag=1, eps=eps)
    return vis.reshape(shape)


def visibilities_dft(image, u, v, pixel_rad, chunk=4096):
    """Exact direct sum V = sum I exp(-2 pi i (u l + v m)) (slow; for checks)."""
    img = jnp.asarray(image)
    ny, nx = img.shape
    ll = -(jnp.arange(nx) - nx // 2) * pixel_rad
    mm = (jnp.arange(ny) - ny // 2) * pixel_rad
    uf, vf = jnp.ravel(u), jnp.ravel(v)
    out = []
    for s in range(0, uf.size, chunk):
        us, vs = uf[s : s + chunk], vf[s : s + chunk]
        pl = jnp.exp(-2j * jnp.pi * us[:, None] * ll[None, :])  # (c, nx)
        pm = jnp.exp(-2j * jnp.pi * vs[:, None] * mm[None, :])  # (c, ny)
        out.append(jnp.einsum("cj,ji,ci->c", pm, img, pl))
    return jnp.concatenate(out).reshape(jnp.shape(u))


def parse_weighting(weighting):
    """'natural' | 'uniform' | 'briggs:R' (or 'briggs' = robust 0.5) -> (kind, robust)."""
    if isinstance(weighting, tuple):
        return weighting
    s = str(weighting).strip().lower()
    if s == "natural":
        return ("natural", 0.0)
    if s == "uniform":
        return ("uniform", 0.0)
    if s.startswith("briggs"):
        rest = s[6:].lstrip(":= ")
        try:
            r = float(rest) if rest else 0.5
        except ValueError:
            raise ValueError(f"weighting: cannot read the robust parameter in {weighting!r}") from None
        if not -2.0 <= r <= 2.0:
            raise ValueError(f"weighting: robust must lie in [-2, 2], got {r}")
        return ("briggs", r)
    raise ValueError(f"weighting must be 'natural', 'uniform' or 'briggs:R', got {weighting!r}")


def _cell_density(u, v, w, npix, pixel_rad):
    """Sum of natural weights per uv cell (cell 1/(npix dx)), both Hermitian halves.

    A visibility falls in cell floor(u / du + npix//2), as CASA's weight density assigns it
    (``Int(uscale u + uorigin)``, truncation of a positive number; casacore VisImagingWeight /
    VisSetUtil): the cells are not centred on the uv origin, so a visibility and its conjugate
    land in cells that are not mirror images. Rounding instead (cells centred on multiples of du)
    leaves beam and thermal RMS unchanged to 0.3 % but changes the weights of the shortest spacings:
    on the default disc the noise-free dirty image's off-source RMS was 370 / 217 uJy/beam at
    220 / 680 GHz against tclean's 411 / 296; with truncation it is 415 / 294 (docs/observe.md)."""
    du = 1.0 / (npix * pixel_rad)
    uu = jnp.concatenate([u, -u])
    vv = jnp.concatenate([v, -v])
    ww = jnp.concatenate([w, w])
    iu = jnp.clip(jnp.floor(uu / du + npix // 2).astype(jnp.int32), 0, npix - 1)
    iv = jnp.clip(jnp.floor(vv / du + npix // 2).astype(jnp.int32), 0, npix - 1)
    flat = iv * npix + iu
    grid = jnp.zeros(npix * npix, ww.dtype).at[flat].add(ww)
    return grid, flat[: u.size]


def imaging_weights(u, v, sigma, weighting, npix, pixel_rad):
    """Imaging weights as in CASA tclean (Briggs 1995): natural 1/sigma^2; uniform w/W_k;
    Briggs w / (1 + W_k f^2), f^2 = (5 10^-R)^2 / (sum_k W_k^2 / sum_i w_i), W_k the
    gridded natural weight of the visibility's cell (cell = 1/(npix pixel), CASA's cell
    assignment: :func:`_cell_density`)."""
    kind, robust = parse_weighting(weighting)
    uf, vf = jnp.ravel(u), jnp.ravel(v)
    w = jnp.broadcast_to(1.0 / jnp.asarray(sigma) ** 2, jnp.shape(u)).ravel()
    if kind == "natural":
        return w.reshape(jnp.shape(u))
    grid, cell = _cell_density(uf, vf, w, npix, pixel_rad)
    wk = grid[cell]
    if kind == "uniform":
        out = w / wk
    else:
        f2 = (5.0 * 10.0 ** (-robust)) ** 2 / (jnp.sum(grid**2) / (2.0 * jnp.sum(w)))
        out = w / (1.0 + wk * f2)
    return out.reshape(jnp.shape(u))


def dirty_image(vis, weights, u, v, npix, pixel_rad, eps=1e-9):
    """Dirty image [Jy/beam] = Re sum w V exp(+2 pi i (u l + v m)) / sum w (type-1 NUFFT)."""
    from jax_finufft import nufft1

    x, y = _points(jnp.ravel(u), jnp.ravel(v), pixel_rad)
    c = (jnp.ravel(weights) * jnp.ravel(vis)).astype(jnp.complex128)
    img = nufft1((npix, npix), c, x, y, iflag=-1, eps=eps)
    return jnp.real(img) / jnp.sum(weights)


def dirty_beam(weights, u, v, npix, pixel_rad, eps=1e-9):
    """Point-spread function (peak 1 at pixel (npix//2, npix//2))."""
    return dirty_image(jnp.ones(jnp.shape(u), jnp.complex128), weights, u, v, npix, pixel_rad, eps)


def max_recoverable_scale_arcsec(u_m, v_m, freq_ghz):
    """ALMA maximum recoverable scale 0.983 lambda / L5 (L5: 5th percentile of projected baselines)."""
    lam = 2.99792458e8 / (freq_ghz * 1e9)
    L5 = np.percentile(np.hypot(np.ravel(u_m), np.ravel(v_m)), 5.0)
    return float(np.degrees(0.983 * lam / L5) * 3600.0)


def primary_beam_fwhm_arcsec(freq_ghz, diameter_m=12.0):
    """12-m primary beam FWHM = 1.13 lambda / D (ALMA Technical Handbook)."""
    lam = 2.99792458e8 / (freq_ghz * 1e9)
    return float(np.degrees(1.13 * lam / diameter_m) * 3600.0)


def primary_beam(shape, pixel_arcsec, freq_ghz, diameter_m=12.0):
    """Gaussian primary-beam attenuation on the image grid, centred on the phase centre."""
    ny, nx = shape
    fwhm = primary_beam_fwhm_arcsec(freq_ghz, diameter_m)
    y = (np.arange(ny) - ny // 2) * pixel_arcsec
    x = (np.arange(nx) - nx // 2) * pixel_arcsec
    r2 = y[:, None] ** 2 + x[None, :] ** 2
    return np.exp(-4.0 * np.log(2.0) * r2 / fwhm**2)
