"""sgdisc's UVFITS read by the field's tools: pyuvdata (UVData) and CASA (importuvfits + tclean).

    python experiments/uvfits_external_check.py WORKDIR --pyuvdata-python VENV1/bin/python \
        --casa-python VENV2/bin/python --casa-config /abs/path/config.py

Neither tool is an sgdisc dependency: pyuvdata 3.2 needs numpy < 2.4 (through numba) and CASA
brings its own 2 GB; install each in its own venv outside the repository
(``pip install pyuvdata``; ``pip install casatools casatasks casadata six`` plus the offline
config of the shared CASA reference README). Either interpreter may be left out.

1. sgdisc (this interpreter) writes noiseless point-source visibilities, V = F exp(-2 pi i (u l + v m)),
   F = 10 mJy at (l, m) = (+0.3", +0.1") (East, North), 345 GHz, dec -24, for C40-1, C40-6, C40-8
   and C43-10, 30 min, 60 s dumps, default Stokes XX/YY (and Stokes I for C40-1).
2. pyuvdata: reads each file (warnings listed), compares uvw with sgdisc's (u, v, w), the data
   with F exp(+2 pi i (u l + v m)) (its convention: UVData._apply_w_proj multiplies by
   exp(-2 pi i dw/lambda)) and recomputes uvw from the antenna table and times.
3. CASA: importuvfits, the MS columns (UVW = -(u, v, w) lambda, DATA, WEIGHT, TIME), and a
   natural-weighted tclean dirty image of the C40-6 file, whose peak must sit at (+0.3", +0.1").
4. CASA on sgdisc's own Measurement Set of the C40-6 table (``sgdisc.observe.ms.write_ms``, written
   when python-casacore is installed here): its columns against the importuvfits MS, listobs, and
   tclean's dirty peak position.

Prints a table, writes WORKDIR/uvfits_external_check.json and figures/uvfits_casa_check.png.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
FIG = os.path.join(os.path.dirname(HERE), "figures", "uvfits_casa_check.png")
L_AS, M_AS, FLUX = 0.3, 0.1, 0.01
CASES = (("C40-1", "I"), ("C40-1", "XXYY"), ("C40-6", "XXYY"), ("C40-8", "XXYY"), ("C43-10", "XXYY"))

PYUVDATA_CHECK = r'''
import json, sys, warnings, numpy as np
from pyuvdata import UVData
import pyuvdata
out = []
for f in sys.argv[1:]:
    tr = np.load(f.replace(".uvfits", "_truth.npz"))
    with warnings.catch_warnings(record=True) as wl:
        warnings.simplefilter("always")
        uvd = UVData.from_file(f)
    lam = 2.99792458e8 / uvd.freq_array.ravel()[0]
    uvw = uvd.uvw_array / lam
    d = uvd.data_array[:, 0, 0]
    expect = tr["flux"] * np.exp(2j * np.pi * (uvw[:, 0] * tr["l"] + uvw[:, 1] * tr["m"]))
    tmp = uvd.copy(); tmp.set_uvws_from_antenna_positions()
    out.append({"file": f, "pyuvdata": pyuvdata.__version__, "warnings": [str(w.message)[:160] for w in wl],
                "pols": [int(p) for p in uvd.polarization_array],
                "uvw_minus_sgdisc_rel": float(np.max(np.abs(uvw - np.stack([tr["u"], tr["v"], tr["w"]], -1))) / np.abs(tr["u"]).max()),
                "data_minus_expected": float(np.max(np.abs(d - expect)) / tr["flux"]),
                "data_minus_opposite_sign": float(np.max(np.abs(d - np.conj(expect))) / tr["flux"]),
                "uvw_antpos_minus_file_m": float(np.max(np.abs(tmp.uvw_array - uvd.uvw_array))),
                "max_baseline_m": float(np.max(np.hypot(uvd.uvw_array[:, 0], uvd.uvw_array[:, 1])))})
print(json.dumps(out))
'''

CASA_CHECK = r'''
import json, os, shutil, sys, numpy as np
from casatasks import importuvfits, tclean
from casatools import table, image
import casatools
f, work = sys.argv[1], sys.argv[2]
tr = np.load(f.replace(".uvfits", "_truth.npz"))
ms = work + "/casa_check.ms"; img = work + "/casa_check"
shutil.rmtree(ms, ignore_errors=True)
for ext in (".image", ".psf", ".pb", ".residual", ".model", ".sumwt", ".weight"):
    shutil.rmtree(img + ext, ignore_errors=True)
importuvfits(fitsfile=f, vis=ms)
tb = table(); tb.open(ms)
uvw = tb.getcol("UVW"); data = tb.getcol("DATA"); wt = tb.getcol("WEIGHT"); tm = tb.getcol("TIME"); tb.close()
tb.open(ms + "/FIELD"); pd = tb.getcol("PHASE_DIR").ravel(); tb.close()
lam = 2.99792458e8 / float(tr["freq"])
res = {"casatools": casatools.version_string(),
       "uvw_plus_sgdisc_m": float(np.max(np.abs(uvw.T + np.stack([tr["u"], tr["v"], tr["w"]], -1) * lam))),
       "data_minus_sgdisc_rel": float(np.max(np.abs(data[:, 0] - tr["vis"][None])) / float(tr["flux"])),
       "weight_times_2sigma2_minus_1": float(np.max(np.abs(wt * 2 * tr["sigma"][None] ** 2 - 1))),
       "time_minus_s": float(np.max(np.abs(tm / 86400.0 + 2400000.5 - tr["jd"])) * 86400)}
tclean(vis=ms, imagename=img, imsize=256, cell="0.01arcsec", niter=0, weighting="natural", specmode="mfs", stokes="I")
ia = image(); ia.open(img + ".image"); pix = ia.getchunk()[:, :, 0, 0]; cs = ia.coordsys(); ia.close()
i, j = np.unravel_index(np.argmax(pix), pix.shape)
sub = lambda a, k: k + 0.5 * (a[k - 1] - a[k + 1]) / (a[k - 1] - 2 * a[k] + a[k + 1])
w = cs.toworld([sub(pix[:, j], i), sub(pix[i, :], j), 0, 0], "n")["numeric"]
res["peak_jy_beam"] = float(pix.max())
res["peak_east_arcsec"] = float(np.degrees(w[0] - pd[0]) * np.cos(pd[1]) * 3600)
res["peak_north_arcsec"] = float(np.degrees(w[1] - pd[1]) * 3600)
np.save(work + "/casa_check_dirty.npy", pix)
own = f.replace(".uvfits", ".ms")  # sgdisc.observe.ms.write_ms of the same table: opened as CASA's own MS
if os.path.isdir(own):
    cols = {}
    for subt, col in (("", "UVW"), ("", "DATA"), ("", "WEIGHT"), ("", "SIGMA"), ("", "TIME"), ("", "ANTENNA1"),
                     ("", "ANTENNA2"), ("/ANTENNA", "POSITION"), ("/FIELD", "PHASE_DIR"),
                     ("/SPECTRAL_WINDOW", "CHAN_FREQ"), ("/POLARIZATION", "CORR_TYPE")):
        vals = []
        for m in (ms, own):
            tb.open(m + subt); vals.append(tb.getcol(col)); tb.close()
        a, b = (np.asarray(v) for v in vals)
        cols[(subt[1:] + "." if subt else "") + col] = float(np.max(np.abs(a - b))) if a.shape == b.shape else f"shape {a.shape} vs {b.shape}"
    res["ms_vs_importuvfits_max_abs"] = cols
    from casatasks import listobs
    res["ms_listobs_ok"] = bool(listobs(vis=own, listfile=work + "/own_listobs.txt", overwrite=True))
    for ext in (".image", ".psf", ".pb", ".residual", ".model", ".sumwt", ".weight"):
        shutil.rmtree(img + "_ms" + ext, ignore_errors=True)
    tclean(vis=own, imagename=img + "_ms", imsize=256, cell="0.01arcsec", niter=0, weighting="natural", specmode="mfs", stokes="I")
    ia.open(img + "_ms.image"); pix2 = ia.getchunk()[:, :, 0, 0]; cs2 = ia.coordsys(); ia.close()
    i, j = np.unravel_index(np.argmax(pix2), pix2.shape)
    w = cs2.toworld([sub(pix2[:, j], i), sub(pix2[i, :], j), 0, 0], "n")["numeric"]
    res["ms_peak_jy_beam"] = float(pix2.max())
    res["ms_peak_east_arcsec"] = float(np.degrees(w[0] - pd[0]) * np.cos(pd[1]) * 3600)
    res["ms_peak_north_arcsec"] = float(np.degrees(w[1] - pd[1]) * 3600)
    res["ms_dirty_minus_importuvfits_dirty_rel"] = float(np.max(np.abs(pix2 - pix)) / pix.max())
print(json.dumps(res))
'''


def write_cases(work):
    from sgdisc.observe import Scene, uvfits
    from sgdisc.observe.beam import Beam
    from sgdisc.observe.simulate import Observation, coverage

    lr, mr = np.radians(L_AS / 3600.0), np.radians(M_AS / 3600.0)
    files = []
    for arr, stokes in CASES:
        sc = Scene(freq_ghz=345.0, array=arr, time_s=1800.0, integration_s=60.0, mode="uv", dec_deg=-24.0)
        cov = coverage(sc)
        vis = FLUX * np.exp(-2j * np.pi * (cov.u * lr + cov.v * mr))
        obs = Observation(image=np.zeros((2, 2)), pixel_arcsec=0.01, freq_ghz=345.0, beam=Beam(1.0, 1.0, 0.0),
                          rms_jy_beam=1.0, sigma_vis_jy=1.0, mode="uv", mode_reason="check", flux_model_jy=FLUX,
                          flux_recovered_jy=FLUX, scene=sc, ra_deg=70.0, dec_deg=-24.0, extras={"vis": vis})
        t = uvfits.from_observation(obs, object_name="point source")
        f = os.path.join(work, f"pt_{arr}_{stokes}.uvfits")
        uvfits.write_uvfits(f, t, stokes=stokes)
        if arr == "C40-6" and stokes == "XXYY":  # the same table as a Measurement Set, if python-casacore is here
            try:
                from sgdisc.observe import ms

                ms.write_ms(f.replace(".uvfits", ".ms"), t, overwrite=True)
            except ValueError as exc:
                print(f"no Measurement Set check: {exc}")
        np.savez(f.replace(".uvfits", "_truth.npz"), u=t.u, v=t.v, w=t.w, vis=t.vis, sigma=t.sigma, jd=t.time_jd,
                 l=lr, m=mr, flux=FLUX, freq=345e9)
        files.append(f)
    return files


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("work", help="scratch directory")
    ap.add_argument("--pyuvdata-python", default=None)
    ap.add_argument("--casa-python", default=None)
    ap.add_argument("--casa-config", default=None, help="absolute path of CASA's offline config.py")
    a = ap.parse_args(argv)
    os.makedirs(a.work, exist_ok=True)
    work = os.path.abspath(a.work)
    files = write_cases(work)
    results = {}
    if a.pyuvdata_python:
        r = subprocess.run([a.pyuvdata_python, "-c", PYUVDATA_CHECK, *files], capture_output=True, text=True, cwd=work)
        if r.returncode:
            raise RuntimeError(r.stderr[-3000:])
        results["pyuvdata"] = json.loads(r.stdout.strip().splitlines()[-1])
        print(f"pyuvdata {results['pyuvdata'][0]['pyuvdata']}")
        print(f"{'file':<22} {'pols':>8} {'|uvw-sgdisc|/|u|max':>19} {'|V-F e^+2pi i ul|/F':>19} "
              f"{'opposite sign':>13} {'uvw(antpos)-uvw [m]':>19} {'B_max [m]':>9} warnings")
        for x in results["pyuvdata"]:
            print(f"{os.path.basename(x['file']):<22} {str(x['pols']):>8} {x['uvw_minus_sgdisc_rel']:>19.2e} "
                  f"{x['data_minus_expected']:>19.2e} {x['data_minus_opposite_sign']:>13.2f} "
                  f"{x['uvw_antpos_minus_file_m']:>19.3f} {x['max_baseline_m']:>9.0f} {len(x['warnings'])}")
    if a.casa_python:
        env = dict(os.environ)
        if a.casa_config:
            env["CASASITECONFIG"] = a.casa_config
        f = next(x for x in files if "C40-6" in x)
        r = subprocess.run([a.casa_python, "-c", CASA_CHECK, f, work], capture_output=True, text=True, cwd=work, env=env)
        if r.returncode:
            raise RuntimeError(r.stderr[-3000:])
        results["casa"] = json.loads(r.stdout.strip().splitlines()[-1])
        c = results["casa"]
        print(f"CASA {c['casatools']}: importuvfits of {os.path.basename(f)}: MS UVW + sgdisc uvw lambda "
              f"{c['uvw_plus_sgdisc_m']:.1e} m, DATA - V {c['data_minus_sgdisc_rel']:.1e} F, WEIGHT x 2 sigma_I^2 - 1 "
              f"{c['weight_times_2sigma2_minus_1']:.1e}, TIME {c['time_minus_s'] * 1e3:.2f} ms; tclean dirty peak "
              f"{c['peak_jy_beam'] * 1e3:.3f} mJy/beam at {c['peak_east_arcsec']:+.4f}\" E {c['peak_north_arcsec']:+.4f}\" N "
              f"(source at {L_AS:+.4f}\" E {M_AS:+.4f}\" N)")
        if "ms_vs_importuvfits_max_abs" in c:
            print("sgdisc's own Measurement Set (sgdisc.observe.ms) against CASA's importuvfits MS of the same "
                  "table, max |difference| per column:")
            for k, v in c["ms_vs_importuvfits_max_abs"].items():
                print(f"  {k:<28} {v:.3g}" if not isinstance(v, str) else f"  {k:<28} {v}")
            print(f"  listobs ok: {c['ms_listobs_ok']}; tclean dirty peak {c['ms_peak_jy_beam'] * 1e3:.3f} mJy/beam at "
                  f"{c['ms_peak_east_arcsec']:+.4f}\" E {c['ms_peak_north_arcsec']:+.4f}\" N; dirty image - "
                  f"importuvfits dirty image: {c['ms_dirty_minus_importuvfits_dirty_rel']:.1e} of the peak")
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        pix = np.load(os.path.join(work, "casa_check_dirty.npy"))  # CASA order [x (RA), y (Dec)]
        n, cell = pix.shape[0], 0.01
        ext = [(n // 2 + 0.5) * cell, -(n // 2 - 0.5) * cell, -(n // 2 + 0.5) * cell, (n // 2 - 0.5) * cell]
        fig, ax = plt.subplots(figsize=(4.6, 4.2))
        im = ax.imshow(pix.T * 1e3, origin="lower", extent=ext, cmap="inferno")
        ax.plot([L_AS], [M_AS], "c+", ms=14, mew=1.5, label="sgdisc source position")
        ax.plot([0], [0], "wx", ms=8, label="phase centre")
        ax.set_xlim(0.8, -0.8)
        ax.set_ylim(-0.8, 0.8)
        ax.set_xlabel("offset East [arcsec]")
        ax.set_ylabel("offset North [arcsec]")
        ax.set_title("CASA importuvfits + tclean of sgdisc UVFITS", fontsize=9)
        fig.colorbar(im, ax=ax, label="mJy/beam")
        ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        os.makedirs(os.path.dirname(FIG), exist_ok=True)
        fig.savefig(FIG, dpi=120)
        print(f"saved {FIG}")
    with open(os.path.join(work, "uvfits_external_check.json"), "w") as fh:
        json.dump(results, fh, indent=1)


if __name__ == "__main__":
    sys.exit(main())
