"""CLEAN to a threshold with major and minor cycles, as CASA's tclean: Hogbom (Hogbom 1974, A&AS 15,
417) and multiscale (Cornwell 2008, IEEE JSTSP 2, 793) minor cycles, and restoration, in JAX.

    result = clean(dirty, psf, mask, threshold, residual_fn=..., deconvolver="hogbom")

Major/minor cycles (tclean's loop):

1. peak = max |R| in the mask of the residual R (at the start, the dirty image). Stop if
   peak < ``threshold`` ("threshold") or the iteration guard ``niter`` is spent ("max_iterations").
2. Minor cycle down to the cycle threshold
   T_cyc = max(threshold, f peak),  f = clip(cyclefactor x max PSF sidelobe, 0.05, 0.8)
   (tclean's cyclethreshold with its minpsffraction / maxpsffraction). It runs inside the mask's
   bounding box, in float32, and subtracts each component with the PSF patch of twice the box,
   so the whole box is updated exactly (a principal block of the positive semi-definite PSF
   matrix: Hogbom CLEAN converges, Schwarz 1978, A&A 65, 345; a PSF truncated to a small patch is
   not positive definite, and its minor cycles diverged on the default disc). The major cycle
   then removes the float32 rounding and the NUFFT error and gives the residual outside the box.
3. Major cycle: the exact residual over the whole image, ``residual_fn(model)`` (the dirty image
   of V - V_model from the visibilities) or dirty - model * PSF by FFT for a PSF twice the image.
   Back to 1.

Multiscale (tclean deconvolver='multiscale'; casacore MatrixCleaner): scale functions S_s are
tapered truncated paraboloids (1 - r^2/s^2) psi(r/s) for r < s (psi: the prolate spheroidal
function of Schwab 1984 in its rational approximation), normalised to unit sum; scale 0 is a delta.
The residual is smoothed by each scale, R_s = R * S_s; the cross PSFs are B_st = PSF * S_s * S_t.
Each iteration picks the scale and pixel maximising b_s |R_s| / B_ss(0) in the scale's mask
(the mask convolved with S_s above 0.9), with the scale bias b_s = 1 - smallscalebias s / s_max
(tclean's ``smallscalebias``, default 0), adds g R_s / B_ss(0) x S_s to the model and subtracts
g R_s / B_ss(0) x B_st from every R_t.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .beam import Beam, convolve_beam

__all__ = ["CleanResult", "clean", "hogbom", "restore", "circular_mask", "scale_kernel", "spheroidal",
           "psf_sidelobe_level", "DECONVOLVERS"]

DECONVOLVERS = ("hogbom", "multiscale")
MIN_PSF_FRACTION = 0.05  # tclean minpsffraction: the cycle threshold is at least 5 % of the peak
MAX_PSF_FRACTION = 0.8  # tclean maxpsffraction: and at most 80 %
SCALE_MASK_LEVEL = 0.9  # casacore MatrixCleaner: a scale's centres where mask * S_s > 0.9


def circular_mask(shape, radius_pix):
    """Boolean mask of pixels within ``radius_pix`` of the phase centre (n//2, n//2)."""
    ny, nx = shape
    y = np.arange(ny)[:, None] - ny // 2
    x = np.arange(nx)[None, :] - nx // 2
    return (y**2 + x**2) <= radius_pix**2


# Schwab (1984) rational approximation of the prolate spheroidal function (m = 6, alpha = 1), as in
# AIPS / casacore: psi(nu) = P(nu^2 - nu_end^2) / Q(nu^2 - nu_end^2), nu_end = 0.75 or 1
_SPH_P = np.array([[8.203343e-2, -3.644705e-1, 6.278660e-1, -5.335581e-1, 2.312756e-1],
                   [4.028559e-3, -3.697768e-2, 1.021332e-1, -1.201436e-1, 6.412774e-2]])
_SPH_Q = np.array([[1.0, 8.212018e-1, 2.078043e-1], [1.0, 9.599102e-1, 2.918724e-1]])


def spheroidal(nu):
    """Prolate spheroidal function psi(nu) on 0 <= nu <= 1 (Schwab 1984; 1 at 0, 0 at nu >= 1)."""
    nu = np.asarray(nu, float)
    part = (nu >= 0.75).astype(int)
    d = nu**2 - np.where(part == 1, 1.0, 0.75) ** 2
    top = sum(_SPH_P[part, k] * d**k for k in range(5))
    bot = sum(_SPH_Q[part, k] * d**k for k in range(3))
    out = np.where(bot != 0, top / np.where(bot != 0, bot, 1.0), 0.0)
    return np.where(nu <= 0, 1.0, np.where(nu >= 1.0, 0.0, out))


def scale_kernel(scale_pix: float, half: int) -> np.ndarray:
    """Multiscale scale function on a (2 half + 1)^2 grid centred on (half, half), unit sum:
    (1 - r^2/s^2) psi(r/s) for r < s (Cornwell 2008; casacore MatrixCleaner::makeScale); s = 0: delta."""
    k = np.zeros((2 * half + 1, 2 * half + 1))
    if scale_pix <= 0:
        k[half, half] = 1.0
        return k
    y, x = np.mgrid[-half : half + 1, -half : half + 1]
    r2 = (x**2 + y**2) / float(scale_pix) ** 2
    inside = r2 < 1.0
    k[inside] = (1.0 - r2[inside]) * spheroidal(np.sqrt(r2[inside]))
    return k / k.sum()


def psf_sidelobe_level(psf) -> float:
    """Largest |PSF| outside its main lobe (tclean's 'PSF sidelobe level'): the main lobe is the
    connected region of PSF > 0 around the peak (pixel (P//2, P//2), peak 1)."""
    from scipy import ndimage

    psf = np.asarray(psf)
    c = psf.shape[0] // 2
    lab, _ = ndimage.label(psf > 0)
    side = np.abs(psf[lab != lab[c, c]])
    return float(side.max()) if side.size else 0.0


@dataclasses.dataclass(frozen=True, eq=False)
class CleanResult:
    """Result of :func:`clean`: model [Jy/pixel] and residual [Jy/beam] on the image grid, and the
    record of the run (``record()`` gives the scalars as a dict)."""

    model: np.ndarray
    residual: np.ndarray
    iterations: int
    n_major_cycles: int
    stop_reason: str
    threshold_jy_beam: float
    peak_residual_jy_beam: float
    deconvolver: str
    scales_pix: tuple
    cycle_thresholds: tuple
    psf_sidelobe: float
    flux_per_scale_jy: tuple

    @property
    def clean_flux_jy(self) -> float:
        return float(np.sum(self.model))

    def record(self, mask=None) -> dict:
        d = {"iterations": int(self.iterations), "n_major_cycles": int(self.n_major_cycles),
             "stop_reason": self.stop_reason, "clean_flux_jy": self.clean_flux_jy,
             "threshold_jy_beam": float(self.threshold_jy_beam),
             "peak_residual_in_mask_jy_beam": float(self.peak_residual_jy_beam),
             "deconvolver": self.deconvolver, "scales_pix": [float(s) for s in self.scales_pix],
             "psf_sidelobe": float(self.psf_sidelobe),
             "cycle_thresholds_jy_beam": [float(t) for t in self.cycle_thresholds],
             "flux_per_scale_jy": [float(f) for f in self.flux_per_scale_jy]}
        if mask is not None:
            r = np.asarray(self.residual)
            d["residual_rms_in_mask_jy_beam"] = float(np.sqrt(np.mean(r[mask] ** 2)))
            d["residual_rms_outside_mask_jy_beam"] = float(np.sqrt(np.mean(r[~mask] ** 2)))
        return d


@jax.jit
def _minor_cycle(res, mask, psf_kl, norm, bias, gain, threshold, niter):
    """Minor cycle on the mask's bounding box (Hogbom for one scale, Cornwell 2008 for several).

    res: (S, m, m) the residual smoothed by each scale on the box; mask: (S, m, m) 0/1 where scale
    s may centre a component; psf_kl: (S, S, 2m, 2m) the cross PSFs B_st centred on (m, m), so
    every component updates the whole box exactly; norm: (S,) B_ss(0); bias: (S,) scale bias.
    Runs while max |R_0| in the mask > ``threshold`` and fewer than ``niter`` components.
    Returns (components (S, m, m) [amplitude of S_s at each centre], residuals, iterations)."""
    S, m, _ = res.shape
    ar = jnp.arange(S)

    def peaks(r):
        # two-stage argmax (row maxima, then within the row): ~3x faster than a flat argmax on CPU
        a = jnp.abs(r) * mask
        rmax = jnp.max(a, axis=2)
        j = jnp.argmax(rmax, axis=1)
        i = jnp.argmax(a[ar, j], axis=1)
        return j, i, rmax[0, j[0]]

    def cond(state):
        it, _, _, _, _, amp = state
        return (it < niter) & (amp > threshold)

    def body(state):
        it, r, comp, j, i, _ = state
        val = r[ar, j, i]
        k = jnp.argmax(jnp.abs(val) / norm * bias)  # the scale with the largest biased strength
        jk, ik = j[k], i[k]
        a = gain * val[k] / norm[k]
        comp = comp.at[k, jk, ik].add(a)
        r = r - a * jax.lax.dynamic_slice(psf_kl[k], (0, m - jk, m - ik), (S, m, m))
        j, i, amp = peaks(r)
        return it + 1, r, comp, j, i, amp

    j, i, amp = peaks(res)
    it, res, comp, _, _, _ = jax.lax.while_loop(cond, body, (jnp.asarray(0), res, jnp.zeros_like(res), j, i, amp))
    return comp, res, it


def _fft_convolve_same(img, kern):
    """Linear convolution of an (n, n) image with a small centred (K, K) kernel, same size."""
    n = img.shape[0]
    K = kern.shape[0]
    big = n + K
    kp = np.zeros((big, big))
    kp[:K, :K] = kern
    kp = np.roll(kp, (-(K // 2), -(K // 2)), axis=(0, 1))
    pad = jnp.zeros((big, big), img.dtype).at[:n, :n].set(img)
    return jnp.fft.irfft2(jnp.fft.rfft2(pad) * jnp.fft.rfft2(jnp.asarray(kp)), s=(big, big))[:n, :n]


def _convolve_psf(model, psf2):
    """model * PSF on the (n, n) grid: circular convolution of size 2n has no wrap for |shift| < n."""
    n = model.shape[0]
    pad = jnp.zeros((2 * n, 2 * n), model.dtype).at[:n, :n].set(model)
    kern = jnp.fft.ifftshift(psf2)  # peak (n, n) -> (0, 0)
    return jnp.fft.irfft2(jnp.fft.rfft2(pad) * jnp.fft.rfft2(kern), s=pad.shape)[:n, :n]


def clean(dirty, psf, mask, threshold: float, residual_fn: Optional[Callable] = None, gain: float = 0.1,
          niter: int = 100_000, cyclefactor: float = 1.0, deconvolver: str = "hogbom",
          scales_pix: Sequence[float] = (0.0,), smallscalebias: float = 0.0, max_major_cycles: int = 100) -> CleanResult:
    """CLEAN a square dirty image (n, n) [Jy/beam] to ``threshold`` with major and minor cycles
    (module docstring). ``psf``: (P, P), peak 1 at (P//2, P//2), P >= 2 (mask box + 2 s_max).

    ``residual_fn(model) -> residual`` is the exact major cycle (e.g. the dirty image of
    V - V_model); without it the PSF must be at least twice the image (FFT residual).
    ``niter``: the iteration guard over all cycles. Stops with
    stop_reason "threshold" (masked peak residual below ``threshold``), "max_iterations" or
    "max_major_cycles"."""
    if deconvolver not in DECONVOLVERS:
        raise ValueError(f"deconvolver must be one of {DECONVOLVERS}, got {deconvolver!r}")
    dirty = jnp.asarray(dirty)
    n = dirty.shape[0]
    psf = np.asarray(psf)
    Pp = psf.shape[0]
    if dirty.shape != (n, n) or psf.shape != (Pp, Pp):
        raise ValueError("clean: dirty and psf must be square")
    mask = np.ones((n, n), bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (n, n):
        raise ValueError(f"clean: the mask shape {mask.shape} differs from the image's {(n, n)}")
    if not mask.any():
        raise ValueError("clean_mask: the clean mask is empty")
    if residual_fn is None and Pp < 2 * n:
        raise ValueError("clean: give residual_fn or a PSF twice the image size")
    scales = tuple(float(s) for s in scales_pix) if deconvolver == "multiscale" else (0.0,)
    scales = tuple(sorted(set(scales)))
    if any(s < 0 for s in scales):
        raise ValueError(f"clean_scales must be >= 0, got {scales}")
    rows, cols = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    j0, j1, i0, i1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    m = int(max(j1 - j0, i1 - i0))
    j0, i0 = int(min(j0, n - m)), int(min(i0, n - m))
    smax = int(np.ceil(max(scales)))
    c = Pp // 2
    e = 2 * smax  # margin: B_st = PSF * S_s * S_t is exact on the 2m patch from a PSF patch 2 s_max wider
    if 2 * (m + e) > Pp:
        raise ValueError(f"clean: the PSF ({Pp} px) must be at least twice the mask box plus four largest "
                         f"scales ({2 * (m + e)} px)")
    psf_big = psf[c - m - e : c + m + e, c - m - e : c + m + e]
    kern = [scale_kernel(s, smax) for s in scales]
    S = len(scales)
    psf_s = [psf_big if s == 0 else np.asarray(_fft_convolve_same(jnp.asarray(psf_big), k)) for s, k in zip(scales, kern)]
    psf_kl = np.zeros((S, S, 2 * m, 2 * m), np.float32)
    for a in range(S):
        for b in range(S):
            x = psf_s[a] if scales[b] == 0 else np.asarray(_fft_convolve_same(jnp.asarray(psf_s[a]), kern[b]))
            psf_kl[a, b] = x[e : e + 2 * m, e : e + 2 * m]
    norm = np.array([psf_kl[s, s, m, m] for s in range(S)], np.float32)
    if np.any(norm <= 0):
        raise ValueError(f"scales: the largest of {scales} (pixels) exceed the PSF's main lobe "
                         "(negative peak of PSF * scale * scale); use smaller scales")
    bias = np.array([1.0 - smallscalebias * s / scales[-1] if scales[-1] > 0 else 1.0 for s in scales], np.float32)
    box_mask = mask[j0 : j0 + m, i0 : i0 + m]
    mask_s = np.zeros((S, m, m), np.float32)
    for s, k in enumerate(kern):
        mask_s[s] = box_mask if scales[s] == 0 else (
            np.asarray(_fft_convolve_same(jnp.asarray(box_mask, float), k)) > SCALE_MASK_LEVEL)
    live = [s for s in range(S) if s == 0 or mask_s[s].any()]  # scales too large for the mask drop out
    if len(live) < S:
        scales = tuple(scales[s] for s in live)
        kern = [kern[s] for s in live]
        psf_kl = psf_kl[np.ix_(live, live)]
        norm, bias, mask_s = norm[live], bias[live], mask_s[live]
        S = len(live)
    psf_kl_j, mask_j = jnp.asarray(psf_kl), jnp.asarray(mask_s)
    norm_j, bias_j = jnp.asarray(norm), jnp.asarray(bias)
    sidelobe = psf_sidelobe_level(psf)
    frac = float(np.clip(cyclefactor * sidelobe, MIN_PSF_FRACTION, MAX_PSF_FRACTION))

    def embed(box):
        return jnp.zeros((n, n), box.dtype).at[j0 : j0 + m, i0 : i0 + m].set(box)

    def smoothed_box(resid):
        """(S, m, m) float32: the residual smoothed by each scale, on the box."""
        out = [resid if scales[s] == 0 else _fft_convolve_same(resid, kern[s]) for s in range(S)]
        return jnp.stack([o[j0 : j0 + m, i0 : i0 + m] for o in out]).astype(jnp.float32)

    def residual_of(model):
        if residual_fn is not None:
            return jnp.asarray(residual_fn(model))
        return dirty - _convolve_psf(model, jnp.asarray(psf)[c - n : c + n, c - n : c + n])

    comps = jnp.zeros((S, m, m))
    model = jnp.zeros_like(dirty)
    resid = dirty
    it_total, n_major, cyc = 0, 0, []
    stop = "max_major_cycles"
    for _ in range(int(max_major_cycles) + 1):
        peak = float(jnp.max(jnp.abs(resid) * mask))
        if peak < threshold:
            stop = "threshold"
            break
        if it_total >= niter:
            stop = "max_iterations"
            break
        if n_major >= max_major_cycles:
            break
        t_cyc = max(float(threshold), frac * peak)
        cyc.append(t_cyc)
        dcomp, _, it = _minor_cycle(smoothed_box(resid), mask_j, psf_kl_j, norm_j, bias_j,
                                    jnp.float32(gain), jnp.float32(t_cyc), int(niter - it_total))
        it_total += int(it)
        comps = comps + dcomp.astype(comps.dtype)
        model = embed(sum(comps[s] if scales[s] == 0 else _fft_convolve_same(comps[s], kern[s]) for s in range(S)))
        resid = residual_of(model)
        n_major += 1
    peak = float(jnp.max(jnp.abs(resid) * mask))
    flux_s = tuple(float(jnp.sum(comps[s])) for s in range(S))
    return CleanResult(model=np.asarray(model), residual=np.asarray(resid), iterations=it_total,
                       n_major_cycles=n_major, stop_reason=stop, threshold_jy_beam=float(threshold),
                       peak_residual_jy_beam=peak, deconvolver=deconvolver, scales_pix=scales,
                       cycle_thresholds=tuple(cyc), psf_sidelobe=sidelobe,
                       flux_per_scale_jy=flux_s)


def hogbom(dirty, psf, mask=None, gain=0.1, niter=2000, threshold=0.0, residual_fn=None):
    """Hogbom CLEAN of a square dirty image to ``threshold`` or ``niter`` components (exact minor
    cycles in the mask's bounding box, then major cycles; :func:`clean`).
    Returns (model [Jy/pixel], residual [Jy/beam], n_iterations)."""
    r = clean(dirty, psf, mask, threshold, residual_fn=residual_fn, gain=gain, niter=niter)
    return r.model, r.residual, r.iterations


def restore(model, residual, beam: Beam, pixel_arcsec: float):
    """Restored image [Jy/beam] = model * clean beam (peak 1) + residual."""
    return convolve_beam(model, beam, pixel_arcsec) + residual
