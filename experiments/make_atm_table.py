"""Generate sgdisc/data/atmosphere/alma_atm.npz with CASA's ATM model (casatools.atmosphere).

Run once, in a separate virtual environment that has casatools (never a dependency of
sgdisc)::

    CASASITECONFIG=/abs/path/config.py python experiments/make_atm_table.py

The site profile is the one CASA's simulator (AtmosCorruptor::initAtm) uses for
``thermalnoise='tsys-atm'``: altitude 5000 m, ground T 270 K, P 560 mbar, relative humidity
20 %, water scale height 2 km, lapse rate -5.6 K/km, top 48 km, pressure step 10 mbar
(factor 1.2), tropical atmosphere (type 1).

Tabulated (monochromatic, one ATM channel per grid frequency):
  tau_dry[f]            zenith dry opacity
  tau_wet_per_mm[f]     zenith wet opacity per mm of PWV (ATM's wet opacity is linear in PWV)
  tebb_sky[f, p, a]     equivalent blackbody sky temperature [K] (CMB 2.73 K behind the
                        atmosphere), perfect sky coupling, at PWV p and air mass a.
Spillover mixing with the ground (eta_s = 0.95, T_ground = 270 K) is applied in
``sgdisc.observe.atmosphere``, not here. Direct ATM values at a few check points (band
centres, paper PWVs, off-grid air mass, spillover 0.95) go to tests/data/casa/atm_checkpoints.json.
CASA writes a casa-*.log file into the working directory: run it from a scratch directory.
"""

from __future__ import annotations

import json
import os
import sys
import time

import numpy as np

from casatools import atmosphere

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT_TABLE = os.path.join(ROOT, "sgdisc", "data", "atmosphere", "alma_atm.npz")
OUT_CHECK = os.path.join(ROOT, "tests", "data", "casa", "atm_checkpoints.json")

F_MIN, F_MAX, DF = 84.0, 950.0, 0.5  # GHz (T_ebb grid)
DF_FINE = 0.05  # GHz (opacity grid: resolves the line wings for off-grid frequencies)
PWV = np.array([0.3, 0.472, 0.658, 0.913, 1.0, 1.262, 1.5, 1.796, 2.0, 2.5, 2.748, 2.784, 3.5, 4.0, 5.0])
AIRMASS = np.array([1.0, 1.02, 1.05, 1.1, 1.2, 1.35, 1.5, 1.75, 2.0, 2.5, 3.0])
CHECKS = [  # (freq GHz, pwv mm, elevation deg)
    (220.0, 1.262, 89.0), (220.0, 2.784, 89.0), (220.0, 1.262, 83.0), (220.0, 1.262, 76.0),
    (345.0, 1.262, 89.0), (460.0, 1.262, 89.0), (680.0, 0.472, 89.0), (680.0, 0.472, 60.0),
    (100.0, 0.8, 70.0), (850.0, 0.35, 65.0),
]
# plus off-grid points in the ALMA windows (frequency, PWV and elevation all off the grid)
_rng = np.random.default_rng(2016)
for _lo, _hi in ((90.0, 115.0), (211.0, 275.0), (275.0, 373.0), (385.0, 500.0), (602.0, 720.0), (787.0, 950.0)):
    for _ in range(2):
        CHECKS.append((round(float(_rng.uniform(_lo, _hi)), 3), round(float(_rng.uniform(0.35, 3.0)), 3),
                       round(float(_rng.uniform(40.0, 88.0)), 2)))


def init_profile(at):
    at.initAtmProfile(
        altitude={"value": 5000.0, "unit": "m"}, temperature={"value": 270.0, "unit": "K"},
        pressure={"value": 560.0, "unit": "mbar"}, maxAltitude={"value": 48.0, "unit": "km"},
        humidity=20.0, dTem_dh={"value": -5.6, "unit": "K/km"}, dP={"value": 10.0, "unit": "mbar"},
        dPm=1.2, h0={"value": 2.0, "unit": "km"}, atmType=1,
    )


def _val(q):
    return float(np.atleast_1d(q["value"] if isinstance(q, dict) else q)[0])


def main() -> int:
    t0 = time.time()
    freqs = np.round(np.arange(F_MIN, F_MAX + 0.5 * DF, DF), 6)
    at = atmosphere()
    init_profile(at)
    nf = freqs.size
    at.initSpectralWindow(1, {"value": 0.5 * (freqs[0] + freqs[-1]), "unit": "GHz"},
                          {"value": nf * DF, "unit": "GHz"}, {"value": DF, "unit": "GHz"})
    if at.getNumChan(0) != nf:
        raise SystemExit(f"ATM made {at.getNumChan(0)} channels, expected {nf}")
    fa = np.array([_val(at.getChanFreq(i, 0)) for i in range(nf)])
    if np.max(np.abs(fa - freqs)) > 1e-6:
        raise SystemExit(f"ATM channel frequencies differ from the grid by {np.max(np.abs(fa - freqs))} GHz")
    at.setUserWH2O({"value": 1.0, "unit": "mm"})
    tau_dry = np.array([_val(at.getDryOpacity(i, 0)) for i in range(nf)])
    tau_wet = np.array([_val(at.getWetOpacity(i, 0)) for i in range(nf)])
    # fine opacity grid in a second ATM instance
    fine = np.round(np.arange(F_MIN, F_MAX + 0.5 * DF_FINE, DF_FINE), 6)
    af = atmosphere()
    init_profile(af)
    af.initSpectralWindow(1, {"value": 0.5 * (fine[0] + fine[-1]), "unit": "GHz"},
                          {"value": fine.size * DF_FINE, "unit": "GHz"}, {"value": DF_FINE, "unit": "GHz"})
    if af.getNumChan(0) != fine.size:
        raise SystemExit(f"ATM made {af.getNumChan(0)} fine channels, expected {fine.size}")
    af.setUserWH2O({"value": 1.0, "unit": "mm"})
    tau_dry_fine = np.asarray(af.getDryOpacitySpec(0)[1], dtype=float)
    tau_wet_fine = np.asarray(af.getWetOpacitySpec(0)[1]["value"], dtype=float)
    f_chk = np.array([_val(af.getChanFreq(i, 0)) for i in (0, fine.size // 2, fine.size - 1)])
    if np.max(np.abs(f_chk - fine[[0, fine.size // 2, -1]])) > 1e-6:
        raise SystemExit("ATM fine channel frequencies differ from the grid")
    if np.max(np.abs(tau_dry_fine[::10] - tau_dry)) > 1e-9 * max(1.0, tau_dry.max()):
        raise SystemExit("fine and coarse dry opacities disagree at common nodes")
    af.done()
    print(f"fine opacity grid done ({time.time() - t0:.1f} s)", flush=True)
    tebb = np.zeros((nf, PWV.size, AIRMASS.size))
    for ip, p in enumerate(PWV):
        at.setUserWH2O({"value": float(p), "unit": "mm"})
        wet_p = np.array([_val(at.getWetOpacity(i, 0)) for i in range(0, nf, 97)])
        lin = np.max(np.abs(wet_p - p * tau_wet[::97]) / np.maximum(p * tau_wet[::97], 1e-30))
        if lin > 1e-6:
            raise SystemExit(f"wet opacity is not linear in PWV (rel. dev {lin:g} at {p} mm)")
        for ia, a in enumerate(AIRMASS):
            at.setAirMass(float(a))
            tebb[:, ip, ia] = np.asarray(at.getTebbSkySpec(0)[1]["value"], dtype=float)
        print(f"pwv {p} done ({time.time() - t0:.1f} s)", flush=True)
    os.makedirs(os.path.dirname(OUT_TABLE), exist_ok=True)
    np.savez_compressed(
        OUT_TABLE, freq_ghz=freqs, pwv_mm=PWV, airmass=AIRMASS, tau_dry=tau_dry,
        tau_wet_per_mm=tau_wet, freq_fine_ghz=fine, tau_dry_fine=tau_dry_fine,
        tau_wet_per_mm_fine=tau_wet_fine, tebb_sky=tebb.astype(np.float32), atm_version=str(at.getAtmVersion()),
    )
    checks = []
    for f, p, el in CHECKS:
        a2 = atmosphere()
        init_profile(a2)
        a2.initSpectralWindow(1, {"value": f, "unit": "GHz"}, {"value": 7.5, "unit": "GHz"}, {"value": 7.5, "unit": "GHz"})
        a2.setUserWH2O({"value": p, "unit": "mm"})
        X = 1.0 / np.sin(np.radians(el))
        a2.setAirMass(float(X))
        tau0 = _val(a2.getDryOpacity(0, 0)) + _val(a2.getWetOpacity(0, 0))
        tsky = _val(a2.getTebbSky(0, 0))
        checks.append({"freq_ghz": f, "pwv_mm": p, "elevation_deg": el, "airmass": X,
                       "tau0": tau0, "tebb_sky_K": tsky})
        a2.done()
    meta = {"generator": "experiments/make_atm_table.py", "casatools": _casatools_version(),
            "atm_version": str(at.getAtmVersion()), "checks": checks}
    with open(OUT_CHECK, "w") as fh:
        json.dump(meta, fh, indent=1)
    at.done()
    print(f"wrote {OUT_TABLE} and {OUT_CHECK} in {time.time() - t0:.1f} s")
    return 0


def _casatools_version():
    import casatools
    return getattr(casatools, "__version__", getattr(casatools, "version_string", lambda: "?")())


if __name__ == "__main__":
    sys.exit(main())
