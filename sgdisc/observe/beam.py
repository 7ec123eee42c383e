"""Elliptical Gaussian beams: kernels, flux-conserving convolution, correlated noise, PSF fitting.

A beam is (bmaj, bmin, bpa): FWHM major and minor axes [arcsec] and position angle of the
major axis [deg] measured from North through East (FITS/CASA BPA). The beam's peak is 1, so
convolving an image in Jy/pixel with it gives Jy/beam; its area is
Omega = pi bmaj bmin / (4 ln 2), and flux = sum(Jy/beam) * pixel^2 / Omega.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "Beam",
    "beam_area_pixels",
    "beam_covariance_pixels",
    "gaussian_kernel",
    "convolve_beam",
    "correlated_noise",
    "noise_kernel_ft",
    "fit_psf",
]

FWHM_TO_SIGMA = 1.0 / np.sqrt(8.0 * np.log(2.0))


@dataclasses.dataclass(frozen=True)
class Beam:
    """Elliptical Gaussian beam: FWHM axes [arcsec], PA [deg E of N]."""

    bmaj: float
    bmin: float
    bpa: float = 0.0

    def __post_init__(self):
        if not (np.isfinite(self.bmaj) and np.isfinite(self.bmin) and self.bmaj > 0 and self.bmin > 0):
            raise ValueError(f"beam axes must be positive, got bmaj={self.bmaj}, bmin={self.bmin}")
        if self.bmin > self.bmaj:  # keep bmaj >= bmin, rotate PA by 90 deg
            a, b, pa = self.bmin, self.bmaj, self.bpa + 90.0
            object.__setattr__(self, "bmaj", a)
            object.__setattr__(self, "bmin", b)
            object.__setattr__(self, "bpa", pa)
        pa = (float(self.bpa) + 90.0) % 180.0 - 90.0
        object.__setattr__(self, "bpa", pa)

    @property
    def area_arcsec2(self) -> float:
        return float(np.pi * self.bmaj * self.bmin / (4.0 * np.log(2.0)))


def beam_area_pixels(beam: Beam, pixel_arcsec: float) -> float:
    """Omega / pixel^2 = pi bmaj bmin / (4 ln2 pixel^2)."""
    return beam.area_arcsec2 / pixel_arcsec**2


def beam_covariance_pixels(beam: Beam, pixel_arcsec: float) -> np.ndarray:
    """Covariance matrix of the Gaussian in array index space (j, i) [pixel^2].

    Major axis at PA theta: direction (dl, dm) = (sin theta, cos theta), i.e. (dj, di) =
    (cos theta, -sin theta) since l = -i.
    """
    th = np.radians(beam.bpa)
    e_maj = np.array([np.cos(th), -np.sin(th)])
    e_min = np.array([np.sin(th), np.cos(th)])
    smaj = beam.bmaj * FWHM_TO_SIGMA / pixel_arcsec
    smin = beam.bmin * FWHM_TO_SIGMA / pixel_arcsec
    return smaj**2 * np.outer(e_maj, e_maj) + smin**2 * np.outer(e_min, e_min)


def gaussian_kernel(shape, beam: Beam, pixel_arcsec: float):
    """Peak-1 Gaussian sampled on a grid centred on (n//2, n//2)."""
    ny, nx = shape
    cinv = np.linalg.inv(beam_covariance_pixels(beam, pixel_arcsec))
    dj = (np.arange(ny) - ny // 2)[:, None]
    di = (np.arange(nx) - nx // 2)[None, :]
    q = cinv[0, 0] * dj**2 + 2 * cinv[0, 1] * dj * di + cinv[1, 1] * di**2
    return np.exp(-0.5 * q)


def _kernel_ft(shape, beam: Beam, pixel_arcsec: float, real: bool = False):
    """Analytic Fourier transform of the peak-1 Gaussian on the FFT frequency grid.

    G~(f) = 2 pi sqrt(det C) exp(-2 pi^2 f^T C f), f in cycles/pixel; G~(0) is exactly the
    beam area in pixels, which makes the convolution conserve flux to rounding error.
    """
    c = beam_covariance_pixels(beam, pixel_arcsec)
    fj = np.fft.fftfreq(shape[0])[:, None]
    fi = (np.fft.rfftfreq(shape[1]) if real else np.fft.fftfreq(shape[1]))[None, :]
    q = c[0, 0] * fj**2 + 2 * c[0, 1] * fj * fi + c[1, 1] * fi**2
    return 2.0 * np.pi * np.sqrt(np.linalg.det(c)) * np.exp(-2.0 * np.pi**2 * q)


def fft_size(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n (fast FFT lengths)."""
    m = int(n)
    while True:
        k = m
        for p in (2, 3, 5):
            while k % p == 0:
                k //= p
        if k == 1:
            return m
        m += 1


def padded_shape(shape, beam: Beam, pixel_arcsec: float, n_sigma: float = 8.0):
    """FFT grid for a linear (non-wrapping) convolution: the image plus n_sigma major-axis sigmas
    of margin on each side (the Gaussian is < exp(-32) beyond 8 sigma)."""
    margin = int(np.ceil(n_sigma * beam.bmaj * FWHM_TO_SIGMA / pixel_arcsec))
    return tuple(fft_size(n + 2 * margin) for n in shape)


def convolve_beam(image, beam: Beam, pixel_arcsec: float):
    """Image [Jy/pixel] convolved with the beam -> Jy/beam (zero-padded FFT, no wrap-around)."""
    img = jnp.asarray(image)
    ny, nx = img.shape
    shape = padded_shape((ny, nx), beam, pixel_arcsec)
    kft = jnp.asarray(_kernel_ft(shape, beam, pixel_arcsec, real=True))
    pad = jnp.zeros(shape, img.dtype).at[:ny, :nx].set(img)
    out = jnp.fft.irfft2(jnp.fft.rfft2(pad) * kft, s=shape)
    return out[:ny, :nx]


def noise_kernel_ft(shape, beam: Beam, pixel_arcsec: float):
    """rfft-layout transfer function that turns unit white noise into beam-correlated noise of unit
    variance: G~ / sqrt(mean |G~|^2) (Parseval over the full periodic grid)."""
    full = _kernel_ft(shape, beam, pixel_arcsec)
    return _kernel_ft(shape, beam, pixel_arcsec, real=True) / np.sqrt(np.mean(full**2))


def correlated_noise(key, shape, beam: Beam, pixel_arcsec: float, rms):
    """White Gaussian noise convolved with the beam (periodic on the image grid, so stationary
    everywhere), scaled to a pixel RMS of ``rms`` in expectation."""
    kft = jnp.asarray(noise_kernel_ft(shape, beam, pixel_arcsec))
    white = jax.random.normal(key, shape)
    return rms * jnp.fft.irfft2(jnp.fft.rfft2(white) * kft, s=shape)


def _main_lobe_mask(psf, cutoff, box):
    """Pixels above ``cutoff`` connected to the peak (flood fill in a box around it)."""
    from scipy import ndimage

    ny, nx = psf.shape
    j0, i0 = np.unravel_index(np.argmax(psf), psf.shape)
    js, je = max(j0 - box, 0), min(j0 + box + 1, ny)
    is_, ie = max(i0 - box, 0), min(i0 + box + 1, nx)
    sub = psf[js:je, is_:ie]
    lab, _ = ndimage.label(sub > cutoff)
    mask = lab == lab[j0 - js, i0 - is_]
    return sub, mask, (j0 - js, i0 - is_)


def fit_psf(psf, pixel_arcsec: float, cutoff: float = 0.35, box: int = 64) -> Beam:
    """Restoring beam: least-squares elliptical Gaussian (peak 1) fitted to the PSF main lobe
    above ``cutoff`` of the peak (CASA tclean's psfcutoff = 0.35 default)."""
    from scipy.optimize import least_squares

    p = np.asarray(psf, float)
    p = p / p.max()
    sub, mask, (jc, ic) = _main_lobe_mask(p, cutoff, box)
    jj, ii = np.nonzero(mask)
    dj, di = jj - jc, ii - ic
    z = sub[jj, ii]
    # initial guess: log-quadratic fit  -2 ln z = a dj^2 + 2 b dj di + c di^2
    A = np.stack([dj**2, 2 * dj * di, di**2], axis=1).astype(float)
    coef, *_ = np.linalg.lstsq(A, -2.0 * np.log(np.clip(z, 1e-6, None)), rcond=None)

    def model(c):
        return np.exp(-0.5 * (c[0] * dj**2 + 2 * c[1] * dj * di + c[2] * di**2))

    sol = least_squares(lambda c: model(c) - z, coef, method="lm")
    a, b, c = sol.x
    cov = np.linalg.inv(np.array([[a, b], [b, c]]))
    evals, evecs = np.linalg.eigh(cov)
    smin, smaj = np.sqrt(evals)
    e = evecs[:, 1]  # major axis in (dj, di)
    pa = np.degrees(np.arctan2(-e[1], e[0]))  # (dl, dm) = (-di, dj)
    fw = pixel_arcsec / FWHM_TO_SIGMA
    return Beam(float(smaj * fw), float(smin * fw), float(pa))
