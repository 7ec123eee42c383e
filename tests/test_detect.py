"""Detectability measures (sgdisc.detect): matched filter against analytic S/N, azimuthal average,
the arm-interarm check, the calibration fit."""

import dataclasses
import json
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sgdisc import detect
from sgdisc.observe import correlated_noise
from sgdisc.observe.beam import Beam, beam_covariance_pixels


def _sinusoid(n, kj, ki, amp=1.0):
    j, i = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return amp * np.cos(2 * np.pi * (kj * j + ki * i) / n)


def test_matched_filter_white_noise_analytic():
    # s = A cos(k.x) with an integer number of cycles: s^T s = A^2 N / 2, s^T C s = sigma^2 A^2 N / 2
    n, amp, sigma = 64, 0.3, 2.0
    s = _sinusoid(n, 3, 5, amp)
    snr = float(detect.matched_filter_snr(s, detect.white_noise_power((n, n), sigma)))
    assert snr == pytest.approx(amp * np.sqrt(n * n / 2) / sigma, rel=1e-12)


def test_matched_filter_beam_noise_analytic():
    # beam noise: P(k) = sigma^2 g(k)^2 / mean g^2, g = exp(-2 pi^2 k^T C k); for a beam of several
    # pixels mean g^2 -> int g^2 d^2k = 1 / (4 pi sqrt(det C)) (aliasing ~ exp(-pi^2 sigma_pix^2 ...))
    n, pix, amp, sigma = 128, 0.01, 1.0, 0.5
    beam = Beam(0.06, 0.04, 30.0)
    C = beam_covariance_pixels(beam, pix)
    kj, ki = 4, -7
    s = _sinusoid(n, kj, ki, amp)
    f = np.array([kj, ki]) / n
    g = np.exp(-2 * np.pi**2 * f @ C @ f)
    mean_g2 = 1.0 / (4 * np.pi * np.sqrt(np.linalg.det(C)) * n * n)  # per grid mode: the integral / N
    expected = amp * np.sqrt(n * n / 2) / (sigma * g / np.sqrt(mean_g2 * n * n))
    snr = float(detect.matched_filter_snr(s, detect.beam_noise_power((n, n), beam, pix, sigma)))
    assert snr == pytest.approx(expected, rel=1e-6)


def test_matched_filter_matches_monte_carlo_of_observe_noise():
    # the projection s^T n of the observe stage's own beam-correlated noise has variance s^T C s
    n, pix, rms = 64, 0.01, 1.0
    beam = Beam(0.05, 0.035, -20.0)
    rng = np.random.default_rng(1)
    s = np.asarray(detect.embed_centred(rng.normal(size=(32, 32)), n))  # an arbitrary template
    keys = jax.random.split(jax.random.PRNGKey(0), 800)
    noise = jax.vmap(lambda k: correlated_noise(k, (n, n), beam, pix, rms))(keys)
    proj = np.asarray(jnp.tensordot(noise, s, axes=((1, 2), (0, 1))))
    snr_mc = np.sum(s * s) / np.std(proj)
    snr = float(detect.matched_filter_snr(s, detect.beam_noise_power((n, n), beam, pix, rms)))
    assert snr == pytest.approx(snr_mc, rel=4 / np.sqrt(2 * 800))


def _axisym(n, pix, incl=0.0, pa=0.0, r0=0.15, w=0.05):
    g = detect.disc_geometry((n, n), pix, incl, pa)
    return np.exp(-0.5 * ((g.r - r0) / w) ** 2) + np.exp(-g.r / 0.1), g


def test_axisymmetric_image_gives_zero_face_on():
    n, pix = 96, 0.01
    img, g = _axisym(n, pix)
    assert g.exact
    d = np.asarray(detect.nonaxisymmetric(img, g))
    assert np.max(np.abs(d)) < 1e-12 * img.max()
    # an elliptical beam acting on it is not a spiral: the average is taken before the beam
    s = detect.spiral_signal(img, g, Beam(0.05, 0.03, 40.0), pix)
    assert float(jnp.max(jnp.abs(s))) < 1e-10
    assert float(detect.matched_filter_snr(s, detect.white_noise_power((n, n), 1.0))) < 1e-9


def test_axisymmetric_image_small_when_inclined():
    # inclined: bins of 0.5 pixel in deprojected radius; the residual is second order in the bin width
    n, pix = 128, 0.01
    img, g = _axisym(n, pix, incl=50.0, pa=30.0)
    assert not g.exact
    beam = Beam(0.05, 0.04, 10.0)
    P = detect.beam_noise_power((n, n), beam, pix, 1e-3)
    snr_axi = float(detect.matched_filter_snr(detect.spiral_signal(img, g, beam, pix), P))
    spiral = img * (1 + 0.1 * np.cos(4 * g.phi + 8 * np.log(g.r + 1e-3)))
    snr_sp = float(detect.matched_filter_snr(detect.spiral_signal(spiral, g, beam, pix), P))
    assert snr_sp > 100
    assert snr_axi < 0.02 * snr_sp


def test_snr_linear_and_differentiable_in_amplitude():
    n, pix = 64, 0.01
    img, g = _axisym(n, pix)
    beam = Beam(0.04, 0.04)
    P = detect.beam_noise_power((n, n), beam, pix, 1e-3)
    pattern = img * np.cos(5 * g.phi)

    def snr(a):
        return detect.matched_filter_snr(detect.spiral_signal(img + a * pattern, g, beam, pix), P)

    s1, s2 = float(snr(0.1)), float(snr(0.2))
    assert s2 == pytest.approx(2 * s1, rel=1e-10)
    assert float(jax.grad(snr)(0.1)) == pytest.approx(s1 / 0.1, rel=1e-8)


def _ring_pattern(n, pix, amp, m=6):
    g = detect.disc_geometry((n, n), pix)
    ring = (g.r > 0.1) & (g.r < 0.45)
    return np.where(ring, amp * np.cos(m * g.phi), 0.0), g


def test_arm_contrast_threshold():
    # I = a cos(m phi): with |cos| > 1/2 masks the contrast is 2 a sin(pi/3)/(pi/3) = 1.654 a
    n, pix, rms = 128, 0.01, 1.0
    beam = Beam(0.03, 0.03)
    tmpl, g = _ring_pattern(n, pix, 1.0)
    rings = detect.contrast_rings(tmpl, g, beam, r_max=0.4)
    c = detect.arm_contrast(tmpl, rings)
    inner = rings.valid & (rings.radii > 0.14) & (rings.radii < 0.41)
    assert np.nanmedian(c[inner]) == pytest.approx(2 * np.sin(np.pi / 3) / (np.pi / 3), rel=0.03)
    yes = detect.spiral_check(2.2 * tmpl, rings, rms)     # C = 3.6 sigma
    no = detect.spiral_check(1.6 * tmpl, rings, rms)      # C = 2.6 sigma
    assert yes["detected"] and yes["fraction"] > 0.5
    assert not no["detected"] and no["fraction"] == 0.0


def test_empirical_detection_rate_increases_with_snr():
    n, pix, rms = 96, 0.01, 1.0
    beam = Beam(0.04, 0.04)
    tmpl, g = _ring_pattern(n, pix, 1.0, m=5)
    s = np.asarray(detect.spiral_signal(tmpl, g, beam, pix))
    P = detect.beam_noise_power((n, n), beam, pix, rms)
    rings = detect.contrast_rings(s, g, beam, r_max=0.4)
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    noise = np.asarray(jax.vmap(lambda k: correlated_noise(k, (n, n), beam, pix, rms))(keys))
    c0 = np.nanmax(rings.template_contrast)
    rates = []
    for a in (1.5 / c0, 3.0 / c0, 6.0 / c0):
        rates.append(detect.spiral_check(a * s + noise, rings, rms)["detected"].mean())
    assert rates[0] < 0.3 and rates[2] > 0.9 and rates[0] <= rates[1] <= rates[2]


def test_calibration_fit_recovers_logistic_and_is_monotone():
    rng = np.random.default_rng(0)
    snr = np.geomspace(2, 200, 15)
    x0, w, n = np.log(20.0), 0.4, 400
    p_true = 1 / (1 + np.exp(-(np.log(snr) - x0) / w))
    k = rng.binomial(n, p_true)
    cal = detect.fit_calibration(snr, k / n, n)
    assert cal.snr50 == pytest.approx(20.0, rel=0.05)
    assert cal.width == pytest.approx(w, rel=0.15)
    p = np.asarray(cal.p)
    assert np.all(np.diff(p) >= 0) and p[0] == 0 and p[-1] == 1
    q = cal.probability(np.geomspace(0.1, 1e4, 300))
    assert np.all(np.diff(q) >= 0) and cal.probability(1e6) == 1.0 and cal.probability(1e-3) == 0.0


def test_stored_calibration_table_is_monotone():
    cal = detect.load_calibration()
    if cal is None:
        pytest.skip("no stored calibration (run experiments/detect_calibration.py)")
    p = np.asarray(cal.p)
    assert np.all(np.diff(p) >= 0) and np.all(np.diff(cal.snr) > 0)
    assert 0.0 <= p.min() and p.max() <= 1.0


def test_uv_calibration_is_its_own_table():
    # the uv-mode table (experiments/detect_calibration.py --mode uv): stored, monotone, p from 0 to 1,
    # consistent with its logistic parameters, and made in uv mode (not the beam fallback)
    assert detect.CALIBRATION_FILES["uv"].exists(), "run experiments/detect_calibration.py --mode uv"
    cal = detect.load_calibration(mode="uv")
    p, snr = np.asarray(cal.p), np.asarray(cal.snr)
    assert np.all(np.diff(p) >= 0) and np.all(np.diff(snr) > 0)
    assert p[0] == 0.0 and p[-1] == 1.0
    assert cal.probability(cal.snr50) == pytest.approx(0.5, abs=1e-3)
    assert "uv mode" in cal.source and "beam-mode calibration used" not in cal.source
    assert detect.load_calibration().source != cal.source  # mode="beam" (default) reads the other file
    s = np.array([0.5, 1.0, 2.0]) * cal.snr50
    assert np.array_equal(detect.detection_probability(s, mode="uv"), cal.probability(s))


def test_uv_calibration_falls_back_to_beam_with_a_note(monkeypatch, tmp_path):
    beam = detect.load_calibration(mode="beam")
    if beam is None:
        pytest.skip("no stored beam calibration")
    monkeypatch.setitem(detect.CALIBRATION_FILES, "uv", tmp_path / "absent.json")
    cal = detect.load_calibration(mode="uv")
    assert (cal.snr50, cal.p) == (beam.snr50, beam.p)
    assert cal.source.startswith("beam-mode calibration used for a uv-mode observation")


def test_calibration_rejects_unknown_mode():
    with pytest.raises(ValueError, match="mode"):
        detect.load_calibration(mode="interferometer")
    with pytest.raises(ValueError, match="mode"):
        detect.detection_probability(10.0, mode="auto")


def test_per_band_calibration_uses_the_nearest_band(tmp_path):
    """Two bands whose transitions differ (as 220 vs 680 GHz do in uv mode): probability(snr, f)
    reads the table of the nearest band in ln f, broadcasts over arrays, survives a JSON round trip,
    and without a frequency gives the pooled table."""
    lo = detect.fit_calibration([10, 20, 40], [0.0, 0.5, 1.0], 100)
    hi = detect.fit_calibration([25, 50, 100], [0.0, 0.5, 1.0], 100)
    pooled = detect.fit_calibration([10, 20, 40, 25, 50, 100], [0.0, 0.5, 1.0, 0.0, 0.5, 1.0], 100, source="t")
    cal = dataclasses.replace(pooled, bands=((220.0, lo), (680.0, hi)))
    assert cal.probability(20.0, 230.0) == pytest.approx(0.5, abs=0.01)
    assert cal.probability(50.0, 600.0) == pytest.approx(0.5, abs=0.01)
    assert cal.probability(20.0, 600.0) < 0.01 and cal.probability(50.0, 230.0) > 0.99
    assert cal.band_for(386.0) == 220.0 and cal.band_for(387.0) == 680.0  # sqrt(220 x 680) = 386.8
    p = cal.probability(np.array([20.0, 50.0]), np.array([220.0, 680.0]))
    np.testing.assert_allclose(p, [0.5, 0.5], atol=0.01)
    assert cal.probability(30.0) == pooled.probability(30.0)
    with pytest.raises(ValueError, match="freq_ghz"):
        cal.probability(20.0, -1.0)
    path = tmp_path / "cal.json"
    path.write_text(json.dumps(cal.to_json()))
    back = detect.load_calibration(path)
    assert [b[0] for b in back.bands] == [220.0, 680.0]
    assert back.probability(20.0, 220.0) == cal.probability(20.0, 220.0)


def test_stored_uv_calibration_has_both_paper_bands():
    cal = detect.load_calibration(mode="uv")
    assert [b[0] for b in cal.bands] == [220.0, 680.0]
    for _, b in cal.bands:
        assert np.all(np.diff(b.p) >= 0) and b.p[0] == 0.0 and b.p[-1] == 1.0


def test_axisymmetric_detection_flux():
    n, pix = 64, 0.01
    beam = Beam(0.05, 0.05)
    from sgdisc.observe import convolve_beam
    from sgdisc.observe.beam import beam_area_pixels

    sky = np.zeros((n, n))
    sky[20:40, 25:35] = 1e-3  # 0.2 Jy in Jy/pixel
    img = np.asarray(convolve_beam(sky, beam, pix))
    out = detect.axisymmetric_detection(img, 1e-4, beam_area_pixels(beam, pix))
    assert out["flux_image_jy"] == pytest.approx(0.2, rel=1e-3)
    assert out["peak_snr"] == pytest.approx(img.max() / 1e-4)


def test_geometry_rejects_bad_inclination():
    with pytest.raises(ValueError, match="incl_deg"):
        detect.disc_geometry((8, 8), 0.1, incl_deg=95.0)
