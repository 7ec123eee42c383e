"""Plan estimate vs measured peak memory (issue 14; sgdisc.plan).

Each config runs ``sgdisc.pipeline.run`` in a fresh subprocess; the child reports its peak RSS
(resource.getrusage ru_maxrss) next to the plan's peak estimate. Prints a table, writes
figures/plan_memory.png and experiments/plan_memory.json.

    python3 experiments/plan_memory.py            # the quick configs (minutes on 2 cores)
    python3 experiments/plan_memory.py tiny uv    # some of them
"""

from __future__ import annotations

import json
import pathlib
import subprocess
import sys
import tempfile

HERE = pathlib.Path(__file__).resolve().parent
TINY = {"seed": 1, "disc": {"mdot_msun_yr": 1e-7, "r_out_au": 30.0}, "spiral": {"m": 4},
        "scene": {"freq_ghz": [345.0], "distance_pc": 50.0, "array": "C40-3", "time_s": 600.0, "mode": "beam"}}


def _with(doc, **sections):
    out = json.loads(json.dumps(doc))
    for sec, kv in sections.items():
        if isinstance(kv, dict):
            out.setdefault(sec, {}).update(kv)
        else:
            out[sec] = kv
    return out


CONFIGS = {
    "tiny": TINY,
    "tiny-uv": _with(TINY, scene={"mode": "uv"}),
    "thin-1k": _with(TINY, disc={"r_out_au": 100.0}, scene={"distance_pc": 30.0, "array": "C40-6"}),
    "default": {},
    # auto rescales the packets up to 1e6 for this scene: > 40 min on a loaded 2-core machine
    "mcrt-2d": _with(TINY, rt={"temperature": "mcrt-2d", "n_photons": 30000}),
}
QUICK = ("tiny", "tiny-uv", "thin-1k", "default")

CHILD = r"""
import json, resource, sys, time
from sgdisc import pipeline, plan
doc = json.loads(sys.argv[1])
cfg = pipeline.validate_config(doc)
p = plan.plan_run(cfg, check=False)
t = time.perf_counter()
pipeline.run(cfg, out_dir=sys.argv[2], previews=False, log=None)
wall = time.perf_counter() - t
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0
print(json.dumps({"estimate_bytes": p.peak_bytes, "measured_bytes": rss, "estimate_s": p.time_s, "wall_s": wall,
                  "stages": {s.name: s.bytes for s in p.stages}}))
"""


def measure(doc: dict) -> dict:
    with tempfile.TemporaryDirectory() as d:
        r = subprocess.run([sys.executable, "-c", CHILD, json.dumps(doc), d + "/out"], capture_output=True,
                           text=True, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(names):
    rows = {}
    print(f"{'config':<10s} {'estimate':>10s} {'measured':>10s} {'ratio':>6s} {'est. time':>10s} {'wall':>8s}")
    for n in names:
        r = measure(CONFIGS[n])
        rows[n] = r
        print(f"{n:<10s} {r['estimate_bytes'] / 2**20:8.0f}MB {r['measured_bytes'] / 2**20:8.0f}MB "
              f"{r['estimate_bytes'] / r['measured_bytes']:6.2f} {r['estimate_s']:9.1f}s {r['wall_s']:7.1f}s",
              flush=True)
    (HERE / "plan_memory.json").write_text(json.dumps(rows, indent=1))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 4))
        m = [rows[n]["measured_bytes"] / 2**30 for n in rows]
        e = [rows[n]["estimate_bytes"] / 2**30 for n in rows]
        ax.loglog(m, e, "o")
        for n, x, y in zip(rows, m, e):
            ax.annotate(n, (x, y), fontsize=8)
        lim = [min(m + e) / 1.5, max(m + e) * 1.5]
        ax.plot(lim, lim, "k-", lw=0.8)
        ax.plot(lim, [2 * x for x in lim], "k:", lw=0.8)
        ax.plot(lim, [x / 2 for x in lim], "k:", lw=0.8)
        ax.set_xlabel("measured peak RSS [GiB]")
        ax.set_ylabel("plan estimate [GiB]")
        ax.set_title("sgdisc.plan: estimate vs measured (dotted: 2x)")
        fig.tight_layout()
        fig.savefig(HERE.parent / "figures" / "plan_memory.png", dpi=110)
    except ImportError:  # pragma: no cover
        pass


if __name__ == "__main__":
    main(sys.argv[1:] or list(QUICK))
