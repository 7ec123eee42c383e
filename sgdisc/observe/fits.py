"""FITS input/output for sky models (Jy/pixel, CASA simobserve-ready) and observed images (Jy/beam).

Both are 4D images, numpy shape (1, 1, ny, nx), axes RA---SIN, DEC--SIN, FREQ, STOKES
(FITS order), with CDELT1 = -pixel (RA increases to the left), CDELT2 = +pixel, CRVAL3 = RESTFRQ
= the frequency [Hz], CDELT3 = the bandwidth [Hz], CRVAL4 = 1 (Stokes I), RADESYS = FK5,
EQUINOX = 2000 unless another frame is asked for (``radesys``: the CLI keeps the input model's,
see :func:`sky_frame`; no conversion is needed then, CRVAL stays in that frame). Observed images
carry BMAJ, BMIN [deg] and BPA [deg E of N]; uv-mode images also the CLEAN record (CLNDECON,
CLNITER, CLNMAJOR, CLNSTOP, CLNTHRES, CLNFLUX, CLNRMSIN, CLNRMSOU, CLNPEAK, CLNNITER, CLNGAIN, CLNMASK) and the noise (SIGIMAGE off-source robust RMS, SIGTHERM).

Pixel convention (one for every sgdisc image): the source centre (disc centre and star) lies at
the geometric centre of the n x n array, 0-based pixel ((n-1)/2, (n-1)/2) -- a pixel corner for
even n -- as the ray tracer, the thin-disc images, ``sgdisc.detect`` and ``sgdisc.fit`` put it.
CRVAL1/2 (the SkyModel's ra_deg, dec_deg) is that position, so the 1-based reference pixel is
CRPIX1 = CRPIX2 = (n + 1)/2 for sky models (n), beam-mode images (n) and uv-mode images (2n),
the observation carrying model pixel i to output pixel i + (N - n)/2. The observation's phase
centre (uv phase reference, primary-beam centre) is pixel n//2 of the model (N//2 of the output),
half a pixel west and north of the source for even n; observed images record it as OBSRA/OBSDEC,
and the UVFITS of the visibilities (``sgdisc.observe.uvfits.from_observation``) takes it from
:func:`phase_centre`. A model whose CRPIX is neither (n + 1)/2 nor n//2 + 1 (e.g. 513^2 with
CRPIX 257.5, a pixel corner) keeps this rule: its SkyModel position is the world coordinate of
its array centre, so every output header places the source where it is, and the phase centre,
pixel n//2, lies half a pixel from CRVAL -- recorded, not hidden (tests/test_observe_fits_wcs.py).
"""

from __future__ import annotations

import numpy as np
from astropy.io import fits
from astropy.wcs import WCS

from .scene import SkyModel

__all__ = ["sky_header", "write_sky_model", "read_sky_model", "write_observation", "read_image",
           "sky_frame", "read_sky_frame", "phase_centre", "to_fk5_j2000"]

# the celestial frames whose coordinates sgdisc passes through unchanged (FITS Paper II, sec. 3.1)
RADESYS_KNOWN = ("ICRS", "FK5", "FK4", "FK4-NO-E")


def sky_frame(header) -> tuple:
    """(RADESYS, EQUINOX or None) of a FITS header, with the FITS standard's defaults (Greisen &
    Calabretta 2002, A&A 395, 1061, sec. 3.1; FITS 4.0 sec. 8.1): RADESYS absent -> FK4 if EQUINOX
    (or the old EPOCH) < 1984, FK5 if >= 1984, ICRS if there is no EQUINOX; EQUINOX absent -> 1950
    for FK4, 2000 for FK5; ICRS has none. Other frames (GAPPT...) raise ValueError."""
    eq = header.get("EQUINOX", header.get("EPOCH"))
    eq = None if eq is None or str(eq).strip() == "" else float(eq)
    rs = str(header.get("RADESYS", header.get("RADECSYS", ""))).strip().upper()
    if rs == "":
        rs = "ICRS" if eq is None else ("FK4" if eq < 1984.0 else "FK5")
    if rs not in RADESYS_KNOWN:
        raise ValueError(f"RADESYS: frame {rs!r} is not supported (give one of {', '.join(RADESYS_KNOWN)})")
    if rs == "ICRS":
        return rs, None
    return rs, (eq if eq is not None else (1950.0 if rs.startswith("FK4") else 2000.0))


def read_sky_frame(path) -> tuple:
    """:func:`sky_frame` of the FITS image at ``path`` (what ``sgdisc observe`` keeps for its output)."""
    return sky_frame(read_image(path)[1])


def to_fk5_j2000(ra_deg, dec_deg, radesys="FK5", equinox=2000.0) -> tuple:
    """(ra, dec) [deg] from ``radesys``/``equinox`` to FK5 J2000 (astropy.coordinates), for files
    whose format implies FK5 J2000 (UVFITS: EQUINOX 2000, no RADESYS); unchanged when already there."""
    rs = str(radesys).strip().upper()
    if rs == "FK5" and equinox is not None and float(equinox) == 2000.0:
        return float(ra_deg), float(dec_deg)
    from astropy import units as u
    from astropy.coordinates import FK4, FK5, ICRS, FK4NoETerms, SkyCoord
    from astropy.time import Time

    if rs == "ICRS":
        frame = ICRS()
    elif rs == "FK5":
        frame = FK5(equinox=Time(float(equinox), format="jyear"))
    elif rs in ("FK4", "FK4-NO-E"):
        cls = FK4 if rs == "FK4" else FK4NoETerms
        frame = cls(equinox=Time(float(equinox), format="byear"))
    else:
        raise ValueError(f"RADESYS: frame {radesys!r} is not supported (give one of {', '.join(RADESYS_KNOWN)})")
    c = SkyCoord(float(ra_deg) * u.deg, float(dec_deg) * u.deg, frame=frame).transform_to(FK5(equinox="J2000"))
    return float(c.ra.deg), float(c.dec.deg)


def sky_header(npix, pixel_arcsec, freq_ghz, ra_deg=0.0, dec_deg=-24.0, bandwidth_ghz=7.5,
               bunit="Jy/pixel", radesys="FK5", equinox=None) -> fits.Header:
    """Header with a full celestial + spectral + Stokes WCS (valid for CASA's importfits); the
    reference position (ra_deg, dec_deg) is the array centre, CRPIX = (npix + 1)/2, in the frame
    ``radesys`` (ICRS, FK5, FK4, FK4-NO-E; EQUINOX ``equinox``, default 2000 for FK5, 1950 for FK4,
    none for ICRS)."""
    radesys, equinox = sky_frame({"RADESYS": radesys, **({} if equinox is None else {"EQUINOX": equinox})})
    h = fits.Header()
    h["SIMPLE"] = True
    h["BITPIX"] = -64
    h["NAXIS"] = 4
    h["NAXIS1"] = npix
    h["NAXIS2"] = npix
    h["NAXIS3"] = 1
    h["NAXIS4"] = 1
    h["BUNIT"] = (bunit, "brightness unit")
    h["BTYPE"] = "Intensity"
    h["CTYPE1"], h["CRVAL1"], h["CDELT1"], h["CRPIX1"], h["CUNIT1"] = (
        "RA---SIN", float(ra_deg), -pixel_arcsec / 3600.0, (npix + 1) / 2.0, "deg")
    h["CTYPE2"], h["CRVAL2"], h["CDELT2"], h["CRPIX2"], h["CUNIT2"] = (
        "DEC--SIN", float(dec_deg), pixel_arcsec / 3600.0, (npix + 1) / 2.0, "deg")
    h["CTYPE3"], h["CRVAL3"], h["CDELT3"], h["CRPIX3"], h["CUNIT3"] = (
        "FREQ", freq_ghz * 1e9, bandwidth_ghz * 1e9, 1.0, "Hz")
    h["CTYPE4"], h["CRVAL4"], h["CDELT4"], h["CRPIX4"], h["CUNIT4"] = ("STOKES", 1.0, 1.0, 1.0, "")
    h["RESTFRQ"] = (freq_ghz * 1e9, "rest frequency [Hz]")
    h["SPECSYS"] = "LSRK"
    h["RADESYS"] = radesys
    if equinox is not None:
        h["EQUINOX"] = float(equinox)
    h["TELESCOP"] = "ALMA"
    h["ORIGIN"] = "sgdisc"
    return h


def write_sky_model(path, sky: SkyModel, bandwidth_ghz=7.5, overwrite=True, object_name="sgdisc model",
                    radesys="FK5", equinox=None):
    """Write a sky model in Jy/pixel (usable as simobserve's ``skymodel`` without edits); its
    (ra_deg, dec_deg) are in the frame ``radesys`` (see :func:`sky_header`)."""
    h = sky_header(sky.npix, sky.pixel_arcsec, sky.freq_ghz, sky.ra_deg, sky.dec_deg, bandwidth_ghz,
                   radesys=radesys, equinox=equinox)
    h["OBJECT"] = object_name
    fits.PrimaryHDU(sky.image[None, None].astype(np.float64), header=h).writeto(path, overwrite=overwrite)


def _observation_header(obs, bandwidth_ghz=None, radesys="FK5", equinox=None) -> fits.Header:
    """The WCS part of an observed image's header: CRVAL = (ra_deg, dec_deg) at the source pixel."""
    bw = obs.scene.bandwidth_ghz if bandwidth_ghz is None else bandwidth_ghz
    h = sky_header(np.shape(obs.image)[0], obs.pixel_arcsec, obs.freq_ghz, obs.ra_deg, obs.dec_deg, bw, "Jy/beam",
                   radesys=radesys, equinox=equinox)
    if "source_pixel" in obs.extras:  # uv mode with its own cell: CRVAL (the source) at its 0-based pixel
        h["CRPIX1"] = h["CRPIX2"] = float(obs.extras["source_pixel"]) + 1.0
    return h


def phase_centre(obs) -> tuple:
    """(ra, dec) [deg] of an observation's phase centre, pixel N//2 (0-based) of its N x N image
    (the uv phase reference and primary-beam centre, ``sgdisc.observe.uv``), by the image's WCS: the
    source, (ra_deg, dec_deg), sits at ``extras["source_pixel"]`` (uv mode) or (N - 1)/2, so for an
    even-size model the phase centre is half a model pixel West and North of it. OBSRA/OBSDEC;
    in the frame of (ra_deg, dec_deg)."""
    h = _observation_header(obs)
    n = int(np.shape(obs.image)[0])
    pra, pdec = WCS(h).celestial.wcs_pix2world([[n // 2, n // 2]], 0)[0]
    return float(pra), float(pdec)


def write_observation(path, obs, overwrite=True, bandwidth_ghz=None, run_id=None, radesys="FK5", equinox=None):
    """Write an observed image in Jy/beam with BMAJ/BMIN/BPA and the summary as HISTORY/keywords;
    ``run_id`` (``sgdisc run``'s hash of config + version) goes into SGRUNID, so that ``sgdisc fit``
    can check that an image and its visibilities come from the same run. ``radesys``/``equinox``:
    the frame of ``obs.ra_deg, obs.dec_deg`` (that of the sky model; ``sgdisc observe`` passes the
    input file's, :func:`read_sky_frame`), written as it is, without conversion."""
    img = np.asarray(obs.image, dtype=np.float64)
    h = _observation_header(obs, bandwidth_ghz, radesys, equinox)
    h["BMAJ"] = (obs.beam.bmaj / 3600.0, "beam major axis FWHM [deg]")
    h["BMIN"] = (obs.beam.bmin / 3600.0, "beam minor axis FWHM [deg]")
    h["BPA"] = (obs.beam.bpa, "beam position angle [deg E of N]")
    h["OBJECT"] = "sgdisc observation"
    h["OBSMODE"] = (obs.mode, "sgdisc mode: beam or uv")
    h["ARRAY"] = (obs.scene.array, "ALMA configuration")
    h["NOISERMS"] = (obs.rms_jy_beam, "predicted thermal RMS [Jy/beam]")
    h["SIGVIS"] = (obs.sigma_vis_jy, "per-visibility sigma [Jy]")
    h["PWV"] = (obs.scene.pwv_mm, "precipitable water vapour [mm]")
    h["EXPOSURE"] = (obs.scene.time_s, "on-source time [s]")
    h["WEIGHTNG"] = (str(obs.scene.weighting), "imaging weights")
    if run_id is not None:
        h["SGRUNID"] = (str(run_id), "sgdisc run id (config + version hash)")
    c = obs.extras.get("clean")
    if c is not None:  # the CLEAN record (uv mode)
        h["CLNDECON"] = (str(c["deconvolver"]), "CLEAN deconvolver (hogbom, multiscale)")
        h["CLNITER"] = (int(c["iterations"]), "CLEAN components over all cycles")
        h["CLNMAJOR"] = (int(c["n_major_cycles"]), "CLEAN major cycles")
        h["CLNSTOP"] = (str(c["stop_reason"]), "CLEAN stop: threshold or max_iterations")
        h["CLNTHRES"] = (float(c["threshold_jy_beam"]), "CLEAN threshold [Jy/beam]")
        h["CLNFLUX"] = (float(c["clean_flux_jy"]), "CLEAN model flux [Jy]")
        h["CLNRMSIN"] = (float(c["residual_rms_in_mask_jy_beam"]), "residual RMS in the mask [Jy/beam]")
        h["CLNRMSOU"] = (float(c["residual_rms_outside_mask_jy_beam"]), "residual RMS outside the mask [Jy/beam]")
        h["CLNPEAK"] = (float(c["peak_residual_in_mask_jy_beam"]), "peak |residual| in the mask [Jy/beam]")
        h["CLNNITER"] = (int(obs.scene.clean_niter), "CLEAN iteration guard")
        h["CLNGAIN"] = (float(obs.scene.clean_gain), "CLEAN loop gain")
    if "mask_radius_arcsec" in obs.extras:
        h["CLNMASK"] = (float(obs.extras["mask_radius_arcsec"]), "clean mask radius [arcsec]")
    if "sigma_image_jy_beam" in obs.extras:
        h["SIGIMAGE"] = (float(obs.extras["sigma_image_jy_beam"]), "robust off-source RMS of the image [Jy/beam]")
        h["SIGTHERM"] = (float(obs.rms_jy_beam), "predicted thermal RMS [Jy/beam]")
    n = img.shape[0]  # the phase centre, pixel n//2 (0-based), in world coordinates
    pra, pdec = WCS(h).celestial.wcs_pix2world([[n // 2, n // 2]], 0)[0]
    h["OBSRA"] = (float(pra), "phase centre RA [deg] (pixel n//2)")
    h["OBSDEC"] = (float(pdec), "phase centre Dec [deg] (pixel n//2)")
    fits.PrimaryHDU(img[None, None], header=h).writeto(path, overwrite=overwrite)


def read_image(path):
    """Read the first 2D plane of a FITS image -> (data [ny, nx], header)."""
    with fits.open(path) as hdul:
        hdu = next((h for h in hdul if h.data is not None and h.data.ndim >= 2), None)
        if hdu is None:
            raise ValueError(f"{path}: no image data")
        data = np.asarray(hdu.data, dtype=np.float64)
        header = hdu.header.copy()
    while data.ndim > 2:
        data = data[0]
    return data, header


def _axis(header, prefix):
    for k in range(1, int(header.get("NAXIS", 0)) + 1):
        if str(header.get(f"CTYPE{k}", "")).upper().startswith(prefix):
            return k
    return None


def read_sky_model(path, freq_ghz=None) -> SkyModel:
    """Read a sky model FITS (BUNIT Jy/pixel, or Jy/arcsec2 / Jy/sr converted to Jy/pixel).

    The pixel scale comes from CDELT (or CD) of the RA/Dec axes, which must be square; the
    frequency from the FREQ axis, else RESTFRQ, else ``freq_ghz``; (ra_deg, dec_deg) are the
    world coordinates of the array centre (CRVAL when CRPIX = (n + 1)/2; CRPIX may lie up to a
    pixel from it, e.g. n//2 + 1, or a pixel corner of an odd-size model), in the file's frame
    (:func:`read_sky_frame`; RADESYS other than ICRS/FK5/FK4 raises ValueError)."""
    data, h = read_image(path)
    sky_frame(h)  # a frame sgdisc can carry (ICRS, FK5, FK4); read_sky_frame gives it
    if data.shape[0] != data.shape[1]:
        raise ValueError(f"{path}: the image must be square, got {data.shape}")
    ka, kd = _axis(h, "RA"), _axis(h, "DEC")
    if ka is None or kd is None:
        raise ValueError(f"{path}: needs RA and DEC axes (CTYPE RA---SIN / DEC--SIN)")
    cd1 = h.get(f"CDELT{ka}", h.get(f"CD{ka}_{ka}"))
    cd2 = h.get(f"CDELT{kd}", h.get(f"CD{kd}_{kd}"))
    if cd1 is None or cd2 is None:
        raise ValueError(f"{path}: no CDELT on the sky axes")
    px1, px2 = (float(f"{abs(float(c)) * 3600.0:.12g}") for c in (cd1, cd2))
    if abs(px1 - px2) > 1e-6 * px1:
        raise ValueError(f"{path}: non-square pixels ({px1:g}\" x {px2:g}\") are not supported")
    n = data.shape[0]
    c = (n + 1) / 2.0  # the array centre, 1-based
    crpix = [float(h.get(f"CRPIX{ka}", c)), float(h.get(f"CRPIX{kd}", c))]
    if abs(crpix[0] - c) > 1.0 + 1e-9 or abs(crpix[1] - c) > 1.0 + 1e-9:
        raise ValueError(f"{path}: the reference pixel must be within a pixel of the image centre "
                         f"(CRPIX = {c:g}), got ({crpix[0]:g}, {crpix[1]:g})")
    if float(cd1) > 0:  # RA must increase to the left
        data, crpix[0] = data[:, ::-1], n + 1 - crpix[0]
    if float(cd2) < 0:
        data, crpix[1] = data[::-1, :], n + 1 - crpix[1]
    kf = _axis(h, "FREQ")
    if kf is not None:
        f = float(h[f"CRVAL{kf}"]) / 1e9
    elif "RESTFRQ" in h:
        f = float(h["RESTFRQ"]) / 1e9
    elif freq_ghz is not None:
        f = float(freq_ghz)
    else:
        raise ValueError(f"{path}: no frequency (FREQ axis or RESTFRQ); pass freq_ghz")
    bunit = str(h.get("BUNIT", "Jy/pixel")).strip().lower().replace(" ", "")
    if bunit in ("jy/pixel", "jy/pix", "jy"):
        pass
    elif bunit in ("jy/arcsec2", "jy/arcsec**2", "jy/arcsec^2"):
        data = data * px1**2
    elif bunit == "jy/sr":
        data = data * np.radians(px1 / 3600.0) ** 2
    else:
        raise ValueError(f"{path}: BUNIT {h.get('BUNIT')!r} is not a sky-model unit (Jy/pixel)")
    ra = float(h.get(f"CRVAL{ka}", 0.0))
    dec = float(h.get(f"CRVAL{kd}", -24.0))
    if abs(crpix[0] - c) > 1e-6 or abs(crpix[1] - c) > 1e-6:
        # e.g. CRPIX = n//2 + 1 (CASA's and sgdisc's earlier convention): the SkyModel's position
        # is the world coordinate of the array centre, 0-based ((n-1)/2, (n-1)/2)
        hc = h.copy()
        hc[f"CRVAL{ka}"], hc[f"CRVAL{kd}"] = ra, dec
        w = WCS(hc).celestial
        ra, dec = (float(x) for x in w.wcs_pix2world([[(n - 1) / 2.0, (n - 1) / 2.0]], 0)[0])
    return SkyModel(np.ascontiguousarray(data), px1, f, ra_deg=ra, dec_deg=dec)
