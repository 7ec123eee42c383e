"""Issue 14: every input ends in seconds with a result or one clear line.

Frequencies inside ALMA's bands, duplicate frequencies, the paper's PWV by band, physical ranges,
discs without a solution (solve_disc, `sgdisc disc` / `max-mdot`), the plan's refusals, the CLI's
error convention (one line, exit 2, --json) and atomic run directories."""

import json
import pathlib

import numpy as np
import pytest

import sgdisc
from sgdisc import cli, pipeline, plan
from sgdisc.disc import solution_report
from sgdisc.observe import noise


def _err(doc):
    with pytest.raises(ValueError) as e:
        pipeline.validate_config(doc)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


# ------------------------------------------------------------------------------ frequencies
@pytest.mark.parametrize("f, lo_band, hi_band", [(550.0, 8, 9), (750.0, 9, 10), (120.0, 3, 4), (60.0, 1, 2),
                                                 (380.0, 7, 8)])
def test_frequency_between_alma_bands_is_refused(f, lo_band, hi_band):
    msg = _err({"scene": {"freq_ghz": [f]}})
    assert msg.startswith("scene.freq_ghz[0]:") and f"band {lo_band} " in msg and f"band {hi_band} " in msg
    assert "allow_any_frequency" in msg


def test_band_edges_from_the_alma_table():
    for b, (lo, hi) in noise.ALMA_BANDS_GHZ.items():
        assert noise.alma_band(lo) is not None and noise.alma_band(hi) is not None
    assert noise.alma_band(500.1) is None and noise.alma_band(601.9) is None and noise.alma_band(100.0) == 3
    with pytest.raises(ValueError, match="between ALMA band 8"):
        noise.receiver_temperature(550.0)  # the CASA table has no receiver there
    assert noise.receiver_temperature(550.0, 300.0) == 300.0  # a user's receiver temperature is taken


def test_any_frequency_needs_a_receiver_temperature_and_a_transparent_sky():
    msg = _err({"scene": {"freq_ghz": [550.0], "allow_any_frequency": True}})
    assert msg.startswith("scene.allow_any_frequency:") and "trx" in msg
    # 550 GHz sits in the 557 GHz water line: tau0 = 88 at 1.262 mm, T_sys would be ~1e46 K (the RMS 2e34 Jy/beam
    # of issue 14); refused before any work
    msg = _err({"scene": {"freq_ghz": [550.0], "allow_any_frequency": True, "trx": 300.0}})
    assert msg.startswith("scene.freq_ghz:") and "opaque" in msg
    cfg = pipeline.validate_config({"scene": {"freq_ghz": [600.0], "allow_any_frequency": True, "trx": 300.0}})
    assert cfg["scene"]["trx"] == 300.0 and pipeline._scene(cfg, 600.0).trx == 300.0


@pytest.mark.parametrize("freqs", [[220.0, 220.0], [220.0, 220.0001], [680.0, 220.0, 220.5]])
def test_duplicate_frequencies_refused(freqs):
    msg = _err({"scene": {"freq_ghz": freqs}})
    assert msg.startswith("scene.freq_ghz:") and "same observation" in msg


def test_paper_pwv_by_band_not_by_exact_float():
    # Hall et al. 2016: 2.784 mm in band 6 (220 GHz), 1.262 in bands 7/8, 0.472 in band 9 (680 GHz)
    assert pipeline.pwv_for(220.0, "paper") == 2.784 and pipeline.pwv_for(230.0, "paper") == 2.784
    assert pipeline.pwv_for(220.0001, "paper") == 2.784 and pipeline.pwv_for(650.0, "paper") == 0.472
    assert pipeline.pwv_for(345.0, "paper") == pipeline.pwv_for(460.0, "paper") == 1.262
    assert pipeline.pwv_for(100.0, "paper") == pipeline.DEFAULT_PWV_MM


# ------------------------------------------------------------------------------ ranges
@pytest.mark.parametrize("doc, key", [
    ({"scene": {"time_s": 1e12}}, "scene.time_s"),          # issue 14: 745 GiB of hour angles
    ({"scene": {"distance_pc": 1e-6}}, "scene.distance_pc"),  # 117 GiB of pixels
    ({"disc": {"mdot_msun_yr": 1e3}}, "disc.mdot_msun_yr"),  # minutes
    ({"disc": {"t_irr_k": 1e6}}, "disc.t_irr_k"),
    ({"rt": {"n_photons": 10**12}}, "rt.n_photons"),
    ({"star": {"mass_msun": 1e6}}, "star.mass_msun"),
    ({"spiral": {"m": 10**6}}, "spiral.m"),
    ({"scene": {"pa_deg": 1e300}}, "scene.pa_deg"),
    ({"seed": 2**70}, "seed"),
    ({"scene": {"dec_deg": 60.0}}, "scene.dec_deg"),       # never above 19.5 deg at ALMA
    ({"scene": {"trx": "casa99"}}, "scene.trx"),
])
def test_every_key_has_a_physical_range(doc, key):
    assert _err(doc).startswith(key + ":")


# ------------------------------------------------------------------------------ no solution
def test_solution_report_flags_none_and_partial():
    none = solution_report(sgdisc.solve_disc(1e-10, 100.0, mstar=2.0, preset="hall2016"))
    assert none.status == "none" and none.n_no_root == none.n_radii == 256 and none.message.startswith("no solution")
    part = solution_report(sgdisc.solve_disc(1e10, 100.0))
    assert part.status == "partial" and part.n_no_root == 209 and len(part.no_root_ranges_au) == 1
    lo, hi = part.no_root_ranges_au[0]
    assert lo == pytest.approx(1.0) and 40 < hi < 45
    ok = solution_report(sgdisc.solve_disc(1e-7, 100.0))
    assert ok.ok and ok.n_no_root == 0
    assert bool(sgdisc.disc.has_solution(sgdisc.solve_disc(1e-7, 100.0)))
    assert not bool(sgdisc.disc.has_solution(sgdisc.solve_disc(1e-10, 100.0, mstar=2.0, preset="hall2016")))


def test_disc_cli_no_solution_exits_2_with_the_reason(capsys):
    rc = cli.main(["disc", "--mdot", "1e-10", "--r-out", "100", "--mstar", "2", "--preset", "hall2016"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == "" and err.count("\n") == 1 and "no solution" in err and "--mdot" in err
    rc = cli.main(["disc", "--mdot", "1e10", "--r-out", "100", "--json"])
    out, err = capsys.readouterr()
    assert rc == 2 and json.loads(out) == {"error": err.split("error: ", 1)[1].strip(), "key": "--mdot"}
    assert "209 of 256 radii" in err
    assert cli.main(["disc", "--mdot", "1e10", "--r-out", "100", "--allow-partial"]) == 0
    assert "WARNING: partial solution" in capsys.readouterr().out


def test_disc_cli_n_radii_bounded(capsys):
    assert cli.main(["disc", "--mdot", "1e-7", "--r-out", "100", "--n-radii", "100000000"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--n-radii" in err


def test_max_mdot_without_an_answer_exits_2(capsys):
    # a 3 au disc at T_irr = 1000 K does not fragment at any Mdot up to 1e-2 Msun/yr
    rc = cli.main(["max-mdot", "--r-out", "3", "--t-irr", "1000"])
    err = capsys.readouterr().err
    assert rc == 2 and "no Mdot_max" in err and "does not fragment" in err


# ------------------------------------------------------------------------------ CLI convention
def test_usage_errors_are_one_line_and_json(capsys):
    assert cli.main(["run", "--seed", "x"]) == 2
    out, err = capsys.readouterr()
    assert err.count("\n") == 1 and "--seed" in err and "usage" not in err
    assert cli.main(["run", "missing.toml", "--json"]) == 2
    out, err = capsys.readouterr()
    assert json.loads(out) == {"error": "config: file 'missing.toml' not found", "key": "config"}


# ------------------------------------------------------------------------------ plan
def test_plan_refuses_with_the_key_the_estimate_and_the_limit():
    big = plan.Limits(max_bytes=1e15, max_time_s=1e12)
    cfg = pipeline.validate_config({"scene": {"distance_pc": 1.0, "freq_ghz": [220.0]}})
    p = plan.plan_run(cfg, big)
    assert p.peak_bytes > 100 * 2**30  # npix ~ 1e5: ~10^3 GiB of sub-pixels
    with pytest.raises(ValueError) as e:
        plan.check_plan(plan.Plan(p.stages, plan.Limits(8 * 2**30, 1e9, "test limit")))
    msg = str(e.value)
    assert msg.startswith("scene.distance_pc:") and "GiB" in msg and "8 GiB" in msg and "test limit" in msg
    mc = pipeline.validate_config({"rt": {"temperature": "mcrt-2d", "n_photons": 10**9}, "scene": {"freq_ghz": [220.0]}})
    with pytest.raises(ValueError, match=r"^rt\.n_photons: .* time limit"):
        plan.plan_run(mc, plan.Limits(1e15, 6 * 3600.0))
    with pytest.raises(ValueError, match=r"^--n-radii:"):
        plan.plan_disc_cli(1, 10**9, plan.Limits(2**30, 1e9))
    with pytest.raises(ValueError, match=r"^fit\.n_sub: .*1024\^2"):  # issue 14: a 1024^2 fit grew to 17 GB
        plan.plan_fit(1024, 3, 6, 1024**2, plan.Limits(8 * 2**30, 1e9))
    # the Monte Carlo loop: 5e6 cells need 3 GB + 22 GB; 1e9 packets x 4 iterations ~7 days
    with pytest.raises(ValueError, match=r"^fit\.temperature: the mc_loop stage .*5e\+06-cell"):
        plan.plan_fit(30, 3, 5, 31200, plan.Limits(16 * 2**30, 1e9), mc_cells=5_000_000, mc_packets=100_000, mc_outer=4)
    with pytest.raises(ValueError, match=r"^fit\.mc_packets: the mc_loop stage would take"):
        plan.plan_fit(30, 3, 5, 31200, plan.Limits(16 * 2**30, 6 * 3600), mc_cells=300_000, mc_packets=10**9,
                      mc_outer=4)
    with pytest.raises(ValueError, match=r"^fit\.n_sub: "):  # the thin fit alone over: its key, not the loop's
        plan.plan_fit(1024, 3, 6, 1024**2, plan.Limits(8 * 2**30, 1e9), mc_cells=300_000, mc_packets=100_000, mc_outer=4)
    ok = plan.plan_fit(30, 3, 5, 31200, plan.Limits(16 * 2**30, 6 * 3600), mc_cells=300_000, mc_packets=100_000,
                       mc_outer=4)
    assert ok.stages[1].name == "mc_loop" and ok.peak_bytes > plan.BYTES_MC_LOOP
    with pytest.raises(ValueError, match=r"^axes: .*3e\+10 points"):  # the 3 x 1e5 x 1e5 scan grid
        plan.plan_scan_grid(3 * 10**10, 3, 8, 64, plan.Limits(16 * 2**30, 1e9))


def test_dry_run_prints_the_plan_and_writes_nothing(tmp_path, capsys):
    cfgp = tmp_path / "s.toml"
    cfgp.write_text('[disc]\nmdot_msun_yr = 1e-7\nr_out_au = 30.0\n[scene]\nfreq_ghz = [345.0]\n'
                    'array = "C40-3"\ntime_s = 600.0\nmode = "beam"\n')
    assert cli.main(["run", str(cfgp), "--out", str(tmp_path / "o"), "--dry-run", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    st = res["plan"]["stages"]
    assert {"disc", "scene", "structure", "temperature", "images", "observe"} <= set(st)
    assert st["images"]["counts"]["npix"] > 0 and st["scene"]["counts"]["visibilities_per_frequency"] == 780 * 60
    assert res["verdict"] == "ok" and len(res["run_id"]) == 16
    assert not (tmp_path / "o").exists()
    cfgp.write_text("[scene]\ndistance_pc = 1.0\n")
    assert cli.main(["run", str(cfgp), "--dry-run"]) == 2
    assert "verdict: refused: scene.distance_pc:" in capsys.readouterr().out


# ------------------------------------------------------------------------------ outputs
def test_output_directory_rules(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="is not empty .* --overwrite"):
        pipeline._prepare_out(out, overwrite=False)
    with pytest.raises(ValueError, match="not an sgdisc run"):
        pipeline._prepare_out(out, overwrite=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        pipeline._prepare_out(tmp_path / "file", overwrite=True)
    # an earlier run's directory is replaced as a whole: no stale file survives
    (out / "summary.json").write_text("{}")
    tmp = pipeline._prepare_out(out, overwrite=True)
    assert tmp.parent == out.parent and tmp.name.startswith(".run.part-")
    (tmp / "summary.json").write_text('{"new": 1}')
    pipeline._commit_out(tmp, out)
    assert sorted(p.name for p in out.iterdir()) == [pipeline.RUN_MARKER, "summary.json"]
    assert not tmp.exists() and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert pipeline.run_id(pipeline.validate_config({})) == pipeline.run_id(pipeline.default_config())
    assert pipeline.run_id(pipeline.validate_config({"seed": 1})) != pipeline.run_id(pipeline.validate_config({}))


def test_a_killed_runs_temporary_directory_is_removed_by_the_next_run(tmp_path):
    """SIGKILL leaves the run's .part directory behind; the next run into the same place removes
    the ones whose process is gone and keeps a live run's."""
    import subprocess
    import sys

    from sgdisc import run_io

    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    live = tmp_path / f".run.part-{run_io._HOST}-{p.pid}-abc"
    live.mkdir()
    dead_proc = subprocess.Popen([sys.executable, "-c", "pass"])
    dead_proc.wait()
    dead = tmp_path / f".run.part-{run_io._HOST}-{dead_proc.pid}-xyz"
    (dead / "sub").mkdir(parents=True)
    other_host = tmp_path / ".run.part-elsewhere-1-q"
    other_host.mkdir()
    try:
        tmp = pipeline._prepare_out(tmp_path / "run", overwrite=False)
        assert not dead.exists() and live.is_dir() and other_host.is_dir() and tmp.is_dir()
    finally:
        p.kill()
        p.wait()
