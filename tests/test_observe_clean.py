"""CLEAN to a threshold (major/minor cycles, Hogbom and multiscale), its record, and the image noise."""

import numpy as np
import pytest
import jax

import sgdisc  # noqa: F401  (x64)
from sgdisc.observe import Scene, SkyModel, models, observe, simulate
from sgdisc.observe import noise_image
from sgdisc.observe.clean import clean, scale_kernel, spheroidal

SC = dict(array="C40-4", time_s=1200, integration_s=60, mode="uv")


def _pb(n, pix, f=220.0):
    return simulate.uvm.primary_beam((n, n), pix, f)


def test_point_source_cleans_to_threshold():
    # noise-free: CLEAN stops when the masked peak residual is below T = 3 sigma; for a point source the
    # residual at its position is the unmodelled flux (PSF peak 1), so the model holds F x PB to within T
    sky = models.point_source(64, 0.08, 220.0, 0.01)  # ~6 pixels per beam
    o = observe(sky, Scene(clean_mask_arcsec=0.8, **SC), add_noise=False)
    c = o.extras["clean"]
    T = c["threshold_jy_beam"]
    assert c["stop_reason"] == "threshold" and c["deconvolver"] == "hogbom"
    assert T == pytest.approx(3.0 * o.rms_jy_beam)
    assert c["peak_residual_in_mask_jy_beam"] < T
    assert np.max(np.abs(o.extras["residual"][o.extras["mask"]])) < T
    f_true = 0.01 * _pb(64, 0.08)[32, 32]
    assert abs(c["clean_flux_jy"] - f_true) < T
    assert c["clean_flux_jy"] == pytest.approx(float(o.extras["model"].sum()))
    assert c["n_major_cycles"] >= 1 and c["iterations"] > 10
    for k in ("iterations", "n_major_cycles", "stop_reason", "residual_rms_in_mask_jy_beam",
              "residual_rms_outside_mask_jy_beam", "clean_flux_jy", "threshold_jy_beam", "deconvolver"):
        assert k in c
    assert o.extras["sigma_thermal_jy_beam"] == o.rms_jy_beam
    assert o.extras["mask"].dtype == bool and o.extras["mask"].shape == o.image.shape


def test_gaussian_cleans_to_threshold_and_keeps_its_flux():
    # a Gaussian (FWHM 0.4", under one beam of 0.52") far below C40-4's MRS: its visibilities are sampled
    # where the flux is, so CLEAN to T = 3 sigma (noise-free) recovers the PB-weighted flux up to the
    # flux left below T in each of the ~3 beams the source and its wings cover: |dF| < 3 T (1 % here)
    sky = models.gaussian_source(64, 0.05, 220.0, 0.02, fwhm_arcsec=0.4)
    o = observe(sky, Scene(clean_mask_arcsec=0.9, **SC), add_noise=False)
    c = o.extras["clean"]
    assert c["stop_reason"] == "threshold" and c["peak_residual_in_mask_jy_beam"] < c["threshold_jy_beam"]
    f_true = float(np.sum(sky.image * _pb(64, 0.05)))
    assert abs(c["clean_flux_jy"] - f_true) < 3 * c["threshold_jy_beam"]


def test_iteration_guard_is_reported():
    sky = models.gaussian_source(64, 0.08, 220.0, 0.02, fwhm_arcsec=0.8)
    o = observe(sky, Scene(clean_mask_arcsec=1.6, clean_niter=50, **SC), add_noise=False)
    c = o.extras["clean"]
    assert c["stop_reason"] == "max_iterations" and c["iterations"] == 50
    assert c["peak_residual_in_mask_jy_beam"] > c["threshold_jy_beam"]


def test_multiscale_beats_hogbom_on_an_extended_gaussian():
    # a Gaussian of FWHM 1.2" (~2.3 beams) with C40-4: both deconvolvers stop at the same threshold
    # (equal residual criterion); multiscale models the extended flux with scale components and leaves
    # a smaller residual in the mask (Cornwell 2008, Fig. 2), and its model holds more of the flux
    sky = models.gaussian_source(64, 0.06, 220.0, 0.05, fwhm_arcsec=1.2)
    f_true = float(np.sum(sky.image * _pb(64, 0.06)))
    out = {}
    for dec in ("hogbom", "multiscale"):
        o = observe(sky, Scene(clean_mask_arcsec=1.9, deconvolver=dec, scales=(0, 1, 3), **SC), add_noise=False)
        out[dec] = o.extras["clean"]
        assert out[dec]["stop_reason"] == "threshold"
    h, m = out["hogbom"], out["multiscale"]
    assert m["flux_per_scale_jy"][-1] > 0.5 * m["clean_flux_jy"]  # most flux in the largest scale
    assert m["residual_rms_in_mask_jy_beam"] < h["residual_rms_in_mask_jy_beam"]
    assert abs(m["clean_flux_jy"] - f_true) < abs(h["clean_flux_jy"] - f_true)


def test_clean_exact_on_a_synthetic_psf_with_scales():
    # dirty = PSF * (a scale-3 component + a point): multiscale recovers the model (gain 1 on an exact
    # PSF, FFT major cycles); the scale functions have unit sum and the spheroidal is 1 at 0, 0 at 1
    from sgdisc.observe import Beam, gaussian_kernel

    assert spheroidal(0.0) == 1.0 and spheroidal(1.0) == 0.0 and 0 < spheroidal(0.5) < 1
    assert scale_kernel(3.0, 4).sum() == pytest.approx(1.0) and scale_kernel(0.0, 2)[2, 2] == 1.0
    n = 48
    psf2 = gaussian_kernel((2 * n + 16, 2 * n + 16), Beam(0.04, 0.03, 20.0), 0.01)
    truth = np.zeros((n, n))
    truth[20:27, 20:27] = 0.3 * scale_kernel(3.0, 3)
    truth[30, 31] += 0.2
    from sgdisc.observe.clean import _convolve_psf

    dirty = np.asarray(_convolve_psf(truth, psf2[8:-8, 8:-8]))
    r = clean(dirty, psf2, None, 1e-4, gain=0.5, niter=3000, deconvolver="multiscale", scales_pix=(0, 3))
    assert r.stop_reason == "threshold" and np.max(np.abs(r.residual)) < 1e-4
    # the flux left is below the residual's: sum |R| / sum PSF ~ 1e-4 x 40 px / 13 px
    assert r.clean_flux_jy == pytest.approx(0.5, abs=1e-3)
    assert r.flux_per_scale_jy[1] > 0.8 * r.clean_flux_jy  # the extended part is modelled by the scale


def test_bad_imaging_input():
    with pytest.raises(ValueError, match="clean_threshold_rms"):
        Scene(clean_threshold_rms=0.5)
    with pytest.raises(ValueError, match="deconvolver"):
        Scene(deconvolver="mem")
    with pytest.raises(ValueError, match="scales"):
        Scene(scales=(-1.0,))
    with pytest.raises(ValueError, match="cyclefactor"):
        Scene(cyclefactor=0.0)
    sky = models.point_source(64, 0.02, 220.0, 0.01)
    with pytest.raises(ValueError, match="clean_mask_arcsec"):
        observe(sky, Scene(clean_mask_arcsec=2.0, **SC))  # image half-width 0.64"
    with pytest.raises(ValueError, match="cell_arcsec"):
        observe(sky, Scene(cell_arcsec=0.5, **SC))


def test_imsize_and_cell_set_the_grid():
    # tclean-like imsize / cell: a point source at the phase centre images to the same flux
    sky = models.point_source(64, 0.02, 220.0, 0.01)
    o = observe(sky, Scene(clean_mask_arcsec=0.3, imsize=96, cell_arcsec=0.015, **SC), add_noise=False)
    assert o.image.shape == (96, 96) and o.pixel_arcsec == 0.015
    assert o.extras["clean"]["stop_reason"] == "threshold"
    assert o.extras["clean"]["clean_flux_jy"] == pytest.approx(0.01 * _pb(64, 0.02)[32, 32], abs=3 * o.rms_jy_beam)
    assert np.unravel_index(np.argmax(o.image), o.image.shape) == (48, 48)


def test_sigma_image_of_noise_only_equals_thermal_rms():
    # an empty sky: the restored image off the source is the thermal noise image, whose RMS is the
    # predicted sigma_thermal. Sampling error of the robust (MAD) RMS over N_b independent beams:
    # 1.65 / sqrt(2 N_b) (MAD efficiency 0.37); 3 of them allowed
    n, pix = 64, 0.08  # ~6 pixels per beam
    sky = SkyModel(np.zeros((n, n)), pix, 220.0)
    o = observe(sky, Scene(clean_mask_arcsec=0.6, **SC), jax.random.PRNGKey(4))
    reg = o.extras["off_source_region"]
    n_b = reg.sum() / simulate.beam_area_pixels(o.beam, pix)
    tol = 3 * 1.65 / np.sqrt(2 * n_b)
    assert o.extras["sigma_image_jy_beam"] == pytest.approx(o.rms_jy_beam, rel=tol)
    assert o.summary()["sigma_image_jy_beam"] == o.extras["sigma_image_jy_beam"]
    # the thermal noise power: mean = sigma^2 (Parseval), and the periodogram of noise images, averaged
    # over 8 realisations and uv annuli (> 50 cells each), follows it to 15 %
    P = o.extras["noise_power_thermal"]
    assert P.mean() == pytest.approx(o.rms_jy_beam**2, rel=1e-9)
    sc = Scene(clean_mask_arcsec=0.6, **SC)
    fn, _ = simulate.make_uv_observer(sc, n, pix, 0.6)
    per = np.mean([np.abs(np.fft.fft2(fn(sky.image, k, clean=False)["noise_image"])) ** 2
                   for k in jax.random.split(jax.random.PRNGKey(5), 8)], axis=0) / (2 * n) ** 2
    q, p_t = noise_image.radial_power(P, pix, 32)
    _, p_m = noise_image.radial_power(per, pix, 32)
    ok = p_t > 0.1 * p_t.max()
    assert ok.sum() >= 3
    assert np.allclose(p_m[ok], p_t[ok], rtol=0.15)


def test_robust_rms():
    x = jax.random.normal(jax.random.PRNGKey(0), (40000,))
    x = np.asarray(x).copy()
    assert noise_image.robust_rms(x) == pytest.approx(1.0, rel=0.02)
    x[:200] = 1e3  # 0.5 % outliers move the standard deviation a lot, the MAD estimate by ~1 %
    assert noise_image.robust_rms(x) == pytest.approx(1.0, rel=0.03)


def test_weight_density_uses_casas_cell_assignment():
    # CASA puts a visibility in uv cell Int(u/du + N/2) (truncation, casacore VisImagingWeight), not
    # the nearest cell: u = 0.3 du and 0.6 du share cell N/2 (uniform weights 1/2 each), whereas
    # rounding would split them (0.6 du -> cell N/2 + 1, alone with nothing: weight 1). With this
    # assignment the default disc's off-source dirty RMS matches tclean's (docs/observe.md, Weighting)
    from sgdisc.observe import uv as uvm

    npix, dx = 64, 1e-7
    du = 1.0 / (npix * dx)
    u = np.array([0.3, 0.6]) * du
    w = np.asarray(uvm.imaging_weights(u, np.zeros(2), np.ones(2), "uniform", npix, dx))
    assert np.allclose(w, [0.5, 0.5])


def test_cli_imaging_flags(tmp_path, capsys):
    import json

    from astropy.io import fits

    from sgdisc.cli import main
    from sgdisc.observe import write_sky_model

    write_sky_model(tmp_path / "m.fits", models.gaussian_source(64, 0.05, 220.0, 0.02, fwhm_arcsec=0.4))
    rc = main(["observe", str(tmp_path / "m.fits"), "--array", "C40-4", "--time", "600", "--integration", "60",
               "--mode", "uv", "--imsize", "96", "--cell", "0.04", "--threshold", "2", "--mask", "0.9",
               "--out", str(tmp_path / "o.fits"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["npix"] == 96 and out["pixel_arcsec"] == 0.04 and out["clean"]["stop_reason"] == "threshold"
    assert out["clean"]["threshold_jy_beam"] == pytest.approx(2 * out["rms_jy_beam"])
    h = fits.getheader(tmp_path / "o.fits")
    assert h["CLNSTOP"] == "threshold" and h["CLNITER"] == out["clean"]["iterations"]
    assert h["SIGTHERM"] == pytest.approx(out["rms_jy_beam"]) and h["CLNMASK"] == pytest.approx(0.9)
    # the source (model pixel 31.5 of 64 at 0.05") sits at 48 - 0.5 x 0.05 / 0.04 (0-based) on the 0.04" grid
    assert h["CRPIX1"] == pytest.approx(48 - 0.625 + 1)
    rc = main(["observe", str(tmp_path / "m.fits"), "--mode", "uv", "--threshold", "0.5", "--out",
               str(tmp_path / "x.fits")])
    assert rc == 2 and "clean_threshold_rms" in capsys.readouterr().err
