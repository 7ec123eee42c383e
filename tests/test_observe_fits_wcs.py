"""Sky-model reference pixels and celestial frames through the FITS input/output of ``sgdisc observe``
(sgdisc.observe.fits, issue 17).

1. A point source exactly at CRVAL in models of even size (CRPIX n/2 + 1, a pixel centre), even size
   (CRPIX (n + 1)/2 = n/2 + 0.5, a pixel corner: sgdisc's own models), odd size (CRPIX (n + 1)/2, a pixel
   centre) and odd size with a corner reference (CRPIX n/2 + 1, e.g. 513^2 with 257.5) lands at CRVAL of
   every output image (beam and uv mode, peak fit, world coordinates by astropy.wcs) to < 0.05 pixel; in
   uv mode its visibilities, re-phased from the phase centre the files record (OBSRA/OBSDEC, the UVFITS
   RA/DEC) to CRVAL, have zero phase, i.e. the four agree. Before the fix the UVFITS labelled the source
   position as the phase centre, 0.5 pixel from the true one (pixel n//2) on both axes for even n: the
   re-phased visibilities of the even-size models then had phases up to 0.52 rad on this scene.
2. RADESYS passes through unchanged (ICRS stays ICRS, FK5 stays FK5), a missing RADESYS follows the
   FITS default (FK5 with EQUINOX, ICRS without); UVFITS (FK5 J2000 by format) gets a converted
   phase centre."""

import jax
import numpy as np
import pytest
from astropy.io import fits
from astropy.wcs import WCS

from sgdisc.observe import Scene
from sgdisc.observe.fits import (read_sky_frame, read_sky_model, sky_frame, sky_header, to_fk5_j2000,
                                 write_observation)
from sgdisc.observe.simulate import observe_beam, observe_uv
from sgdisc.observe.uvfits import from_observation, read_uvfits, write_uvfits
from test_observe_imaging import _peak_position as _peak  # noqa: E402  (the sub-pixel peak fit)

PIX, FREQ, RA, DEC = 0.05, 345.0, 240.5, -24.0
CASES = [(32, 17.0), (32, 16.5), (33, 17.0), (33, 17.5)]  # (n, CRPIX): even, even corner, odd, odd corner


def _point_model(path, n, crpix, radesys="FK5"):
    """A 1 mJy point source at CRVAL (0-based pixel crpix - 1 on both axes; on a pixel corner its
    flux is shared bilinearly among the four pixels, whose centroid and visibility phase are the
    point's: V = F cos(pi u dx) cos(pi v dx) exp(...), the cosines > 0 for |u dx| < 1/2)."""
    img = np.zeros((n, n))
    p0 = crpix - 1.0
    i0 = int(np.floor(p0))
    fr = p0 - i0
    for dj, wj in ((0, 1 - fr), (1, fr)):
        for di, wi in ((0, 1 - fr), (1, fr)):
            if wj * wi > 0:
                img[i0 + dj, i0 + di] += 1e-3 * wj * wi
    h = sky_header(n, PIX, FREQ, RA, DEC, radesys=radesys)
    h["CRPIX1"] = h["CRPIX2"] = crpix
    fits.PrimaryHDU(img[None, None], header=h).writeto(path, overwrite=True)


def _lm(ra, dec, ra0, dec0):
    """SIN direction cosines (l East, m North) [rad] of (ra, dec) about (ra0, dec0) [deg]."""
    a, d, a0, d0 = np.radians([ra, dec, ra0, dec0])
    return (np.cos(d) * np.sin(a - a0),
            np.sin(d) * np.cos(d0) - np.cos(d) * np.sin(d0) * np.cos(a - a0))


@pytest.fixture(scope="module")
def observed(tmp_path_factory):
    d = tmp_path_factory.mktemp("wcs")
    out = {}
    for n, crpix in CASES:
        _point_model(d / f"m{n}_{crpix}.fits", n, crpix)
        sky = read_sky_model(d / f"m{n}_{crpix}.fits")
        # as `sgdisc observe`: the scene's declination is the model's
        scene = Scene(freq_ghz=FREQ, array="C40-3", time_s=600.0, integration_s=60.0, dec_deg=sky.dec_deg)
        key = jax.random.PRNGKey(0)
        for mode, obs in (("beam", observe_beam(sky, scene, key, add_noise=False)),
                          ("uv", observe_uv(sky, scene, key, clean=False, add_noise=False))):
            p = d / f"o{n}_{crpix}_{mode}.fits"
            write_observation(p, obs)
            out[(n, crpix, mode)] = (obs, fits.getheader(p))
    return out


@pytest.mark.parametrize("mode", ["beam", "uv"])
def test_point_at_crval_lands_at_crval(observed, mode):
    for n, crpix in CASES:
        obs, h = observed[(n, crpix, mode)]
        j, i = _peak(np.asarray(obs.image))
        ra, dec = WCS(h).celestial.wcs_pix2world([[i, j]], 0)[0]
        l, m = _lm(ra, dec, RA, DEC)
        off = np.degrees(np.hypot(l, m)) * 3600.0 / obs.pixel_arcsec  # output pixels
        assert off < 0.05, (n, crpix, mode, off)


def test_visibility_phases_agree_at_crval(observed, tmp_path):
    """uv mode: V re-phased from the recorded phase centre to CRVAL is real and positive (phase 0)
    for all four models; the phase centre in the image header (OBSRA/OBSDEC) and in the UVFITS
    written from the observation (RA/DEC axes, read back) are the same direction, pixel N//2."""
    phases = []
    for n, crpix in CASES:
        obs, h = observed[(n, crpix, "uv")]
        t = from_observation(obs)
        write_uvfits(tmp_path / "v.uvfits", t, stokes="I")
        r = read_uvfits(tmp_path / "v.uvfits")
        cosd = np.cos(np.radians(DEC))
        tol_deg = 1e-3 * PIX / 3600.0
        assert abs((r.ra_deg - h["OBSRA"]) * cosd) < tol_deg and abs(r.dec_deg - h["OBSDEC"]) < tol_deg
        x, y = WCS(h).celestial.wcs_world2pix([[h["OBSRA"], h["OBSDEC"]]], 0)[0]
        assert abs(x - obs.image.shape[0] // 2) < 1e-6 and abs(y - obs.image.shape[0] // 2) < 1e-6
        l0, m0 = _lm(RA, DEC, t.ra_deg, t.dec_deg)  # CRVAL relative to the recorded phase centre
        v = t.vis * np.exp(2j * np.pi * (t.u * l0 + t.v * m0))
        phases.append(np.angle(v))
        assert np.max(np.abs(np.angle(v))) < 1e-3, (n, crpix, np.max(np.abs(np.angle(v))))
    # the point source's visibility phases, referred to CRVAL, agree between the four models
    for p in phases[1:]:
        assert np.max(np.abs(np.angle(np.exp(1j * (p - phases[0]))))) < 1e-3


def test_sky_frame_defaults():
    assert sky_frame({"RADESYS": "ICRS", "EQUINOX": 2000.0}) == ("ICRS", None)
    assert sky_frame({"RADESYS": "fk5 "}) == ("FK5", 2000.0)
    assert sky_frame({"RADESYS": "FK5", "EQUINOX": 2000.0}) == ("FK5", 2000.0)
    assert sky_frame({}) == ("ICRS", None)  # FITS default without EQUINOX
    assert sky_frame({"EQUINOX": 2000.0}) == ("FK5", 2000.0)  # ... and with one >= 1984
    assert sky_frame({"EPOCH": 1950.0}) == ("FK4", 1950.0)
    with pytest.raises(ValueError, match="RADESYS"):
        sky_frame({"RADESYS": "GAPPT"})


@pytest.mark.parametrize("edit, want", [
    ({"RADESYS": "ICRS"}, ("ICRS", None)),
    ({}, ("FK5", 2000.0)),
    ({"RADESYS": None}, ("FK5", 2000.0)),  # no RADESYS, EQUINOX 2000: FK5
    ({"RADESYS": None, "EQUINOX": None}, ("ICRS", None)),  # neither: ICRS
])
def test_cli_keeps_the_input_frame(tmp_path, edit, want):
    from sgdisc.cli import main

    _point_model(tmp_path / "m.fits", 32, 16.5)
    with fits.open(tmp_path / "m.fits", mode="update") as hd:
        for k, val in edit.items():
            if val is None:
                del hd[0].header[k]
            else:
                hd[0].header[k] = val
    assert read_sky_frame(tmp_path / "m.fits") == want
    rc = main(["observe", str(tmp_path / "m.fits"), "--array", "C40-3", "--time", "600", "--mode", "beam",
               "--out", str(tmp_path / "o.fits")])
    assert rc == 0
    h = fits.getheader(tmp_path / "o.fits")
    assert h["RADESYS"] == want[0] and h.get("EQUINOX") == want[1]
    assert h["CRVAL1"] == pytest.approx(RA, abs=1e-12) and h["CRVAL2"] == pytest.approx(DEC, abs=1e-12)


def test_uvfits_phase_centre_converted_to_fk5():
    """UVFITS implies FK5 J2000: an ICRS phase centre is converted (the FK5-ICRS frame tie, 31 mas here,
    0.6 of a 0.05" pixel), an FK5 J2000 one kept bit for bit."""
    from astropy import units as u
    from astropy.coordinates import FK5, SkyCoord

    assert to_fk5_j2000(RA, DEC, "FK5", 2000.0) == (RA, DEC)
    ra, dec = to_fk5_j2000(RA, DEC, "ICRS", None)
    c = SkyCoord(RA * u.deg, DEC * u.deg, frame="icrs").transform_to(FK5(equinox="J2000"))
    assert ra == pytest.approx(c.ra.deg, abs=1e-12) and dec == pytest.approx(c.dec.deg, abs=1e-12)
    sep = np.hypot((ra - RA) * np.cos(np.radians(DEC)), dec - DEC) * 3.6e6  # mas
    assert 5.0 < sep < 40.0


def test_vis_out_of_an_icrs_model_is_labelled_fk5_j2000(observed, tmp_path):
    """``sgdisc observe --vis-out``: the UVFITS phase centre of an ICRS model is its ICRS phase
    centre converted to FK5 J2000; an FK5 model's is the image's OBSRA/OBSDEC as it stands."""
    from sgdisc.cli.observe import write_visibilities

    obs, h = observed[(32, 16.5, "uv")]
    write_visibilities(tmp_path / "fk5.uvfits", obs, ("FK5", 2000.0))
    write_visibilities(tmp_path / "icrs.uvfits", obs, ("ICRS", None))
    a, b = read_uvfits(tmp_path / "fk5.uvfits"), read_uvfits(tmp_path / "icrs.uvfits")
    assert (a.ra_deg, a.dec_deg) == (h["OBSRA"], h["OBSDEC"])
    ra, dec = to_fk5_j2000(h["OBSRA"], h["OBSDEC"], "ICRS", None)
    assert b.ra_deg == pytest.approx(ra, abs=1e-12) and b.dec_deg == pytest.approx(dec, abs=1e-12)
    assert abs(b.ra_deg - a.ra_deg) > 1e-6  # the frame tie (31 mas) is applied
    np.testing.assert_array_equal(a.vis, b.vis)


def test_sky_and_scene_declinations_must_agree():
    """observe() tracks the source at Scene.dec_deg and writes that position out: a sky model at
    another declination would be observed at the wrong elevation and labelled with the wrong
    position, so it is refused naming the key (raised before any uv track is computed)."""
    from sgdisc.observe import SkyModel, observe
    sky = SkyModel(np.zeros((8, 8)), 0.01, 220.0, dec_deg=30.0)
    with pytest.raises(ValueError, match=r"^dec_deg: the sky model is at declination \+30\.0+ deg"):
        observe(sky, Scene(freq_ghz=220.0, array="C40-5", dec_deg=-24.0))
