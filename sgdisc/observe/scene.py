"""The observing setup (a *scene*) and the sky model, as frozen parameter objects.

All quantities are plain floats in documented units (GHz, s, mm, deg, arcsec, pc) or astropy
Quantities, converted and validated once at construction (``ValueError`` naming the field).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import astropy.units as u
import numpy as np

from ..units import to_value
from . import arrays, noise
from .beam import Beam
from .uv import parse_weighting

__all__ = ["Scene", "SkyModel", "PAPER_BANDS"]

# Hall et al. 2016 ch. 7: band -> (frequency GHz, PWV mm)
PAPER_BANDS = {6: (220.0, 2.784), 7: (345.0, 1.262), 8: (460.0, 1.262), 9: (680.0, 0.472)}


def _pos(x, unit, name, allow_zero=False):
    val = float(to_value(x, unit, name))
    if not np.isfinite(val) or val < 0 or (val == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else 'positive'}, got {val:g}")
    return val


DECONVOLVERS = ("hogbom", "multiscale")


def _check_imaging(sc) -> None:
    """Validate (and normalise) the CLEAN and image-grid fields of a Scene (ValueError naming the field)."""
    s = object.__setattr__
    try:
        niter = int(sc.clean_niter)
    except (TypeError, ValueError):
        raise ValueError(f"clean_niter must be an integer >= 1, got {sc.clean_niter!r}") from None
    if niter < 1 or niter != sc.clean_niter:
        raise ValueError(f"clean_niter must be an integer >= 1, got {sc.clean_niter!r}")
    s(sc, "clean_niter", niter)
    thr = float(sc.clean_threshold_rms)
    if not np.isfinite(thr) or thr < 1.0:
        raise ValueError(f"clean_threshold_rms must be >= 1 (x the thermal RMS: CLEAN below the noise "
                         f"cleans noise), got {sc.clean_threshold_rms!r}")
    s(sc, "clean_threshold_rms", thr)
    g = float(sc.clean_gain)
    if not 0.0 < g <= 1.0:
        raise ValueError(f"clean_gain must lie in (0, 1], got {sc.clean_gain!r}")
    s(sc, "clean_gain", g)
    if sc.clean_mask_arcsec is not None:
        s(sc, "clean_mask_arcsec", _pos(sc.clean_mask_arcsec, u.arcsec, "clean_mask_arcsec"))
    if sc.deconvolver not in DECONVOLVERS:
        raise ValueError(f"deconvolver must be one of {', '.join(DECONVOLVERS)}, got {sc.deconvolver!r}")
    try:
        sca = tuple(float(x) for x in (sc.scales if np.ndim(sc.scales) else [sc.scales]))
    except (TypeError, ValueError):
        raise ValueError(f"scales must be a list of numbers >= 0, got {sc.scales!r}") from None
    if not sca or any(not np.isfinite(x) or x < 0 for x in sca):
        raise ValueError(f"scales must be a non-empty list of numbers >= 0, got {sc.scales!r}")
    s(sc, "scales", tuple(sorted(set(sca))))
    if sc.scales_unit not in ("beam", "pixel"):
        raise ValueError(f"scales_unit must be 'beam' or 'pixel', got {sc.scales_unit!r}")
    b = float(sc.smallscalebias)
    if not -1.0 <= b <= 1.0:
        raise ValueError(f"smallscalebias must lie in [-1, 1] (tclean), got {sc.smallscalebias!r}")
    s(sc, "smallscalebias", b)
    cf = float(sc.cyclefactor)
    if not np.isfinite(cf) or cf <= 0:
        raise ValueError(f"cyclefactor must be positive, got {sc.cyclefactor!r}")
    s(sc, "cyclefactor", cf)
    if sc.imsize is not None:
        if int(sc.imsize) != sc.imsize or int(sc.imsize) < 16:
            raise ValueError(f"imsize must be an integer >= 16, got {sc.imsize!r}")
        s(sc, "imsize", int(sc.imsize))
    if sc.cell_arcsec is not None:
        s(sc, "cell_arcsec", _pos(sc.cell_arcsec, u.arcsec, "cell_arcsec"))


@dataclasses.dataclass(frozen=True)
class Scene:
    """An ALMA observation setup.

    freq_ghz: observing (band-centre) frequency; bandwidth_ghz: continuum bandwidth (7.5);
    array: configuration name (``C40-8``...); time_s: on-source time; integration_s: dump
    time (10 s); pwv_mm: precipitable water vapour; dec_deg: source declination;
    ha_center_h: hour angle of the track centre (0 = transit); weighting: 'natural',
    'uniform' or 'briggs:R'; mode: 'beam', 'uv' or 'auto'; trx: receiver temperatures,
    'casa6.7' (default), 'casa4' (thesis era) or a value in K; band: optional ALMA band
    number to validate freq_ghz against; beam: optional fixed restoring beam (bmaj, bmin
    [arcsec], bpa [deg]) for beam mode; distance_pc: source distance (metadata);
    auto_tolerance: flux accuracy asked of beam mode when mode='auto'; n_channels: number
    of channels of width bandwidth/n_channels (continuum: 1).

    Imaging (uv mode; as CASA tclean, ``sgdisc.observe.clean``): clean_threshold_rms: CLEAN
    threshold in units of the predicted thermal RMS (>= 1; default 3: in the ~700 beams of the
    default disc's mask pure noise exceeds 3 sigma in about two, so CLEAN stops where the masked
    residual is noise-like); clean_niter: the iteration guard over all cycles (recorded when hit);
    clean_gain; clean_mask_arcsec: mask radius (None = 1.2 x the 99 %-flux radius + one beam);
    deconvolver: 'hogbom' or 'multiscale'; scales: multiscale scale sizes (support radius of the
    scale function, ~ its FWHM), in beam FWHMs (scales_unit='beam', the geometric mean of the
    restoring beam's axes) or pixels ('pixel', as tclean); smallscalebias: tclean's scale bias
    (b_s = 1 - smallscalebias s / s_max); cyclefactor: tclean's (cycle threshold = cyclefactor x
    max PSF sidelobe x peak residual, clipped to 0.05-0.8 of the peak); imsize, cell_arcsec: the
    image grid (None: twice the model's size, the model's pixel).
    """

    freq_ghz: float = 220.0
    bandwidth_ghz: float = 7.5
    array: str = "C40-8"
    time_s: float = 3600.0
    integration_s: float = 10.0
    pwv_mm: float = 1.262
    dec_deg: float = -24.0
    ha_center_h: float = 0.0
    weighting: str = "natural"
    mode: str = "auto"
    trx: object = "casa6.7"
    band: Optional[int] = None
    beam: Optional[tuple] = None
    distance_pc: float = 140.0
    auto_tolerance: float = 0.1
    n_channels: int = 1
    clean_niter: int = 100_000
    clean_gain: float = 0.1
    clean_mask_arcsec: Optional[float] = None
    clean_threshold_rms: float = 3.0
    deconvolver: str = "hogbom"
    scales: tuple = (0.0, 1.0, 3.0)
    scales_unit: str = "beam"
    smallscalebias: float = 0.0
    cyclefactor: float = 1.0
    imsize: Optional[int] = None
    cell_arcsec: Optional[float] = None
    latitude_deg: float = arrays.ALMA_LATITUDE_DEG

    def __post_init__(self):
        s = object.__setattr__
        s(self, "freq_ghz", _pos(self.freq_ghz, u.GHz, "freq_ghz"))
        s(self, "bandwidth_ghz", _pos(self.bandwidth_ghz, u.GHz, "bandwidth_ghz"))
        s(self, "time_s", _pos(self.time_s, u.s, "time_s"))
        s(self, "integration_s", _pos(self.integration_s, u.s, "integration_s"))
        s(self, "pwv_mm", _pos(self.pwv_mm, u.mm, "pwv_mm"))
        s(self, "distance_pc", _pos(self.distance_pc, u.pc, "distance_pc"))
        dec = float(to_value(self.dec_deg, u.deg, "dec_deg"))
        if not -90.0 <= dec <= 90.0:
            raise ValueError(f"dec_deg must lie in [-90, 90], got {dec:g}")
        s(self, "dec_deg", dec)
        s(self, "ha_center_h", float(to_value(self.ha_center_h, u.hourangle, "ha_center_h")))
        if self.integration_s > self.time_s:
            raise ValueError(f"integration_s ({self.integration_s:g}) exceeds time_s ({self.time_s:g})")
        noise.casa_band(self.freq_ghz)  # range check
        if self.band is not None:
            noise.check_named_band(int(self.band), self.freq_ghz)
        noise.receiver_temperature(self.freq_ghz, self.trx)
        arrays.load_config(self.array)  # raises ValueError for unknown names
        parse_weighting(self.weighting)
        if self.mode not in ("beam", "uv", "auto"):
            raise ValueError(f"mode must be 'beam', 'uv' or 'auto', got {self.mode!r}")
        if self.beam is not None:
            b = tuple(float(x) for x in self.beam)
            if len(b) == 2:
                b = b + (0.0,)
            Beam(*b)  # validates
            s(self, "beam", b)
        if not 0.0 < self.auto_tolerance < 1.0:
            raise ValueError(f"auto_tolerance must lie in (0, 1), got {self.auto_tolerance}")
        if int(self.n_channels) < 1:
            raise ValueError(f"n_channels must be >= 1, got {self.n_channels}")
        _check_imaging(self)

    @classmethod
    def paper_band(cls, band: int, **kw) -> "Scene":
        """Hall et al. 2016 ch. 7 setup for band 6, 7, 8 or 9 (220/345/460/680 GHz, paper PWV)."""
        if band not in PAPER_BANDS:
            raise ValueError(f"band must be one of {sorted(PAPER_BANDS)}, got {band!r}")
        f, p = PAPER_BANDS[band]
        kw.setdefault("pwv_mm", p)
        return cls(freq_ghz=f, band=band, **kw)

    def replace(self, **kw) -> "Scene":
        return dataclasses.replace(self, **kw)


@dataclasses.dataclass(frozen=True, eq=False)
class SkyModel:
    """A sky image in Jy/pixel: ``image[j, i]`` = [Dec, RA] (RA increasing to the left, as in
    FITS with CDELT1 < 0), square pixels of ``pixel_arcsec``, at ``freq_ghz``; the phase
    position (ra_deg, dec_deg) is the array's centre, 0-based pixel ((n-1)/2, (n-1)/2), where the
    source sits (FITS CRPIX = (n+1)/2; the observation's phase centre is pixel n//2)."""

    image: np.ndarray
    pixel_arcsec: float
    freq_ghz: float
    ra_deg: float = 0.0
    dec_deg: float = -24.0

    def __post_init__(self):
        img = np.asarray(self.image, dtype=np.float64)
        if img.ndim != 2:
            raise ValueError(f"image must be 2D (ny, nx), got shape {img.shape}")
        if img.shape[0] != img.shape[1]:
            raise ValueError(f"image must be square, got shape {img.shape}")
        if not np.all(np.isfinite(img)):
            raise ValueError("image contains NaN or inf")
        object.__setattr__(self, "image", img)
        object.__setattr__(self, "pixel_arcsec", _pos(self.pixel_arcsec, u.arcsec, "pixel_arcsec"))
        object.__setattr__(self, "freq_ghz", _pos(self.freq_ghz, u.GHz, "freq_ghz"))

    @property
    def npix(self) -> int:
        return int(self.image.shape[0])

    @property
    def flux_jy(self) -> float:
        return float(self.image.sum())
