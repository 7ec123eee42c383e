"""Analytic sky models for tests and examples (images in Jy/pixel on a centred grid)."""

from __future__ import annotations

import numpy as np

from .scene import SkyModel

__all__ = ["point_source", "gaussian_source", "powerlaw_disc", "gaussian_visibility"]


def _grid(npix, pixel_arcsec):
    c = (np.arange(npix) - npix // 2) * pixel_arcsec
    # x towards East (l = -i), y towards North
    return -c[None, :], c[:, None]


def point_source(npix, pixel_arcsec, freq_ghz, flux_jy=1.0, offset_pix=(0, 0), **kw) -> SkyModel:
    """A point source of ``flux_jy`` at pixel (n//2 + dj, n//2 + di)."""
    img = np.zeros((npix, npix))
    img[npix // 2 + offset_pix[0], npix // 2 + offset_pix[1]] = flux_jy
    return SkyModel(img, pixel_arcsec, freq_ghz, **kw)


def gaussian_source(npix, pixel_arcsec, freq_ghz, flux_jy=1.0, fwhm_arcsec=0.1, **kw) -> SkyModel:
    """Circular Gaussian of total flux ``flux_jy`` and FWHM ``fwhm_arcsec`` at the phase centre."""
    x, y = _grid(npix, pixel_arcsec)
    s = fwhm_arcsec / np.sqrt(8 * np.log(2))
    img = flux_jy * pixel_arcsec**2 / (2 * np.pi * s**2) * np.exp(-(x**2 + y**2) / (2 * s**2))
    return SkyModel(img, pixel_arcsec, freq_ghz, **kw)


def gaussian_visibility(u_lambda, v_lambda, flux_jy, fwhm_arcsec):
    """Analytic V = F exp(-2 pi^2 s^2 (u^2 + v^2)) of the centred circular Gaussian."""
    s = np.radians(fwhm_arcsec / 3600.0) / np.sqrt(8 * np.log(2))
    return flux_jy * np.exp(-2 * np.pi**2 * s**2 * (np.asarray(u_lambda) ** 2 + np.asarray(v_lambda) ** 2))


def powerlaw_disc(npix=512, pixel_arcsec=0.005, freq_ghz=220.0, flux_jy=0.05, r_in_au=1.0,
                  r_out_au=100.0, distance_pc=140.0, power=-1.0, supersample=4, **kw) -> SkyModel:
    """Face-on disc I ~ r^power for r_in <= r <= r_out (the CASA reference model: r^-1, 1-100 au at
    140 pc, 50 mJy at 220 GHz, 512^2 x 0.005"), normalised to ``flux_jy``; pixels are
    supersampled ``supersample``^2 times so the edges are area-weighted."""
    ss = int(supersample)
    fine = (np.arange(npix * ss) - (npix // 2) * ss - (ss - 1) / 2.0) * pixel_arcsec / ss
    r_as = np.hypot(fine[:, None], fine[None, :])
    r_au = r_as * distance_pc
    prof = np.where((r_au >= r_in_au) & (r_au <= r_out_au), np.maximum(r_au, r_in_au) ** power, 0.0)
    img = prof.reshape(npix, ss, npix, ss).sum(axis=(1, 3))
    img = flux_jy * img / img.sum()
    return SkyModel(img, pixel_arcsec, freq_ghz, **kw)
