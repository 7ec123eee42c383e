"""The blind search's surrogate on the map path (detect.blind_probability, detect_map's p_detect_blind;
docs/detect.md, "The maps' blind-search surrogate")."""

import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import detect
from sgdisc import detect_map as dm
from sgdisc import detect_scan
from sgdisc.disc import solve_disc_cgs

CAL_B = detect.load_calibration(mode="blind")


def test_resolution_radius_is_nine_beams_for_the_maps_spiral():
    # r_res = 2 FWHM m / (2 pi sin atan b): 2 * 10 / (2 pi * 0.38 / sqrt(1 + 0.38^2)) = 8.96 FWHM (docs/detect.md)
    assert detect.blind_resolution_radius(1.0) == pytest.approx(20.0 / (2 * np.pi * 0.38 / np.hypot(1.0, 0.38)),
                                                                rel=1e-12)
    assert 8.9 < detect.blind_resolution_radius(1.0) < 9.0
    # the gate uses its arguments' beam and distance: a 100 au disc with FWHM 0.054" (220 GHz map beam)
    # is resolvable at 50 pc (2.0" > 0.48") and not at 140 pc for a beam 2x wider (0.71" < 0.97")
    assert detect.blind_resolvable(100.0, 50.0, 0.054)
    assert not detect.blind_resolvable(100.0, 140.0, 0.108)
    with pytest.raises(ValueError, match="distance_pc"):
        detect.blind_resolvable(100.0, 0.0, 0.054)


def test_gate_zero_inside_and_table_outside():
    assert CAL_B is not None and dict(CAL_B.resolution_gate)["m"] == 10.0
    fwhm, d = 0.0544, 140.0  # the 220 GHz map beam: r_res = 0.487" = 68 au at 140 pc
    r_res_au = detect.blind_resolution_radius(fwhm) * d
    snr = np.array([3.0, 6.0, 10.0, 30.0])
    small = detect.blind_probability(snr, 220.0, 0.9 * r_res_au, d, fwhm)
    large = detect.blind_probability(snr, 220.0, 1.1 * r_res_au, d, fwhm)
    assert np.all(small == 0.0)
    np.testing.assert_array_equal(large, CAL_B.probability(snr, 220.0))
    assert large[-1] > 0.99 and large[0] < 0.05  # the table spans its transition between S/N 3 and 30
    assert np.isnan(detect.blind_probability(np.nan, 220.0, 200.0, d, fwhm))


@pytest.mark.parametrize("freq", [220.0, 680.0])
def test_monotone_in_snr_and_half_at_the_fitted_snr50(freq):
    snr = np.geomspace(1.0, 100.0, 400)
    p = detect.blind_probability(snr, freq, 200.0, 140.0, 0.02)
    assert np.all(np.diff(p) >= 0.0)
    assert p[0] == 0.0 and p[-1] == 1.0
    # the stored per-band fit (docs/detect.md: S/N_50 = 6.34 at 220 GHz, 5.67 at 680 GHz)
    s50 = dict(CAL_B.bands)[freq].snr50
    assert s50 == pytest.approx({220.0: 6.34, 680.0: 5.67}[freq], abs=0.01)
    assert detect.blind_probability(s50, freq, 200.0, 140.0, 0.02) == pytest.approx(0.5, abs=0.02)


def test_p_detect_blind_in_the_detect_set_and_in_detect_batch():
    assert "p_detect_blind" in dm.QUANTITIES
    assert "p_detect_blind" in [q.name for q in detect_scan.DETECT_SET.quantities]
    # a tiny scene (345 GHz, C40-3 10 min, 50 pc) with an m = 4 spiral: r_res = 3.6 FWHM; a flat table
    # p = 0.7 isolates the gate, which must use this scene's beam and distance. (The scene and batch
    # size of test_detect_map.py's flags test: in one session the compiled program is reused.)
    sc = dm.make_map_scene(345.0, 50.0, 100.0, array="C40-3", time_s=600.0)
    fwhm = float(np.sqrt(sc.beam.bmaj * sc.beam.bmin))
    r_res_au = detect.blind_resolution_radius(fwhm, m=4.0) * 50.0
    assert 30.0 < r_res_au < 100.0 and r_res_au * 140.0 / 50.0 > 100.0  # gated at 140 pc, resolved at 50 pc
    flat = detect.Calibration(snr50=1.0, width=1.0, snr=(1e-6, 1e6), p=(0.7, 0.7))
    b = np.atleast_1d
    prof = solve_disc_cgs(b([1e-7, 1e-7, 3e-7]) * const.MSUN_PER_YR, b([const.M_SUN] * 3), b([0.0] * 3),
                          b([0.01] * 3), b([const.AU] * 3), np.array([30.0, 100.0, 100.0]) * const.AU)
    r = dm.detect_batch(sc, None, None, profile=prof, m=4, arm_check=False, calibration_blind=flat)
    assert np.all(r["snr_spiral"] > 0) and np.all(r["r_edge_au"] > 0.9 * np.array([30.0, 100.0, 45.0]))
    assert r["r_edge_au"][0] < r_res_au < r["r_edge_au"][1]
    np.testing.assert_array_equal(r["p_detect_blind"][:2], [0.0, 0.7])
    np.testing.assert_array_equal(r["p_detect_blind"][2], 0.7 if r["r_edge_au"][2] >= r_res_au else 0.0)
    # with the stored table: the same S/N through detect.blind_probability
    r2 = dm.detect_batch(sc, None, None, profile=prof, m=4, arm_check=False)
    np.testing.assert_allclose(r2["p_detect_blind"], detect.blind_probability(
        r2["snr_spiral"], 345.0, r2["r_edge_au"], 50.0, fwhm, m=4.0), rtol=0, atol=0)


def test_pipeline_run_points_get_the_surrogate_of_their_own_observation():
    # scan points that go through pipeline.run: the observation's beam and distance, beam mode only
    pts = {"freq_ghz": np.array([220.0]), "distance_pc": np.array([50.0]), "m": np.array([10])}
    o = {"mode": "beam", "snr_spiral": 8.0, "beam_arcsec": [0.06, 0.05]}
    s = {"disc": {"r_edge_au": 100.0}}
    want = detect.blind_probability(8.0, 220.0, 100.0, 50.0, np.sqrt(0.06 * 0.05))
    assert 0.5 < want < 1.0
    cal_b = detect.load_calibration(mode="blind")
    assert detect_scan._blind_surrogate(o, s, pts, 0, cal_b) == pytest.approx(float(want), rel=1e-12)
    # the same disc at 140 pc with a beam 3x wider is unresolvable: 0.71" < r_res = 1.5"
    assert detect_scan._blind_surrogate({**o, "beam_arcsec": [0.18, 0.15]}, s,
                                        {**pts, "distance_pc": np.array([140.0])}, 0, cal_b) == 0.0
    assert np.isnan(detect_scan._blind_surrogate({**o, "mode": "uv"}, s, pts, 0, cal_b))
