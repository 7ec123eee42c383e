"""End-to-end check against CASA simobserve (run with casatools + casatasks, never a dependency).

    python -c "import sgdisc; from sgdisc.observe import powerlaw_disc, write_sky_model; \\
        write_sky_model('model64.fits', powerlaw_disc(npix=64, pixel_arcsec=0.05, ra_deg=240.0))"
    CASASITECONFIG=/abs/path/config.py python experiments/casa_simobserve_check.py WORKDIR model64.fits

Runs simobserve on an sgdisc sky model as written (no edits): C40-1 (alma.cycle4.1.cfg),
60 s of 10 s integrations at transit, refdate 2014/05/21, thermalnoise='tsys-atm', PWV 1.262 mm,
t_ground 270 K. Writes tests/data/casa/simobserve_c40-1.json with: the UVW, antenna pairs and
noiseless XX visibilities of a subset of rows (every 13th row), the time stamps, and the standard
deviation of (noisy - noiseless) per polarisation and part over all rows.
CASA writes casa-*.log files into the working directory: run it from a scratch directory.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main(workdir, model):
    from casatasks import simobserve
    from casatools import table

    os.chdir(workdir)
    proj = "sgd"
    simobserve(project=proj, skymodel=os.path.abspath(model), integration="10s", obsmode="int",
               antennalist="alma.cycle4.1.cfg", refdate="2014/05/21", hourangle="transit", totaltime="60s",
               thermalnoise="tsys-atm", user_pwv=1.262, t_ground=270.0, seed=11111, graphics="none",
               overwrite=True, verbose=False)
    tb = table()
    base = os.path.join(proj, f"{proj}.alma.cycle4.1")
    tb.open(base + ".ms")
    uvw = tb.getcol("UVW")
    a1, a2 = tb.getcol("ANTENNA1"), tb.getcol("ANTENNA2")
    t = tb.getcol("TIME")
    clean = tb.getcol("DATA")[:, 0, :]  # (npol, nrow)
    tb.close()
    tb.open(base + ".noisy.ms")
    noisy = tb.getcol("DATA")[:, 0, :]
    tb.close()
    cross = a1 != a2
    d = (noisy - clean)[:, cross]
    sel = np.nonzero(cross)[0][::13]
    out = {
        "model": os.path.basename(model), "config": "alma.cycle4.1.cfg", "pwv_mm": 1.262, "integration_s": 10.0,
        "n_rows": int(cross.sum()), "times_unique_s": sorted(set(float(x) for x in t)),
        "noise_std_jy": {"re_xx": float(np.std(d[0].real)), "im_xx": float(np.std(d[0].imag)),
                         "re_yy": float(np.std(d[-1].real)), "im_yy": float(np.std(d[-1].imag))},
        "rows": [{"a1": int(a1[i]), "a2": int(a2[i]), "time": float(t[i]), "uvw_m": [float(x) for x in uvw[:, i]],
                  "vis_xx": [float(clean[0, i].real), float(clean[0, i].imag)]} for i in sel],
    }
    with open(os.path.join(ROOT, "tests", "data", "casa", "simobserve_c40-1.json"), "w") as fh:
        json.dump(out, fh, indent=1)
    print(json.dumps(out["noise_std_jy"]), out["n_rows"], len(out["rows"]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
