"""UVFITS out and in: round trip, the file's conventions (AIPS Memo 117), the sign of the phase for
a point source East of the phase centre, times vs hour angles, and pyuvdata reading our file."""

import numpy as np
import pytest

from sgdisc import fit
from sgdisc.observe import Scene
from sgdisc.observe import arrays
from sgdisc.observe import uv as uvm
from sgdisc.observe import uvfits
from sgdisc.observe.beam import Beam
from sgdisc.observe.simulate import Observation, coverage

C = 2.99792458e8
L_EAST = np.radians(0.15 / 3600.0)  # a point source 0.15" East of the phase centre (l > 0)
M_NORTH = np.radians(-0.05 / 3600.0)  # and 0.05" South
FLUX = 0.01


@pytest.fixture(scope="module")
def obs():
    """A uv-mode Observation carrying the exact visibilities of a point source (sgdisc's sign:
    V = F exp(-2 pi i (u l + v m))), plus noise of the scene's sigma; no imaging needed."""
    sc = Scene(freq_ghz=345.0, array="C40-1", time_s=600.0, integration_s=60.0, mode="uv", dec_deg=-24.0)
    cov = coverage(sc)
    rng = np.random.default_rng(3)
    sig = cov.sigma_vis / np.sqrt(2.0)
    vis = FLUX * np.exp(-2j * np.pi * (cov.u * L_EAST + cov.v * M_NORTH))
    vis = vis + sig * (rng.standard_normal(vis.shape) + 1j * rng.standard_normal(vis.shape)) * 1e-3
    return Observation(image=np.zeros((2, 2)), pixel_arcsec=0.05, freq_ghz=345.0, beam=Beam(1.0, 1.0, 0.0),
                       rms_jy_beam=1e-5, sigma_vis_jy=cov.sigma_vis_rms, mode="uv", mode_reason="test",
                       flux_model_jy=FLUX, flux_recovered_jy=FLUX, scene=sc, ra_deg=70.0, dec_deg=-24.0,
                       extras={"vis": vis})


@pytest.fixture(scope="module")
def table(obs):
    return uvfits.from_observation(obs)


@pytest.mark.parametrize("stokes", ["I", "XXYY"])
def test_round_trip(tmp_path, table, stokes):
    p = tmp_path / "obs.uvfits"
    uvfits.write_uvfits(p, table, stokes=stokes)
    r = uvfits.read_uvfits(p)
    assert r.n_vis == table.n_vis
    # float32 storage (BITPIX = -32): relative 2^-24 ~ 6e-8 per number
    for k in ("u", "v", "w", "sigma"):
        np.testing.assert_allclose(getattr(r, k), getattr(table, k), rtol=1e-6, err_msg=k)
    np.testing.assert_allclose(r.vis, table.vis, rtol=0, atol=1e-6 * np.abs(table.vis).max())
    np.testing.assert_allclose(r.weights, table.weights, rtol=1e-6)
    np.testing.assert_array_equal(r.ant1, table.ant1)
    np.testing.assert_array_equal(r.ant2, table.ant2)
    # DATE is the float32 fraction of the day (PZERO holds the integer day): < 10 ms
    assert np.max(np.abs(r.time_jd - table.time_jd)) * 86400.0 < 0.01
    np.testing.assert_allclose(r.antenna_enu_m, table.antenna_enu_m, atol=1e-6)
    assert r.antenna_names == table.antenna_names
    assert r.freq_ghz == pytest.approx(345.0, rel=1e-12) and r.dec_deg == -24.0 and r.ra_deg == 70.0
    assert r.integration_s == 60.0


def test_table_matches_scene(obs, table):
    """uvw of each visibility = the scene's tracks; antenna pairs in CASA order (ant1 < ant2)."""
    sc = obs.scene
    cfg = arrays.load_config(sc.array)
    ha = uvm.hour_angles(sc.time_s, sc.integration_s, sc.ha_center_h)
    i, j = np.triu_indices(cfg.n_antennas, k=1)
    assert table.n_vis == ha.size * i.size
    b = cfg.enu_m[table.ant2] - cfg.enu_m[table.ant1]
    u_m, v_m, w_m = uvm.uvw_tracks(b[: i.size], sc.latitude_deg, sc.dec_deg, ha)
    lam = C / 345e9
    np.testing.assert_allclose(table.u, (u_m / lam).ravel(), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(table.w, (w_m / lam).ravel(), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(table.sigma, np.ravel(coverage(sc).sigma_vis) / np.sqrt(2.0), rtol=1e-12)


def test_file_conventions(tmp_path, table):
    """What AIPS Memo 117 / CASA exportuvfits readers expect, and the sign: UU = -(x2 - x1)/c with
    DATA = F exp(+2 pi i nu (UU l + VV m)) for a source at (l, m) -- the same numbers as sgdisc's
    V = F exp(-2 pi i (u l + v m))."""
    from astropy.io import fits

    p = tmp_path / "obs.uvfits"
    uvfits.write_uvfits(p, table, stokes="I")
    with fits.open(p) as hd:
        g = hd[0]
        h = g.header
        assert h["GROUPS"] and h["BITPIX"] == -32 and h["NAXIS1"] == 0
        assert [h[f"CTYPE{k}"] for k in range(2, 8)] == ["COMPLEX", "STOKES", "FREQ", "IF", "RA", "DEC"]
        assert h["CRVAL3"] == 1.0 and h["CRVAL4"] == 345e9 and h["CRVAL6"] == 70.0 and h["CRVAL7"] == -24.0
        assert h["OBSRA"] == 70.0 and h["OBSDEC"] == -24.0 and h["EQUINOX"] == 2000.0
        assert [s.strip() for s in g.data.parnames] == ["UU", "VV", "WW", "BASELINE", "DATE", "INTTIM"]
        nu = h["CRVAL4"]
        uu, vv = g.data.par("UU").astype(float), g.data.par("VV").astype(float)
        np.testing.assert_allclose(uu, -table.u / nu, rtol=1e-6)
        bl = g.data.par("BASELINE").astype(int)
        np.testing.assert_array_equal(bl, 256 * (table.ant1 + 1) + table.ant2 + 1)
        d = g.data.data.astype(float)[:, 0, 0, 0, 0, 0]
        vis = d[:, 0] + 1j * d[:, 1]
        expect = FLUX * np.exp(2j * np.pi * nu * (uu * L_EAST + vv * M_NORTH))
        tol = 8e-3 * table.sigma.max() + 1e-6 * FLUX  # the fixture's noise is 1e-3 sigma; float32
        assert np.max(np.abs(vis - expect)) < tol
        assert np.max(np.abs(vis - np.conj(expect))) > 0.5 * FLUX  # the other sign is far off
        np.testing.assert_allclose(d[:, 2], table.weights, rtol=1e-6)
        an = hd["AIPS AN"]
        assert an.data["STABXYZ"].shape == (40, 3) and an.header["FRAME"] == "ITRF"
        # STABXYZ: equatorial frame of TMS eq. 4.3 -> its Z differences are baseline Z
        x = an.data["STABXYZ"]
        cfg = arrays.load_config("C40-1")
        np.testing.assert_allclose(x, uvm.enu_to_equatorial(cfg.enu_m, np.radians(table.latitude_deg)), atol=1e-9)
        # ARRAYX/Y/Z: a point on the WGS84 ellipsoid near ALMA (|r| ~ 6375 km at 23 S, 5 km up)
        r = np.sqrt(an.header["ARRAYX"] ** 2 + an.header["ARRAYY"] ** 2 + an.header["ARRAYZ"] ** 2)
        assert 6.37e6 < r < 6.385e6


def test_default_is_xx_yy(tmp_path, table):
    """The default file holds XX and YY (CASA's importuvfits refuses Stokes I alone): each = V_I,
    each with half the Stokes-I weight, so that I = (XX + YY)/2 keeps weight 1/sigma_I^2."""
    from astropy.io import fits

    p = tmp_path / "obs.uvfits"
    uvfits.write_uvfits(p, table)
    with fits.open(p) as hd:
        h = hd[0].header
        assert (h["CTYPE3"], h["CRVAL3"], h["CDELT3"], h["NAXIS3"]) == ("STOKES", -5.0, -1.0, 2)
        d = hd[0].data.data.astype(float)[:, 0, 0, 0, 0]
    np.testing.assert_array_equal(d[:, 0], d[:, 1])
    np.testing.assert_allclose(d[:, 0, 2], 0.5 * table.weights, rtol=1e-6)
    np.testing.assert_allclose(d[:, 0, 0] + 1j * d[:, 0, 1], table.vis, atol=1e-6 * np.abs(table.vis).max())


def test_times_follow_hour_angles(obs, table):
    """Local apparent sidereal time at the stored UTC - RA = the track's hour angle."""
    from astropy import units as u
    from astropy.coordinates import EarthLocation
    from astropy.time import Time

    sc = obs.scene
    ha = uvm.hour_angles(sc.time_s, sc.integration_s, sc.ha_center_h)
    jd = np.unique(table.time_jd)
    assert jd.size == ha.size
    loc = EarthLocation.from_geodetic(table.longitude_deg * u.deg, table.latitude_deg * u.deg, table.height_m * u.m)
    lst = Time(jd, format="jd", scale="utc", location=loc).sidereal_time("apparent").to_value(u.rad)
    dh = np.angle(np.exp(1j * (lst - np.radians(obs.ra_deg) - ha)))
    assert np.max(np.abs(dh)) < 1e-7  # rad (2 ms of time)
    # sgdisc's hour angles advance at the sidereal rate per UTC second: one dump = 60 s of UTC
    np.testing.assert_allclose(np.diff(jd) * 86400.0, 60.0, atol=1e-3)


def test_fit_reads_uvfits(tmp_path, obs, table):
    p = tmp_path / "vis.uvfits"
    uvfits.write_uvfits(p, table)
    a = fit.read_vis_data(p)
    b = fit.vis_data_from_observation(obs)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-6)
    np.testing.assert_allclose(a.v, b.v, rtol=1e-6)
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-6)
    np.testing.assert_allclose(a.vis, b.vis, atol=1e-6 * np.abs(b.vis).max())
    assert a.freq_ghz == pytest.approx(b.freq_ghz, rel=1e-12)


def test_errors(tmp_path, table, obs):
    from astropy.io import fits

    with pytest.raises(ValueError, match="stokes"):
        uvfits.write_uvfits(tmp_path / "x.uvfits", table, stokes="RR")
    with pytest.raises(ValueError, match="directory"):
        uvfits.write_uvfits(tmp_path / "nope" / "x.uvfits", table)
    fits.PrimaryHDU(np.zeros((2, 2))).writeto(tmp_path / "img.fits")
    with pytest.raises(ValueError, match="random-groups"):
        uvfits.read_uvfits(tmp_path / "img.fits")
    with pytest.raises(ValueError, match="uv-mode"):
        uvfits.from_observation(Observation(**{**obs.__dict__, "mode": "beam", "extras": {}}))


def test_pyuvdata_reads_our_file(tmp_path, table):
    """pyuvdata (the RASG reader) reads the file without warnings; its uvw are sgdisc's
    (pyuvdata's convention is also x_ant2 - x_ant1) and its data the complex conjugate, as
    pyuvdata's phase convention is V = sum I exp(+2 pi i (u l + v m)) (UVData._apply_w_proj
    multiplies by exp(-2 pi i dw/lambda)); the uvw it recomputes from the AN table's antenna
    positions and the stored times agree with the file's."""
    pyuvdata = pytest.importorskip("pyuvdata")
    import warnings

    p = tmp_path / "obs.uvfits"
    uvfits.write_uvfits(p, table)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        uvd = pyuvdata.UVData.from_file(str(p))
    lam = C / uvd.freq_array.ravel()[0]
    np.testing.assert_allclose(uvd.uvw_array / lam, np.stack([table.u, table.v, table.w], -1), rtol=1e-6, atol=1e-3)
    d = uvd.data_array[:, 0, 0]
    uvw = uvd.uvw_array / lam
    expect = FLUX * np.exp(2j * np.pi * (uvw[:, 0] * L_EAST + uvw[:, 1] * M_NORTH))
    assert np.max(np.abs(d - expect)) < 8e-3 * table.sigma.max() + 1e-6 * FLUX
    tmp = uvd.copy()
    tmp.set_uvws_from_antenna_positions()
    assert np.max(np.abs(tmp.uvw_array - uvd.uvw_array)) < 0.05  # m, on <= 160 m baselines


def test_cli_vis_out_writer(tmp_path, obs):
    """``sgdisc observe --vis-out``: .uvfits through this module, .npz through sgdisc.fit; beam mode refused."""
    from sgdisc.observe.cli import write_visibilities

    write_visibilities(tmp_path / "v.uvfits", obs)
    write_visibilities(tmp_path / "v.npz", obs)
    a, b = fit.read_vis_data(tmp_path / "v.uvfits"), fit.read_vis_data(tmp_path / "v.npz")
    np.testing.assert_allclose(a.u, b.u, rtol=1e-6)
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-6)
    with pytest.raises(ValueError, match="beam mode"):
        write_visibilities(tmp_path / "w.uvfits", Observation(**{**obs.__dict__, "mode": "beam"}))
