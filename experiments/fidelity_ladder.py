"""The fidelity ladder: from ``auto`` to ``max`` one choice at a time, on one scene.

``fidelity_auto_vs_max.py`` found auto and max far apart on Hall et al. (2016) Fig. 6.8a
(Mdot = 2.8e-7 Msun/yr, R = 100 au, 140 pc, 220 GHz, C40-8 1 h). This script separates the
causes. Each rung is ``pipeline.run(fidelity="max", force=...)`` with some of max's choices
replaced by auto's (same seed, same uv coverage, hence the same thermal-noise realisation):

  auto        the auto chain (semi-analytic T, 1 size, thin image, beam grid)
  sa-3d       semi-analytic T, 1 size, 3D ray trace on max's beam/3 grid
  2d-1        mcrt-2d (star + accretion + T_irr), 1 size
  2d-N        mcrt-2d, all sizes
  3d-1        mcrt-3d, 1 size
  max         mcrt-3d, all sizes
(the Monte Carlo rungs with the pipeline's diffusion fill-in, tau_all = 3; mcrt-3d is the hybrid of
docs/rt.md: phi-averaged absorbed energy per ring, 3D diffusion in the thick interior)

Per rung: total flux, peak/sigma, S/N_spiral (debiased and raw), p, the arm check, the MC image
noise in units of sigma (Monte Carlo rungs), what the diffusion fill-in did, and the rms / max of
the difference of the noisy images from max's inside the disc in units of sigma; the wall time.
Sky and observed images go to figures/fidelity_ladder[_TAG].npz (float32, not committed); the
table to figures/fidelity_ladder[_TAG].json after every rung (``--resume`` keeps finished
rungs). ``--figure`` redraws figures/fidelity_ladder.png from fidelity_ladder.json and, if
present, fidelity_ladder_fill_only.json (session 3: fill-in by statistics only, bare mcrt-3d) and
fidelity_ladder_before_diffusion.json (the same ladder before the MC had its diffusion fill-in).

    python3 experiments/fidelity_ladder.py [--mdot 2.8e-7] [--freq 220] [--photons 200000] [--resume] [--figure]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import tempfile
import time

import numpy as np

from sgdisc import pipeline
from sgdisc.observe import read_image

ROOT = pathlib.Path(__file__).resolve().parents[1]
RUNGS = [
    ("auto", "auto", {}),
    ("sa-3d", "max", {"temperature": "semi-analytic", "n_sizes": 1}),
    ("2d-1", "max", {"temperature": "mcrt-2d", "n_sizes": 1}),
    ("2d-N", "max", {"temperature": "mcrt-2d"}),
    ("3d-1", "max", {"n_sizes": 1}),
    ("max", "max", {}),
]


def figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sets = [("now: fill-in with tau_all = 3, mcrt-3d hybrid", ROOT / "figures" / "fidelity_ladder.json"),
            ("fill-in only, bare mcrt-3d (session 3)", ROOT / "figures" / "fidelity_ladder_fill_only.json"),
            ("bare MC (before the fill-in)", ROOT / "figures" / "fidelity_ladder_before_diffusion.json")]
    sets = [(lab, json.loads(p.read_text())["rows"]) for lab, p in sets if p.exists()]
    names = [r[0] for r in RUNGS]
    fig, ax = plt.subplots(1, 4, figsize=(16, 4.2))
    wd = 0.8 / len(sets)
    for j, (lab, rows) in enumerate(sets):
        x = np.array([i for i, n in enumerate(names) if n in rows], dtype=float) + (j - (len(sets) - 1) / 2) * wd
        rr = [rows[n] for n in names if n in rows]
        ax[0].bar(x, [r["flux_jy"] for r in rr], wd, label=lab)
        ax[1].bar(x, [r["peak_snr"] for r in rr], wd, label=lab)
        ax[2].bar(x, [r["snr_spiral"] for r in rr], wd, label=lab + " (debiased)")
        ax[2].scatter(x, [np.nan if r.get("snr_spiral_raw") is None else r["snr_spiral_raw"] for r in rr], marker="_", s=200, color="k", zorder=3,
                      label="raw (MC noise included)" if j == 0 else None)
        ax[3].bar(x, [(r.get("mc_noise_over_sigma") or {}).get(next(iter(r.get("mc_noise_over_sigma") or {"": 0})), 0)
                      for r in rr], wd, label=lab)
    ax[3].axhline(0.2, color="r", ls="--", lw=1, label="0.2σ target")
    for a, t in zip(ax, ("total flux [Jy]", "peak / σ", "S/N$_{spiral}$", "MC image noise / σ (part scatter)")):
        a.set_xticks(range(len(names)))
        a.set_xticklabels(names, fontsize=8)
        a.set_title(t, fontsize=9)
        a.legend(fontsize=7)
    doc = json.loads((ROOT / "figures" / "fidelity_ladder.json").read_text())["scene"]
    fig.suptitle(f"fidelity ladder, auto -> max one choice at a time: Mdot {doc['disc']['mdot_msun_yr']:.2g} Msun/yr, "
                 f"{doc['scene']['freq_ghz'][0]:g} GHz, {doc['scene']['distance_pc']:g} pc, "
                 f"{doc['rt']['n_photons']:.0e} packets (C40-8 1 h, same noise seed)", fontsize=10)
    fig.tight_layout()
    fig.savefig(ROOT / "figures" / "fidelity_ladder.png", dpi=110)
    print("wrote figures/fidelity_ladder.png")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mdot", type=float, default=2.8e-7)
    ap.add_argument("--freq", type=float, default=220.0)
    ap.add_argument("--distance", type=float, default=140.0)
    ap.add_argument("--photons", type=int, default=200_000)
    ap.add_argument("--rungs", default=",".join(r[0] for r in RUNGS))
    ap.add_argument("--tag", default="")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--figure", action="store_true", help="only redraw the figure")
    args = ap.parse_args()
    if args.figure:
        return figure()
    stem = "fidelity_ladder" + (f"_{args.tag}" if args.tag else "")
    out_json, out_npz = ROOT / "figures" / f"{stem}.json", ROOT / "figures" / f"{stem}.npz"
    done = json.loads(out_json.read_text()) if (args.resume and out_json.exists()) else {"rows": {}}
    arrays = dict(np.load(out_npz)) if (args.resume and out_npz.exists()) else {}
    doc = {"disc": {"mdot_msun_yr": args.mdot}, "rt": {"n_photons": args.photons},
           "scene": {"freq_ghz": [args.freq], "distance_pc": args.distance}}
    done["scene"] = doc
    band = f"{args.freq:g}GHz"
    want = args.rungs.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        for name, level, force in RUNGS:
            if name not in want or name in done["rows"]:
                continue
            cfg = pipeline.validate_config({**doc, "fidelity": level})
            out = pathlib.Path(tmp) / name
            t0 = time.perf_counter()
            s = pipeline.run(cfg, out_dir=out, previews=False, log=None, force=force)
            wall = time.perf_counter() - t0
            o = s["observations"][band]
            sky = read_image(out / f"sky_{band}.fits")[0]
            obs = read_image(out / f"obs_{band}.fits")[0]
            arrays[f"{name}_sky"] = sky.astype(np.float32)
            arrays[f"{name}_obs"] = obs.astype(np.float32)
            done["rows"][name] = {
                "force": force, "level": level, "wall_s": wall, "timings_s": s["timings_s"],
                "choices": {k: v["value"] for k, v in s["fidelity"]["choices"].items()},
                "flux_jy": o["flux_model_jy"], "peak_snr": o["peak_snr"], "snr_spiral": o["snr_spiral"],
                "snr_spiral_raw": o["snr_spiral_raw"], "p": o["p_detect_spiral"],
                "arm_noisy": o["spiral_check_noisy"]["detected"], "arm_fraction": o["spiral_check_noisy"]["fraction"],
                "mc_noise_over_sigma": s["fidelity"]["choices"].get("n_photons", {}).get("mc_noise_over_sigma"),
                "diffusion": s["fidelity"]["choices"]["temperature"].get("diffusion"),
                "rms_jy_beam": o["rms_jy_beam"], "pixel_arcsec": s["image"]["pixel_arcsec"],
                "r_edge_arcsec": s["disc"]["r_edge_au"] / args.distance}
            print(f"{name:6s} flux {o['flux_model_jy']:.4g} Jy  peak/sigma {o['peak_snr']:.4g}  "
                  f"S/N_spiral {o['snr_spiral']:.4g}  arm {o['spiral_check_noisy']['detected']}  {wall:.0f} s",
                  flush=True)
            out_json.write_text(json.dumps(done, indent=1, default=pipeline._json_default))
            np.savez_compressed(out_npz, **arrays)
    rows = done["rows"]
    if "max" in rows:
        ref = arrays["max_obs"]
        for name, r in rows.items():
            a = arrays[f"{name}_obs"]
            if a.shape != ref.shape:
                continue
            n = a.shape[0]
            y, x = np.indices(a.shape)
            rad = np.hypot(y - (n - 1) / 2, x - (n - 1) / 2) * r["pixel_arcsec"]
            d = (a - ref)[rad <= r["r_edge_arcsec"]] / r["rms_jy_beam"]
            r["dimage_rms_sigma"] = float(np.sqrt(np.mean(d ** 2)))
            r["dimage_max_sigma"] = float(np.max(np.abs(d)))
        out_json.write_text(json.dumps(done, indent=1, default=pipeline._json_default))
    print(f"{'rung':6s} {'flux':>8s} {'peak/s':>8s} {'S/N_sp':>8s} {'dI rms':>8s} {'dI max':>8s} {'wall':>6s}")
    for name, r in rows.items():
        print(f"{name:6s} {r['flux_jy']:8.4g} {r['peak_snr']:8.4g} {r['snr_spiral']:8.4g} "
              f"{r.get('dimage_rms_sigma', float('nan')):8.3g} {r.get('dimage_max_sigma', float('nan')):8.3g} "
              f"{r['wall_s']:6.0f}")


if __name__ == "__main__":
    main()
