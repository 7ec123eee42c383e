"""One spiral-signal definition: pipeline.run and sgdisc.detect_map give the same S/N_spiral on the same scene.

Both subtract the exact spiral-free (A = 0) image of the scene, rendered on the same sub-pixels, before
the azimuthal average (``detect.spiral_signal(..., spiral_free=...)``; docs/detect.md), and both
evaluate the thin-disc intensity with ``rt.thin.midplane_planck`` / ``rt.thin.formal_solution``.
"""

import numpy as np
import pytest

from sgdisc import constants as const
from sgdisc import detect, detect_map as dm, pipeline, rt
from sgdisc.observe.beam import Beam

# the tiny scene of tests/test_pipeline.py (images ~50 pixels), face-on and inclined
TINY = {"seed": 1, "disc": {"mdot_msun_yr": 1e-7, "r_out_au": 30.0}, "spiral": {"m": 4},
        "scene": {"freq_ghz": [345.0], "distance_pc": 50.0, "array": "C40-3", "time_s": 600.0, "mode": "beam"},
        "detect": {"blind": False}}
STAR = rt.Star(2.325 * const.R_SUN, 4350.0, const.M_SUN)  # pipeline.run's default star


def test_pipeline_and_detect_map_same_snr():
    # inclined (the old definitions differed most there) with pipeline.run's thin-disc images forced
    incl, pa = 40.0, 30.0
    cfg = {**TINY, "scene": {**TINY["scene"], "inclination_deg": incl, "pa_deg": pa}}
    res = pipeline.run(pipeline.validate_config(cfg), write=False, log=None, force={"imaging": "thin"})
    o, im = res["observations"]["345GHz"], res["image"]
    assert im["method"] == "thin" and o["mode"] == "beam"
    sc = dm.make_map_scene(345.0, 50.0, 30.0, pixel_arcsec=im["pixel_arcsec"], npix=im["npix"],
                           n_sub=pipeline.THIN_N_SUB, incl_deg=incl, pa_deg=pa, array="C40-3", time_s=600.0)
    r = dm.detect_batch(sc, 1e-7, 30.0, m=4, star=STAR, seeds=[1], arm_check=False)
    assert r["status"][0] == 0 and o["snr_spiral"] > 1.0
    # same sub-pixels, the same spiral-free subtraction, beam and noise power: what is left is
    # detect_map's radial tables (linear interpolation on 4096 points in ln R: pixel error
    # ~ (d ln R)^2/8 ~ 1e-7 of the image; the spiral signal is ~0.1 of the image, so ~1e-6 of
    # S/N_spiral) and its float32 sub-pixel azimuths (~1e-7 rad x m). Measured 4.8e-7; 3e-6
    # bounds it. Before the unification pipeline.run's thin path had no spiral-free image and gave
    # S/N_spiral 26.2 here (the inclined pixel-sampling leak of the sharp edge), now 7.92.
    assert r["snr_spiral"][0] == pytest.approx(o["snr_spiral"], rel=3e-6)
    assert r["rms_jy_beam"][0] == pytest.approx(o["rms_jy_beam"], rel=1e-12)


def test_spiral_free_image_gives_zero_signal():
    # an axisymmetric disc (the spiral-free image itself) has no spiral signal, on any grid
    geom = detect.disc_geometry((32, 32), 0.05, 30.0, 10.0)
    yy, xx = np.mgrid[:32, :32] - 15.5
    img = np.exp(-(xx**2 + yy**2) / 40.0) + 0.1 * (xx > 3)  # not axisymmetric on the pixel grid
    beam = Beam(0.2, 0.15, 20.0)
    s = detect.spiral_signal(img, geom, beam, 0.05, spiral_free=img)
    assert np.max(np.abs(np.asarray(s))) == 0.0
    s1 = np.asarray(detect.spiral_signal(img, geom, beam, 0.05))
    assert np.max(np.abs(s1)) > 1e-3
