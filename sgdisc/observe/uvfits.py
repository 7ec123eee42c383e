"""Visibilities out and in: random-groups UVFITS (AIPS Memo 117), the exchange format that CASA
``exportuvfits`` writes and ``importuvfits``, pyuvdata, AIPS and Difmap read.

    vt = uvfits.from_observation(obs)            # a uv-mode sgdisc.observe.Observation
    uvfits.write_uvfits("obs.uvfits", vt)
    vt2 = uvfits.read_uvfits("obs.uvfits")       # u, v, w [wavelengths], vis, sigma, weights...

File layout (what ``write_uvfits`` writes): one group per visibility (time-major, baselines
ant1 < ant2 in CASA order within a time), random parameters UU, VV, WW [s], BASELINE
(256 ant1 + ant2, 1-based), DATE [Julian date, UTC; PZERO holds the integer day] and INTTIM [s];
data axes COMPLEX (re, im, weight), STOKES (XX, YY: CRVAL3 = -5, CDELT3 = -1, the default, which
CASA's importuvfits needs; or Stokes I alone, CRVAL3 = 1),
FREQ (one channel: CRVAL4 = frequency, CDELT4 = bandwidth [Hz]), IF, RA, DEC (the phase centre,
also OBSRA/OBSDEC, EQUINOX 2000, FK5); BITPIX = -32 (float32, what CASA writes). An ``AIPS AN``
table carries the antennas of the configuration: ANNAME (pad), STABXYZ [m] in the rotated
earth-centred frame of Memo 117 (X towards the local meridian on the equator, Y east, Z to the
pole: TMS eq. 4.3 applied to the configuration's local east-north-up positions), ARRAYX/Y/Z (the
array centre, geocentric, from the WGS84 position below), DIAMETER [m].

Sign convention. sgdisc's visibilities are V(u, v) = sum I(l, m) exp(-2 pi i (u l + v m)) with
(u, v, w) = (x_ant2 - x_ant1)/lambda (docs/conventions.md). UVFITS (AIPS Memo 117, CASA's
exportuvfits, and pyuvdata's reader, which flips both back on reading) uses baselines
x_ant1 - x_ant2 with V = sum I exp(+2 pi i (u l + v m)): the same complex numbers on the opposite
uv points. So the file stores UU, VV, WW = -(u, v, w) lambda / c [s] and the data unchanged, and
:func:`read_uvfits` negates them back. Weights are 1/sigma^2 with sigma the noise of the real (or
imaginary) part of that correlation: Stokes I, sigma_I = sigma_vis/sqrt(2); XX and YY each carry
the per-polarisation sigma_vis (so that I = (XX + YY)/2 has weight w_XX + w_YY ... = 1/sigma_I^2;
sgdisc simulates Stokes I only, so XX = YY = V_I and the two share one noise realisation).
Checked with CASA 6.7.0 (importuvfits + tclean): MS UVW = -(u, v, w) lambda (CASA's x_ant1 - x_ant2),
DATA = sgdisc's V, WEIGHT = 1/(2 sigma_I^2) per polarisation, and a point source put 0.3" East,
0.1" North of the phase centre images at +0.3000" E, +0.1000" N (docs/observe.md).

Times. sgdisc's tracks are hour angles H; the file needs UTC. The track is placed on
``date`` (default 2000-01-01, the J2000.0 epoch, where the mean J2000 and apparent coordinates
differ least) at the UTC when the local apparent sidereal time at the array centre equals
RA + H (astropy, IERS-B UT1 bundled with astropy, no download). Readers that recompute uvw from
the antenna positions, the times and the J2000 phase centre (pyuvdata's check) then agree with the
stored uvw to the apparent-vs-J2000 offset of the phase centre (nutation and aberration, tens of
arcsec: <= 1.3e-4 of the baseline; measured with pyuvdata 3.2.8: 1.2 cm on C40-1, 0.5-0.9 m on
C40-8's 7 km, inside its 1 m tolerance, 1.0-1.9 m on C43-10's 16 km, where it may warn;
experiments/uvfits_external_check.py). sgdisc's tracks have no
precession (docs/observe.md, "What is approximate"); the stored uvw are the ones the visibilities
were computed at, exactly.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

__all__ = ["UVTable", "from_observation", "write_uvfits", "read_uvfits", "ALMA_LONGITUDE_DEG",
           "ALMA_HEIGHT_M", "C_M_S"]

C_M_S = 2.99792458e8
# ALMA array centre: longitude -67 d 45' 17" W, ellipsoidal height ~5050 m (ALMA Technical Handbook);
# the latitude is sgdisc.observe.arrays.ALMA_LATITUDE_DEG. Only the file's self-consistency
# (antenna positions vs uvw vs times) depends on these.
ALMA_LONGITUDE_DEG = -(67.0 + 45.0 / 60.0 + 17.0 / 3600.0)
ALMA_HEIGHT_M = 5050.0
_STOKES_CODE = {"I": (1,), "XXYY": (-5, -6)}


@dataclasses.dataclass(frozen=True, eq=False)
class UVTable:
    """Visibilities with their metadata, flat arrays of one entry per visibility (time-major).

    u, v, w [wavelengths] in sgdisc's convention (x_ant2 - x_ant1); vis [Jy] Stokes I with
    V = sum I exp(-2 pi i (u l + v m)); sigma [Jy] per real/imaginary part of Stokes I; ant1 < ant2
    0-based antenna indices; time_jd [UTC Julian date]; freq_ghz, bandwidth_ghz; ra_deg, dec_deg
    (phase centre, J2000); antenna_enu_m (n_ant, 3) local east-north-up [m], antenna_names,
    antenna_diameter_m; integration_s; latitude/longitude [deg] and height [m] of the array centre."""

    u: np.ndarray
    v: np.ndarray
    w: np.ndarray
    vis: np.ndarray
    sigma: np.ndarray
    ant1: np.ndarray
    ant2: np.ndarray
    time_jd: np.ndarray
    freq_ghz: float
    bandwidth_ghz: float
    ra_deg: float
    dec_deg: float
    antenna_enu_m: np.ndarray
    antenna_names: tuple
    antenna_diameter_m: np.ndarray
    integration_s: float = 10.0
    latitude_deg: float = -23.029167
    longitude_deg: float = ALMA_LONGITUDE_DEG
    height_m: float = ALMA_HEIGHT_M
    telescope: str = "ALMA"
    object_name: str = "sgdisc model"

    def __post_init__(self):
        n = np.size(self.u)
        for k in ("v", "w", "vis", "sigma", "ant1", "ant2", "time_jd"):
            if np.size(getattr(self, k)) != n:
                raise ValueError(f"{k}: needs one entry per visibility ({n}), got {np.size(getattr(self, k))}")
        if n == 0:
            raise ValueError("u: no visibilities")
        if not np.all(np.asarray(self.sigma) > 0):
            raise ValueError("sigma must be positive")
        if not self.freq_ghz > 0:
            raise ValueError(f"freq_ghz must be positive, got {self.freq_ghz}")

    @property
    def n_vis(self) -> int:
        return int(np.size(self.u))

    @property
    def weights(self) -> np.ndarray:
        """Stokes-I weights 1/sigma^2 [Jy^-2]."""
        return 1.0 / np.asarray(self.sigma) ** 2


def _hour_angles_to_jd(ha_rad, ra_deg, lon_deg, lat_deg, height_m, date):
    """UTC Julian dates at which the local apparent sidereal time is RA + H (the same sidereal day)."""
    from astropy import units as u
    from astropy.coordinates import EarthLocation, Longitude
    from astropy.time import Time
    from astropy.utils import iers

    iers.conf.auto_download = False  # IERS-B bundled with astropy covers 2000
    loc = EarthLocation.from_geodetic(lon_deg * u.deg, lat_deg * u.deg, height_m * u.m)
    t0 = Time(date, scale="utc", location=loc)
    lst0 = t0.sidereal_time("apparent").to_value(u.rad)
    h_c = float(np.mean(ha_rad))
    # solar seconds per radian of sidereal rotation
    rate = 2.0 * np.pi / 86164.0905
    target = np.radians(ra_deg) + h_c
    dt = Longitude((target - lst0) * u.rad).to_value(u.rad) / rate
    t_c = t0 + dt * u.s
    for _ in range(2):  # refine: the apparent sidereal time is not exactly linear
        err = Longitude((target - t_c.sidereal_time("apparent").to_value(u.rad)) * u.rad, wrap_angle=np.pi * u.rad)
        t_c = t_c + err.to_value(u.rad) / rate * u.s
    return (t_c + (np.asarray(ha_rad) - h_c) / rate * u.s).jd


def from_observation(obs, date: str = "2000-01-01T00:00:00", object_name: str = "sgdisc model") -> UVTable:
    """The noisy visibilities of a uv-mode :class:`sgdisc.observe.Observation`, with uvw, antenna
    pairs and UTC times of the scene's tracks (``date``: the day of the observation, see the
    module docstring) and sigma per part of Stokes I (sigma_vis / sqrt(2 n_channels))."""
    from . import arrays
    from . import uv as uvm
    from .simulate import coverage

    if getattr(obs, "mode", None) != "uv" or "vis" not in getattr(obs, "extras", {}):
        raise ValueError("obs: needs a uv-mode observation (it carries the visibilities)")
    sc = obs.scene
    cfg = arrays.load_config(sc.array)
    cov = coverage(sc)
    ha = uvm.hour_angles(sc.time_s, sc.integration_s, sc.ha_center_h)
    bl = arrays.baseline_enu(cfg.enu_m)
    _, _, w_m = uvm.uvw_tracks(bl, sc.latitude_deg, sc.dec_deg, ha)
    lam = C_M_S / (sc.freq_ghz * 1e9)
    vis = np.asarray(obs.extras["vis"])
    if vis.shape != cov.u.shape:
        raise ValueError(f"obs: visibilities shaped {vis.shape} do not match the scene's coverage {cov.u.shape}")
    i, j = np.triu_indices(cfg.n_antennas, k=1)
    n_t = ha.size
    # the phase centre: pixel N//2 of an observe_uv image (half a model pixel West and North of the
    # source, obs.ra_deg/dec_deg, for an even-size model), as OBSRA/OBSDEC of its FITS image
    from .fits import phase_centre

    ra0, dec0 = phase_centre(obs) if "source_pixel" in obs.extras else (float(obs.ra_deg), float(sc.dec_deg))
    jd = _hour_angles_to_jd(ha, ra0, ALMA_LONGITUDE_DEG, sc.latitude_deg, ALMA_HEIGHT_M, date)
    sig = np.asarray(cov.sigma_vis) / np.sqrt(2.0 * sc.n_channels)
    return UVTable(
        u=cov.u.ravel(), v=cov.v.ravel(), w=(w_m / lam).ravel(), vis=vis.ravel(), sigma=sig.ravel(),
        ant1=np.tile(i, n_t), ant2=np.tile(j, n_t), time_jd=np.repeat(jd, i.size),
        freq_ghz=float(sc.freq_ghz), bandwidth_ghz=float(sc.bandwidth_ghz) / sc.n_channels,
        ra_deg=ra0, dec_deg=dec0, antenna_enu_m=cfg.enu_m,
        antenna_names=tuple(cfg.pads), antenna_diameter_m=cfg.diameter_m,
        integration_s=float(sc.integration_s), latitude_deg=float(sc.latitude_deg), object_name=object_name)


def _enu_to_rotated_ecef(enu, lat_deg):
    """Local (E, N, U) -> Memo 117's rotated earth-centred frame (TMS eq. 4.3, geodetic latitude)."""
    from .uv import enu_to_equatorial

    return enu_to_equatorial(np.asarray(enu, float), np.radians(lat_deg))


def write_uvfits(path, table: UVTable, stokes: str = "XXYY", overwrite: bool = True) -> None:
    """Write ``table`` as a random-groups UVFITS file (layout and sign convention: module docstring).

    ``stokes``: 'XXYY' (default: two linear correlations XX = YY = V_I, each with the
    per-polarisation weight 1/(2 sigma_I^2); CASA's importuvfits refuses a file holding Stokes I
    alone, "Stokes I cannot be decomposed into proper correlation types") or 'I' (one Stokes I
    correlation; pyuvdata, AIPS and Difmap read it)."""
    from astropy import units as u
    from astropy.coordinates import EarthLocation
    from astropy.io import fits
    from astropy.time import Time

    if stokes not in _STOKES_CODE:
        raise ValueError(f"stokes must be 'I' or 'XXYY', got {stokes!r}")
    d = os.path.dirname(os.fspath(path))
    if d and not os.path.isdir(d):
        raise ValueError(f"path: directory {d!r} does not exist")
    t = table
    n_ant = int(np.shape(t.antenna_enu_m)[0])
    if n_ant > 255:
        raise ValueError(f"antenna_enu_m: the BASELINE parameter encodes at most 255 antennas, got {n_ant}")
    a1, a2 = np.asarray(t.ant1, int), np.asarray(t.ant2, int)
    if np.any(a1 < 0) or np.any(a2 >= n_ant) or np.any(a1 >= a2):
        raise ValueError("ant1/ant2: need 0 <= ant1 < ant2 < n_antennas")
    nu = t.freq_ghz * 1e9
    codes = _STOKES_CODE[stokes]
    n = t.n_vis
    vis = np.asarray(t.vis, np.complex128).ravel()
    wt = t.weights.ravel() / (2.0 if stokes == "XXYY" else 1.0)
    data = np.zeros((n, 1, 1, 1, 1, len(codes), 3), np.float32)
    data[..., 0] = vis.real[:, None, None, None, None, None]
    data[..., 1] = vis.imag[:, None, None, None, None, None]
    data[..., 2] = wt[:, None, None, None, None, None]
    jd = np.asarray(t.time_jd, np.float64).ravel()
    jd0 = np.floor(jd.min() - 0.5) + 0.5  # 0h UTC of the first day
    pars = {
        "UU": -np.asarray(t.u, float).ravel() / nu,  # -(x2 - x1)/c: Memo 117's x1 - x2, in seconds
        "VV": -np.asarray(t.v, float).ravel() / nu,
        "WW": -np.asarray(t.w, float).ravel() / nu,
        "BASELINE": 256.0 * (a1 + 1) + (a2 + 1),
        "DATE": jd - jd0,
        "INTTIM": np.full(n, float(t.integration_s)),
    }
    gd = fits.GroupData(data, parnames=list(pars), pardata=list(pars.values()), bitpix=-32)
    hdu = fits.GroupsHDU(gd)
    h = hdu.header
    for k, name in enumerate(pars, start=1):
        h[f"PSCAL{k}"] = 1.0
        h[f"PZERO{k}"] = float(jd0) if name == "DATE" else 0.0
    date_obs = Time(jd0, format="jd", scale="utc").strftime("%Y-%m-%d")
    axes = [("COMPLEX", 1.0, 1.0), ("STOKES", float(codes[0]), -1.0), ("FREQ", nu, t.bandwidth_ghz * 1e9),
            ("IF", 1.0, 1.0), ("RA", float(t.ra_deg), 1.0), ("DEC", float(t.dec_deg), 1.0)]
    for k, (ct, cv, cd) in enumerate(axes, start=2):
        h[f"CTYPE{k}"] = ct
        h[f"CRVAL{k}"] = cv
        h[f"CDELT{k}"] = cd
        h[f"CRPIX{k}"] = 1.0
        h[f"CROTA{k}"] = 0.0
    h["BUNIT"] = "JY"
    h["BSCALE"] = 1.0
    h["BZERO"] = 0.0
    h["OBJECT"] = t.object_name[:68]
    h["TELESCOP"] = t.telescope
    h["INSTRUME"] = t.telescope
    h["OBSERVER"] = "sgdisc"
    h["DATE-OBS"] = date_obs
    h["EPOCH"] = 2000.0
    h["EQUINOX"] = 2000.0
    # no RADESYS: EQUINOX/EPOCH 2000 means FK5 (FITS Paper II); pyuvdata 3.2 rejects the
    # upper-case RADESYS = 'FK5' that the FITS standard spells
    h["OBSRA"] = float(t.ra_deg)
    h["OBSDEC"] = float(t.dec_deg)
    h["SPECSYS"] = "TOPOCENT"
    h["LAT"] = float(t.latitude_deg)
    h["LON"] = float(t.longitude_deg)
    h["ALT"] = float(t.height_m)
    h["ORIGIN"] = "sgdisc"
    h.add_history("sgdisc: UU,VV,WW = -(x_ant2 - x_ant1)/c, DATA = sum I exp(+2 pi i (UU l + VV m) nu);")
    h.add_history("sgdisc: weights 1/sigma^2 per real/imaginary part")

    loc = EarthLocation.from_geodetic(t.longitude_deg * u.deg, t.latitude_deg * u.deg, t.height_m * u.m)
    xyz = _enu_to_rotated_ecef(t.antenna_enu_m, t.latitude_deg)
    names = [str(s)[:8] for s in t.antenna_names]
    cols = [
        fits.Column(name="ANNAME", format="8A", array=np.array(names)),
        fits.Column(name="STABXYZ", format="3D", unit="METERS", array=xyz),
        fits.Column(name="NOSTA", format="1J", array=np.arange(1, n_ant + 1)),
        fits.Column(name="MNTSTA", format="1J", array=np.zeros(n_ant, int)),
        fits.Column(name="STAXOF", format="1E", unit="METERS", array=np.zeros(n_ant)),
        fits.Column(name="POLTYA", format="1A", array=np.array(["X"] * n_ant)),
        fits.Column(name="POLAA", format="1E", unit="DEGREES", array=np.zeros(n_ant)),
        fits.Column(name="POLTYB", format="1A", array=np.array(["Y"] * n_ant)),
        fits.Column(name="POLAB", format="1E", unit="DEGREES", array=np.full(n_ant, 90.0)),
        fits.Column(name="DIAMETER", format="1E", unit="METERS", array=np.asarray(t.antenna_diameter_m, float)),
    ]
    an = fits.BinTableHDU.from_columns(cols)
    ah = an.header
    ah["EXTNAME"] = "AIPS AN"
    ah["EXTVER"] = 1
    ah["ARRAYX"] = float(loc.x.to_value(u.m))
    ah["ARRAYY"] = float(loc.y.to_value(u.m))
    ah["ARRAYZ"] = float(loc.z.to_value(u.m))
    ah["FRAME"] = "ITRF"
    ah["FREQ"] = nu
    ah["RDATE"] = date_obs
    t0 = Time(jd0, format="jd", scale="utc")
    ah["GSTIA0"] = float(t0.sidereal_time("apparent", "greenwich").deg)
    ah["DEGPDY"] = 360.9856438593
    ah["UT1UTC"] = float(t0.delta_ut1_utc)
    ah["IATUTC"] = float((t0.tai.jd - t0.utc.jd) * 86400.0)
    ah["TIMESYS"] = "UTC"
    ah["ARRNAM"] = t.telescope
    ah["NUMORB"] = 0
    ah["NOPCAL"] = 0
    ah["NO_IF"] = 1
    ah["FREQID"] = 1
    ah["POLTYPE"] = "X-Y LIN"
    ah["POLARX"] = 0.0
    ah["POLARY"] = 0.0
    ah["DATUTC"] = 0.0
    ah["XYZHAND"] = "RIGHT"
    fits.HDUList([hdu, an]).writeto(path, overwrite=overwrite)


def read_uvfits(path) -> UVTable:
    """Read a single-source, single-channel random-groups UVFITS file (as written by
    :func:`write_uvfits` or CASA's ``exportuvfits`` of a continuum MS) back into sgdisc's
    convention: u, v, w = -(UU, VV, WW) nu [wavelengths], vis unchanged; Stokes I from an I
    correlation or from (XX + YY)/2 (or (RR + LL)/2), sigma = 1/sqrt(weight_I) with
    weight_I = 4 / (1/w_XX + 1/w_YY). Visibilities with a non-positive weight (flagged) are dropped."""
    from astropy.io import fits

    try:
        hdul = fits.open(path, memmap=False)
    except (OSError, FileNotFoundError) as exc:
        raise ValueError(f"{path}: cannot read UVFITS ({exc})") from None
    with hdul:
        g = hdul[0]
        if not getattr(g.header, "get", None) or not g.header.get("GROUPS", False):
            raise ValueError(f"{path}: not a random-groups UVFITS file (GROUPS = T missing)")
        h = g.header
        axes = {str(h.get(f"CTYPE{k}", "")).strip().upper(): k for k in range(2, int(h["NAXIS"]) + 1)}
        for need in ("COMPLEX", "STOKES", "FREQ"):
            if need not in axes:
                raise ValueError(f"{path}: no {need} axis")
        data = np.asarray(g.data.data, np.float64)  # (n, ..., in FITS axis order reversed)
        # move to (n, freq, stokes, complex), collapsing singleton IF/RA/DEC axes
        order = [axes[k] for k in ("FREQ", "STOKES", "COMPLEX")]
        nd = data.ndim
        perm = [0] + [nd - (k - 1) for k in order]
        rest = [a for a in range(nd) if a not in perm]
        if any(data.shape[a] != 1 for a in rest):
            raise ValueError(f"{path}: only one IF and one source (pointing) are supported")
        arr = np.transpose(data, perm + rest).reshape(data.shape[0], data.shape[perm[1]], data.shape[perm[2]], 3)
        if arr.shape[1] != 1:
            raise ValueError(f"{path}: {arr.shape[1]} channels; sgdisc reads one continuum channel")
        arr = arr[:, 0]
        ks = axes["STOKES"]
        scode = float(h[f"CRVAL{ks}"]) + (np.arange(arr.shape[1]) + 1 - float(h.get(f"CRPIX{ks}", 1.0))) * float(h[f"CDELT{ks}"])
        scode = np.round(scode).astype(int).tolist()
        re, im, wt = arr[..., 0], arr[..., 1], arr[..., 2]
        if 1 in scode:
            p = scode.index(1)
            vis = re[:, p] + 1j * im[:, p]
            w_i = wt[:, p]
        else:
            pair = next(((a, b) for a, b in ((-5, -6), (-1, -2)) if a in scode and b in scode), None)
            if pair is None:
                raise ValueError(f"{path}: needs Stokes I or both XX/YY (or RR/LL) correlations, got codes {scode}")
            pa, pb = scode.index(pair[0]), scode.index(pair[1])
            vis = 0.5 * ((re[:, pa] + re[:, pb]) + 1j * (im[:, pa] + im[:, pb]))
            wa, wb = wt[:, pa], wt[:, pb]
            with np.errstate(divide="ignore", invalid="ignore"):
                w_i = np.where((wa > 0) & (wb > 0), 4.0 / (1.0 / wa + 1.0 / wb), 0.0)
        kf = axes["FREQ"]
        nu = float(h[f"CRVAL{kf}"])
        bw = abs(float(h.get(f"CDELT{kf}", 0.0)))
        pn = [s.strip().upper() for s in g.data.parnames]

        def par(name):  # by name: astropy sums repeated parameters (DATE, DATE) and applies PZERO
            for a in (name, name + "--", name + "---SIN"):
                if a in pn:
                    return np.asarray(g.data.par(g.data.parnames[pn.index(a)]), np.float64)
            raise ValueError(f"{path}: no {name} random parameter")

        uu, vv, ww = par("UU"), par("VV"), par("WW")
        if "BASELINE" in pn:
            b = np.round(par("BASELINE")).astype(int)
            a1, a2 = b // 256 - 1, b % 256 - 1
        else:
            a1, a2 = np.round(par("ANTENNA1")).astype(int) - 1, np.round(par("ANTENNA2")).astype(int) - 1
        jd = par("DATE")
        inttim = float(np.median(par("INTTIM"))) if "INTTIM" in pn else 0.0
        ra = float(h.get("OBSRA", h.get(f"CRVAL{axes.get('RA', 0)}", 0.0)))
        dec = float(h.get("OBSDEC", h.get(f"CRVAL{axes.get('DEC', 0)}", 0.0)))
        names, enu, diam = (), np.zeros((0, 3)), np.zeros(0)
        lat = float(h.get("LAT", -23.029167))
        lon = float(h.get("LON", ALMA_LONGITUDE_DEG))
        alt = float(h.get("ALT", ALMA_HEIGHT_M))
        if "AIPS AN" in hdul:
            an = hdul["AIPS AN"].data
            names = tuple(str(s).strip() for s in an["ANNAME"])
            xyz = np.asarray(an["STABXYZ"], float)
            sl, cl = np.sin(np.radians(lat)), np.cos(np.radians(lat))
            # inverse of TMS eq. 4.3: E = Y, N = -sin(phi) X + cos(phi) Z, U = cos(phi) X + sin(phi) Z
            enu = np.stack([xyz[:, 1], -sl * xyz[:, 0] + cl * xyz[:, 2], cl * xyz[:, 0] + sl * xyz[:, 2]], axis=-1)
            diam = np.asarray(an["DIAMETER"], float) if "DIAMETER" in an.columns.names else np.full(len(names), 12.0)
        tel = str(h.get("TELESCOP", "ALMA")).strip()
        obj = str(h.get("OBJECT", "")).strip()
    keep = w_i > 0
    if not np.any(keep):
        raise ValueError(f"{path}: every visibility is flagged (weight <= 0)")
    return UVTable(
        u=-uu[keep] * nu, v=-vv[keep] * nu, w=-ww[keep] * nu, vis=vis[keep], sigma=1.0 / np.sqrt(w_i[keep]),
        ant1=a1[keep], ant2=a2[keep], time_jd=jd[keep], freq_ghz=nu / 1e9, bandwidth_ghz=bw / 1e9,
        ra_deg=ra, dec_deg=dec, antenna_enu_m=enu, antenna_names=names, antenna_diameter_m=diam,
        integration_s=inttim, latitude_deg=lat, longitude_deg=lon, height_m=alt, telescope=tel, object_name=obj)
