"""Visibilities as a CASA Measurement Set (MS v2), written and read with python-casacore.

    from sgdisc.observe import ms, uvfits
    ms.write_ms("obs.ms", uvfits.from_observation(obs))     # a uv-mode Observation
    t = ms.read_ms("obs.ms")                                 # a uvfits.UVTable again

python-casacore is optional (``pip install python-casacore``; the ``ms`` extra): without it
:func:`write_ms` / :func:`read_ms` raise a one-line error naming it. The UVFITS path
(:mod:`sgdisc.observe.uvfits`) needs nothing beyond astropy.

What is written (one field, one spectral window of one channel, one scan; the MS v2 definition,
Kemball & Wieringa 2000, AIPS++ Note 229):
  * main table: one row per visibility (time-major, ant1 < ant2 in CASA order), UVW [m],
    DATA (1 channel x 2 correlations XX, YY, both = sgdisc's Stokes I visibility, as the UVFITS
    writer does, since sgdisc simulates Stokes I only), WEIGHT = 1/(2 sigma_I^2) and
    SIGMA = sqrt(2) sigma_I per correlation (so that I = (XX + YY)/2 carries 1/sigma_I^2),
    FLAG false, TIME = TIME_CENTROID [MJD seconds, UTC], INTERVAL = EXPOSURE = the integration;
  * ANTENNA: pad names, ITRF positions [m] (the array centre's WGS84 position plus the pads'
    local east-north-up offsets rotated to the earth-centred frame), dish diameters, ALT-AZ;
  * SPECTRAL_WINDOW (TOPO), POLARIZATION (CORR_TYPE 9, 12 = XX, YY), DATA_DESCRIPTION, FIELD
    (PHASE_DIR = DELAY_DIR = REFERENCE_DIR, J2000), FEED (X, Y receptors), OBSERVATION (ALMA).

Sign convention (the same as CASA's importuvfits of sgdisc's UVFITS file, measured with CASA 6.7:
docs/observe.md): sgdisc's u = (x_ant2 - x_ant1)/lambda with V = sum I exp(-2 pi i (u l + v m));
the MS stores UVW = -(u, v, w) lambda and DATA = V unchanged, so CASA's tclean images a source
East of the phase centre East. :func:`read_ms` negates UVW back.
"""

from __future__ import annotations

import os

import numpy as np

from .uvfits import C_M_S, UVTable

__all__ = ["write_ms", "read_ms"]

_CORR = {"XXYY": (9, 12), "I": (1,)}  # casacore Stokes enum: I = 1, XX = 9, YY = 12
_MJD0_JD = 2400000.5


def _casacore_tables():
    try:
        import casacore.tables as ct
    except ImportError:
        raise ValueError("ms: writing or reading a Measurement Set needs python-casacore "
                         "(pip install python-casacore, or sgdisc's 'ms' extra); UVFITS needs nothing more") from None
    return ct


def _centre_and_axes(lat_deg, lon_deg, height_m):
    """The array centre (ITRF, geocentric [m], from its WGS84 position) and the matrix whose columns
    are the local east, north and up unit vectors in the earth-centred frame."""
    from astropy import units as u
    from astropy.coordinates import EarthLocation

    loc = EarthLocation.from_geodetic(lon_deg * u.deg, lat_deg * u.deg, height_m * u.m)
    centre = np.array([loc.x.to_value(u.m), loc.y.to_value(u.m), loc.z.to_value(u.m)])
    lam, phi = np.radians(lon_deg), np.radians(lat_deg)
    axes = np.array([[-np.sin(lam), -np.sin(phi) * np.cos(lam), np.cos(phi) * np.cos(lam)],
                     [np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi) * np.sin(lam)],
                     [0.0, np.cos(phi), np.sin(phi)]])
    return centre, axes


def _itrf_positions(table: UVTable) -> np.ndarray:
    """Antenna positions [m], ITRF: the array centre plus the pads' east-north-up offsets, rotated."""
    centre, axes = _centre_and_axes(table.latitude_deg, table.longitude_deg, table.height_m)
    return centre[None, :] + np.asarray(table.antenna_enu_m, float) @ axes.T


def _enu_offsets(pos, lat_deg, lon_deg, height_m) -> np.ndarray:
    """The inverse of :func:`_itrf_positions`: ITRF [m] -> east-north-up offsets from the centre."""
    centre, axes = _centre_and_axes(lat_deg, lon_deg, height_m)
    return (np.asarray(pos, float) - centre[None, :]) @ axes


def write_ms(path, table: UVTable, stokes: str = "XXYY", overwrite: bool = False) -> str:
    """Write ``table`` (a :class:`sgdisc.observe.uvfits.UVTable`) as a Measurement Set directory at
    ``path`` (layout and sign convention: module docstring); returns the path.

    ``stokes``: 'XXYY' (default, what CASA's tasks expect of ALMA data) or 'I' (one Stokes I
    correlation). An existing ``path`` is refused unless ``overwrite``."""
    import shutil

    if stokes not in _CORR:
        raise ValueError(f"stokes must be 'XXYY' or 'I', got {stokes!r}")
    path = os.fspath(path)
    if os.path.exists(path):
        if not overwrite:
            raise ValueError(f"ms: {path!r} exists; pass overwrite=True to replace it")
        if not os.path.isfile(os.path.join(path, "table.dat")):
            raise ValueError(f"ms: {path!r} exists and is not a casacore table: not replaced")
        shutil.rmtree(path)
    ct = _casacore_tables()
    corr = _CORR[stokes]
    n_corr, n = len(corr), table.n_vis
    lam = C_M_S / (table.freq_ghz * 1e9)
    desc = ct.maketabdesc([ct.makearrcoldesc("DATA", 0j, shape=[1, n_corr], valuetype="complex",
                                             comment="The data column"),
                           ct.makearrcoldesc("FLAG", False, shape=[1, n_corr], valuetype="boolean",
                                             comment="The data flags")])
    main = ct.default_ms(path, desc)
    try:
        main.addrows(n)
        sig_i = np.asarray(table.sigma, float)
        # per correlation: XX and YY each 1/(2 sigma_I^2), so (XX + YY)/2 has 1/sigma_I^2
        scale = np.sqrt(2.0) if n_corr == 2 else 1.0
        sigma = np.repeat((scale * sig_i)[:, None], n_corr, axis=1).astype(np.float32)
        vis = np.repeat(np.asarray(table.vis, np.complex128)[:, None, None], n_corr, axis=2).astype(np.complex64)
        t_mjd_s = (np.asarray(table.time_jd, float) - _MJD0_JD) * 86400.0
        uvw = -np.stack([table.u, table.v, table.w], axis=1) * lam
        cols = {"UVW": uvw, "DATA": vis, "FLAG": np.zeros((n, 1, n_corr), bool), "SIGMA": sigma,
                "WEIGHT": (1.0 / sigma.astype(float) ** 2).astype(np.float32),
                "ANTENNA1": np.asarray(table.ant1, np.int32), "ANTENNA2": np.asarray(table.ant2, np.int32),
                "TIME": t_mjd_s, "TIME_CENTROID": t_mjd_s, "INTERVAL": np.full(n, table.integration_s),
                "EXPOSURE": np.full(n, table.integration_s), "SCAN_NUMBER": np.ones(n, np.int32),
                "STATE_ID": np.full(n, -1, np.int32)}
        for k, v in cols.items():
            main.putcol(k, v)
        n_ant = len(table.antenna_names)
        with ct.table(main.getkeyword("ANTENNA"), readonly=False, ack=False) as a:
            a.addrows(n_ant)
            a.putcol("NAME", list(table.antenna_names))
            a.putcol("STATION", list(table.antenna_names))
            a.putcol("POSITION", _itrf_positions(table))
            a.putcol("OFFSET", np.zeros((n_ant, 3)))
            a.putcol("DISH_DIAMETER", np.broadcast_to(np.asarray(table.antenna_diameter_m, float), (n_ant,)).copy())
            a.putcol("TYPE", ["GROUND-BASED"] * n_ant)
            a.putcol("MOUNT", ["ALT-AZ"] * n_ant)
        f_hz, bw_hz = table.freq_ghz * 1e9, table.bandwidth_ghz * 1e9
        with ct.table(main.getkeyword("SPECTRAL_WINDOW"), readonly=False, ack=False) as s:
            s.addrows(1)
            for k, v in {"NUM_CHAN": [1], "CHAN_FREQ": [[f_hz]], "CHAN_WIDTH": [[bw_hz]], "EFFECTIVE_BW": [[bw_hz]],
                         "RESOLUTION": [[bw_hz]], "REF_FREQUENCY": [f_hz], "TOTAL_BANDWIDTH": [bw_hz],
                         "MEAS_FREQ_REF": [5], "NET_SIDEBAND": [1], "NAME": ["sgdisc continuum"]}.items():
                s.putcol(k, np.asarray(v) if not isinstance(v[0], str) else v)
        with ct.table(main.getkeyword("POLARIZATION"), readonly=False, ack=False) as p:
            p.addrows(1)
            p.putcol("NUM_CORR", np.array([n_corr], np.int32))
            p.putcol("CORR_TYPE", np.array([corr], np.int32))
            prod = [[0, 0], [1, 1]][:n_corr] if n_corr == 2 else [[0, 0]]
            p.putcol("CORR_PRODUCT", np.array([prod], np.int32))
        with ct.table(main.getkeyword("DATA_DESCRIPTION"), readonly=False, ack=False) as d:
            d.addrows(1)
            d.putcol("SPECTRAL_WINDOW_ID", np.array([0], np.int32))
            d.putcol("POLARIZATION_ID", np.array([0], np.int32))
        direction = np.radians([[[table.ra_deg, table.dec_deg]]])  # (row, NUM_POLY + 1, 2), J2000
        with ct.table(main.getkeyword("FIELD"), readonly=False, ack=False) as fl:
            fl.addrows(1)
            for k in ("PHASE_DIR", "DELAY_DIR", "REFERENCE_DIR"):
                fl.putcol(k, direction)
            fl.putcol("NAME", [table.object_name])
            fl.putcol("CODE", [""])
            fl.putcol("TIME", np.array([t_mjd_s.min()]))
            fl.putcol("SOURCE_ID", np.array([-1], np.int32))
        with ct.table(main.getkeyword("FEED"), readonly=False, ack=False) as fe:
            fe.addrows(n_ant)
            fe.putcol("ANTENNA_ID", np.arange(n_ant, dtype=np.int32))
            fe.putcol("SPECTRAL_WINDOW_ID", np.full(n_ant, -1, np.int32))
            fe.putcol("NUM_RECEPTORS", np.full(n_ant, 2, np.int32))
            for k in range(n_ant):
                fe.putcell("POLARIZATION_TYPE", k, ["X", "Y"])
            fe.putcol("RECEPTOR_ANGLE", np.tile([0.0, np.pi / 2], (n_ant, 1)))
            fe.putcol("POL_RESPONSE", np.tile(np.eye(2, dtype=np.complex64), (n_ant, 1, 1)))
            fe.putcol("BEAM_OFFSET", np.zeros((n_ant, 2, 2)))
            fe.putcol("POSITION", np.zeros((n_ant, 3)))
            fe.putcol("TIME", np.full(n_ant, t_mjd_s.min()))
            fe.putcol("INTERVAL", np.full(n_ant, 0.0))
        with ct.table(main.getkeyword("OBSERVATION"), readonly=False, ack=False) as o:
            o.addrows(1)
            o.putcol("TELESCOPE_NAME", [table.telescope])
            o.putcol("OBSERVER", ["sgdisc"])
            o.putcol("PROJECT", ["sgdisc simulation"])
            o.putcol("TIME_RANGE", np.array([[t_mjd_s.min(), t_mjd_s.max()]]))
    finally:
        main.close()
    return path


def read_ms(path) -> UVTable:
    """Read a one-field, one-channel continuum Measurement Set (``write_ms``'s, or CASA's after
    ``split``/channel averaging) into a :class:`sgdisc.observe.uvfits.UVTable`: Stokes I from
    (XX + YY)/2 or (RR + LL)/2 with weight w_1 + w_2 (or a lone I column), unflagged rows only,
    DATA column, u, v, w = -UVW / lambda (module docstring)."""
    path = os.fspath(path)
    if not os.path.isfile(os.path.join(path, "table.dat")):
        raise ValueError(f"ms: {path!r} is not a Measurement Set (no table.dat)")
    ct = _casacore_tables()
    with ct.table(path, ack=False) as main:
        if "DATA" not in main.colnames():
            raise ValueError(f"ms: {path!r} has no DATA column")
        with ct.table(main.getkeyword("SPECTRAL_WINDOW"), ack=False) as s:
            chan = s.getcol("CHAN_FREQ")
            width = s.getcol("CHAN_WIDTH")
        if chan.shape != (1, 1):
            raise ValueError(f"ms: {path!r} has {chan.shape[0]} spectral window(s) x {chan.shape[1]} channel(s); "
                             "sgdisc reads one continuum channel (average with CASA split first)")
        with ct.table(main.getkeyword("FIELD"), ack=False) as fl:
            if fl.nrows() != 1:
                raise ValueError(f"ms: {path!r} has {fl.nrows()} fields; sgdisc reads one")
            ra, dec = np.degrees(fl.getcol("PHASE_DIR")[0, 0])
            name = fl.getcol("NAME")[0]
        with ct.table(main.getkeyword("POLARIZATION"), ack=False) as p:
            corr = [int(c) for c in p.getcol("CORR_TYPE")[0]]
        with ct.table(main.getkeyword("ANTENNA"), ack=False) as a:
            names = tuple(a.getcol("NAME"))
            diam = a.getcol("DISH_DIAMETER")
            itrf = a.getcol("POSITION")
        data = main.getcol("DATA")[:, 0, :]
        flag = main.getcol("FLAG")[:, 0, :] | main.getcol("FLAG_ROW")[:, None]
        weight = main.getcol("WEIGHT").astype(float)
        uvw = main.getcol("UVW")
        a1, a2 = main.getcol("ANTENNA1"), main.getcol("ANTENNA2")
        t = main.getcol("TIME")
        interval = float(np.median(main.getcol("INTERVAL")))
    pairs = {(9, 12), (5, 8)}  # XX YY, RR LL
    if len(corr) == 1 and corr[0] == 1:
        vis_i, w_i = data[:, 0], np.where(flag[:, 0], 0.0, weight[:, 0])
    elif len(corr) >= 2 and (corr[0], corr[-1]) in pairs:
        w1, w2 = (np.where(flag[:, k], 0.0, weight[:, k]) for k in (0, -1))
        w_i = w1 + w2
        vis_i = np.where(w_i > 0, (w1 * data[:, 0] + w2 * data[:, -1]) / np.where(w_i > 0, w_i, 1.0), 0.0)
    else:
        raise ValueError(f"ms: {path!r} has correlations {corr}; sgdisc reads I, XX/YY or RR/LL")
    keep = (w_i > 0) & (a1 != a2)
    if not keep.any():
        raise ValueError(f"ms: {path!r} has no unflagged cross-correlation with positive weight")
    lam = C_M_S / float(chan[0, 0])
    # Stokes I of (XX + YY)/2: weight w_XX + w_YY is the weight of the mean (1/sigma_I^2)
    return UVTable(
        u=-uvw[keep, 0] / lam, v=-uvw[keep, 1] / lam, w=-uvw[keep, 2] / lam, vis=vis_i[keep].astype(np.complex128),
        sigma=1.0 / np.sqrt(w_i[keep]), ant1=a1[keep], ant2=a2[keep], time_jd=t[keep] / 86400.0 + _MJD0_JD,
        freq_ghz=float(chan[0, 0]) / 1e9, bandwidth_ghz=abs(float(width[0, 0])) / 1e9, ra_deg=float(ra) % 360.0,
        dec_deg=float(dec), antenna_names=names,
        antenna_enu_m=_enu_offsets(itrf, UVTable.latitude_deg, UVTable.longitude_deg, UVTable.height_m),
        antenna_diameter_m=np.asarray(diam, float), integration_s=interval, object_name=str(name))
