"""Checks of sgdisc's conventions against CASA itself (run with casatools, never a dependency).

    python -c "import sgdisc; from sgdisc.observe import powerlaw_disc, write_sky_model; \
        write_sky_model('model64.fits', powerlaw_disc(npix=64, pixel_arcsec=0.05, ra_deg=240.0))"
    CASASITECONFIG=/abs/path/config.py python experiments/casa_checks.py WORKDIR [model64.fits]

1. Sign and baseline convention (writes tests/data/casa/sign_convention.json):
Simulates (casatools.simulator, noiseless) one 10 s integration of 3 ALMA antennas observing a
1 Jy point source offset by +1" in RA (East) and +2" in Dec (North) from the phase centre,
reads UVW, ANTENNA1/2 and DATA from the MeasurementSet and reports which of
exp(-2 pi i (u l + v m)) and exp(+2 pi i (u l + v m)) the data follow, and whether
UVW = x(ANTENNA2) - x(ANTENNA1).

2. With a FITS path: how CASA's image tool reads an sgdisc sky model (shape, unit, axes,
   increments, reference pixel/value, rest frequency, Stokes, flux) -> tests/data/casa/fits_casa_read.json.
CASA writes a casa-*.log file into the working directory: run it from a scratch directory.
"""

from __future__ import annotations

import json
import os
import shutil
import sys

import numpy as np

from casatools import componentlist, image, measures, simulator, table

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(workdir="."):
    ms = os.path.join(workdir, "sign.ms")
    cl_path = os.path.join(workdir, "pt.cl")
    for p in (ms, cl_path):
        shutil.rmtree(p, ignore_errors=True)
    me = measures()
    ra0, dec0 = "16h00m00s", "-24d00m00s"
    cl = componentlist()
    d = me.direction("J2000", ra0, dec0)
    dra = np.radians(1.0 / 3600.0) / np.cos(np.radians(-24.0))  # +1" on the sky towards East
    src = me.direction("J2000", f"{d['m0']['value'] + dra}rad", f"{d['m1']['value'] + np.radians(2.0 / 3600)}rad")
    cl.addcomponent(dir=src, flux=1.0, fluxunit="Jy", freq="220GHz", shape="point")
    cl.rename(cl_path)
    cl.close()
    sm = simulator()
    sm.open(ms)
    enu = np.array([[0.0, 0.0, 0.0], [300.0, 0.0, 0.0], [0.0, 500.0, 0.0]])
    obs = me.observatory("ALMA")
    sm.setconfig(telescopename="ALMA", x=enu[:, 0], y=enu[:, 1], z=enu[:, 2], dishdiameter=[12.0] * 3,
                 mount=["alt-az"] * 3, antname=["A1", "A2", "A3"], padname=["P1", "P2", "P3"],
                 coordsystem="local", referencelocation=obs)
    sm.setspwindow(spwname="b6", freq="220GHz", deltafreq="7.5GHz", freqresolution="7.5GHz", nchannels=1,
                   stokes="XX YY")
    sm.setfeed(mode="perfect X Y")
    sm.setfield(sourcename="pt", sourcedirection=d)
    sm.setlimits(shadowlimit=0.0, elevationlimit="0deg")
    sm.setauto(autocorrwt=0.0)
    sm.settimes(integrationtime="10s", usehourangle=True, referencetime=me.epoch("UTC", "2014/05/21"))
    sm.observe("pt", "b6", starttime="-5s", stoptime="5s")
    sm.predict(complist=cl_path)
    sm.close()
    tb = table()
    tb.open(ms)
    uvw = tb.getcol("UVW")  # (3, nrow) metres
    a1, a2 = tb.getcol("ANTENNA1"), tb.getcol("ANTENNA2")
    data = tb.getcol("DATA")[0, 0]  # XX
    tb.close()
    lam = 2.99792458e8 / 220e9
    l, m = np.radians(1.0 / 3600), np.radians(2.0 / 3600)
    u, v = uvw[0] / lam, uvw[1] / lam
    neg = np.exp(-2j * np.pi * (u * l + v * m))
    pos = np.exp(+2j * np.pi * (u * l + v * m))
    res = {
        "casatools": "see pip", "rows": int(len(a1)),
        "antenna1": a1.tolist(), "antenna2": a2.tolist(), "uvw_m": uvw.T.tolist(),
        "data_re_im": [[float(x.real), float(x.imag)] for x in data],
        "max_dev_from_exp_minus": float(np.max(np.abs(data - neg))),
        "max_dev_from_exp_plus": float(np.max(np.abs(data - pos))),
        # sign of u for the East-West baseline A1 -> A2 (A2 is 300 m East of A1)
        "u_of_A1_A2_m": float(uvw[0][(a1 == 0) & (a2 == 1)][0]),
    }
    res["sign"] = "exp(-2 pi i (u l + v m))" if res["max_dev_from_exp_minus"] < res["max_dev_from_exp_plus"] else "exp(+2 pi i (u l + v m))"
    res["baseline"] = "x(ANTENNA2) - x(ANTENNA1)" if res["u_of_A1_A2_m"] > 0 else "x(ANTENNA1) - x(ANTENNA2)"
    out = os.path.join(ROOT, "tests", "data", "casa", "sign_convention.json")
    with open(out, "w") as fh:
        json.dump(res, fh, indent=1)
    print(json.dumps({k: res[k] for k in ("sign", "baseline", "max_dev_from_exp_minus", "max_dev_from_exp_plus",
                                          "u_of_A1_A2_m")}, indent=1))
    return 0


def fits_check(path):
    ia = image()
    ia.open(path)
    cs = ia.coordsys()
    out = {"file": os.path.basename(path), "shape": [int(x) for x in ia.shape()], "brightnessunit": ia.brightnessunit(),
           "increment": [float(x) for x in cs.increment()["numeric"]],
           "referencevalue": [float(x) for x in cs.referencevalue()["numeric"]],
           "referencepixel": [float(x) for x in cs.referencepixel()["numeric"]],
           "axes": list(cs.names()), "units": list(cs.units()), "projection": cs.projection()["type"],
           "restfrequency_hz": float(cs.restfrequency()["value"][0]), "stokes": list(cs.stokes()),
           "flux_sum": float(ia.statistics()["sum"][0])}
    ia.close()
    with open(os.path.join(ROOT, "tests", "data", "casa", "fits_casa_read.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
    if len(sys.argv) > 2:
        fits_check(sys.argv[2])
