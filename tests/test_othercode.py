"""sgdisc.fit on data that sgdisc did not make (tests/data/othercode/PROVENANCE): a Q = 2 disc whose
temperatures and image come from Hyperion (another Monte Carlo radiative-transfer code) and whose
visibilities come from CASA simobserve, read as CASA's own UVFITS export.

The full study (both heating cases, both presets, with and without the temperature nuisance) is
experiments/othercode_fit.py; here the small case C runs one fit."""

from __future__ import annotations

import json
import math
import pathlib

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)

from sgdisc import constants as const  # noqa: E402
from sgdisc import fit  # noqa: E402
from sgdisc.rt import Star  # noqa: E402

DATA = pathlib.Path(__file__).parent / "data" / "othercode"


def _case(case):
    d = DATA / f"case_{case}"
    if not (d / "vis.uvfits").exists():
        pytest.skip(f"othercode case {case} not packed")
    return d, json.loads((d / "truth.json").read_text())


def _problem(d, truth, free, preset="physical", n_sub=3):
    data = fit.read_vis_data(d / "vis.uvfits")
    st = truth["star"]
    star = Star(rstar_cm=st["radius_rsun"] * const.R_SUN, teff_k=st["teff_k"], mstar_g=st["mass_msun"] * const.M_SUN)
    r_max = 2.0 * truth["r_out_au"]
    model = fit.ThinDiscModel.for_data(data, r_out_max_au=r_max, distance_pc=truth["dpc"],
                                       mstar_msun=st["mass_msun"], preset=preset, star=star, n_sub=n_sub)
    half = 0.25 * model.grid.npix * model.grid.pixel_arcsec
    specs = {"r_out_au": {"hi": r_max}, "dx_arcsec": {"lo": -half, "hi": half}, "dy_arcsec": {"lo": -half, "hi": half}}
    init = {"log_mdot": math.log10(truth["mdot_msun_yr"]) - 0.3, "r_out_au": 0.8 * truth["r_out_au"],
            "incl_deg": 0.0, "pa_deg": 30.0}
    return fit.FitProblem(model, data, free=tuple(free), init=init, specs=specs), data


@pytest.mark.parametrize("case", ["A", "C", "D", "E", "F", "G", "H", "I", "J", "K"])
def test_casa_uvfits_of_the_hyperion_disc_reads_with_casa_noise(case):
    """The CASA export reads as sgdisc visibilities: the frequency and row count of truth.json,
    per-visibility sigma equal to CASA's SIGMA column (the radiometer noise of tsys-atm), and the
    zero-spacing amplitude within the resolved-out fraction of Hyperion's total flux."""
    d, truth = _case(case)
    data = fit.read_vis_data(d / "vis.uvfits")
    assert data.freq_ghz == pytest.approx(truth["freq_ghz"], rel=1e-6)
    assert data.u.size == truth["casa"]["n_rows"]
    # Stokes I sigma per part = sigma_pol / sqrt(2) for two polarisations of equal weight
    assert np.median(data.sigma) == pytest.approx(truth["casa"]["sigma_vis_jy"] / math.sqrt(2), rel=0.02)
    q = np.hypot(data.u, data.v)
    short = q < np.quantile(q, 0.02)
    amp0 = float(np.abs(np.mean(data.vis[short])))
    assert 0.3 * truth["hyperion"]["flux_jy"] < amp0 < 1.05 * truth["hyperion"]["flux_jy"]


@pytest.mark.extended  # end to end, run by .ci/run after the default suite (issue 13: default suite <= 6 min)
def test_fit_to_hyperion_casa_data_recovers_r_out_and_says_the_fit_is_poor():
    """The uv fit (physical preset, semi-analytic temperatures, m = 6 fixed, free log Mdot, R_out, PA,
    one start 0.3 dex and 20 % off) on case C: R_out within 10 % of the truth, and the goodness of
    fit flags the model as unable to explain the data (experiments/othercode_fit.py's 5-parameter,
    2-start fit of the same data measured R_out -4 %, chi^2/dof 1.30 for 31 200 data, z = 37):
    the temperature systematic (Hyperion's star-heated interior is
    colder than the semi-analytic model) biases log Mdot by -0.7 dex with a Laplace error of
    0.001 dex, and the fit must not pass that off as a good fit (docs/fit.md, "Data sgdisc did
    not make")."""
    d, truth = _case("C")
    # the disc centre is the phase centre (simobserve of a sky model centred on CRVAL): dx, dy fixed
    prob, data = _problem(d, truth, ("log_mdot", "r_out_au", "pa_deg"), n_sub=2)
    res = fit.fit(prob, m_values=(int(truth["m"]),), n_starts=1, key=jax.random.PRNGKey(0), max_steps=100)
    b = res.best
    assert abs(b.params["r_out_au"] / truth["r_out_au"] - 1.0) < 0.10
    assert not b.gof["acceptable"], b.gof
    assert b.gof["chi2_reduced"] > 1.05
    dlog = b.params["log_mdot"] - math.log10(truth["mdot_msun_yr"])
    # the bias is the temperature systematic's, far outside the Laplace error (coverage fails here)
    assert abs(dlog) > 10 * b.errors["log_mdot"]


@pytest.mark.parametrize("case, twin", [("D", "C"), ("F", "E")])
def test_hall2016_cases_are_their_twins_scene_with_the_hall2016_density(case, twin):
    """Cases D and F (the preset systematic's other direction) are cases C's and E's scene, heating
    and observation with the hall2016 preset's density: truth.json says hall2016 and matches the
    twin in every scene setting, and its CASA UVFITS reads at the observing frequency with the
    twin's row count."""
    d, truth = _case(case)
    _, tc = _case(twin)
    assert truth["preset"] == "hall2016" and tc["preset"] == "physical"
    for k in ("mdot_msun_yr", "r_out_au", "m", "dpc", "freq_ghz", "heating", "incl_deg", "star", "grid"):
        assert truth[k] == tc[k], k
    assert truth["casa"]["config"] == tc["casa"]["config"]
    data = fit.read_vis_data(d / "vis.uvfits")
    assert data.freq_ghz == pytest.approx(truth["freq_ghz"], rel=1e-6)
    assert data.u.size == truth["casa"]["n_rows"] == tc["casa"]["n_rows"]
    assert np.median(data.sigma) == pytest.approx(truth["casa"]["sigma_vis_jy"] / math.sqrt(2), rel=0.02)
    # another density than the twin's (the two presets' discs differ in dust mass by 11-15 %)
    assert abs(truth["dust"]["mass_msun"] / tc["dust"]["mass_msun"] - 1.0) > 0.05


@pytest.mark.parametrize("case, original", [("G", "F"), ("H", "E"), ("I", "D"), ("J", "A"), ("K", "C")])
def test_remade_cases_are_their_originals_disc_with_more_packets(case, original):
    """Cases G, H and I are F, E and D remade (session 15), J and K are A and C (session 16), with
    only Hyperion's sampling changed: the same truth, scene, grid, density (T(r, theta) on the same
    walls, the same dust mass) and CASA settings; at least 4x the packets per Lucy iteration (two iterations from the original's temperatures);
    and fewer unreached dusty cells. The remake's interior is warmer where the original left cells
    unreached, not everywhere: beyond 30 au the mass-weighted temperatures agree to 3 % and the
    midplane ones to 8 % (5 % for G, H, I, K; A's massive outer midplane was under-sampled too:
    J reads 1-7 % warmer there; docs/fit.md, "The data remade")."""
    d, truth = _case(case)
    _, t0 = _case(original)
    for k in ("mdot_msun_yr", "r_out_au", "m", "preset", "dpc", "freq_ghz", "heating", "incl_deg", "star", "grid",
              "spiral"):
        assert truth[k] == t0[k], k
    # the dust mass is summed again from the rebuilt density: the same to rounding (A, C: 3e-16)
    assert {k: v for k, v in truth["dust"].items() if k != "mass_msun"} == \
        {k: v for k, v in t0["dust"].items() if k != "mass_msun"}
    assert truth["dust"]["mass_msun"] == pytest.approx(t0["dust"]["mass_msun"], rel=1e-12)
    for k in ("config", "n_rows", "pwv_mm"):
        assert truth["casa"][k] == t0["casa"][k], k
    h, h0 = truth["hyperion"], t0["hyperion"]
    assert h["n_photons_per_iteration"] >= 4 * h0["n_photons_per_iteration"]
    assert h["initial_specific_energy"].startswith(f"case {original}'s")
    assert h["n_cells_with_dust"] == h0["n_cells_with_dust"]
    assert h["n_cells_unreached_filled"] < 0.6 * h0["n_cells_unreached_filled"]
    z, z0 = (np.load(DATA / f"case_{c}" / "temperature.npz") for c in (case, original))
    np.testing.assert_allclose(z["theta_walls"], z0["theta_walls"], rtol=0, atol=1e-12)  # A, C: rebuilt to 4e-16
    np.testing.assert_allclose(z["rho_dust_r_theta"], z0["rho_dust_r_theta"], rtol=1e-10)
    outer = z["r_au"] > 30.0
    np.testing.assert_allclose(z["t_mass_weighted_k"][outer], z0["t_mass_weighted_k"][outer], rtol=0.03)
    np.testing.assert_allclose(z["t_midplane_k"][outer], z0["t_midplane_k"][outer], rtol=0.08)


def test_the_plan_bounds_the_measured_monte_carlo_loop_and_refuses_before_fitting(tmp_path, capsys):
    """The fit's plan with the Monte Carlo loop (sgdisc.plan.plan_fit, mc_*): on every committed
    whole-command run of experiments/othercode_cli.py the planned peak (the full model's cells from
    fit_mc.loop_grid_cells at that run's scene, R_out at its upper bound) is at least the measured
    peak resident memory and within 2x of it (case C's runs peaked at 2.4-3.4 GiB on the same
    cells: the session-11 code and loops of 1-3 iterations the lower); and `sgdisc fit` on case C's CASA visibilities
    refuses a loop of 1e9 packets per iteration in one line naming fit.mc_packets, and a loop over
    a 2 GiB memory limit naming fit.temperature, before the thin fit starts."""
    import sys

    from sgdisc import cli, fit_mc, plan

    sys.path.insert(0, str(DATA.parents[2] / "experiments"))
    from othercode_cli import scene_toml
    from sgdisc.cli import fit as cli_fit

    rows = json.loads((DATA.parents[2] / "experiments" / "othercode_cli.json").read_text())
    cells = {}
    for r in rows:
        d, truth = _case(r["case"])
        cfgp = tmp_path / f"{r['case']}_{r['preset']}.toml"
        cfgp.write_text(scene_toml(truth, r["preset"], r["packets"], r["outer"], r["starts"], r["correction"],
                                   r.get("n_sub", 3)))
        cfg, opts = cli_fit.load_fit_config(cfgp)
        data = fit.read_vis_data(d / "vis.uvfits")
        prob = cli_fit.build_problem(cfg, opts, data)
        key = (r["case"], r["preset"])
        if key not in cells:
            cells[key] = fit_mc.loop_grid_cells(prob, int(truth["m"]))
        pl = plan.plan_fit(prob.model.grid.npix, prob.model.grid.n_sub, len(prob.free), prob.n_data,
                           plan.Limits(1e15, 1e15), mc_cells=cells[key], mc_packets=r["packets"], mc_outer=r["outer"])
        measured = r["peak_rss_gb"] * 2**30
        assert measured <= pl.peak_bytes <= 2.0 * measured, (key, r.get("n_sub"), measured / 2**30, pl.peak_bytes / 2**30)
    d, truth = _case("C")
    for extra, flags, key in (("mc_packets = 1000000000", [], "fit.mc_packets"),
                              ("mc_packets = 100000", ["--max-memory-gb", "2"], "fit.temperature")):
        cfgp = tmp_path / "refuse.toml"
        cfgp.write_text(scene_toml(truth, "physical", 100_000, 4, 2).replace("mc_packets = 100000", extra))
        rc = cli.main(["fit", "--uv", str(d / "vis.uvfits"), "--config", str(cfgp), "--out", str(tmp_path / "f"), *flags])
        err = capsys.readouterr().err
        assert rc == 2 and f"{key}: the mc_loop stage" in err, err
        assert not (tmp_path / "f").exists()



@pytest.mark.extended  # compiles one refit program (~1 min); run by .ci/run after the default suite
@pytest.mark.parametrize("case", ["C"])
def test_the_other_codes_own_image_as_the_loops_correction_fits_its_casa_data_at_the_truth(case):
    """The chain CASA -> UVFITS reader -> uv loss -> the loop's disc-frame correction, closed on data
    sgdisc did not make: with D made at the truth from Hyperion's own sky model (sky.fits turned into
    the disc frame, :func:`sgdisc.fit_mc.sky_image_as_full_image`), thin + D is Hyperion's image at
    the truth, so a refit started 0.1 dex and 10 % off must come back to the truth within the
    noise and fit the CASA visibilities (chi^2/dof ~ 1). A flipped axis, a wrong pixel centre, a flux
    or frequency error would show as a shift or a poor fit; sgdisc's own full model in its place
    leaves the fit 0.1-0.2 dex off with chi^2/dof 2-4 (experiments/othercode_discrepancy.py)."""
    import dataclasses

    import jax.numpy as jnp
    from astropy.io import fits as afits

    from sgdisc import fit_mc

    d, truth = _case(case)
    # the centre free: simobserve puts the even-sized sky model's centre about half a sky pixel
    # (0.0027") east and south of the phase centre (every case's whole-command fit: dx +0.002 to
    # +0.004", dy -0.001 to -0.004"), which at this S/N is chi^2/dof 1.3 if held at 0
    prob, _ = _problem(d, truth, ("log_mdot", "r_out_au", "dx_arcsec", "dy_arcsec"), preset=truth["preset"], n_sub=3)
    lm0, r0, m = math.log10(truth["mdot_msun_yr"]), float(truth["r_out_au"]), int(truth["m"])
    p = {**prob.init, "log_mdot": lm0, "r_out_au": r0, "pa_deg": 0.0, "dx_arcsec": 0.0, "dy_arcsec": 0.0}
    pk = {n: jnp.asarray(v, jnp.float64) for n, v in p.items()}
    sky = afits.getdata(d / "sky.fits")[0, 0]
    pix = abs(afits.getheader(d / "sky.fits")["CDELT2"]) * 3600.0
    full = fit_mc.sky_image_as_full_image(sky, pix, prob.model, pk)
    assert full.image.sum() == pytest.approx(float(sky.sum()), rel=0.01)  # the resampling keeps the flux
    corr = fit_mc.disc_frame_correction(prob.model, full, pk, m)
    model_k = dataclasses.replace(prob.model, sky_correction=corr)
    init = fit.inside_bounds({**p, "log_mdot": lm0 + 0.1, "r_out_au": 0.9 * r0}, prob.specs, prob.free, 1e-9)
    q = prob.with_model(model_k, init)
    res = fit.fit(q, m_values=(m,), n_starts=1, key=jax.random.PRNGKey(0), max_steps=100)
    b = res.best
    assert abs(b.params["log_mdot"] - lm0) < 0.01, b.params
    assert abs(b.params["r_out_au"] / r0 - 1.0) < 0.005, b.params
    assert abs(b.params["dx_arcsec"]) < pix and abs(b.params["dy_arcsec"]) < pix, b.params  # within a sky pixel
    assert b.gof["chi2_reduced"] < 1.1, b.gof
