"""Hogbom CLEAN (Hogbom 1974, A&AS 15, 417) and restoration, in JAX.

The minor cycle runs inside the bounding box of the clean mask with an exact PSF patch of twice
the box size, so every component is subtracted exactly where components can be found; the
residual over the whole image is then recomputed once, exactly: from the visibilities
(dirty image of V - V_model, as a CASA major cycle) or as dirty - model * PSF by FFT when the
PSF is given on a grid twice the image size.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .beam import Beam, convolve_beam

__all__ = ["hogbom", "restore", "circular_mask"]


def circular_mask(shape, radius_pix):
    """Boolean mask of pixels within ``radius_pix`` of the phase centre (n//2, n//2)."""
    ny, nx = shape
    y = np.arange(ny)[:, None] - ny // 2
    x = np.arange(nx)[None, :] - nx // 2
    return (y**2 + x**2) <= radius_pix**2


@functools.partial(jax.jit, static_argnames=("niter",))
def _minor_cycle(res_box, psf_patch, mask_box, gain, threshold, niter):
    m = res_box.shape[0]

    def peak(res):
        # two-stage argmax (row maxima, then within the row): ~3x faster than a flat argmax on CPU
        a = jnp.abs(res) * mask_box
        rmax = jnp.max(a, axis=1)
        j = jnp.argmax(rmax)
        return j * m + jnp.argmax(a[j]), rmax[j]

    def cond(state):
        it, _, _, _, amp = state
        return (it < niter) & (amp > threshold)

    def body(state):
        it, res, model, k, _ = state
        j, i = k // m, k % m
        val = gain * res[j, i]
        model = model.at[j, i].add(val)
        res = res - val * jax.lax.dynamic_slice(psf_patch, (m - j, m - i), (m, m))
        k, amp = peak(res)
        return it + 1, res, model, k, amp

    k0, a0 = peak(res_box)
    it, res, model, _, _ = jax.lax.while_loop(cond, body, (0, res_box, jnp.zeros_like(res_box), k0, a0))
    return model, it


def hogbom(dirty, psf, mask=None, gain=0.1, niter=2000, threshold=0.0, residual_fn=None):
    """Hogbom CLEAN of a square dirty image (n, n) with its PSF (P, P), peak at (P//2, P//2).

    The PSF must be at least twice the mask's bounding box. The final residual is
    ``residual_fn(model)`` when given (e.g. the exact dirty image of V - V_model, a CASA-style
    major cycle), else dirty - model * PSF by FFT, which needs P >= 2n.
    Returns (model [Jy/pixel], residual [Jy/beam], n_iterations). Stops after ``niter``
    components or when the masked peak residual is below ``threshold``.
    """
    dirty = jnp.asarray(dirty)
    n = dirty.shape[0]
    P = psf.shape[0]
    if dirty.shape != (n, n) or psf.shape != (P, P):
        raise ValueError("hogbom: dirty and psf must be square")
    mask = np.ones((n, n), bool) if mask is None else np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("hogbom: the clean mask is empty")
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    j0, j1, i0, i1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    m = int(max(j1 - j0, i1 - i0))
    if 2 * m > P:
        raise ValueError(f"hogbom: the PSF ({P} px) must be at least twice the mask box ({m} px)")
    if residual_fn is None and P < 2 * n:
        raise ValueError("hogbom: give residual_fn or a PSF twice the image size")
    j0, i0 = min(j0, n - m), min(i0, n - m)
    res_box = dirty[j0 : j0 + m, i0 : i0 + m]
    mask_box = jnp.asarray(mask[j0 : j0 + m, i0 : i0 + m], dirty.dtype)
    c = P // 2
    psf_patch = jnp.asarray(psf)[c - m : c + m, c - m : c + m]
    model_box, it = _minor_cycle(res_box, psf_patch, mask_box, gain, threshold, int(niter))
    model = jnp.zeros_like(dirty).at[j0 : j0 + m, i0 : i0 + m].set(model_box)
    if residual_fn is not None:
        residual = residual_fn(model)
    else:
        residual = dirty - _convolve_psf(model, jnp.asarray(psf)[c - n : c + n, c - n : c + n])
    return model, residual, int(it)


def _convolve_psf(model, psf2):
    """model * PSF on the (n, n) grid: circular convolution of size 2n has no wrap for |shift| < n."""
    n = model.shape[0]
    pad = jnp.zeros((2 * n, 2 * n), model.dtype).at[:n, :n].set(model)
    kern = jnp.fft.ifftshift(psf2)  # peak (n, n) -> (0, 0)
    return jnp.fft.irfft2(jnp.fft.rfft2(pad) * jnp.fft.rfft2(kern), s=pad.shape)[:n, :n]


def restore(model, residual, beam: Beam, pixel_arcsec: float):
    """Restored image [Jy/beam] = model * clean beam (peak 1) + residual."""
    return convolve_beam(model, beam, pixel_arcsec) + residual
