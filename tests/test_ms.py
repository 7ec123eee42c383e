"""Measurement Sets out and in (sgdisc.observe.ms, python-casacore): round trip, the uvw the file
holds agree with its own antenna positions, times and phase centre (the geometry a reader such as
CASA recomputes), and ``sgdisc fit`` / ``sgdisc observe --vis-out`` take an .ms.

CASA itself reading the file (tclean puts the source where it is) is checked outside the suite:
experiments/uvfits_external_check.py --casa-python (docs/observe.md)."""

import numpy as np
import pytest

pytest.importorskip("casacore.tables")

from sgdisc import fit  # noqa: E402
from sgdisc.observe import ms  # noqa: E402
from test_uvfits import FLUX, L_EAST, M_NORTH, obs, table  # noqa: E402,F401  (the point-source fixtures)

C = 2.99792458e8


@pytest.mark.parametrize("stokes", ["XXYY", "I"])
def test_round_trip(tmp_path, table, stokes):  # noqa: F811
    p = ms.write_ms(tmp_path / "obs.ms", table, stokes=stokes)
    r = ms.read_ms(p)
    assert r.n_vis == table.n_vis
    for k in ("u", "v", "w"):  # float64 columns
        np.testing.assert_allclose(getattr(r, k), getattr(table, k), rtol=1e-12, err_msg=k)
    # DATA complex64, SIGMA / WEIGHT float32: relative 2^-24 ~ 6e-8
    np.testing.assert_allclose(r.vis, table.vis, rtol=0, atol=3e-7 * np.abs(table.vis).max())
    np.testing.assert_allclose(r.sigma, table.sigma, rtol=1e-6)
    np.testing.assert_array_equal(r.ant1, table.ant1)
    np.testing.assert_array_equal(r.ant2, table.ant2)
    assert np.max(np.abs(r.time_jd - table.time_jd)) * 86400.0 < 1e-4  # MJD seconds in float64
    np.testing.assert_allclose(r.antenna_enu_m, table.antenna_enu_m, atol=1e-6)
    assert r.antenna_names == table.antenna_names
    assert r.freq_ghz == pytest.approx(table.freq_ghz, rel=1e-12)
    assert r.bandwidth_ghz == pytest.approx(table.bandwidth_ghz, rel=1e-12)
    assert r.ra_deg == pytest.approx(table.ra_deg, abs=1e-9) and r.dec_deg == pytest.approx(table.dec_deg, abs=1e-9)
    assert r.integration_s == table.integration_s


def test_uvw_follow_from_antenna_positions_and_times(tmp_path, table):  # noqa: F811
    """What a reader recomputes: for every row, the baseline between the ANTENNA table's ITRF
    positions, rotated to (u, v, w) at the hour angle of TIME (local apparent sidereal time minus the
    FIELD's RA; TMS eq. 4.1), equals -UVW (module docstring: the MS holds x_ant1 - x_ant2, as CASA's
    importuvfits of sgdisc's UVFITS does). This recomputation uses the same geometry as sgdisc's
    tracks (apparent sidereal time, the J2000 RA as the hour angle's origin, no precession), so what
    is left is the writer's conversions (ENU -> ITRF, hour angle -> UTC -> MJD seconds, radians):
    bound 1e-6 of the baseline (measured 2e-9; a wrong longitude of 1 arcsec would give 5e-6). A
    reader that precesses the phase centre to date sees <= 1.3e-4 more (docs/observe.md)."""
    import casacore.tables as ct
    from astropy import units as u
    from astropy.coordinates import EarthLocation
    from astropy.time import Time
    from astropy.utils import iers

    iers.conf.auto_download = False
    p = ms.write_ms(tmp_path / "obs.ms", table)
    with ct.table(p, ack=False) as t:
        uvw = t.getcol("UVW")
        a1, a2, tm = t.getcol("ANTENNA1"), t.getcol("ANTENNA2"), t.getcol("TIME")
        with ct.table(t.getkeyword("ANTENNA"), ack=False) as a:
            pos = a.getcol("POSITION")
        with ct.table(t.getkeyword("FIELD"), ack=False) as f:
            ra, dec = f.getcol("PHASE_DIR")[0, 0]
    loc = EarthLocation.from_geocentric(*pos.mean(0), unit=u.m)
    lst = Time(tm / 86400.0, format="mjd", scale="utc", location=loc).sidereal_time("apparent").to_value(u.rad)
    h = lst - ra
    b = pos[a2] - pos[a1]  # ITRF: X to Greenwich on the equator, Z to the pole
    lon = loc.lon.to_value(u.rad)
    # the baseline in the frame X to the local meridian (H = 0), Y East (TMS eq. 4.1's Lx, Ly, Lz)
    bx = b[:, 0] * np.cos(lon) + b[:, 1] * np.sin(lon)
    by = -b[:, 0] * np.sin(lon) + b[:, 1] * np.cos(lon)
    bz = b[:, 2]
    su, sv, sw = (np.sin(h) * bx + np.cos(h) * by,
                  -np.sin(dec) * np.cos(h) * bx + np.sin(dec) * np.sin(h) * by + np.cos(dec) * bz,
                  np.cos(dec) * np.cos(h) * bx - np.cos(dec) * np.sin(h) * by + np.sin(dec) * bz)
    expect = np.stack([su, sv, sw], 1)  # x_ant2 - x_ant1 = sgdisc's (u, v, w) lambda
    blen = np.linalg.norm(b, axis=1)
    assert np.max(np.abs(uvw + expect) / blen[:, None]) < 1e-6
    np.testing.assert_allclose(-uvw[:, :2] * table.freq_ghz * 1e9 / C, np.stack([table.u, table.v], 1), rtol=1e-12)


def test_fit_and_cli_take_a_measurement_set(tmp_path, obs, table):  # noqa: F811
    from sgdisc.cli.observe import write_visibilities

    p = write_visibilities(tmp_path / "v.ms", obs)
    a, b = fit.read_vis_data(p), fit.vis_data_from_observation(obs)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-9)
    np.testing.assert_allclose(a.v, b.v, rtol=1e-9)
    np.testing.assert_allclose(a.sigma, b.sigma, rtol=1e-6)
    np.testing.assert_allclose(a.vis, b.vis, atol=3e-7 * np.abs(b.vis).max())
    # the point source's phase: V = F exp(-2 pi i (u l + v m)) on sgdisc's (u, v)
    expect = FLUX * np.exp(-2j * np.pi * (a.u * L_EAST + a.v * M_NORTH))
    assert np.max(np.abs(a.vis - expect)) < 8e-3 * table.sigma.max() + 1e-6 * FLUX


def test_errors(tmp_path, table):  # noqa: F811
    p = ms.write_ms(tmp_path / "obs.ms", table)
    with pytest.raises(ValueError, match="exists; pass overwrite"):
        ms.write_ms(p, table)
    ms.write_ms(p, table, overwrite=True)  # replaced as a whole
    (tmp_path / "mine").mkdir()
    with pytest.raises(ValueError, match="not a casacore table"):
        ms.write_ms(tmp_path / "mine", table, overwrite=True)
    with pytest.raises(ValueError, match="stokes"):
        ms.write_ms(tmp_path / "x.ms", table, stokes="RR")
    with pytest.raises(ValueError, match="not a Measurement Set"):
        ms.read_ms(tmp_path / "mine")
