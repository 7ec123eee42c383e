"""Radiometer noise, atmosphere table, image-noise and beam predictions vs CASA's numbers."""

import json
import os

import numpy as np
import pytest

import sgdisc  # noqa: F401  (x64)
from sgdisc.observe import atmosphere as atm
from sgdisc.observe import noise
from sgdisc.observe.scene import Scene
from sgdisc.observe import simulate

HERE = os.path.dirname(__file__)
REF = json.load(open(os.path.join(HERE, "data", "casa", "casa_reference.json")))
ATM_CHECK = json.load(open(os.path.join(HERE, "data", "casa", "atm_checkpoints.json")))


def test_antenna_efficiency_matches_casa():
    # README: eta_a = 0.6461 at 220 GHz, 0.4100 at 680 GHz (4 digits given)
    assert noise.antenna_efficiency(220.0) == pytest.approx(REF["eta_a"]["220"], abs=1e-4)
    assert noise.antenna_efficiency(680.0) == pytest.approx(REF["eta_a"]["680"], abs=1e-4)


@pytest.mark.parametrize("chk", ATM_CHECK["checks"], ids=lambda c: f"{c['freq_ghz']}-{c['pwv_mm']}-{c['elevation_deg']}")
def test_atm_table_interpolation_matches_direct_atm(chk):
    # Points on the 0.5 GHz frequency grid (band centres): only PWV / air-mass interpolation,
    # in ln(300 K - T_ebb) which is nearly linear in both: 0.2 %. Off-grid frequencies
    # (random points in the ALMA windows, some in steep line wings such as 437.6 GHz next to
    # the 439 GHz water line): tau0 from the 0.05 GHz opacity grid within 1 %, T_ebb with the
    # line-wing correction within 2.5 %.
    on_grid = abs(chk["freq_ghz"] * 2 - round(chk["freq_ghz"] * 2)) < 1e-9
    tau = atm.zenith_opacity(chk["freq_ghz"], chk["pwv_mm"])
    assert tau == pytest.approx(chk["tau0"], rel=1e-6 if on_grid else 1e-2)
    tsky = atm.sky_tebb(chk["freq_ghz"], chk["pwv_mm"], chk["airmass"])
    assert tsky == pytest.approx(chk["tebb_sky_K"], rel=2e-3 if on_grid else 2.5e-2)


def test_tsys_and_sigma_vis_at_220ghz():
    p = REF["point_220"]
    X = 1.0 / np.sin(np.radians(p["elevation_deg"]))
    assert atm.zenith_opacity(p["freq_ghz"], p["pwv_mm"]) == pytest.approx(p["tau0"], abs=1e-4)
    assert atm.tebb_with_spillover(p["freq_ghz"], p["pwv_mm"], X) == pytest.approx(p["tebb_spill_k"], abs=0.1)
    assert noise.system_temperature(p["freq_ghz"], p["pwv_mm"], p["elevation_deg"]) == pytest.approx(p["tsys_k"], abs=0.1)
    s = noise.sigma_visibility(p["freq_ghz"], p["pwv_mm"], p["elevation_deg"], p["integration_s"], p["bandwidth_ghz"])
    # target 2 %; the README quotes 3 digits, so agreement must be within its rounding (0.1 %)
    assert s == pytest.approx(p["sigma_vis_jy"], rel=1e-3)


def test_rayleigh_jeans_form_agrees():
    # README's T_sys = e^{tau X}[J(T_ebb) + T_rx] vs CASA's occupation-number form (< 0.2 %)
    f, pwv, el = 220.0, 1.262, 89.0
    X = 1 / np.sin(np.radians(el))
    te = atm.tebb_with_spillover(f, pwv, X)
    hk = 6.62607015e-27 * f * 1e9 / 1.380649e-16
    rj = np.exp(atm.zenith_opacity(f, pwv) * X) * (hk / np.expm1(hk / te) + 50.0)
    assert noise.system_temperature(f, pwv, el) == pytest.approx(rj, rel=2e-3)


def test_natural_rms_formula():
    s = 9.5e-3
    assert noise.natural_image_rms(s, 780, 360) == pytest.approx(s / np.sqrt(2 * 780 * 360))
    w = np.ones(780 * 360)
    assert noise.weighted_image_rms(w, s) == pytest.approx(noise.natural_image_rms(s, 780, 360))


@pytest.fixture(scope="module")
def predictions():
    out = {}
    for run in REF["runs"]:
        sc = Scene(array=run["array"], freq_ghz=run["freq_ghz"], pwv_mm=run["pwv_mm"], time_s=run["time_s"],
                   dec_deg=run["dec_deg"], weighting=run["weighting"])
        cov = simulate.coverage(sc)
        w = simulate._weights(cov, sc, 1024, 0.005)  # CASA: tclean 1024^2 x 0.005"
        out[(run["time_s"], run["weighting"])] = (cov, simulate.predict_rms(cov, w),
                                                  simulate.predict_beam(cov, w, 0.005))
    return out


@pytest.mark.parametrize("run", REF["runs"], ids=lambda r: f"{r['time_s']}s-{r['weighting']}")
def test_against_casa_table(run, predictions):
    cov, rms, beam = predictions[(run["time_s"], run["weighting"])]
    assert cov.sigma_vis_rms == pytest.approx(run["sigma_vis_jy"], rel=0.02)  # issue target 2 %
    assert rms == pytest.approx(run["rms_jy_beam"], rel=0.10)  # issue target 10 %
    assert beam.bmaj == pytest.approx(run["bmaj"], rel=0.10)  # issue target 10 %
    assert beam.bmin == pytest.approx(run["bmin"], rel=0.10)
    assert abs(beam.bpa - run["bpa"]) < 5.0
    if run["weighting"] == "natural":
        # natural weighting: the closed form sigma / sqrt(2 N_bl N_int)
        n_int = int(run["time_s"] / 10)
        assert rms == pytest.approx(noise.natural_image_rms(cov.sigma_vis_rms, 780, n_int), rel=1e-3)


def test_elevations_match_casa_track():
    for t, (lo, mid, hi) in REF["elevations_deg"].items():
        cov = simulate.coverage(Scene(time_s=float(t)))
        assert cov.elevation_deg[0] == pytest.approx(lo, abs=0.6)
        assert cov.elevation_deg.max() == pytest.approx(mid, abs=0.6)
        assert cov.elevation_deg[-1] == pytest.approx(hi, abs=0.6)


def test_thesis_table_1():
    # Hall et al. 2016: beam 0.053" x 0.048", RMS 18-21 uJy/beam; Briggs 0, CASA 4.x T_rx (55 K)
    th = REF["thesis"]
    sc = Scene(weighting="briggs:0", trx="casa4")
    cov = simulate.coverage(sc)
    w = simulate._weights(cov, sc, 1024, 0.005)
    rms = simulate.predict_rms(cov, w)
    beam = simulate.predict_beam(cov, w, 0.005)
    lo, hi = th["rms_jy_beam_range"]
    assert 0.75 * lo <= rms <= 1.25 * hi
    assert beam.bmaj == pytest.approx(th["bmaj"], rel=0.25)
    assert beam.bmin == pytest.approx(th["bmin"], rel=0.25)


def test_band_and_trx_validation():
    assert noise.casa_band(220.0) == 6 and noise.casa_band(680.0) == 9 and noise.casa_band(345.0) == 7
    assert noise.receiver_temperature(220.0, "casa4") == 55.0
    assert noise.receiver_temperature(460.0) == 135.0
    with pytest.raises(ValueError, match="band 6"):
        noise.check_named_band(6, 300.0)
    with pytest.raises(ValueError, match="freq_ghz"):
        noise.casa_band(1200.0)
    with pytest.raises(ValueError, match="trx"):
        noise.receiver_temperature(220.0, "bogus")
    with pytest.raises(ValueError, match="freq_ghz"):
        atm.zenith_opacity(60.0, 1.0)  # below the table
    with pytest.raises(ValueError, match="integration"):
        noise.sigma_visibility(220.0, 1.0, 80.0, -10.0, 7.5)


@pytest.mark.parametrize("band", [6, 7, 8, 9])
def test_paper_bands_tsys_from_direct_atm(band):
    # Hall et al. 2016 bands: T_sys from the table equals T_sys built from the direct ATM values
    # (checkpoints) with the same CASA formula, to 0.2 %.
    f, pwv = {6: (220.0, 2.784), 7: (345.0, 1.262), 8: (460.0, 1.262), 9: (680.0, 0.472)}[band]
    chk = next(c for c in ATM_CHECK["checks"] if c["freq_ghz"] == f and c["pwv_mm"] == pwv
               and c["elevation_deg"] == 89.0)
    occ = atm.planck_occupation
    n_ebb = atm.ETA_SPILL * occ(chk["tebb_sky_K"], f) + (1 - atm.ETA_SPILL) * occ(atm.T_GROUND, f)
    r = occ(atm.T_CMB, f) + np.exp(chk["tau0"] * chk["airmass"]) * (n_ebb + occ(noise.receiver_temperature(f), f))
    tsys_direct = atm.brightness_temperature(r, f)
    assert noise.system_temperature(f, pwv, 89.0) == pytest.approx(tsys_direct, rel=2e-3)
    sc = Scene.paper_band(band)
    assert sc.freq_ghz == f and sc.pwv_mm == pwv
    assert noise.sigma_visibility(f, pwv, 89.0, 10.0, 7.5) > 0
