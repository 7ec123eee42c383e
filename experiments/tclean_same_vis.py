"""CASA side of experiments/clean_vs_tclean.py: tclean the visibilities sgdisc exported (run with the
casatools/casatasks Python of a separate virtual environment; never an sgdisc dependency).

    python experiments/clean_vs_tclean.py RUN --export DIR          # sgdisc's Python
    CASASITECONFIG=/abs/config.py CASA_PYTHON experiments/tclean_same_vis.py DIR 220 [hogbom|multiscale]
    python experiments/clean_vs_tclean.py RUN --compare DIR          # sgdisc's Python

Reads DIR/vis<f>.uvfits and DIR/sg<f>.npz (grid, mask radius, thermal RMS, beam), runs importuvfits
and tclean on the same grid with Briggs 0.5, the standard gridder, gain 0.1, threshold 3 x the
thermal RMS, the same circular mask (centred on pixel N/2), niter 100 000, and writes
DIR/tc<f>_<deconvolver>.npz: image, residual, model ([Dec, RA] as sgdisc's arrays), restoring
beam and the wall time of tclean. CASA writes casa-*.log files into DIR.
"""

import os
import shutil
import sys
import time

import numpy as np
from casatasks import importuvfits, tclean
from casatools import image


def main(d, f, dec="hogbom"):
    os.chdir(d)
    sg = np.load(f"sg{f}.npz")
    n, pix, r, rms = int(sg["n"]), float(sg["pix"]), float(sg["mask_r"]), float(sg["rms"])
    ms = f"vis{f}.ms"
    shutil.rmtree(ms, ignore_errors=True)
    importuvfits(fitsfile=f"vis{f}.uvfits", vis=ms)
    name = f"tc{f}_{dec}"
    for ext in ("image", "model", "residual", "psf", "pb", "sumwt", "mask", "weight"):
        shutil.rmtree(f"{name}.{ext}", ignore_errors=True)
    fwhm = np.sqrt(float(sg["bmaj"]) * float(sg["bmin"])) / pix
    kw = (dict(deconvolver="multiscale", scales=[0, int(round(fwhm)), int(round(3 * fwhm))])
          if dec == "multiscale" else dict(deconvolver="hogbom"))
    t = time.perf_counter()
    tclean(vis=ms, imagename=name, imsize=n, cell=f"{pix}arcsec", specmode="mfs", stokes="I", weighting="briggs",
           robust=0.5, niter=100000, gain=0.1, threshold=f"{3 * rms}Jy", usemask="user",
           mask=f"circle[[{n // 2}pix,{n // 2}pix],{r / pix}pix]", gridder="standard", **kw)
    dt = time.perf_counter() - t
    ia = image()
    out = {}
    for ext in ("image", "residual", "model"):
        ia.open(f"{name}.{ext}")
        out[ext] = ia.getchunk()[:, :, 0, 0].T  # CASA [RA pixel, Dec pixel] -> sgdisc [Dec, RA]
        ia.close()
    ia.open(f"{name}.image")
    bm = ia.restoringbeam()
    ia.close()
    np.savez(f"{name}.npz", t=dt, bmaj=bm["major"]["value"], bmin=bm["minor"]["value"],
             bpa=bm["positionangle"]["value"], **out)
    print(f"tclean {dec} {f} GHz: {dt:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], int(sys.argv[2]), *(sys.argv[3:4])))
