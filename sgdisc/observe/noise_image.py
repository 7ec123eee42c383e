"""The noise of the image actually made: sigma_image and noise power spectra (uv mode).

A restored image's errors are thermal noise plus deconvolution errors (residual sidelobes of
flux CLEAN did not find, e.g. the resolved-out part of an extended disc), so its off-source RMS
can exceed the thermal RMS sigma_thermal predicted from the visibility weights. Detection
statistics should use what the image carries:

- ``sigma_image``: robust RMS of the restored image off the source -- outside the clean mask
  grown by one beam, inside the primary beam (response >= 0.2) -- as 1.4826 x the median
  absolute deviation from the median (robust to the few bright outliers a sidelobe or a
  background source gives; equal to the standard deviation for Gaussian noise).
- ``thermal_noise_power``: the expected power spectrum of the thermal part, analytic from the
  weights: the noise image n = (1/W) sum_i w_i Re(eps_i e^{2 pi i u_i x}) has
  E|FFT(n)_k|^2 / N_pix proportional to the sum of w_i^2 sigma_i^2 over the visibilities
  (both Hermitian halves) in uv cell k (cell 1/(N dx)), scaled so that its mean over k is
  sigma_thermal^2 (Parseval).
- ``image_noise_power``: the power spectrum of the residual map off the source (masked
  periodogram normalised by the unmasked fraction, smoothed over 5 x 5 uv cells); its mean over k
  is the residual's off-source variance.

Both spectra use the convention of ``sgdisc.detect.matched_filter_sums``: arrays (N, N) in
numpy FFT order, P_k = E|FFT(x)_k|^2 / N_pix, mean_k P = pixel variance.
"""

from __future__ import annotations

import numpy as np

from . import uv as uvm
from .beam import Beam

__all__ = ["robust_rms", "off_source_region", "sigma_image", "thermal_noise_power", "image_noise_power",
           "radial_power", "PB_LEVEL"]

MAD_TO_SIGMA = 1.482602218505602  # 1 / Phi^-1(3/4): MAD of a Gaussian = 0.6745 sigma
PB_LEVEL = 0.2  # off-source region: primary-beam response >= 0.2 (ALMA's usual pblimit)


def robust_rms(x) -> float:
    """1.4826 x median |x - median(x)|: the standard deviation for Gaussian x, robust to outliers."""
    x = np.asarray(x, float).ravel()
    if x.size == 0:
        raise ValueError("robust_rms: no pixels")
    return float(MAD_TO_SIGMA * np.median(np.abs(x - np.median(x))))


def off_source_region(shape, mask, beam: Beam, pixel_arcsec: float, freq_ghz: float,
                      pb_level: float = PB_LEVEL) -> np.ndarray:
    """Pixels off the source: outside the clean ``mask`` grown by one beam FWHM (bmaj), inside
    the primary beam above ``pb_level``. ``mask`` (bool, ``shape``) is centred on pixel N//2."""
    from scipy import ndimage

    grow = int(np.ceil(beam.bmaj / pixel_arcsec))
    yy, xx = np.mgrid[-grow : grow + 1, -grow : grow + 1]
    grown = ndimage.binary_dilation(np.asarray(mask, bool), structure=(xx**2 + yy**2) <= grow**2)
    pb = uvm.primary_beam(shape, pixel_arcsec, freq_ghz)
    return (~grown) & (pb >= pb_level)  # may be empty (a mask filling the image): sigma_image is then NaN


def sigma_image(image, region) -> float:
    """Robust RMS [Jy/beam] of ``image`` over the off-source ``region`` (NaN for an empty region)."""
    reg = np.asarray(region, bool)
    return robust_rms(np.asarray(image)[reg]) if reg.any() else float("nan")


def thermal_noise_power(weights, sigma, u, v, npix: int, pixel_arcsec: float, rms: float) -> np.ndarray:
    """Expected power spectrum (N, N), numpy FFT order, of the thermal noise image for imaging
    ``weights`` and per-visibility ``sigma`` (any common scale), normalised to mean ``rms``^2."""
    w2s2 = (np.asarray(weights, float) * np.broadcast_to(np.asarray(sigma, float), np.shape(weights))) ** 2
    grid, _ = uvm._cell_density(np.ravel(u), np.ravel(v), np.ravel(w2s2), npix,
                                np.radians(pixel_arcsec / 3600.0))
    g = np.fft.ifftshift(np.asarray(grid).reshape(npix, npix))  # uv cell (N//2, N//2) -> FFT index 0
    return float(rms) ** 2 * g / g.mean()


def image_noise_power(residual, region, smooth: int = 5) -> np.ndarray:
    """Power spectrum (N, N), numpy FFT order, of ``residual`` over ``region``: the periodogram of
    the mean-subtracted masked map divided by the region's pixel fraction, smoothed over
    ``smooth`` x ``smooth`` uv cells (periodic). mean_k P = the map's variance in the region."""
    from scipy import ndimage

    r = np.asarray(residual, float)
    reg = np.asarray(region, bool)
    if not reg.any():
        return np.full(r.shape, np.nan)
    x = np.where(reg, r - r[reg].mean(), 0.0)
    p = np.abs(np.fft.fft2(x)) ** 2 / x.size / reg.mean()
    if smooth > 1:
        p = ndimage.uniform_filter(p, size=smooth, mode="wrap")
    return p


def radial_power(power, pixel_arcsec: float, n_bins: int = 64):
    """Azimuthal average of a power spectrum (numpy FFT order) -> (q [wavelengths], P(q))."""
    n = power.shape[0]
    f = np.fft.fftfreq(n, d=np.radians(pixel_arcsec / 3600.0))
    q = np.hypot(f[:, None], f[None, :]).ravel()
    edges = np.linspace(0.0, q.max(), n_bins + 1)
    idx = np.clip(np.digitize(q, edges) - 1, 0, n_bins - 1)
    s = np.bincount(idx, weights=np.asarray(power).ravel(), minlength=n_bins)
    c = np.bincount(idx, minlength=n_bins)
    return 0.5 * (edges[1:] + edges[:-1]), np.where(c > 0, s / np.maximum(c, 1), 0.0)
