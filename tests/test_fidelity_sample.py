"""auto's detectability verdicts against the Monte Carlo chain and against max on a sample of scenes.

The first reference is ``pipeline.run`` with the temperature forced to ``mcrt-2d`` (star +
accretion heating + diffusion fill-in, 1e5 packets, 3D ray trace). The second is
``fidelity="max"`` itself: the mcrt-3d hybrid (phi-averaged absorbed energy per ring + 3D
diffusion interior; bare mcrt-3d at these packet counts was starved, 0.95 Jy against 1.82 Jy from
mcrt-2d for the 50 pc disc), all 20 sizes, the beam/3 grid, uv mode, 2e4 packets (~2 min; its
spiral statistic is debiased for its MC noise). Tolerances: auto's S/N_spiral within its stated
model error (pipeline.SEMI_ANALYTIC_SNR_REL_ERROR = 25 %; measured 14 % against mcrt-2d and 12 %
against max here) and the flux within 10 % (measured 4-5 %); the verdict (p >= 0.5) must agree
wherever auto calls it robust. These compare temperature models through the oracle S/N, so the
blind search (tests/test_blind.py, tests/test_pipeline.py) is switched off here.

Cost: the Monte Carlo reference is ~45 s (140 pc) to ~85 s (50 pc) of CPU per scene, most of it the
mcrt-2d run's draining tail on the thick disc, not the packet count (3e4 packets cost as much as
1e5). The default run compares auto against the reference's numbers stored in MC_REFERENCE
(measured with REFERENCE); the slow test recomputes the reference, compares auto against it, and
checks that the stored numbers are still what the chain gives (so they cannot go stale unseen).
"""

import functools

import pytest

from sgdisc import pipeline

SCENES = [
    # a resolved detection: 40 au disc at 50 pc with C40-7 (auto S/N ~ 52)
    {"disc": {"mdot_msun_yr": 1e-7, "r_out_au": 40.0}, "spiral": {"m": "auto"},
     "scene": {"freq_ghz": [220.0], "distance_pc": 50.0, "array": "C40-7"}, "detect": {"blind": False}},
    # an unresolved non-detection: the same disc at 140 pc with C40-6 (auto S/N ~ 3)
    {"disc": {"mdot_msun_yr": 1e-7, "r_out_au": 40.0}, "spiral": {"m": "auto"},
     "scene": {"freq_ghz": [220.0], "distance_pc": 140.0, "array": "C40-6"}, "detect": {"blind": False}},
]
REFERENCE = {"temperature": "mcrt-2d", "n_photons": 100_000}
# pipeline.run(cfg, force=REFERENCE) on each scene (seed 0; measured 2026-12-20 at commit cc179b4)
MC_REFERENCE = [
    {"flux_model_jy": 1.8448, "snr_spiral": 47.271, "p_detect_spiral": 1.0},
    {"flux_model_jy": 0.23532, "snr_spiral": 1.0060, "p_detect_spiral": 0.0},
]
IDS = ["50pc-C40-7", "140pc-C40-6"]


@functools.cache
def _auto(i):
    """fidelity='auto' on SCENES[i], run once per session (the summary is only read)."""
    s = pipeline.run(pipeline.validate_config(SCENES[i]), write=False, log=None)
    return next(iter(s["observations"].values()))


def _check_auto_against(auto, ref):
    """auto's verdict, flux and S/N against a Monte Carlo reference (tolerances: module docstring)."""
    assert auto["verdict_robust"]
    assert (auto["p_detect_spiral"] >= 0.5) == (ref["p_detect_spiral"] >= 0.5)
    assert auto["flux_model_jy"] == pytest.approx(ref["flux_model_jy"], rel=0.10)
    if ref["snr_spiral"] > 10:  # relative S/N error only where there is a signal to compare
        assert auto["snr_spiral"] == pytest.approx(ref["snr_spiral"], rel=pipeline.SEMI_ANALYTIC_SNR_REL_ERROR)
    else:
        assert auto["snr_spiral"] < 10 and auto["p_detect_spiral"] < 0.01


@pytest.mark.parametrize("i", range(len(SCENES)), ids=IDS)
def test_auto_verdict_agrees_with_the_stored_monte_carlo_reference(i):
    """The default run's check: auto against MC_REFERENCE[i] (the slow test below keeps it current)."""
    _check_auto_against(_auto(i), MC_REFERENCE[i])


@pytest.mark.slow  # ~45-85 s of CPU per scene (the mcrt-2d reference); the default run keeps the test above
@pytest.mark.parametrize("i", range(len(SCENES)), ids=IDS)
def test_auto_verdict_agrees_with_the_monte_carlo_chain(i):
    cfg = pipeline.validate_config(SCENES[i])
    auto = _auto(i)
    s_ref = pipeline.run(cfg, write=False, log=None, force=REFERENCE)
    ref = next(iter(s_ref["observations"].values()))
    ch = s_ref["fidelity"]["choices"]
    assert ch["temperature"]["value"] == "mcrt-2d" and ch["imaging"]["value"] == "ray-trace"
    _check_auto_against(auto, ref)
    # the stored reference is still the chain's answer: same seed, so only a change of the chain
    # moves it (flux to 2 %, the half-width of auto's 4-5 % margin; S/N to 5 % or 0.5 below 10)
    st = MC_REFERENCE[i]
    assert ref["flux_model_jy"] == pytest.approx(st["flux_model_jy"], rel=0.02)
    assert ref["snr_spiral"] == pytest.approx(st["snr_spiral"], rel=0.05, abs=0.5)
    assert (ref["p_detect_spiral"] >= 0.5) == (st["p_detect_spiral"] >= 0.5)


@pytest.mark.slow  # ~5 min of CPU; the default run keeps test_max_forces_the_full_chain
def test_auto_verdict_agrees_with_max_on_the_resolved_scene():
    """The 50 pc scene under fidelity='max' (measured: S/N 46.4 vs auto 51.8, 1.96 vs 1.88 Jy)."""
    doc = {**SCENES[0], "fidelity": "max", "rt": {"n_photons": 20_000}}
    cfg = pipeline.validate_config(doc)
    s_max = pipeline.run(cfg, write=False, log=None)
    ch = s_max["fidelity"]["choices"]
    assert ch["temperature"]["value"] == "mcrt-3d" and ch["mode"]["value"] == "uv"
    assert ch["n_sizes"]["value"] > 1 and ch["temperature"]["diffusion"]["cells_filled"] > 0
    ref = next(iter(s_max["observations"].values()))
    auto = _auto(0)
    assert auto["verdict_robust"]
    assert (auto["p_detect_spiral"] >= 0.5) == (ref["p_detect_spiral"] >= 0.5)
    assert auto["flux_model_jy"] == pytest.approx(ref["flux_model_jy"], rel=0.10)
    assert auto["snr_spiral"] == pytest.approx(ref["snr_spiral"], rel=pipeline.SEMI_ANALYTIC_SNR_REL_ERROR)


def test_max_forces_the_full_chain():
    """The default run's cover for fidelity='max' (its end-to-end run against auto is the slow test
    above, ~5 min of CPU; its temperature is tests/test_rt_temperature.py's hybrid tests): the choices
    max makes, each against auto's on the same scene."""
    from sgdisc.observe import Beam

    beams, qmax = {345.0: Beam(0.3, 0.25, 10.0)}, {345.0: 4e5}
    cfg = pipeline.validate_config({"fidelity": "max", "dust": {"n_sizes": 7}, "scene": {"distance_pc": 50.0}})
    ch = pipeline.choose_fidelity(cfg, beams, qmax, 30.0)
    auto = pipeline.choose_fidelity(pipeline.validate_config({"dust": {"n_sizes": 7}, "scene": {"distance_pc": 50.0}}),
                                    beams, qmax, 30.0)
    assert ch["temperature"]["value"] == "mcrt-3d" and auto["temperature"]["value"] == "semi-analytic"
    assert ch["n_photons"]["value"] == cfg["rt"]["n_photons"] and "n_photons" not in auto
    assert ch["n_sizes"]["value"] == 7 and auto["n_sizes"]["value"] == 1
    # choose_grid keeps cells below beam_au / 3: bmin / 3 for max, one bmin for auto
    assert ch["grid_beam_au"]["value"] == pytest.approx(0.25 * 50.0)
    assert auto["grid_beam_au"]["value"] == pytest.approx(3 * 0.25 * 50.0)
    assert ch["imaging"]["value"] == "ray-trace" and auto["imaging"]["value"] == "thin"
    assert ch["mode"]["value"] == "uv" and auto["mode"]["value"] == cfg["scene"]["mode"]
