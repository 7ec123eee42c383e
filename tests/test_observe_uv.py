"""uv geometry, NUFFT vs DFT vs analytic transforms, sign convention, weighting, noise statistics."""

import numpy as np
import pytest
import jax
import jax.numpy as jnp

import sgdisc  # noqa: F401  (x64)
from sgdisc.observe import arrays, models, simulate
from sgdisc.observe import uv as uvm
from sgdisc.observe.scene import Scene

ARCSEC = np.pi / 648000.0


def test_uvw_geometry_limits():
    lat = -23.0
    ha = np.array([0.0])
    ew = np.array([[100.0, 0.0, 0.0]])  # east-west baseline
    ns = np.array([[0.0, 100.0, 0.0]])  # north-south baseline
    u, v, w = uvm.uvw_tracks(ew, lat, -40.0, ha)
    assert u[0, 0] == pytest.approx(100.0) and abs(v[0, 0]) < 1e-12 and abs(w[0, 0]) < 1e-12
    u, v, w = uvm.uvw_tracks(ns, lat, lat, ha)  # source at the zenith: v = |b|, w = 0
    assert abs(u[0, 0]) < 1e-12 and v[0, 0] == pytest.approx(100.0) and abs(w[0, 0]) < 1e-10
    # |uvw| = |b| for any hour angle
    b = np.array([[123.0, -45.0, 6.0]])
    ha = np.linspace(-1, 1, 7)
    u, v, w = uvm.uvw_tracks(b, lat, -60.0, ha)
    assert np.allclose(np.sqrt(u**2 + v**2 + w**2), np.linalg.norm(b))
    assert uvm.elevation_deg(lat, -24.0, 0.0) == pytest.approx(90.0 - 1.0)


def test_configurations():
    c8 = arrays.load_config("C40-8")
    assert c8.n_antennas == 40 and c8.n_baselines == 780
    assert c8.baseline_lengths_m().max() == pytest.approx(6855.0, rel=2e-3)  # README: 6855 m
    assert arrays.load_config("C43-5").n_antennas == 43
    assert arrays.load_config("alma.cycle12.3").n_antennas == 43
    for i in range(1, 10):
        assert arrays.load_config(f"C40-{i}").n_antennas == 40
    with pytest.raises(ValueError, match="unknown ALMA configuration"):
        arrays.load_config("C40-11")


def test_nufft_matches_dft():
    rng = np.random.default_rng(3)
    img = rng.normal(size=(48, 48))
    px = 0.01 * ARCSEC
    q = 0.45 / px  # up to 90 % of Nyquist
    u, v = rng.uniform(-q, q, 300), rng.uniform(-q, q, 300)
    a = np.asarray(uvm.visibilities_nufft(img, u, v, px, eps=1e-12))
    b = np.asarray(uvm.visibilities_dft(img, u, v, px))
    assert np.max(np.abs(a - b)) / np.sum(np.abs(img)) < 1e-10


def test_gaussian_visibility_analytic():
    # A well-sampled Gaussian (FWHM 10 pixels): by Poisson summation the pixel DFT differs from
    # the continuous transform by exp(-2 pi^2 s^2 / dx^2) ~ 1e-77, so 1e-6 tests the NUFFT.
    sky = models.gaussian_source(128, 0.01, 220.0, flux_jy=0.02, fwhm_arcsec=0.1)
    rng = np.random.default_rng(0)
    r = rng.uniform(0, 3.0e6, 400)
    t = rng.uniform(0, 2 * np.pi, 400)
    u, v = r * np.cos(t), r * np.sin(t)
    vis = np.asarray(uvm.visibilities_nufft(sky.image, u, v, 0.01 * ARCSEC, eps=1e-12))
    ana = models.gaussian_visibility(u, v, 0.02, 0.1)
    keep = ana > 1e-3 * 0.02
    assert keep.sum() > 100
    assert np.max(np.abs(vis[keep] - ana[keep]) / ana[keep]) < 1e-6
    # Hermitian symmetry of a real sky
    vm = np.asarray(uvm.visibilities_nufft(sky.image, -u, -v, 0.01 * ARCSEC, eps=1e-12))
    assert np.allclose(vm, np.conj(vis), atol=1e-14)


def test_sign_convention_offset_point_source():
    # a source 5 pixels East (l > 0, i.e. i = c - 5) and 3 pixels North: V = exp(-2 pi i (u l + v m))
    n, px = 64, 0.01
    sky = models.point_source(n, px, 220.0, 1.0, offset_pix=(3, -5))
    rng = np.random.default_rng(1)
    u, v = rng.uniform(-2e6, 2e6, 200), rng.uniform(-2e6, 2e6, 200)
    l, m = 5 * px * ARCSEC, 3 * px * ARCSEC
    vis = np.asarray(uvm.visibilities_dft(sky.image, u, v, px * ARCSEC))
    assert np.allclose(vis, np.exp(-2j * np.pi * (u * l + v * m)), atol=1e-12)
    d = np.asarray(uvm.dirty_image(jnp.asarray(vis), jnp.ones(200), u, v, n, px * ARCSEC))
    assert np.unravel_index(np.argmax(d), d.shape) == (n // 2 + 3, n // 2 - 5)
    assert d.max() == pytest.approx(1.0, abs=1e-8)


def test_weighting_limits():
    rng = np.random.default_rng(2)
    u, v = rng.normal(0, 3e5, 2000), rng.normal(0, 3e5, 2000)
    s = jnp.ones(2000)
    px = 0.01 * ARCSEC
    wn = uvm.imaging_weights(u, v, s, "natural", 256, px)
    wb_hi = uvm.imaging_weights(u, v, s, "briggs:2", 256, px)
    wb_lo = uvm.imaging_weights(u, v, s, "briggs:-2", 256, px)
    wu = uvm.imaging_weights(u, v, s, "uniform", 256, px)
    # robust +2 -> natural, robust -2 -> uniform (up to normalisation), to ~1e-3 (Briggs 1995)
    assert np.allclose(wb_hi / np.mean(wb_hi), wn / np.mean(wn), rtol=0.02)
    assert np.allclose(wb_lo / np.mean(wb_lo), wu / np.mean(wu), rtol=0.05)
    with pytest.raises(ValueError, match="weighting"):
        uvm.parse_weighting("superuniform")


def _small_uv_scene(**kw):
    kw.setdefault("array", "C40-3")
    kw.setdefault("time_s", 600.0)
    kw.setdefault("integration_s", 30.0)
    return Scene(**kw)


def test_visibility_noise_chi2_and_seed():
    sc = _small_uv_scene()
    sky = models.point_source(64, 0.05, 220.0, 0.01)
    o1 = simulate.observe_uv(sky, sc, jax.random.PRNGKey(7), clean=False)
    o2 = simulate.observe_uv(sky, sc, jax.random.PRNGKey(7), clean=False)
    o3 = simulate.observe_uv(sky, sc, jax.random.PRNGKey(8), clean=False)
    assert np.array_equal(o1.image, o2.image)  # reproducible with a key
    assert not np.allclose(o1.image, o3.image)
    cov = simulate.coverage(sc)
    pb = float(simulate.uvm.primary_beam((64, 64), 0.05, 220.0)[32, 32])
    resid = o1.extras["vis"].ravel() - 0.01 * pb  # noise alone (point source at the phase centre)
    s_i = cov.sigma_vis.ravel() / np.sqrt(2.0)
    chi2 = np.sum((resid.real / s_i) ** 2 + (resid.imag / s_i) ** 2)
    dof = 2 * resid.size
    assert abs(chi2 - dof) / np.sqrt(2 * dof) < 5.0  # chi^2 with 2N dof, 5 sigma


def test_image_noise_matches_prediction_many_realisations():
    # RMS of the dirty-image noise at the phase centre over many realisations = prediction
    sc = _small_uv_scene(weighting="briggs:0.5")
    cov = simulate.coverage(sc)
    u = jnp.asarray(cov.u)
    w = simulate._weights(cov, sc, 128, 0.05)
    pred = simulate.predict_rms(cov, w)
    s_i = jnp.asarray(cov.sigma_vis) / np.sqrt(2.0)
    wn = w / jnp.sum(w)

    def centre_pixel(key):  # dirty image at l = m = 0 is sum w Re(V) / sum w
        k1, _ = jax.random.split(key)
        return jnp.sum(wn * jax.random.normal(k1, u.shape) * s_i)

    vals = np.asarray(jax.vmap(centre_pixel)(jax.random.split(jax.random.PRNGKey(0), 4000)))
    chi2 = np.sum(vals**2) / pred**2
    assert abs(chi2 - vals.size) / np.sqrt(2 * vals.size) < 5.0
    # and the image-plane RMS of one realisation (many independent beams)
    o = simulate.observe_uv(models.point_source(64, 0.05, 220.0, 0.0), sc, jax.random.PRNGKey(3), clean=False)
    assert np.std(o.extras["noise_image"]) == pytest.approx(o.rms_jy_beam, rel=0.05)


def test_mrs_and_primary_beam():
    cov = simulate.coverage(Scene(array="C40-1"))
    assert 5.0 < cov.mrs_arcsec < 15.0  # compact configuration: MRS of order 10" at 220 GHz
    assert uvm.primary_beam_fwhm_arcsec(220.0) == pytest.approx(1.13 * 2.99792458e8 / 220e9 / 12 * 206264.806, rel=1e-6)


def test_bad_inputs():
    with pytest.raises(ValueError, match="time_s"):
        Scene(time_s=-1.0)
    with pytest.raises(ValueError, match="band 6"):
        Scene(freq_ghz=345.0, band=6)
    with pytest.raises(ValueError, match="unknown ALMA configuration"):
        Scene(array="C99-1")
    with pytest.raises(ValueError, match="below"):
        simulate.coverage(Scene(dec_deg=80.0))
    with pytest.raises(ValueError, match="too coarse"):
        simulate.observe_uv(models.point_source(32, 0.1, 220.0), Scene(array="C40-8", time_s=60), jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="square"):
        models.SkyModel(np.zeros((4, 5)), 0.01, 220.0)


def test_sign_convention_against_casa_measurement_set():
    # tests/data/casa/sign_convention.json: casatools simulator, 1 Jy point source at
    # (l, m) = (+1", +2"); CASA stores UVW = x(ANT1) - x(ANT2) with DATA = exp(+2 pi i (u l + v m)).
    # Our baseline b = x(ANT2) - x(ANT1) = -UVW with exp(-2 pi i (u l + v m)) gives the same DATA.
    import json
    import os

    ref = json.load(open(os.path.join(os.path.dirname(__file__), "data", "casa", "sign_convention.json")))
    assert ref["baseline"] == "x(ANTENNA1) - x(ANTENNA2)" and ref["sign"] == "exp(+2 pi i (u l + v m))"
    lam = 2.99792458e8 / 220e9
    uvw = -np.asarray(ref["uvw_m"]) / lam
    sky = models.point_source(512, 0.01, 220.0, 1.0, offset_pix=(200, -100))  # 2" North, 1" East
    vis = np.asarray(uvm.visibilities_dft(sky.image, uvw[:, 0], uvw[:, 1], 0.01 * ARCSEC))
    data = np.array([complex(*x) for x in ref["data_re_im"]])
    assert np.max(np.abs(vis - data)) < 1e-4  # CASA DATA is single precision


def test_against_casa_simobserve_end_to_end():
    # tests/data/casa/simobserve_c40-1.json: CASA simobserve run on our FITS model as written.
    import json
    import os

    from sgdisc.observe import noise, read_sky_model

    here = os.path.join(os.path.dirname(__file__), "data", "casa")
    ref = json.load(open(os.path.join(here, "simobserve_c40-1.json")))
    # 1. thermal noise: pooled std of noisy - noiseless (18 720 samples, 0.5 % precision) vs sigma
    s = ref["noise_std_jy"]
    pooled = np.sqrt(np.mean([s[k] ** 2 for k in ("re_xx", "im_xx", "re_yy", "im_yy")]))
    el = uvm.elevation_deg(arrays.ALMA_LATITUDE_DEG, -24.0, 0.0)
    assert pooled == pytest.approx(noise.sigma_visibility(220.0, 1.262, el, 10.0, 7.5), rel=0.02)
    # 2. uv tracks: ours (b = x2 - x1, of-date frame) vs CASA's -UVW (J2000 frame). CASA's uv plane
    # is rotated by the precession since J2000 (0.21 deg for 2014); lengths and shapes must agree.
    cfg = arrays.load_config("C40-1")
    rows = ref["rows"]
    tmid = np.mean(ref["times_unique_s"])
    ours = np.array([[x[0, 0] for x in uvm.uvw_tracks((cfg.enu_m[r["a2"]] - cfg.enu_m[r["a1"]])[None],
                                                      arrays.ALMA_LATITUDE_DEG, -24.0,
                                                      np.array([uvm.SIDEREAL_RATE * (r["time"] - tmid)]))]
                     for r in rows])
    casa = -np.array([r["uvw_m"] for r in rows])
    ang = np.angle((casa[:, 0] + 1j * casa[:, 1]) / (ours[:, 0] + 1j * ours[:, 1]))
    assert abs(np.degrees(np.median(ang))) < 0.3 and np.degrees(np.std(ang)) < 0.01
    rot = np.exp(1j * np.median(ang)) * (ours[:, 0] + 1j * ours[:, 1])
    L = np.linalg.norm(ours, axis=1)
    assert np.max(np.abs(rot - (casa[:, 0] + 1j * casa[:, 1])) / L) < 1e-3
    # 3. model visibilities (flux scale, primary beam, pixel convention) vs CASA's prediction
    sky = read_sky_model(os.path.join(here, "model64.fits"))
    lam = 2.99792458e8 / 220e9
    pb = uvm.primary_beam(sky.image.shape, sky.pixel_arcsec, 220.0)
    vis = np.asarray(uvm.visibilities_dft(sky.image * pb, casa[:, 0] / lam, casa[:, 1] / lam,
                                          sky.pixel_arcsec * ARCSEC))
    cv = np.array([complex(*r["vis_xx"]) for r in rows])
    assert np.max(np.abs(vis - cv)) < 5e-3 * sky.flux_jy
