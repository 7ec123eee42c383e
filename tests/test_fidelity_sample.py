"""auto's detectability verdicts against the Monte Carlo chain on a sample of scenes.

The reference is ``pipeline.run`` with the temperature forced to ``mcrt-2d`` (star + accretion
heating + diffusion fill-in, 1e5 packets, 3D ray trace): the most complete chain that converges
for the spiral statistic on this machine. mcrt-3d at CI-affordable packet counts is not a valid
referee (a 40 au disc at 50 pc: 0.95 Jy against 1.82 Jy from mcrt-2d, its midplane starved;
docs/fidelity.md). Tolerances: auto's S/N_spiral within its stated model error
(pipeline.SEMI_ANALYTIC_SNR_REL_ERROR = 25 %; measured 14 % here) and the flux within 10 %
(measured 4-5 %); the verdict (p >= 0.5) must agree wherever auto calls it robust.
"""

import pytest

from sgdisc import pipeline

SCENES = [
    # a resolved detection: 40 au disc at 50 pc with C40-7 (auto S/N ~ 52)
    {"disc": {"mdot_msun_yr": 1e-7, "r_out_au": 40.0}, "spiral": {"m": "auto"},
     "scene": {"freq_ghz": [220.0], "distance_pc": 50.0, "array": "C40-7"}},
    # an unresolved non-detection: the same disc at 140 pc with C40-6 (auto S/N ~ 3)
    {"disc": {"mdot_msun_yr": 1e-7, "r_out_au": 40.0}, "spiral": {"m": "auto"},
     "scene": {"freq_ghz": [220.0], "distance_pc": 140.0, "array": "C40-6"}},
]
REFERENCE = {"temperature": "mcrt-2d", "n_photons": 100_000}


@pytest.mark.parametrize("doc", SCENES, ids=["50pc-C40-7", "140pc-C40-6"])
def test_auto_verdict_agrees_with_the_monte_carlo_chain(doc):
    cfg = pipeline.validate_config(doc)
    auto = next(iter(pipeline.run(cfg, write=False, log=None)["observations"].values()))
    s_ref = pipeline.run(cfg, write=False, log=None, force=REFERENCE)
    ref = next(iter(s_ref["observations"].values()))
    ch = s_ref["fidelity"]["choices"]
    assert ch["temperature"]["value"] == "mcrt-2d" and ch["imaging"]["value"] == "ray-trace"
    assert auto["verdict_robust"]
    assert (auto["p_detect_spiral"] >= 0.5) == (ref["p_detect_spiral"] >= 0.5)
    assert auto["flux_model_jy"] == pytest.approx(ref["flux_model_jy"], rel=0.10)
    if ref["snr_spiral"] > 10:  # relative S/N error only where there is a signal to compare
        assert auto["snr_spiral"] == pytest.approx(ref["snr_spiral"], rel=pipeline.SEMI_ANALYTIC_SNR_REL_ERROR)
    else:
        assert auto["snr_spiral"] < 10 and auto["p_detect_spiral"] < 0.01
