"""Issue 14: the plan's memory estimate against the measured peak RSS (resource.getrusage in a
fresh subprocess), within 2x. The stage test runs one thin-disc image (the stage that grew to
117 GiB at distance_pc = 1e-6); the slow test a whole small run (experiments/plan_memory.py has
the table over more configs)."""

import json
import subprocess
import sys

import pytest

from sgdisc import pipeline, plan

STAGE = r"""
import json, resource, sys
import numpy as np
import sgdisc
from sgdisc import constants as const, structure
from sgdisc.rt import Star, thin
npix = int(sys.argv[1])
prof = sgdisc.solve_disc(1e-7, 30.0)
spiral = structure.make_spiral_params(m=4)
star = Star(2.325 * const.R_SUN, 4350.0, const.M_SUN)
np.asarray(thin.thin_disc_image(prof, spiral, [220.0], thin.PixelGrid(8, 0.1, 3), distance_pc=50.0, star=star))
r0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
np.asarray(thin.thin_disc_image(prof, spiral, [220.0], thin.PixelGrid(npix, 1.4 / npix, 3), distance_pc=50.0,
                                star=star))
print(json.dumps({"delta": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0 - r0}))
"""


def _child(code, *args):
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # 5-20 s: a fresh interpreter, JAX and two compilations
def test_thin_image_stage_memory_within_2x():
    npix = 512  # 2.4e6 sub-pixels: ~0.3 GiB, far above the allocator's noise
    measured = _child(STAGE, npix)["delta"]
    estimate = (npix * 3) ** 2 * (plan.B_PER_SUBPIXEL + plan.B_PER_SUBPIXEL_FREQ)
    assert 0.5 < estimate / measured < 2.0, (estimate, measured)


RUN = r"""
import json, resource, sys
from sgdisc import pipeline, plan
cfg = pipeline.validate_config(json.loads(sys.argv[1]))
est = plan.plan_run(cfg, check=False).peak_bytes
pipeline.run(cfg, out_dir=sys.argv[2], previews=False, log=None)
print(json.dumps({"estimate": est, "measured": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0}))
"""


@pytest.mark.slow
def test_small_run_peak_memory_within_2x(tmp_path):
    doc = {"disc": {"mdot_msun_yr": 1e-7, "r_out_au": 100.0}, "spiral": {"m": 4},
           "scene": {"freq_ghz": [345.0], "distance_pc": 30.0, "array": "C40-6", "time_s": 600.0, "mode": "beam"}}
    r = _child(RUN, json.dumps(doc), tmp_path / "out")
    assert 0.5 < r["estimate"] / r["measured"] < 2.0, r
    assert pipeline.validate_config(doc)  # the config is a valid scene
