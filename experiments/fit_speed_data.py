"""The "A8" visibilities of experiments/fit_speed.py: CASA's simobserve of case A's Hyperion sky
(tests/data/othercode/case_A/sky.fits: the 100 au disc at 140 pc, 220 GHz) with the long-baseline
C40-8 configuration, 1 h at transit, tsys-atm noise. Integrations of 10 s (not case A's 60 s) so
that the 40 antennas give 360 x 780 = 280 800 rows, the ~3e5 visibilities of the issue. The
observation is experiments/othercode_data.py's step 'casa' (simobserve, SIGMA from noisy - clean,
UVFITS export, tclean), run on a work case "A8" whose settings are case A's with the array and
integration replaced; the products stay in $OTHERCODE_WORK/case_A8 (git-ignored, 16 MB of UVFITS).

    <casa venv>/bin/python experiments/fit_speed_data.py [--integration-s 10] [--array alma.cycle4.8.cfg]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import shutil
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

import othercode_data as ocd  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--name", default="A8", help="work case name (directory case_<name>)")
    ap.add_argument("--array", default="alma.cycle4.8.cfg")
    ap.add_argument("--integration-s", type=float, default=10.0)
    a = ap.parse_args(argv)
    c = dict(ocd.CASES["A"], array=a.array, integration_s=a.integration_s)
    wd = ocd.case_dir(a.name)
    np.savez(wd / "inputs.npz", case=json.dumps(c))  # step_casa reads only the case settings from it
    shutil.copy(ocd.PACK / "case_A" / "sky.fits", wd / "sky.fits")
    ocd.step_casa(a.name)


if __name__ == "__main__":
    main()
