"""Issue 14, case 1: a disc smaller than the beam is an answer ("not resolved"), not a crash."""

import numpy as np

from sgdisc import detect
from sgdisc.observe.beam import Beam


def _spiral(n, pix, r_disc, m=4):
    j, i = np.meshgrid(np.arange(n) - (n - 1) / 2, np.arange(n) - (n - 1) / 2, indexing="ij")
    r, phi = np.hypot(i, j) * pix, np.arctan2(j, i)
    return np.where(r < r_disc, np.cos(m * phi + 8.0 * r / r_disc), 0.0)


def test_disc_inside_the_beam_is_not_resolved():
    # r_max = 0.05" against a 0.7" beam: no ring centre 0.5 FWHM <= r_max, so no ring at all
    # (the case that ended in "cannot reshape array of size 0" in arm_contrast)
    n, pix = 32, 0.02
    geom = detect.disc_geometry((n, n), pix)
    beam = Beam(0.72, 0.59, 10.0)
    tmpl = _spiral(n, pix, 0.05)
    rings = detect.contrast_rings(tmpl, geom, beam, r_max=0.05)
    assert rings.radii.size == 0 and not rings.valid.any()
    assert detect.arm_contrast(tmpl, rings).shape == (0,)
    assert detect.arm_contrast(np.stack([tmpl, tmpl]), rings).shape == (2, 0)  # batched images too
    chk = detect.spiral_check(tmpl + 1.0, rings, rms=1e-3)
    assert chk["resolved"] is False and chk["status"] == detect.NOT_RESOLVED
    assert chk["detected"] is False or not bool(chk["detected"])
    assert float(chk["fraction"]) == 0.0 and float(chk["run_arcsec"]) == 0.0


def test_resolved_spiral_still_checked():
    # the same spiral 20x larger than the beam: rings exist and the noiseless check detects it
    n, pix = 128, 0.02
    geom = detect.disc_geometry((n, n), pix)
    beam = Beam(0.1, 0.1, 0.0)
    tmpl = _spiral(n, pix, 1.2)
    rings = detect.contrast_rings(tmpl, geom, beam, r_max=1.2)
    chk = detect.spiral_check(tmpl, rings, rms=1e-3)
    assert chk["resolved"] is True and chk["status"] == "ok"
    assert bool(chk["detected"]) and float(chk["fraction"]) > 0.5
