"""Outputs that cannot mix (issue 14): an image and visibilities from different runs are refused by
``sgdisc fit`` before any model is built; the run id travels in FITS (SGRUNID) and .npz (run_id)."""

import numpy as np
import pytest
from astropy.io import fits

from sgdisc import cli, fit
from sgdisc.observe.fits import sky_header


def _image(path, run_id):
    h = sky_header(32, 0.02, 220.0, bunit="Jy/beam")
    h["BMAJ"], h["BMIN"], h["BPA"] = 0.06 / 3600, 0.05 / 3600, 0.0
    h["NOISERMS"] = 1e-5
    h["OBSMODE"] = "uv"
    if run_id is not None:
        h["SGRUNID"] = run_id
    fits.PrimaryHDU(np.zeros((1, 1, 32, 32)), h).writeto(path)


def _vis(path, run_id):
    d = fit.VisData(u=np.array([1e4, 2e4]), v=np.array([0.0, 1e4]), vis=np.ones(2, complex),
                    sigma=np.ones(2), freq_ghz=220.0)
    fit.write_vis_data(path, d, run_id=run_id)


def test_run_id_round_trips_and_is_none_without(tmp_path):
    _image(tmp_path / "a.fits", "abc123")
    _image(tmp_path / "b.fits", None)
    _vis(tmp_path / "a.npz", "abc123")
    _vis(tmp_path / "b.npz", None)
    assert fit.file_run_id(tmp_path / "a.fits") == "abc123" and fit.file_run_id(tmp_path / "a.npz") == "abc123"
    assert fit.file_run_id(tmp_path / "b.fits") is None and fit.file_run_id(tmp_path / "b.npz") is None


def test_fit_refuses_an_image_and_visibilities_of_different_runs(tmp_path, capsys):
    _image(tmp_path / "obs.fits", "run-new")
    _vis(tmp_path / "vis.npz", "run-old")
    rc = cli.main(["fit", str(tmp_path / "obs.fits"), "--config", "examples/fit_scene.toml",
                   "--uv", str(tmp_path / "vis.npz"), "--out", str(tmp_path / "fit")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "run-old" in err[0] and "run-new" in err[0] and "another run" in err[0]
    assert not (tmp_path / "fit").exists()
