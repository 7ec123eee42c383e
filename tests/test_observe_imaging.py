"""Beam mode, PSF fitting, CLEAN, auto mode, FITS round trips and the CLI."""

import json
import os

import numpy as np
import pytest
import jax
from astropy.io import fits
from astropy.wcs import WCS

import sgdisc  # noqa: F401  (x64)
from sgdisc.observe import (Beam, Scene, beam_area_pixels, convolve_beam, correlated_noise,
                            fit_psf, gaussian_kernel, models, observe, read_sky_model, simulate,
                            write_observation, write_sky_model)
from sgdisc.observe.clean import hogbom

HERE = os.path.dirname(__file__)
REF = json.load(open(os.path.join(HERE, "data", "casa", "casa_reference.json")))


@pytest.mark.parametrize("beam", [Beam(0.07, 0.05, 78.0), Beam(0.2, 0.05, -30.0), Beam(0.03, 0.03, 0.0)])
def test_beam_convolution_conserves_flux(beam):
    sky = models.gaussian_source(256, 0.005, 220.0, flux_jy=0.05, fwhm_arcsec=0.1)
    out = np.asarray(convolve_beam(sky.image, beam, 0.005))
    assert out.sum() / beam_area_pixels(beam, 0.005) == pytest.approx(sky.flux_jy, rel=1e-6)
    # convolving two Gaussians: peak = F Omega_beam / (Omega_src + Omega_beam) for circular cases
    if beam.bmaj == beam.bmin:
        peak = sky.flux_jy * beam.bmaj**2 / (beam.bmaj**2 + 0.1**2)
        assert out.max() == pytest.approx(peak, rel=1e-6)


def test_point_source_in_beam_mode_peak_equals_flux():
    beam = Beam(0.06, 0.05, 40.0)
    sky = models.point_source(128, 0.005, 220.0, flux_jy=3e-3)
    out = np.asarray(convolve_beam(sky.image, beam, 0.005))
    assert out.max() == pytest.approx(3e-3, rel=1e-6)
    assert np.unravel_index(np.argmax(out), out.shape) == (64, 64)


def test_fit_psf_recovers_gaussian():
    for b in (Beam(0.073, 0.062, 78.0), Beam(0.05, 0.02, -45.0), Beam(0.04, 0.03, 5.0)):
        f = fit_psf(gaussian_kernel((128, 128), b, 0.004), 0.004)
        assert f.bmaj == pytest.approx(b.bmaj, rel=1e-6) and f.bmin == pytest.approx(b.bmin, rel=1e-6)
        assert f.bpa == pytest.approx(b.bpa, abs=1e-4)


def test_pa_convention_east_of_north():
    # PA = 90 deg: major axis East-West, i.e. along the array's i (RA) axis
    k = gaussian_kernel((64, 64), Beam(0.1, 0.02, 90.0), 0.01)
    assert k[32, 32 + 4] > k[32 + 4, 32]
    # PA = 45 deg: major axis towards North-East = (j+1, i-1)
    k = gaussian_kernel((64, 64), Beam(0.1, 0.02, 45.0), 0.01)
    assert k[32 + 3, 32 - 3] > k[32 + 3, 32 + 3]


def test_correlated_noise_rms_and_correlation():
    beam = Beam(0.06, 0.04, 30.0)
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    fields = np.stack([np.asarray(correlated_noise(k, (256, 256), beam, 0.005, 2e-5)) for k in keys])
    assert np.sqrt(np.mean(fields**2)) == pytest.approx(2e-5, rel=0.03)
    # the noise autocorrelation is the beam convolved with itself: at a lag of one FWHM along
    # the major axis it is exp(-4 ln2 / 2) = 0.25 of the zero-lag value (~10 % scatter here)
    th = np.radians(30.0)
    lag = 0.06 / 0.005
    dj, di = int(round(lag * np.cos(th))), int(round(-lag * np.sin(th)))
    a = fields[:, 40:200, 40:200]
    b = fields[:, 40 + dj:200 + dj, 40 + di:200 + di]
    rho = np.mean(a * b) / np.mean(a * a)
    r_exact = np.hypot(dj, di) * 0.005 / 0.06
    assert rho == pytest.approx(np.exp(-4 * np.log(2) * r_exact**2 / 2), abs=0.06)


def test_beam_mode_seed_and_noise():
    sky = models.gaussian_source(128, 0.01, 220.0, 0.01, 0.05)
    sc = Scene(array="C40-5", mode="beam", time_s=600)
    o1 = observe(sky, sc, jax.random.PRNGKey(1))
    o2 = observe(sky, sc, jax.random.PRNGKey(1))
    assert np.array_equal(o1.image, o2.image)
    assert o1.mode == "beam" and o1.mode_reason == "requested"
    resid = o1.image - o1.extras["noiseless"]
    assert np.std(resid) == pytest.approx(o1.rms_jy_beam, rel=0.15)  # one 128^2 realisation


def _point_uv(flux=1.0, **kw):
    sky = models.point_source(128, 0.02, 220.0, flux)
    sc = Scene(array="C40-5", time_s=1200, integration_s=30, mode="uv", **kw)
    return sky, observe(sky, sc, jax.random.PRNGKey(0))


def test_point_source_restores_to_its_flux():
    sky, o = _point_uv(1.0, clean_mask_arcsec=0.5)
    pb = float(simulate.uvm.primary_beam((128, 128), 0.02, 220.0)[64, 64])
    # CLEAN stops at 3 x RMS (~1e-4 Jy here), so the restored peak equals the flux to ~1e-4
    assert o.image.max() == pytest.approx(pb * 1.0, rel=5e-4)
    assert np.sum(o.extras["model"]) == pytest.approx(pb, rel=5e-4)
    assert o.flux_recovered_jy == pytest.approx(pb, rel=2e-3)
    assert o.extras["clean_iterations"] < 2000


def test_hogbom_exact_on_synthetic_psf():
    # dirty = sum of shifted PSFs -> CLEAN (gain 1, exact PSF) recovers the components exactly
    n = 32
    psf2 = gaussian_kernel((2 * n, 2 * n), Beam(0.05, 0.03, 20.0), 0.01)
    comps = {(10, 12): 1.0, (20, 18): 0.5}
    dirty = np.zeros((n, n))
    for (j, i), a in comps.items():
        dirty += a * psf2[n - j:2 * n - j, n - i:2 * n - i]
    model, resid, it = hogbom(dirty, psf2, None, gain=1.0, niter=10, threshold=1e-12)
    assert it == 2
    for (j, i), a in comps.items():
        assert float(model[j, i]) == pytest.approx(a, rel=1e-9)
    assert np.max(np.abs(np.asarray(resid))) < 1e-9


def test_auto_mode_choice():
    compact = models.gaussian_source(256, 0.005, 220.0, 0.01, fwhm_arcsec=0.02)
    disc = models.powerlaw_disc(npix=512)
    sc = Scene(array="C40-8", time_s=600, mode="auto")
    cov = simulate.coverage(sc)
    m1, why1 = simulate.choose_mode(compact, sc, cov)
    m2, why2 = simulate.choose_mode(disc, sc, cov)
    assert m1 == "beam" and m2 == "uv"
    assert "MRS" in why1 and "uv mode" in why2
    # a compact configuration recovers the 1.4" disc -> beam mode
    m3, _ = simulate.choose_mode(disc, sc.replace(array="C40-1"), simulate.coverage(sc.replace(array="C40-1")))
    assert m3 == "beam"


def test_beam_and_uv_modes_agree_for_compact_source():
    # a source much smaller than the MRS: both modes give the same peak and flux (within noise
    # and the CLEAN / Gaussian-beam approximation, 5 %)
    sky = models.gaussian_source(128, 0.02, 220.0, 0.05, fwhm_arcsec=0.3)
    sc = Scene(array="C40-4", time_s=1200, integration_s=30, clean_mask_arcsec=0.8)
    ob = observe(sky, sc, jax.random.PRNGKey(0), mode="beam")
    ou = observe(sky, sc, jax.random.PRNGKey(0), mode="uv")
    assert ob.beam.bmaj == pytest.approx(ou.beam.bmaj, rel=0.02)
    assert ob.image.max() == pytest.approx(ou.image.max(), rel=0.05)
    assert ob.flux_recovered_jy == pytest.approx(ou.flux_recovered_jy, rel=0.05)


def test_casa_disc_flux_recovery():
    # CASA README: C40-8, 1 h, 220 GHz, Hogbom 2000 iterations, threshold 3 x RMS, mask 0.85":
    # peak 1.396 mJy/beam, about 6.5 of 50 mJy recovered. The peak matches Briggs 0.5 imaging.
    c = REF["clean_1h"]
    sky = models.powerlaw_disc()
    sc = Scene(weighting="briggs:0.5", mode="uv", clean_mask_arcsec=c["mask_radius_arcsec"], clean_niter=2000)
    o = observe(sky, sc, jax.random.PRNGKey(2016))
    assert o.extras["clean"]["stop_reason"] == "threshold"  # CASA's cap of 2000 is not reached on this disc
    assert o.flux_model_jy == pytest.approx(c["flux_model_jy"], rel=1e-9)
    assert o.flux_recovered_jy == pytest.approx(c["flux_recovered_jy"], rel=0.20)  # issue: 20 %
    assert o.image.max() == pytest.approx(c["peak_jy_beam"], rel=0.10)
    run = next(x for x in REF["runs"] if x["weighting"] == "briggs:0.5" and x["time_s"] == 3600)
    # thermal RMS measured on the dirty image of the noise alone, as in the CASA table (10 %)
    assert o.extras["rms_measured_jy_beam"] == pytest.approx(run["rms_jy_beam"], rel=0.10)
    r = np.hypot(*np.meshgrid(np.arange(1024) - 512, np.arange(1024) - 512)) * 0.005
    off = o.image[(r > 1.2) & (r < 2.4)]
    assert np.std(off) == pytest.approx(c["offsource_rms_jy_beam"], rel=0.25)


def test_fits_round_trip(tmp_path):
    sky = models.powerlaw_disc(npix=64, pixel_arcsec=0.05, ra_deg=240.5, dec_deg=-24.0)
    p = tmp_path / "model.fits"
    write_sky_model(p, sky)
    back = read_sky_model(p)
    assert np.array_equal(back.image, sky.image)
    assert back.pixel_arcsec == pytest.approx(0.05, rel=1e-12)
    assert back.freq_ghz == pytest.approx(220.0) and back.ra_deg == 240.5 and back.dec_deg == -24.0
    h = fits.getheader(p)
    assert h["BUNIT"] == "Jy/pixel" and h["CTYPE1"] == "RA---SIN" and h["CTYPE3"] == "FREQ"
    assert h["CTYPE4"] == "STOKES" and h["RESTFRQ"] == pytest.approx(220e9)
    w = WCS(h).celestial
    ra, dec = w.wcs_pix2world([[31.5, 31.5], [32.5, 31.5]], 0).T  # (x=i, y=j), 0-based: the array centre
    assert ra[0] == pytest.approx(240.5) and dec[0] == pytest.approx(-24.0)
    assert ra[1] < ra[0]  # RA decreases with i: East is left
    # an RA-flipped copy reads back identically
    hd = fits.getheader(p)
    data = fits.getdata(p)
    hd["CDELT1"] = -hd["CDELT1"]
    hd["CRPIX1"] = 64 + 1 - hd["CRPIX1"]
    fits.writeto(tmp_path / "flip.fits", data[..., ::-1], hd)
    assert np.array_equal(read_sky_model(tmp_path / "flip.fits").image, sky.image)
    # a file with CRPIX = n//2 + 1 (CASA's image centre): the model's position is its array centre's
    hd = fits.getheader(p)
    hd["CRPIX1"], hd["CRPIX2"] = 33.0, 33.0
    fits.writeto(tmp_path / "casa.fits", data, hd)
    old = read_sky_model(tmp_path / "casa.fits")
    ra_c, dec_c = WCS(hd).celestial.wcs_pix2world([[31.5, 31.5]], 0)[0]
    assert np.array_equal(old.image, sky.image)
    assert old.ra_deg == pytest.approx(ra_c, abs=1e-10) and old.dec_deg == pytest.approx(dec_c, abs=1e-10)
    assert old.ra_deg > 240.5 and old.dec_deg < -24.0  # half a pixel east and south of CRVAL
    hd["CRPIX1"] = 40.0
    fits.writeto(tmp_path / "far.fits", data, hd)
    with pytest.raises(ValueError, match="reference pixel"):
        read_sky_model(tmp_path / "far.fits")


def test_fits_observation_and_errors(tmp_path):
    sky = models.gaussian_source(64, 0.02, 345.0, 0.01, 0.1)
    o = observe(sky, Scene(freq_ghz=345.0, array="C40-4", time_s=300, mode="beam"), jax.random.PRNGKey(0))
    p = tmp_path / "obs.fits"
    write_observation(p, o)
    h = fits.getheader(p)
    assert h["BUNIT"] == "Jy/beam" and h["BMAJ"] == pytest.approx(o.beam.bmaj / 3600)
    assert h["BMIN"] == pytest.approx(o.beam.bmin / 3600) and h["BPA"] == pytest.approx(o.beam.bpa)
    assert np.allclose(fits.getdata(p)[0, 0], o.image)
    with pytest.raises(ValueError, match="sky-model unit"):
        read_sky_model(p)  # Jy/beam is not a sky model
    hd = fits.getheader(p)
    hd["BUNIT"] = "Jy/pixel"
    hd["CDELT2"] = 2 * hd["CDELT2"]
    fits.writeto(tmp_path / "rect.fits", fits.getdata(p), hd)
    with pytest.raises(ValueError, match="non-square pixels"):
        read_sky_model(tmp_path / "rect.fits")


def test_cli(tmp_path, capsys):
    from sgdisc.cli import main

    sky = models.gaussian_source(64, 0.02, 220.0, 0.01, 0.1)
    write_sky_model(tmp_path / "m.fits", sky)
    rc = main(["observe", str(tmp_path / "m.fits"), "--array", "C40-3", "--freq", "220", "--time", "600",
               "--pwv", "1.262", "--out", str(tmp_path / "o.fits"), "--mode", "beam", "--seed", "3", "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("beam_bmaj_arcsec", "beam_bmin_arcsec", "beam_pa_deg", "rms_jy_beam", "sigma_vis_jy", "mode",
              "flux_model_jy", "flux_recovered_jy"):
        assert k in out
    assert out["mode"] == "beam" and out["flux_model_jy"] == pytest.approx(0.01)
    assert os.path.exists(tmp_path / "o.fits")
    rc = main(["observe", str(tmp_path / "m.fits"), "--time", "-5", "--out", str(tmp_path / "x.fits")])
    assert rc == 2 and "time_s" in capsys.readouterr().err
    rc = main(["observe", str(tmp_path / "m.fits"), "--array", "C40-42", "--out", str(tmp_path / "x.fits")])
    assert rc == 2 and "unknown ALMA configuration" in capsys.readouterr().err


def test_sky_model_as_casa_reads_it(tmp_path):
    # tests/data/casa/fits_casa_read.json: CASA's image tool opened a model written by
    # write_sky_model with these parameters; our header must still give what CASA saw.
    ref = json.load(open(os.path.join(HERE, "data", "casa", "fits_casa_read.json")))
    sky = models.powerlaw_disc(npix=64, pixel_arcsec=0.05, ra_deg=240.0, dec_deg=-24.0)
    p = tmp_path / "model64.fits"
    write_sky_model(p, sky)
    h = fits.getheader(p)
    assert ref["brightnessunit"] == h["BUNIT"] == "Jy/pixel"
    assert ref["shape"] == [h["NAXIS1"], h["NAXIS2"], h["NAXIS3"], h["NAXIS4"]]
    assert ref["axes"] == ["Right Ascension", "Declination", "Frequency", "Stokes"] and ref["stokes"] == ["I"]
    assert ref["projection"] == "SIN"
    rad = np.pi / 180.0
    assert ref["increment"][0] == pytest.approx(h["CDELT1"] * rad, rel=1e-12)
    assert ref["increment"][1] == pytest.approx(h["CDELT2"] * rad, rel=1e-12)
    assert ref["increment"][2] == pytest.approx(h["CDELT3"], rel=1e-12)
    assert ref["referencevalue"][:2] == pytest.approx([h["CRVAL1"] * rad, h["CRVAL2"] * rad], rel=1e-12)
    # CASA's reference pixel is 0-based CRPIX - 1: 32 for the file it read (CRPIX = n//2 + 1 then);
    # the reference position is now the array centre, CRPIX = (n + 1)/2 (sgdisc.observe.fits)
    assert ref["referencepixel"][:2] == [32.0, 32.0] and [h["CRPIX1"], h["CRPIX2"]] == [32.5, 32.5]
    assert ref["restfrequency_hz"] == pytest.approx(h["RESTFRQ"])
    assert ref["flux_sum"] == pytest.approx(sky.flux_jy, rel=1e-7)  # CASA holds float32


def _peak_position(img, frac=0.5):
    """Sub-pixel peak (j, i) [0-based]: a 2D quadratic fitted by least squares to log(img) over the
    pixels above ``frac`` of the maximum (exact for a Gaussian; the stationary point of a
    point-symmetric image is its centre of symmetry, since the pixel set is symmetric too)."""
    J, I = np.indices(img.shape)
    m = img >= frac * img.max()
    j, i, y = J[m].astype(float), I[m].astype(float), np.log(img[m])
    A = np.stack([np.ones_like(j), j, i, j * j, j * i, i * i], axis=1)
    c = np.linalg.lstsq(A, y, rcond=None)[0]
    H = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    return np.linalg.solve(H, -c[1:3])


def _crval_pixel(path):
    """0-based (j, i) of CRVAL, by astropy.wcs."""
    h = fits.getheader(path)
    x, y = WCS(h).celestial.world_to_pixel_values(h["CRVAL1"], h["CRVAL2"])
    return np.array([float(y), float(x)])


def test_fits_reference_position_is_the_source_centre_in_every_image(tmp_path):
    """One pixel convention (sgdisc.observe.fits): a face-on disc with its star, from the thin-disc
    images, lies at CRVAL in the sky model (disc and star centroids) and in the beam-mode and
    uv-mode observed images (peak), to 0.05 pixel; and a delta at the phase centre (pixel n//2)
    comes back at the same world position, OBSRA/OBSDEC, in both observed images. Before the
    convention was fixed, CRPIX = n//2 + 1 put CRVAL half a pixel from the star on each axis."""
    from sgdisc import rt, solve_disc, structure
    from sgdisc.observe import SkyModel
    from sgdisc.rt import thin

    n, pix, f = 64, 0.02, 345.0
    prof = solve_disc(1e-7, 40.0)
    flat = structure.make_spiral_params(amplitude="fixed_beta", beta_fixed=1e300)
    pg = thin.PixelGrid(n, pix, 2)
    star = rt.paper_star()
    with_star = np.asarray(thin.thin_disc_image(prof, flat, [f], pg, distance_pc=140.0, star=star))[0]
    disc = np.asarray(thin.thin_disc_image(prof, flat, [f], pg, distance_pc=140.0, star=star,
                                           star_in_image=False))[0]
    J, I = np.indices((n, n))
    sky = SkyModel(with_star, pix, f, ra_deg=240.5, dec_deg=-24.0)
    write_sky_model(tmp_path / "sky.fits", sky)
    ref = _crval_pixel(tmp_path / "sky.fits")
    for part in (disc, with_star - disc):
        centroid = np.array([(part * J).sum(), (part * I).sum()]) / part.sum()
        assert np.max(np.abs(centroid - ref)) < 0.05, (centroid, ref)
    delta = np.zeros((n, n))
    delta[n // 2, n // 2] = 1e-3  # the phase centre
    h = fits.getheader(tmp_path / "sky.fits")
    phase_world = WCS(h).celestial.wcs_pix2world([[n // 2, n // 2]], 0)[0]
    for mode in ("beam", "uv"):
        scene = Scene(freq_ghz=f, array="C40-4", time_s=600.0, mode=mode)
        obs = observe(sky, scene, jax.random.PRNGKey(0), add_noise=False)
        write_observation(tmp_path / f"obs_{mode}.fits", obs)
        peak = _peak_position(obs.image)
        assert np.max(np.abs(peak - _crval_pixel(tmp_path / f"obs_{mode}.fits"))) < 0.05, (mode, peak)
        pt = observe(SkyModel(delta, pix, f, ra_deg=240.5, dec_deg=-24.0), scene, jax.random.PRNGKey(0),
                     add_noise=False)
        write_observation(tmp_path / "pt.fits", pt)
        hp = fits.getheader(tmp_path / "pt.fits")
        world = WCS(hp).celestial.wcs_pix2world([_peak_position(pt.image)[::-1]], 0)[0]
        tol = 0.05 * pix / 3600.0
        cosd = np.cos(np.radians(-24.0))
        assert abs((world[0] - phase_world[0]) * cosd) < tol and abs(world[1] - phase_world[1]) < tol
        assert abs((hp["OBSRA"] - world[0]) * cosd) < tol and abs(hp["OBSDEC"] - world[1]) < tol
