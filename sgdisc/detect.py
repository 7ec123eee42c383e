"""Detectability of spirals and discs in synthetic ALMA images (docs/detect.md).

Four measures, computed per observation:

1. **Matched-filter significance of the spiral**, S/N_spiral (noise-free, differentiable in JAX).
   The spiral signal is the non-axisymmetric part of the sky, observed: s = B * [PB (x - <x>_phi)],
   with <x>_phi the azimuthal average after deprojection (inclination, PA) and B the restoring beam.
   Projected onto itself with the noise covariance C of the image:

       S/N_spiral = s^T s / sqrt(s^T C s),     s^T C s = (1/N) sum_k |s~(k)|^2 P(k)

   exactly, on the periodic N-pixel grid, for noise with power spectrum P(k) (numpy FFT
   normalisation, mean_k P(k) = sigma^2, the pixel variance). Beam-mode noise is white noise
   convolved with the beam: P(k) = sigma^2 |B~(k)|^2 / mean_k |B~|^2.
2. **Empirical check on a noisy restored image** (as the paper judged its images): in rings of
   deprojected radius, one beam wide, the arm-interarm contrast C(r) = <I>_arm - <I>_interarm,
   arms and troughs being where the noise-free template s is above +f / below -f of its ring
   maximum; detected at r if C(r) > 3 sigma; the spirals are detected if this holds over a
   contiguous range of radii at least one beam (FWHM) wide; ``fraction`` = the share of the
   disc's radii where it holds.
3. **Calibration** of 2 against 1 over noise realisations: p(detected | S/N_spiral), a logistic
   curve in ln S/N fitted to Monte Carlo fractions, stored as a small table
   (``sgdisc/data/detect/calibration.json``, made by ``experiments/detect_calibration.py``), one
   per observation mode: beam mode (that file) and uv mode, sampled visibilities imaged and
   CLEANed (``calibration_uv.json``, ``--mode uv``).
4. **Axisymmetric detection**: peak / sigma of the noise-free observed image, and the flux.
5. **The blind search's surrogate** for maps (``blind_probability``): p_blind(S/N_spiral) of the
   full blind search (sgdisc.blind), a per-band table (``calibration_blind.json``, beam mode),
   gated to 0 where the disc is smaller than the radius at which its arms are resolvable
   (``blind_resolvable``; docs/detect.md, "The maps' blind-search surrogate").

Image conventions are those of :mod:`sgdisc.observe`: ``image[j, i]`` = [Dec, RA], l (East) =
-(i - i_c) dx, m (North) = (j - j_c) dx; the disc centre defaults to the array centre
((n - 1)/2, (n - 1)/2), where :mod:`sgdisc.rt` puts the star for even n.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from .observe.beam import Beam, beam_covariance_pixels, convolve_beam

__all__ = [
    "DiscGeometry", "disc_geometry", "azimuthal_average", "nonaxisymmetric", "beam_noise_power",
    "white_noise_power", "matched_filter_snr", "spiral_signal", "ContrastRings", "contrast_rings",
    "arm_contrast", "spiral_check", "Calibration", "fit_calibration", "load_calibration",
    "detection_probability", "blind_resolution_radius", "blind_resolvable", "blind_probability", "BLIND_GATE_KEYS",
    "axisymmetric_detection", "embed_centred", "CALIBRATION_FILE", "CALIBRATION_FILES",
]

CALIBRATION_FILE = pathlib.Path(__file__).resolve().parent / "data" / "detect" / "calibration.json"
CALIBRATION_FILES = {"beam": CALIBRATION_FILE, "uv": CALIBRATION_FILE.with_name("calibration_uv.json"),
                     # the maps' surrogate of the blind search (sgdisc.blind), beam mode: p_blind(S/N_spiral)
                     # (experiments/blind_calibration.py; docs/detect.md, "The maps' blind-search surrogate")
                     "blind": CALIBRATION_FILE.with_name("calibration_blind.json")}
FWHM_TO_SIGMA = 1.0 / np.sqrt(8.0 * np.log(2.0))
# spiral_check's status where the disc has no contrast ring (smaller than the beam, or no arm/interarm
# structure left after convolution): an answer, not an error
NOT_RESOLVED = "not resolved: no spiral check possible (the disc has no ring of arm/interarm contrast at this beam)"


# ------------------------------------------------------------------------------- geometry
@dataclasses.dataclass(frozen=True, eq=False)
class DiscGeometry:
    """Deprojected polar coordinates of every pixel and the radial bins of the azimuthal average.

    r, phi: (ny, nx) deprojected radius [arcsec] and azimuth from the major axis [rad];
    bin_index: (ny*nx,) bin of each pixel; bin_r: (n_bins,) mean radius of each bin's pixels;
    bin_count: (n_bins,) pixels per bin; exact: True when the bins are groups of pixels at exactly
    the same radius (face-on, centred; the average of any axisymmetric image is then exact)."""

    shape: tuple
    pixel_arcsec: float
    incl_deg: float
    pa_deg: float
    centre: tuple
    r: np.ndarray
    phi: np.ndarray
    bin_index: np.ndarray
    bin_r: np.ndarray
    bin_count: np.ndarray
    exact: bool


def disc_geometry(shape, pixel_arcsec: float, incl_deg: float = 0.0, pa_deg: float = 0.0, centre=None,
                  bin_width_pix: float = 0.5) -> DiscGeometry:
    """Deprojected radius and azimuth of each pixel (x' along the major axis at PA east of north,
    y' along the minor axis, deprojected y = y'/cos i) and the radial bins of the azimuthal
    average: exact equal-radius groups when the disc is face-on and centred on a pixel corner or
    centre, else bins ``bin_width_pix`` pixels wide in deprojected radius."""
    ny, nx = (int(shape[0]), int(shape[1]))
    if not 0.0 <= incl_deg < 90.0:
        raise ValueError(f"incl_deg must lie in [0, 90), got {incl_deg}")
    if not pixel_arcsec > 0:
        raise ValueError("pixel_arcsec must be positive")
    cj, ci = ((ny - 1) / 2.0, (nx - 1) / 2.0) if centre is None else (float(centre[0]), float(centre[1]))
    j = np.arange(ny)[:, None] - cj
    i = np.arange(nx)[None, :] - ci
    l_ = -i * np.ones_like(j)
    m_ = j * np.ones_like(i)
    pa = np.radians(pa_deg)
    xp = l_ * np.sin(pa) + m_ * np.cos(pa)
    yp = (-l_ * np.cos(pa) + m_ * np.sin(pa)) / np.cos(np.radians(incl_deg))
    r_pix = np.hypot(xp, yp)
    phi = np.arctan2(yp, xp)
    half = lambda c: abs(2 * c - round(2 * c)) < 1e-9  # noqa: E731  (centre on a pixel centre or corner)
    exact = incl_deg == 0.0 and half(cj) and half(ci)
    if exact:
        key = np.round(r_pix.ravel() ** 2 * 4.0).astype(np.int64)  # (2 r)^2 is an integer
    else:
        key = np.floor(r_pix.ravel() / bin_width_pix).astype(np.int64)
    uniq, idx, cnt = np.unique(key, return_inverse=True, return_counts=True)
    bin_r = np.bincount(idx, weights=r_pix.ravel()) / cnt
    return DiscGeometry(shape=(ny, nx), pixel_arcsec=float(pixel_arcsec), incl_deg=float(incl_deg),
                        pa_deg=float(pa_deg), centre=(cj, ci), r=r_pix * pixel_arcsec, phi=phi,
                        bin_index=idx.astype(np.int32), bin_r=bin_r * pixel_arcsec, bin_count=cnt.astype(np.float64),
                        exact=bool(exact))


def azimuthal_average(image, geom: DiscGeometry):
    """<I>_phi at every pixel: the mean over each radial bin, linearly interpolated in radius
    between the bins' mean radii (exact at the nodes; pure jnp, linear in the image)."""
    img = jnp.asarray(image)
    sums = jax.ops.segment_sum(img.ravel(), jnp.asarray(geom.bin_index), num_segments=geom.bin_r.size)
    prof = sums / jnp.asarray(geom.bin_count)
    return jnp.interp(jnp.asarray(geom.r.ravel()), jnp.asarray(geom.bin_r), prof).reshape(img.shape)


def nonaxisymmetric(image, geom: DiscGeometry):
    """I - <I>_phi (deprojected)."""
    return jnp.asarray(image) - azimuthal_average(image, geom)


# --------------------------------------------------------------------------- noise power
def _beam_ft_full(shape, beam: Beam, pixel_arcsec: float) -> np.ndarray:
    """|B~(f)| on the full FFT grid: exp(-2 pi^2 f^T C f), f in cycles/pixel (peak-1 Gaussian of
    covariance C in pixels; the constant 2 pi sqrt(det C) drops out of the normalised power)."""
    c = beam_covariance_pixels(beam, pixel_arcsec)
    fj = np.fft.fftfreq(shape[0])[:, None]
    fi = np.fft.fftfreq(shape[1])[None, :]
    q = c[0, 0] * fj**2 + 2 * c[0, 1] * fj * fi + c[1, 1] * fi**2
    return np.exp(-2.0 * np.pi**2 * q)


def beam_noise_power(shape, beam: Beam, pixel_arcsec: float, rms: float) -> np.ndarray:
    """Power spectrum of beam-correlated noise of pixel RMS ``rms`` (white noise convolved with the
    beam, periodic on the grid, as :func:`sgdisc.observe.correlated_noise`):
    P(k) = rms^2 |B~(k)|^2 / mean_k |B~(k)|^2, so that mean_k P = rms^2 (Parseval)."""
    b2 = _beam_ft_full(shape, beam, pixel_arcsec) ** 2
    return rms**2 * b2 / b2.mean()


def white_noise_power(shape, rms: float) -> np.ndarray:
    """P(k) = rms^2: uncorrelated pixels."""
    return np.full(tuple(shape), float(rms) ** 2)


def matched_filter_sums(signal, noise_power):
    """(s^T s, s^T C s) of eq. (2): the template's power and its noise variance (pure jnp)."""
    s = jnp.asarray(signal)
    return jnp.sum(s * s), jnp.sum(jnp.abs(jnp.fft.fft2(s)) ** 2 * jnp.asarray(noise_power)) / s.size


def matched_filter_snr(signal, noise_power):
    """S/N of the template ``signal`` projected onto itself:
    s^T s / sqrt(s^T C s), s^T C s = (1/N) sum_k |FFT(s)_k|^2 P_k (exact for stationary periodic
    noise of power P). Pure jnp; 0 for s = 0 (gradient defined)."""
    num, var = matched_filter_sums(signal, noise_power)
    ok = var > 0
    return jnp.where(ok, num / jnp.sqrt(jnp.where(ok, var, 1.0)), 0.0)


def embed_centred(image, n_out: int):
    """Place an n x n image in the middle of an n_out x n_out zero grid (n_out - n even), as the
    observe stage's uv mode images a model on a grid twice its size: pixel i -> i + (n_out - n)/2."""
    img = jnp.asarray(image)
    n = img.shape[0]
    if n_out == n:
        return img
    off = (n_out - n) // 2
    if (n_out - n) % 2:
        raise ValueError("n_out - n must be even")
    return jnp.zeros((n_out, n_out), img.dtype).at[off:off + n, off:off + n].set(img)


def spiral_signal(sky, geom_sky: DiscGeometry, beam: Beam, pixel_arcsec: float, primary_beam=None, n_out=None,
                  spiral_free=None):
    """Noise-free observed spiral: s = B * [PB (x - <x>_phi)] in Jy/beam, from a sky image x in
    Jy/pixel (the azimuthal average taken before the beam, so that an elliptical beam acting on an
    axisymmetric disc does not count as a spiral). ``n_out``: the observed image's size.

    ``spiral_free``: the same scene without its spiral (A = 0), on the same pixels: then
    s = B * [PB ((x - x_0) - <x - x_0>_phi)], i.e. x - <x> with the spiral-free disc's own
    non-axisymmetric part x_0 - <x_0> (pixel sampling of a sharp edge, an inclined thick disc's
    near/far-side asymmetry) left out: an axisymmetric disc gives s = 0 exactly. This is the
    spiral signal of both ``sgdisc.pipeline.run`` and ``sgdisc.detect_map`` (docs/detect.md)."""
    if spiral_free is not None:
        sky = jnp.asarray(sky) - jnp.asarray(spiral_free)
    d = nonaxisymmetric(sky, geom_sky)
    if primary_beam is not None:
        d = d * jnp.asarray(primary_beam)
    if n_out is not None:
        d = embed_centred(d, n_out)
    return convolve_beam(d, beam, pixel_arcsec)


# ------------------------------------------------------------------- empirical contrast
@dataclasses.dataclass(frozen=True, eq=False)
class ContrastRings:
    """Rings of deprojected radius and their arm / interarm pixel sets (from a noise-free template).

    radii [arcsec]; arm_idx / arm_ring, inter_idx / inter_ring: flat pixel indices and their ring;
    n_arm, n_inter: pixels per ring; valid: rings with both sets non-empty and inside r_max;
    template_contrast: C(r) of the noise-free template image itself; step, beam_fwhm [arcsec]."""

    radii: np.ndarray
    arm_idx: np.ndarray
    arm_ring: np.ndarray
    inter_idx: np.ndarray
    inter_ring: np.ndarray
    n_arm: np.ndarray
    n_inter: np.ndarray
    valid: np.ndarray
    step: float
    beam_fwhm: float
    template_contrast: np.ndarray


def contrast_rings(template, geom: DiscGeometry, beam: Beam, r_max: float, frac: float = 0.5,
                   step_beams: float = 0.25, min_rel_contrast: float = 0.05) -> ContrastRings:
    """Rings every ``step_beams`` beams (FWHM = sqrt(bmaj bmin), at least one pixel) in deprojected
    radius out to ``r_max`` [arcsec], each one beam FWHM wide; in each, arm pixels where the
    template s > frac max|s| and interarm pixels where s < -frac max|s| (max over the ring). A ring
    counts (``valid``) if both sets are non-empty and the template's own contrast there is at least
    ``min_rel_contrast`` of its largest (where the model has no spiral the masks would be arbitrary
    and pick up, e.g., the elongation of an elliptical beam)."""
    t = np.asarray(template, dtype=np.float64).ravel()
    r = geom.r.ravel()
    fwhm = float(np.sqrt(beam.bmaj * beam.bmin))
    step = max(step_beams * fwhm, geom.pixel_arcsec)
    radii = np.arange(0.5 * fwhm, r_max + 0.5 * step, step)
    a_idx, a_ring, i_idx, i_ring = [], [], [], []
    order = np.argsort(r)
    rs = r[order]
    for k, rc in enumerate(radii):
        lo, hi = np.searchsorted(rs, [rc - 0.5 * fwhm, rc + 0.5 * fwhm])
        pix = order[lo:hi]
        if pix.size == 0:
            continue
        tv = t[pix]
        tmax = np.max(np.abs(tv))
        if tmax <= 0:
            continue
        arm = pix[tv > frac * tmax]
        inter = pix[tv < -frac * tmax]
        a_idx.append(arm); a_ring.append(np.full(arm.size, k))
        i_idx.append(inter); i_ring.append(np.full(inter.size, k))
    cat = lambda xs: np.concatenate(xs) if xs else np.zeros(0, np.int64)  # noqa: E731
    a_idx, a_ring, i_idx, i_ring = cat(a_idx), cat(a_ring), cat(i_idx), cat(i_ring)
    n_arm = np.bincount(a_ring, minlength=radii.size).astype(float)
    n_inter = np.bincount(i_ring, minlength=radii.size).astype(float)
    rings = ContrastRings(radii=radii, arm_idx=a_idx, arm_ring=a_ring, inter_idx=i_idx, inter_ring=i_ring,
                          n_arm=n_arm, n_inter=n_inter, valid=(n_arm > 0) & (n_inter > 0), step=step,
                          beam_fwhm=fwhm, template_contrast=np.zeros(radii.size))
    ct = np.nan_to_num(arm_contrast(t.reshape(geom.shape), rings), nan=0.0)
    valid = rings.valid & (ct > 0) & (ct >= min_rel_contrast * ct.max(initial=0.0))
    return dataclasses.replace(rings, valid=valid, template_contrast=ct)


def arm_contrast(image, rings: ContrastRings) -> np.ndarray:
    """C(r) = mean of the image over the ring's arm pixels - mean over its interarm pixels
    (NaN where a ring has no arm or no interarm pixel). ``image`` may be (..., ny, nx)."""
    img = np.asarray(image, dtype=np.float64)
    flat = img.reshape(img.shape[:-2] + (-1,))
    nr = rings.radii.size

    def ring_mean(idx, ring, n):
        # (batch, pixels) with an explicit batch size: reshape(-1, 0) is ambiguous for an empty pixel
        # set (a disc smaller than the beam has no ring at all)
        vals = flat[..., idx].reshape(int(np.prod(flat.shape[:-1], dtype=np.int64)), idx.size)
        out = np.stack([np.bincount(ring, weights=v, minlength=nr) for v in vals])
        with np.errstate(invalid="ignore", divide="ignore"):
            return out.reshape(flat.shape[:-1] + (nr,)) / n

    c = ring_mean(rings.arm_idx, rings.arm_ring, rings.n_arm) - ring_mean(rings.inter_idx, rings.inter_ring, rings.n_inter)
    return np.where(rings.valid, c, np.nan)


def _longest_run(mask: np.ndarray) -> int:
    """Length of the longest run of True along the last axis."""
    best = np.zeros(mask.shape[:-1], int)
    cur = np.zeros(mask.shape[:-1], int)
    for k in range(mask.shape[-1]):
        cur = np.where(mask[..., k], cur + 1, 0)
        best = np.maximum(best, cur)
    return best


def spiral_check(image, rings: ContrastRings, rms: float, n_sigma: float = 3.0) -> dict:
    """The paper-like verdict on a (noisy, restored) image: detected where C(r) > n_sigma rms over
    a contiguous range of radii >= one beam FWHM. Returns detected (bool), fraction (share of the
    valid rings where C > n_sigma rms), run_arcsec (longest such range), contrast C(r), and
    resolved / status: no valid ring (a disc smaller than the beam) gives detected False, fraction 0,
    resolved False and status NOT_RESOLVED (never NaN, never an exception)."""
    c = arm_contrast(image, rings)
    above = np.where(rings.valid, np.nan_to_num(c, nan=-np.inf) > n_sigma * rms, False)
    run = _longest_run(above) * rings.step
    n_valid = int(rings.valid.sum())
    return {"detected": run >= rings.beam_fwhm - 1e-12, "fraction": above.sum(axis=-1) / max(n_valid, 1),
            "run_arcsec": run, "contrast": c, "resolved": n_valid > 0,
            "status": "ok" if n_valid > 0 else NOT_RESOLVED}


# -------------------------------------------------------------------------- calibration
@dataclasses.dataclass(frozen=True)
class Calibration:
    """p(detected | S/N_spiral) = 1 / (1 + exp(-(ln S/N - ln snr50) / width)), and the table
    (snr, p) it is stored as; ``source`` says how it was made."""

    snr50: float
    width: float
    snr: tuple
    p: tuple
    source: str = ""
    bands: tuple = ()  # ((freq_ghz, Calibration), ...): per-band fits where the bands' transitions differ
    # the blind surrogate's resolution gate constants ((name, value), ...; blind_resolvable), from the JSON's
    # 'resolution_gate'; empty for the oracle tables
    resolution_gate: tuple = ()

    def probability(self, snr, freq_ghz=None):
        """Interpolated in ln S/N from the table (0 below, 1 above its range). With ``freq_ghz``
        (scalar or broadcasting with snr) and per-band tables stored, the table of the nearest
        calibrated band in ln(frequency) is used; without, the pooled one."""
        if freq_ghz is None or not self.bands:
            s = np.log(np.maximum(np.asarray(snr, dtype=np.float64), 1e-300))
            return np.interp(s, np.log(np.asarray(self.snr)), np.asarray(self.p), left=0.0, right=1.0)
        f = np.asarray(freq_ghz, dtype=np.float64)
        if not np.all(np.isfinite(f) & (f > 0)):
            raise ValueError("freq_ghz must be finite and > 0")
        fb = np.array([b[0] for b in self.bands], dtype=np.float64)
        k = np.argmin(np.abs(np.log(f)[..., None] - np.log(fb)), axis=-1)
        ps = [b[1].probability(snr) for b in self.bands]
        k, *ps = np.broadcast_arrays(k, *ps)
        return np.choose(k, ps)

    def band_for(self, freq_ghz) -> float | None:
        """The calibrated band [GHz] whose table ``probability(snr, freq_ghz)`` uses (None: pooled)."""
        if not self.bands:
            return None
        fb = np.array([b[0] for b in self.bands], dtype=np.float64)
        return float(fb[int(np.argmin(np.abs(np.log(float(freq_ghz)) - np.log(fb))))])

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("bands")
        d.pop("resolution_gate")  # written by its maker (experiments/blind_calibration.py) with its rule
        if self.bands:
            d["per_band"] = {f"{f:g}": {k: v for k, v in dataclasses.asdict(c).items() if k not in ("bands", "source")}
                             for f, c in self.bands}
        return d


def _logistic(x, x0, w):
    return 1.0 / (1.0 + np.exp(-(x - x0) / w))


def fit_calibration(snr, detected_fraction, n_trials, source: str = "") -> Calibration:
    """Maximum-likelihood logistic fit in ln S/N to binomial detection fractions (k of n trials at
    each S/N), tabulated on 61 log-spaced S/N values around the transition."""
    from scipy.optimize import minimize

    x = np.log(np.asarray(snr, dtype=np.float64))
    f = np.asarray(detected_fraction, dtype=np.float64)
    n = np.broadcast_to(np.asarray(n_trials, dtype=np.float64), f.shape)
    k = f * n

    def nll(p):
        pr = np.clip(_logistic(x, p[0], np.exp(p[1])), 1e-12, 1 - 1e-12)
        return -np.sum(k * np.log(pr) + (n - k) * np.log(1 - pr))

    i50 = int(np.argmin(np.abs(f - 0.5)))
    sol = minimize(nll, [x[i50], np.log(0.3)], method="Nelder-Mead", options={"xatol": 1e-8, "fatol": 1e-10})
    x0, w = float(sol.x[0]), float(np.exp(sol.x[1]))
    grid = np.linspace(x0 - 8 * w, x0 + 8 * w, 61)
    p = _logistic(grid, x0, w)
    p[0], p[-1] = 0.0, 1.0
    return Calibration(snr50=float(np.exp(x0)), width=w, snr=tuple(np.exp(grid).tolist()), p=tuple(p.tolist()),
                       source=source)


def _read_calibration(path: pathlib.Path) -> Calibration:
    d = json.loads(path.read_text())
    bands = tuple(sorted((float(f), Calibration(snr50=b["snr50"], width=b["width"], snr=tuple(b["snr"]), p=tuple(b["p"])))
                         for f, b in d.get("per_band", {}).items()))
    gate = tuple(sorted((k, float(v)) for k, v in d.get("resolution_gate", {}).items() if k in BLIND_GATE_KEYS))
    return Calibration(snr50=d["snr50"], width=d["width"], snr=tuple(d["snr"]), p=tuple(d["p"]),
                       source=d.get("source", ""), bands=bands, resolution_gate=gate)


def load_calibration(path=None, mode: str = "beam") -> Calibration | None:
    """The stored calibration of observation ``mode`` ("beam": sky x beam + correlated noise;
    "uv": uv sampling, imaging and CLEAN, as :func:`sgdisc.observe.observe` makes them), or the
    file at ``path``; None if the file does not exist yet. ``mode="uv"`` falls back to the beam
    calibration, with ``source`` saying so, while there is no uv file."""
    if mode not in CALIBRATION_FILES:
        raise ValueError(f"mode must be one of {list(CALIBRATION_FILES)}, got {mode!r}")
    if path is not None:
        path = pathlib.Path(path)
        return _read_calibration(path) if path.exists() else None
    path = CALIBRATION_FILES[mode]
    if path.exists():
        return _read_calibration(path)
    if mode == "uv" and CALIBRATION_FILES["beam"].exists():
        cal = _read_calibration(CALIBRATION_FILES["beam"])
        return dataclasses.replace(cal, source=(
            "beam-mode calibration used for a uv-mode observation (no uv calibration stored; run "
            "experiments/detect_calibration.py --mode uv): " + cal.source))
    return None


def detection_probability(snr, calibration: Calibration | None = None, mode: str = "beam", freq_ghz=None):
    """p(detected) for S/N_spiral from the stored calibration table of observation ``mode``
    (ignored when ``calibration`` is given), of the nearest calibrated band when ``freq_ghz`` is given."""
    cal = calibration if calibration is not None else load_calibration(mode=mode)
    if cal is None:
        raise ValueError("calibration: no calibration table; run experiments/detect_calibration.py")
    return cal.probability(snr, freq_ghz)


# ------------------------------------------------------------- the blind search's surrogate
# the gate's constants as experiments/blind_calibration.py stored them with the table (calibration_blind.json,
# 'resolution_gate'): the map's spiral m = 10, b = 0.38 (Hall et al. 2016 Eq. 9), blind.make_bank's
# min_wavelength_beams = 2, and min_window_fwhm = 0 (chosen on the calibration sample, docs/detect.md)
BLIND_GATE_KEYS = ("m", "b", "min_wavelength_beams", "min_window_fwhm")


def blind_resolution_radius(fwhm_arcsec, m=10.0, b=0.38, min_wavelength_beams: float = 2.0):
    """r_res [arcsec]: the radius beyond which the spiral's arm spacing perpendicular to the arms,
    2 pi r sin(p) / m with p = atan|b|, is at least ``min_wavelength_beams`` beam FWHM
    (sgdisc.blind.make_bank's resolution criterion, docs/detect.md section 5):

        r_res = min_wavelength_beams FWHM m / (2 pi sin p)     (9.0 FWHM for m = 10, b = 0.38)."""
    sin_p = np.sin(np.arctan(np.abs(np.asarray(b, dtype=np.float64))))
    return min_wavelength_beams * np.asarray(fwhm_arcsec, dtype=np.float64) * np.asarray(m, np.float64) / (
        2.0 * np.pi * sin_p)


def blind_resolvable(r_edge_au, distance_pc, fwhm_arcsec, m=10.0, b=0.38, min_wavelength_beams: float = 2.0,
                     min_window_fwhm: float = 0.0):
    """The blind surrogate's resolution gate (docs/detect.md, "The maps' blind-search surrogate"):
    True where the disc edge lies beyond the resolvable radius,

        r_edge / d - r_res >= min_window_fwhm FWHM,   r_res = blind_resolution_radius(FWHM, m, b),

    with FWHM = sqrt(bmaj bmin) [arcsec] of the observation's own beam and d its own distance
    (arrays broadcast). A disc that fails it is never detected by the full blind search at any
    S/N (its m-armed spiral is tighter than the bank's templates everywhere inside r_edge)."""
    d = np.asarray(distance_pc, dtype=np.float64)
    fwhm = np.asarray(fwhm_arcsec, dtype=np.float64)
    if not (np.all(d > 0) and np.all(fwhm > 0)):
        raise ValueError("distance_pc and fwhm_arcsec must be > 0")
    r_res = blind_resolution_radius(fwhm, m, b, min_wavelength_beams)
    return np.asarray(r_edge_au, dtype=np.float64) / d - r_res >= min_window_fwhm * fwhm


def blind_probability(snr, freq_ghz, r_edge_au, distance_pc, fwhm_arcsec, m=None, b=None,
                      calibration: Calibration | None = None):
    """p_blind: the surrogate of the full blind search (sgdisc.blind) for a stored oracle S/N_spiral,

        p_blind = p(S/N_spiral) of the band's blind table   where blind_resolvable(r_edge, d, FWHM, m, b),
                = 0                                          elsewhere,

    the table ``load_calibration(mode="blind")`` (beam mode; experiments/blind_calibration.py;
    docs/detect.md, "The maps' blind-search surrogate") and the gate constants stored with it
    (``m``, ``b`` default to the stored m = 10, b = 0.38; pass the disc's own to gate another
    spiral, an extrapolation: the table was fitted for m = 10 at 140 pc). FWHM = sqrt(bmaj bmin)
    [arcsec] and d [pc] are the observation's own. NaN S/N gives NaN. Arrays broadcast."""
    cal = calibration if calibration is not None else load_calibration(mode="blind")
    if cal is None:
        raise ValueError("calibration: no blind-search calibration table; run experiments/blind_calibration.py")
    gate = dict(cal.resolution_gate)
    kw = {k: gate[k] for k in ("min_wavelength_beams", "min_window_fwhm") if k in gate}
    m = gate.get("m", 10.0) if m is None else m
    b = gate.get("b", 0.38) if b is None else b
    snr = np.asarray(snr, dtype=np.float64)
    ok = blind_resolvable(r_edge_au, distance_pc, fwhm_arcsec, m=m, b=b, **kw)
    p = np.asarray(cal.probability(np.nan_to_num(snr), freq_ghz), dtype=np.float64)
    return np.where(np.isfinite(snr), np.where(ok, p, 0.0), np.nan)


# -------------------------------------------------------------------------- axisymmetric
def axisymmetric_detection(noiseless_image, rms: float, beam_area_pix: float, noisy_image=None) -> dict:
    """peak/sigma of the noise-free observed image [Jy/beam] and the image flux
    sum(I) / (beam area in pixels) [Jy]; with ``noisy_image`` also its peak/sigma."""
    img = np.asarray(noiseless_image)
    out = {"peak_jy_beam": float(img.max()), "peak_snr": float(img.max() / rms),
           "flux_image_jy": float(img.sum() / beam_area_pix), "detected": bool(img.max() > 3.0 * rms)}
    if noisy_image is not None:
        out["peak_snr_noisy"] = float(np.max(noisy_image) / rms)
    return out
